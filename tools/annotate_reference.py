#!/usr/bin/env python3
"""Independent Python reference of `cofl annotate` (cofl-annotate/README.md, stages 1-6).

A straightforward numpy / scipy / scikit-image implementation of the procedural annotation of a
semantic bird's-eye-view map into a ground-truth flow field (the CoFL paper's Algorithm 1 and
Appendix A), with exactly the choices the crate README makes. It is used two ways:

* as an oracle: `tools/check_annotate.py` runs it and the Rust binary on random maps and compares
  every output file;
* as the "straightforward Python implementation" of the benchmark: `--bench N` times the stages
  (no file I/O) over N repeats and prints the median milliseconds of each.

Usage (same flags as `cofl annotate`, see /work/shared/docs/DESIGN.md):

    python3 tools/annotate_reference.py --semantic MAP.png --labels LABELS.tsv --target sofa \
        [--instance K] [--side left|right|top|bottom] [--start X,Y] [--lambda-safe 1] \
        [--rho-safe 5] [--w-goal 1] [--w-obs 10] [--sigma 1] [--band 2] [--points 100] --out DIR

    python3 tools/annotate_reference.py --semantic MAP.png --labels LABELS.tsv --target sofa \
        --start 0.1,0.9 --bench 20          # per-stage median ms; --out is then optional

Writes DIR/flow.npy (f32 [H,W,2]), DIR/dist_to_go_px.npy (f32 [H,W], inf unreachable),
DIR/geodesic_cost.npy (f32 [H,W], inf unreachable), DIR/free.npy (u8), DIR/goal_sources.npy (u8),
DIR/trajectory.npy (f32 [K,2], only with --start) and DIR/annotation.json.

The stages, as the README defines them:

1. free mask from the label roles; target instances = 8-connected components (scipy.ndimage.label,
   3x3 structure) of the pixels whose label has the target's name; candidate sources = free pixels
   at Euclidean distance (0, band] of the instance (obstacle target) or the instance itself (free
   target); optional side triangle of the instance's bounding box; fallback to the free pixel
   nearest the centroid (on the side when possible), ties in raster order.
2. D_free = distance_transform_edt(free) (inf without obstacles), C = 1 + lambda*max(0, rho-D_free),
   multi-source 8-connected Dijkstra (skimage.graph.MCP_Geometric, obstacles impassable) -> D_w and
   pred; D_pix(p) = |p - pred(p)| + D_pix(pred(p)) in nondecreasing D_w order.
3. D_obs = distance_transform_edt(~free).
4. Phi = w_goal*D_w (reachable free), w_obs*D_obs + b_obs (obstacles), b_obs (unreachable free).
5. gaussian_filter(Phi, sigma) (reflect, truncate 4), sobel on both axes, u = -g/(|g|+eps),
   V* = (u_x*D_pix/W, u_y*D_pix/H) on reachable free, u on obstacles, 0 on unreachable free.
6. trajectory: start pixel (snapped to the nearest reachable free pixel, ties in raster order),
   pred chain to a source, normalized (px/W, py/H), resampled to K points equally spaced in arc
   length (of the normalized polyline).
"""

import argparse
import json
import math
import os
import sys
import time

import numpy as np
import scipy.ndimage as ndi
from skimage.graph import MCP_Geometric

SIDES = ("left", "right", "top", "bottom")
EIGHT = np.ones((3, 3), dtype=int)  # the 3x3 structure of scipy.ndimage.label


class AnnotateError(Exception):
    """Bad input (the CLI's one-line error)."""


# ----------------------------------------------------------------------------------------------
# Inputs
# ----------------------------------------------------------------------------------------------


def normalize_name(name):
    """Case-insensitive, `_`, `-` and spaces equivalent (as the Rust LabelMap)."""
    return " ".join(name.lower().replace("_", " ").replace("-", " ").split())


def read_labels(path):
    """Label TSV -> {index: (name, role, targetable)}; header with index, name, role[, targetable]."""
    rows = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            line = line.rstrip("\r\n")
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            rows.append([c.strip() for c in line.split("\t")])
    if not rows:
        raise AnnotateError(f"{path}: empty label table")
    header = [c.lower() for c in rows[0]]
    try:
        ci, cn, cr = header.index("index"), header.index("name"), header.index("role")
    except ValueError:
        raise AnnotateError(f"{path}: header must hold index, name, role") from None
    ct = header.index("targetable") if "targetable" in header else None
    table = {}
    for fields in rows[1:]:
        index = int(fields[ci])
        if index in table:
            raise AnnotateError(f"{path}: index {index} defined twice")
        role = fields[cr].lower()
        if role not in ("free", "obstacle"):
            raise AnnotateError(f"{path}: role {role!r} is neither free nor obstacle")
        t = fields[ct].lower() if ct is not None and ct < len(fields) and fields[ct] else ""
        targetable = (role == "obstacle") if t == "" else t in ("yes", "true", "1")
        table[index] = (fields[cn], role, targetable)
    return table


def read_semantic(path):
    """8- or 16-bit grayscale PNG -> int array of label indices [H, W]."""
    from PIL import Image

    with Image.open(path) as im:
        if im.mode not in ("L", "I", "I;16", "I;16B"):
            raise AnnotateError(f"{path}: expected an 8- or 16-bit grayscale PNG, got mode {im.mode}")
        return np.array(im).astype(np.int64)


# ----------------------------------------------------------------------------------------------
# Stage 1: masks, instances, goal sources
# ----------------------------------------------------------------------------------------------


def on_side(bbox, side, rows, cols):
    """Boolean mask: which pixels (rows[i], cols[i]) lie on `side` of bbox = (r0, c0, r1, c1)."""
    r0, c0, r1, c1 = (float(v) for v in bbox)
    cx, cy = (c0 + c1) / 2.0, (r0 + r1) / 2.0
    hx, hy = (c1 - c0) / 2.0 + 0.5, (r1 - r0) / 2.0 + 0.5
    dx = (np.asarray(cols, dtype=np.float64) - cx) / hx
    dy = (np.asarray(rows, dtype=np.float64) - cy) / hy
    if side == "left":
        return (dx < 0) & (-dx >= np.abs(dy))
    if side == "right":
        return (dx > 0) & (dx >= np.abs(dy))
    if side == "top":
        return (dy < 0) & (-dy >= np.abs(dx))
    if side == "bottom":
        return (dy > 0) & (dy >= np.abs(dx))
    raise AnnotateError(f"unknown side {side!r}")


def compute_goal(semantic, labels, target, instance=None, side=None, band=2.0):
    """Stage 1. Returns (free [H,W] bool, sources [H,W] bool, info dict)."""
    values = np.unique(semantic)
    missing = [int(v) for v in values if int(v) not in labels]
    if missing:
        raise AnnotateError(f"label value {missing[0]} is not in the label table")
    lut = np.zeros(max(labels) + 1, dtype=bool)
    for idx, (_, role, _) in labels.items():
        lut[idx] = role == "free"
    free = lut[semantic]
    if not free.any():
        raise AnnotateError("the map has no free space")

    want = normalize_name(target)
    idx = [i for i, (name, _, _) in labels.items() if normalize_name(name) == want]
    if not idx:
        raise AnnotateError(f"target {target!r} is not a category of the label table")
    if not any(labels[i][2] for i in idx):
        raise AnnotateError(f"target {target!r} is not targetable")
    roles = {labels[i][1] for i in idx}
    if len(roles) > 1:
        raise AnnotateError(f"target {target!r} mixes free and obstacle roles")
    role = roles.pop()

    comp, n = ndi.label(np.isin(semantic, idx), structure=EIGHT)
    if n == 0:
        raise AnnotateError(f"target {target!r} is not present in the map")
    if instance is not None and not 0 <= instance < n:
        raise AnnotateError(f"instance {instance} out of range: {target!r} has {n} instance(s)")
    chosen = [instance] if instance is not None else list(range(n))

    h, w = semantic.shape
    sources = np.zeros((h, w), dtype=bool)
    slices = ndi.find_objects(comp)
    free_rows, free_cols = np.nonzero(free)  # raster order
    instances = []
    reach = int(math.ceil(band)) + 1
    for k in range(n):
        sl = slices[k]
        r0, r1, c0, c1 = sl[0].start, sl[0].stop - 1, sl[1].start, sl[1].stop - 1
        rr, cc = np.nonzero(comp[sl] == k + 1)
        rr, cc = rr + r0, cc + c0
        instances.append(
            {
                "index": k,
                "pixel_count": int(rr.size),
                "bbox": [int(r0), int(c0), int(r1), int(c1)],
                "centroid_px": [float(cc.mean()), float(rr.mean())],
                "sources": 0,
                "fallback": False,
            }
        )
    for k in chosen:
        inst = instances[k]
        r0, c0, r1, c1 = inst["bbox"]
        if role == "free":
            cand = np.zeros((h, w), dtype=bool)
            cand[r0:r1 + 1, c0:c1 + 1] = comp[r0:r1 + 1, c0:c1 + 1] == k + 1
        else:
            # Free pixels within Euclidean distance (0, band] of the instance. The EDT of ~instance
            # only needs a window around the bounding box that is `band` wider.
            wr0, wr1 = max(0, r0 - reach), min(h, r1 + reach + 1)
            wc0, wc1 = max(0, c0 - reach), min(w, c1 + reach + 1)
            mine = comp[wr0:wr1, wc0:wc1] == k + 1
            d = ndi.distance_transform_edt(~mine)
            cand = np.zeros((h, w), dtype=bool)
            cand[wr0:wr1, wc0:wc1] = (d > 0) & (d <= band) & free[wr0:wr1, wc0:wc1]
        cr, cc = np.nonzero(cand)
        if side is not None:
            keep = on_side(inst["bbox"], side, cr, cc)
            cr, cc = cr[keep], cc[keep]
        if cr.size:
            sources[cr, cc] = True
            inst["sources"] = int(cr.size)
            continue
        # Fallback: the free pixel nearest the centroid (on the side when some free pixel is).
        cx, cy = inst["centroid_px"]
        pool_r, pool_c = free_rows, free_cols
        if side is not None:
            keep = on_side(inst["bbox"], side, free_rows, free_cols)
            if keep.any():
                pool_r, pool_c = free_rows[keep], free_cols[keep]
        d2 = (pool_c - cx) ** 2 + (pool_r - cy) ** 2
        j = int(np.argmin(d2))  # first minimum = first in raster order
        sources[pool_r[j], pool_c[j]] = True
        inst["sources"] = 1
        inst["fallback"] = True
    info = {
        "role": role,
        "instances": instances,
        "chosen": chosen,
        "fallbacks": sum(instances[k]["fallback"] for k in chosen),
    }
    return free, sources, info


# ----------------------------------------------------------------------------------------------
# Stage 2: cost-weighted geodesic
# ----------------------------------------------------------------------------------------------


def geodesic(free, sources, lambda_safe=1.0, rho_safe=5.0, timings=None, round_f32=False):
    """Stage 2. Returns (D_free, cost, D_w, pred [H,W,2] (-1 = none), D_pix).

    With a dict `timings`, records the sub-steps' ms: edt_cost_ms, dijkstra_ms, d_pix_ms.
    `round_f32` rounds D_free and the cost map to float32 (as the Rust crate stores them); the
    default computes everything in float64.
    """
    t0 = time.perf_counter()
    if free.all():
        d_free = np.full(free.shape, np.inf)
    else:
        d_free = ndi.distance_transform_edt(free)
    if round_f32:
        d_free = d_free.astype(np.float32).astype(np.float64)
    cost = 1.0 + lambda_safe * np.maximum(0.0, rho_safe - d_free)
    if round_f32:
        cost = cost.astype(np.float32).astype(np.float64)
    t1 = time.perf_counter()
    mcp = MCP_Geometric(np.where(free, cost, np.inf), fully_connected=True)
    d_w, traceback = mcp.find_costs([tuple(p) for p in np.argwhere(sources)])
    d_w = np.where(free, d_w, np.inf)  # (MCP already leaves them inf; be explicit)
    offsets = np.asarray(mcp.offsets)
    reach = np.isfinite(d_w)
    pred = np.full(free.shape + (2,), -1, dtype=np.int64)
    has_pred = reach & ~sources
    rr, cc = np.nonzero(has_pred)
    off = offsets[traceback[rr, cc]]
    pred[rr, cc, 0] = rr - off[:, 0]
    pred[rr, cc, 1] = cc - off[:, 1]
    t2 = time.perf_counter()

    # D_pix along pred, in nondecreasing D_w order (pred(p) always costs strictly less than p,
    # so it is done before p). Plain Python lists keep the loop readable and reasonably fast.
    w = free.shape[1]
    step = np.where((off[:, 0] != 0) & (off[:, 1] != 0), math.sqrt(2.0), 1.0)
    d_pix = np.where(sources, 0.0, np.inf).ravel().tolist()
    order = np.argsort(d_w[rr, cc], kind="stable")
    me = (rr * w + cc)[order].tolist()
    parent = (pred[rr, cc, 0] * w + pred[rr, cc, 1])[order].tolist()
    for i, p, s in zip(me, parent, step[order].tolist()):
        d_pix[i] = d_pix[p] + s
    d_pix = np.array(d_pix).reshape(free.shape)
    if timings is not None:
        t3 = time.perf_counter()
        timings.update(edt_cost_ms=(t1 - t0) * 1e3, dijkstra_ms=(t2 - t1) * 1e3,
                       d_pix_ms=(t3 - t2) * 1e3)
    return d_free, cost, d_w, pred, d_pix


# ----------------------------------------------------------------------------------------------
# Stages 3-5: repulsion, potential, flow
# ----------------------------------------------------------------------------------------------


def repulsion(free, round_f32=False):
    """Stage 3: D_obs, distance from obstacle pixels to the nearest free pixel (0 on free)."""
    d_obs = ndi.distance_transform_edt(~free)
    return d_obs.astype(np.float32).astype(np.float64) if round_f32 else d_obs


def flow_field(free, d_w, d_pix, d_obs, w_goal=1.0, w_obs=10.0, sigma=1.0, epsilon=1e-6):
    """Stages 4-5. Returns (Phi, b_obs, u [H,W,2] f64, V* [H,W,2] f32, |grad Phi_s| [H,W])."""
    reach = free & np.isfinite(d_w)
    b_obs = float(np.max(w_goal * d_w[reach])) if reach.any() else 0.0
    phi = np.where(free, b_obs, w_obs * d_obs + b_obs)
    phi[reach] = w_goal * d_w[reach]
    smooth = ndi.gaussian_filter(phi, sigma, mode="reflect", truncate=4.0) if sigma > 0 else phi
    gx = ndi.sobel(smooth, axis=1)
    gy = ndi.sobel(smooth, axis=0)
    norm = np.hypot(gx, gy) + epsilon
    u = np.stack([-gx / norm, -gy / norm], axis=-1)
    h, w = free.shape
    v = np.zeros((h, w, 2))
    v[~free] = u[~free]
    v[reach, 0] = u[reach, 0] * d_pix[reach] / w
    v[reach, 1] = u[reach, 1] * d_pix[reach] / h
    return phi, b_obs, u, v.astype(np.float32), norm - epsilon


# ----------------------------------------------------------------------------------------------
# Stage 6: reference trajectory
# ----------------------------------------------------------------------------------------------


def start_cell(start, shape, reach):
    """Normalized start -> (cell, snapped): its pixel, or the nearest reachable one (raster ties)."""
    x, y = start
    if not (0.0 <= x <= 1.0 and 0.0 <= y <= 1.0):
        raise AnnotateError(f"start ({x}, {y}) is outside [0, 1]^2")
    h, w = shape
    r = min(max(int(math.floor(y * h)), 0), h - 1)
    c = min(max(int(math.floor(x * w)), 0), w - 1)
    if reach[r, c]:
        return (r, c), False
    rr, cc = np.nonzero(reach)
    j = int(np.argmin((rr - r) ** 2 + (cc - c) ** 2))
    return (int(rr[j]), int(cc[j])), True


def resample(poly, k):
    """K points equally spaced in arc length along a polyline [N, 2] (first and last kept)."""
    poly = np.asarray(poly, dtype=np.float64)
    if len(poly) == 1:
        return np.repeat(poly, k, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poly, axis=0).T))])
    if s[-1] == 0.0:
        return np.repeat(poly[:1], k, axis=0)
    t = np.linspace(0.0, s[-1], k)
    out = np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], axis=-1)
    out[0], out[-1] = poly[0], poly[-1]
    return out


def trajectory(pred, d_pix, start, points=100):
    """Stage 6. Returns (points [K,2] f32, raw [(r, c)...], start cell, snapped)."""
    h, w = d_pix.shape
    cell, snapped = start_cell(start, (h, w), np.isfinite(d_pix))
    raw = [cell]
    r, c = cell
    while pred[r, c, 0] >= 0:
        r, c = int(pred[r, c, 0]), int(pred[r, c, 1])
        raw.append((r, c))
    poly = [(c / w, r / h) for r, c in raw]
    return resample(poly, points).astype(np.float32), raw, cell, snapped


# ----------------------------------------------------------------------------------------------
# The whole pipeline
# ----------------------------------------------------------------------------------------------


def annotate(semantic, labels, target, instance=None, side=None, start=None, lambda_safe=1.0,
             rho_safe=5.0, w_goal=1.0, w_obs=10.0, sigma=1.0, band=2.0, points=100,
             epsilon=1e-6, round_f32=False):
    """All stages; returns a dict of every array plus per-stage timings in ms.

    `round_f32=True` rounds D_free, the cost map and D_obs to float32 like the Rust crate (the
    cross-check uses it to tell floating-point conditioning from real differences).
    """
    t = [time.perf_counter()]
    free, sources, info = compute_goal(semantic, labels, target, instance, side, band)
    t.append(time.perf_counter())
    sub = {}
    d_free, cost, d_w, pred, d_pix = geodesic(free, sources, lambda_safe, rho_safe, sub, round_f32)
    t.append(time.perf_counter())
    d_obs = repulsion(free, round_f32)
    t.append(time.perf_counter())
    phi, b_obs, u, flow, grad = flow_field(free, d_w, d_pix, d_obs, w_goal, w_obs, sigma, epsilon)
    t.append(time.perf_counter())
    traj = trajectory(pred, d_pix, start, points) if start is not None else None
    t.append(time.perf_counter())
    ms = [(b - a) * 1e3 for a, b in zip(t, t[1:])]
    return {
        "free": free, "sources": sources, "info": info, "d_free": d_free, "cost": cost,
        "d_w": d_w, "pred": pred, "d_pix": d_pix, "d_obs": d_obs, "phi": phi, "b_obs": b_obs,
        "u": u, "grad": grad, "flow": flow, "trajectory": traj,
        "timings": {"goal_ms": ms[0], "geodesic_ms": ms[1], "geodesic.edt_cost_ms": sub["edt_cost_ms"],
                    "geodesic.dijkstra_ms": sub["dijkstra_ms"], "geodesic.d_pix_ms": sub["d_pix_ms"],
                    "repulsion_ms": ms[2], "flow_ms": ms[3], "trajectory_ms": ms[4],
                    "total_ms": sum(ms)},
    }


def write_outputs(out, res, params):
    os.makedirs(out, exist_ok=True)
    np.save(os.path.join(out, "flow.npy"), res["flow"].astype(np.float32))
    np.save(os.path.join(out, "dist_to_go_px.npy"), res["d_pix"].astype(np.float32))
    np.save(os.path.join(out, "geodesic_cost.npy"), res["d_w"].astype(np.float32))
    np.save(os.path.join(out, "free.npy"), res["free"].astype(np.uint8))
    np.save(os.path.join(out, "goal_sources.npy"), res["sources"].astype(np.uint8))
    meta = {
        "implementation": "tools/annotate_reference.py",
        "params": params,
        "shape": list(res["free"].shape),
        "counts": {
            "free": int(res["free"].sum()),
            "goal_sources": int(res["sources"].sum()),
            "reachable": int(np.isfinite(res["d_pix"]).sum()),
            "instances": len(res["info"]["instances"]),
            "chosen": res["info"]["chosen"],
            "fallbacks": int(res["info"]["fallbacks"]),
        },
        "fallback_instances": int(res["info"]["fallbacks"]),
        "instances": res["info"]["instances"],
        "b_obs": res["b_obs"],
        "timings": res["timings"],
    }
    if res["trajectory"] is not None:
        pts, raw, cell, snapped = res["trajectory"]
        start_req = params["start"]
        np.save(os.path.join(out, "trajectory.npy"), pts)
        meta["start"] = {"requested": list(start_req), "cell": list(cell), "snapped": snapped,
                         "raw_points": len(raw), "length_px": float(res["d_pix"][cell])}
    with open(os.path.join(out, "annotation.json"), "w", encoding="utf-8") as f:
        json.dump(meta, f, indent=2)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--semantic", required=True, help="8/16-bit grayscale PNG of label indices")
    p.add_argument("--labels", required=True, help="label TSV (index, name, role[, targetable])")
    p.add_argument("--target", required=True, help="target category name")
    p.add_argument("--instance", type=int, help="0-based instance (raster order); default all")
    p.add_argument("--side", choices=SIDES, help="restrict the goal to one side of the instance")
    p.add_argument("--start", help="normalized start X,Y: also write trajectory.npy")
    p.add_argument("--lambda-safe", type=float, default=1.0)
    p.add_argument("--rho-safe", type=float, default=5.0)
    p.add_argument("--w-goal", type=float, default=1.0)
    p.add_argument("--w-obs", type=float, default=10.0)
    p.add_argument("--sigma", type=float, default=1.0)
    p.add_argument("--band", type=float, default=2.0)
    p.add_argument("--points", type=int, default=100)
    p.add_argument("--epsilon", type=float, default=1e-6, help=argparse.SUPPRESS)
    p.add_argument("--out", help="output directory (required unless --bench)")
    p.add_argument("--bench", type=int, metavar="N",
                   help="time the stages (no file I/O) over N repeats; print median ms per stage")
    a = p.parse_args(argv)
    if a.out is None and not a.bench:
        p.error("--out is required")
    return a


def main(argv=None):
    a = parse_args(argv)
    try:
        start = None
        if a.start is not None:
            try:
                start = tuple(float(v) for v in a.start.split(","))
                assert len(start) == 2
            except (ValueError, AssertionError):
                raise AnnotateError(f"--start {a.start!r}: expected X,Y") from None
        for name, ok in [("lambda-safe", a.lambda_safe >= 0), ("rho-safe", a.rho_safe >= 0),
                         ("w-goal", a.w_goal > 0), ("w-obs", a.w_obs > 0),
                         ("sigma", 0 <= a.sigma <= 64), ("band", a.band >= 1),
                         ("points", a.points >= 2)]:
            if not ok:
                raise AnnotateError(f"--{name} is out of its domain")
        labels = read_labels(a.labels)
        semantic = read_semantic(a.semantic)
        params = {"target": a.target, "instance": a.instance, "side": a.side, "start": start,
                  "lambda_safe": a.lambda_safe, "rho_safe": a.rho_safe, "w_goal": a.w_goal,
                  "w_obs": a.w_obs, "sigma": a.sigma, "band": a.band, "points": a.points,
                  "epsilon": a.epsilon}
        kw = {k: v for k, v in params.items() if k != "target"}
        res = annotate(semantic, labels, a.target, **kw)
        if a.bench:
            runs = [annotate(semantic, labels, a.target, **kw)["timings"] for _ in range(a.bench)]
            h, w = semantic.shape
            print(f"reference pipeline on {h}x{w}, {a.bench} repeats, median ms:")
            for key in runs[0]:
                label = "  " + key.split(".")[1] if "." in key else key
                print(f"  {label:<14} {np.median([r[key] for r in runs]):9.3f}")
        if a.out:
            write_outputs(a.out, res, params)
    except AnnotateError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
