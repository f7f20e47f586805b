#!/usr/bin/env python3
"""Time the Python peers of the cofl-geom kernels on the maps the Rust bench wrote.

    COFL_BENCH_MAPS=target/bench-maps cargo bench -p cofl-geom --bench geom
    python3 tools/bench_geom_peers.py target/bench-maps      # prints JSON {map: {kernel: seconds}}

Peers (single thread, what a Python user would call):
  edt            scipy.ndimage.distance_transform_edt(free)
  dijkstra       skimage.graph.MCP_Geometric(cost with inf on obstacles, fully_connected=True)
                 .find_costs(sources)   (construction included)
  gaussian_sobel scipy.ndimage.gaussian_filter(field, 2.0) then sobel along both axes
"""
import json
import os
import sys
import timeit

os.environ.setdefault("OMP_NUM_THREADS", "1")
import numpy as np  # noqa: E402
import scipy.ndimage as ndi  # noqa: E402
from skimage.graph import MCP_Geometric  # noqa: E402

SIGMA = 2.0


def best_per_call(fn, budget=1.5):
    """Median over 7 repeats of the mean time per call, with enough calls for ~budget/7 s each."""
    n, t = 1, 0.0
    while True:
        t = timeit.timeit(fn, number=n)
        if t > 0.05:
            break
        n *= 2
    number = max(1, int(n * (budget / 7) / t))
    times = sorted(timeit.repeat(fn, number=number, repeat=7))
    return times[3] / number


def main():
    d = sys.argv[1] if len(sys.argv) > 1 else "target/bench-maps"
    out = {}
    for name in ["free224", "clutter224", "free512", "clutter512"]:
        free = np.load(f"{d}/{name}_free.npy").astype(bool)
        cost = np.load(f"{d}/{name}_cost.npy").astype(np.float64)
        src = np.argwhere(np.load(f"{d}/{name}_sources.npy") != 0)
        field = np.load(f"{d}/{name}_field.npy").astype(np.float32)
        mcp_cost = np.where(free, cost, np.inf)
        starts = [tuple(p) for p in src]

        def mcp():
            MCP_Geometric(mcp_cost, fully_connected=True).find_costs(starts)

        def gs():
            s = ndi.gaussian_filter(field, SIGMA)
            ndi.sobel(s, axis=0)
            ndi.sobel(s, axis=1)

        out[name] = {
            "edt": best_per_call(lambda: ndi.distance_transform_edt(free)),
            "dijkstra": best_per_call(mcp),
            "gaussian_sobel": best_per_call(gs),
        }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
