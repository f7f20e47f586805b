#!/usr/bin/env python3
"""Golden fixtures for cofl-geom, computed by scipy and scikit-image.

    pip install numpy scipy scikit-image
    python3 tools/make_geom_fixtures.py        # writes cofl-geom/tests/fixtures/

Each case is a few small .npy files: the input(s) and the peer's output. The Rust test
`cofl-geom/tests/geom/golden.rs` reads them and compares within 1e-5.
"""
import json
import pathlib

import numpy as np
import scipy
import scipy.ndimage as ndi
import skimage
from skimage.graph import MCP_Geometric

OUT = pathlib.Path(__file__).resolve().parent.parent / "cofl-geom" / "tests" / "fixtures"
rng = np.random.default_rng(20261212)


def save(name, arr):
    np.save(OUT / f"{name}.npy", np.ascontiguousarray(arr))


def blob_mask(shape, n_blobs, p_noise):
    """Free-space-like mask: random discs and rectangles as obstacles plus salt noise."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    free = np.ones(shape, dtype=bool)
    for _ in range(n_blobs):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        if rng.uniform() < 0.5:
            r = rng.uniform(1, max(2, min(h, w) / 5))
            free &= (yy + 0.5 - cy) ** 2 + (xx + 0.5 - cx) ** 2 > r * r
        else:
            hh, hw = rng.uniform(1, h / 4), rng.uniform(1, w / 4)
            free &= ~((abs(yy + 0.5 - cy) < hh) & (abs(xx + 0.5 - cx) < hw))
    free &= rng.uniform(size=shape) > p_noise
    return free


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    cases = {}

    # Euclidean distance transform: distance of every nonzero pixel to the nearest zero pixel.
    for i, (shape, blobs, noise) in enumerate([((37, 53), 6, 0.02), ((64, 40), 10, 0.0), ((1, 29), 0, 0.2), ((48, 48), 3, 0.001)]):
        m = blob_mask(shape, blobs, noise)
        m[0, 0] = False  # at least one zero pixel
        save(f"edt_{i}_mask", m.astype(np.uint8))
        save(f"edt_{i}_scipy", ndi.distance_transform_edt(m).astype(np.float64))
        cases[f"edt_{i}"] = list(shape)

    # Gaussian filter and Sobel on float32 input (scipy keeps float32 between passes).
    for i, shape in enumerate([(31, 45), (64, 64), (5, 90)]):
        yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
        x = (rng.uniform(size=shape) + np.sin(xx / 5.0) * np.cos(yy / 7.0)).astype(np.float32)
        save(f"filt_{i}_input", x)
        for sigma in (0.7, 1.5, 3.0, 12.0):
            save(f"filt_{i}_gauss_{sigma}", ndi.gaussian_filter(x, sigma, mode="reflect", truncate=4.0))
        save(f"filt_{i}_sobel_0", ndi.sobel(x, axis=0, mode="reflect"))
        save(f"filt_{i}_sobel_1", ndi.sobel(x, axis=1, mode="reflect"))
        cases[f"filt_{i}"] = list(shape)

    # Cost-weighted geodesic: MCP_Geometric, 8-connected, edge cost ½(C(p)+C(q))·‖p−q‖.
    for i, shape in enumerate([(29, 41), (50, 50)]):
        free = blob_mask(shape, 5, 0.03)
        cost = (1.0 + 4.0 * rng.uniform(size=shape)).astype(np.float32)
        src = np.zeros(shape, dtype=bool)
        frees = np.argwhere(free)
        for k in rng.choice(len(frees), size=3, replace=False):
            src[tuple(frees[k])] = True
        mcp_cost = np.where(free, cost.astype(np.float64), np.inf)
        mcp = MCP_Geometric(mcp_cost, fully_connected=True)
        dist, _ = mcp.find_costs([tuple(p) for p in np.argwhere(src)])
        dist = np.where(free, dist, np.inf)
        save(f"mcp_{i}_free", free.astype(np.uint8))
        save(f"mcp_{i}_cost", cost)
        save(f"mcp_{i}_sources", src.astype(np.uint8))
        save(f"mcp_{i}_skimage", dist.astype(np.float64))
        cases[f"mcp_{i}"] = list(shape)

    # Connected components with 4- and 8-connectivity.
    m = rng.uniform(size=(33, 47)) > 0.55
    save("label_mask", m.astype(np.uint8))
    save("label_4", ndi.label(m, structure=ndi.generate_binary_structure(2, 1))[0].astype(np.uint32))
    save("label_8", ndi.label(m, structure=ndi.generate_binary_structure(2, 2))[0].astype(np.uint32))
    cases["label"] = [33, 47]

    meta = {"numpy": np.__version__, "scipy": scipy.__version__, "scikit-image": skimage.__version__, "cases": cases}
    (OUT / "versions.json").write_text(json.dumps(meta, indent=2) + "\n")
    print(f"wrote {len(list(OUT.glob('*.npy')))} arrays to {OUT}")


if __name__ == "__main__":
    main()
