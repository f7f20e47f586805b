#!/usr/bin/env python3
"""Cross-check `cofl annotate` (Rust) against tools/annotate_reference.py on random maps.

Generates random semantic maps (sizes incl. non-square; rooms with walls and doorways, rectangles
and discs of furniture of several mpcat40 categories, several instances, targets enclosed by walls
so that the fallback fires, disconnected free pockets, free `door` targets, 8- and 16-bit PNGs, and
label tables where two indices share a name), plus a few hand-made edge cases, runs both
implementations with random targets / instances / sides / starts / parameters and compares every
output file:

    free.npy, goal_sources.npy     exactly
    geodesic_cost.npy              |a-b| <= 1e-5 * max(1, |b|), inf at the same pixels
    dist_to_go_px.npy              same tolerance
    flow.npy                       |a-b| <= 1e-5
    trajectory.npy                 |a-b| <= 1e-5
    annotation.json                instance count, fallback count, source / reachable counts,
                                   start cell and snapped flag, b_obs (1e-5 relative)

Equal-cost ties in Dijkstra may legitimately give other pred chains. Differences that come from a
tie are reported as `tie`, not as failures:

* dist_to_go_px: the Rust D_pix must be the pred-chain length of *some* shortest-path forest under
  the reference costs: every reachable non-source pixel p has a neighbour q with
  D_w(q) + edge(p, q) == D_w(p) (the reference's D_w and edge costs, relative 1e-6) and
  D_pix(q) + |p - q| == D_pix(p) (Rust's D_pix, f32 rounding).
* flow: equal to the reference direction u times the *Rust* D_pix (scaled by 1/W, 1/H).
* trajectory: a depth-first search over the reference's tight edges finds a shortest path from the
  start whose resampling reproduces the Rust points to 1e-5.

Flow pixels where |grad Phi_s| is tiny are ill-conditioned: the f32 rounding of D_free, the cost
map and D_obs in the Rust crate (the README leaves their precision open) moves the direction by
more than 1e-5. Such a case is reported as `fp` when the Rust flow matches the reference run with
those three rasters rounded to f32 (`annotate(..., round_f32=True)`).

Bad input (absent / untargetable / unknown target, instance out of range, start outside [0,1]^2,
parameters out of range, label values missing from the table, no free space) must be rejected by
both implementations.

Usage:

    cargo build --release -p cofl-cli
    python3 tools/check_annotate.py [--cofl target/release/cofl] [--cases 60] [--seed 1]
                                    [--keep DIR] [-v]
    python3 tools/check_annotate.py --save-example DIR   # a cluttered 224x224 map + labels.tsv

Exit status 0 when every difference is within tolerance or explained by a tie, 1 on a real
mismatch (each one is printed with its case, file, pixel and both values).
"""

import argparse
import contextlib
import io
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import scipy.ndimage as ndi
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import annotate_reference as ref  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MPCAT40 = os.path.join(ROOT, "cofl-annotate", "data", "mpcat40.tsv")

FLOOR, WALL, DOOR = 2, 1, 4
FURNITURE = [3, 5, 7, 8, 10, 11, 13, 14, 15, 18, 19, 22, 24, 25, 26, 31, 34, 36, 39]
NONTARGET_OBST = [6, 9, 12, 20, 40]  # picture, window, curtain, towel, misc
SIZES = [(64, 64), (96, 160), (160, 96), (128, 128), (224, 224), (80, 120)]
EXTRA_SOFA = 300  # a second label index named "sofa" in some label tables (16-bit PNGs)

TOL_REL = 1e-5
TOL_ABS = 1e-5
OFFS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


# ----------------------------------------------------------------------------------------------
# Random maps
# ----------------------------------------------------------------------------------------------


def rect(m, r0, c0, r1, c1, v):
    h, w = m.shape
    m[max(0, r0):max(0, min(h, r1)), max(0, c0):max(0, min(w, c1))] = v


def disc(m, r, c, rad, v):
    h, w = m.shape
    yy, xx = np.ogrid[:h, :w]
    m[(yy - r) ** 2 + (xx - c) ** 2 <= rad * rad] = v


def ring(m, r0, c0, r1, c1, t, v):
    """Hollow rectangle of thickness t (outer box r0..r1, c0..c1 exclusive)."""
    rect(m, r0, c0, r0 + t, c1, v)
    rect(m, r1 - t, c0, r1, c1, v)
    rect(m, r0, c0, r1, c0 + t, v)
    rect(m, r0, c1 - t, r1, c1, v)


def random_map(rng, h, w, extra_sofa=False):
    m = np.full((h, w), FLOOR, dtype=np.int64)
    s = min(h, w)
    if rng.random() < 0.8:
        ring(m, 0, 0, h, w, int(rng.integers(1, 4)), WALL)
    # Interior walls with doorways (floor or door label).
    for _ in range(int(rng.integers(0, 4))):
        t = int(rng.integers(1, 4))
        vertical = rng.random() < 0.5
        n = h if vertical else w
        pos = int(rng.integers(s // 6, (w if vertical else h) - s // 6))
        a, b = 0, n
        if rng.random() < 0.3:
            a, b = sorted(int(v) for v in rng.integers(0, n, 2))
        line = np.zeros(n, dtype=bool)
        line[a:b] = True
        for _ in range(int(rng.integers(1, 3))):
            dw = int(rng.integers(3, 14))
            d0 = int(rng.integers(0, max(1, n - dw)))
            line[d0:d0 + dw] = False
        door = DOOR if rng.random() < 0.5 else FLOOR
        for i in range(n):
            if vertical:
                m[i, pos:pos + t] = WALL if line[i] else (door if a <= i < b else m[i, pos])
            else:
                m[pos:pos + t, i] = WALL if line[i] else (door if a <= i < b else m[pos, i])
    # Furniture.
    for _ in range(int(rng.integers(2, 16))):
        v = int(rng.choice(FURNITURE if rng.random() < 0.85 else NONTARGET_OBST))
        r, c = int(rng.integers(0, h)), int(rng.integers(0, w))
        if rng.random() < 0.6:
            rh, rw = int(rng.integers(1, s // 5 + 2)), int(rng.integers(1, s // 5 + 2))
            rect(m, r, c, r + rh, c + rw, v)
        else:
            disc(m, r, c, float(rng.integers(0, s // 12 + 2)), v)
    # Tiny neighbouring instances of one category (shared bands).
    if rng.random() < 0.3:
        v = int(rng.choice(FURNITURE))
        r, c = int(rng.integers(2, h - 8)), int(rng.integers(2, w - 8))
        for k in range(int(rng.integers(2, 5))):
            m[r + int(rng.integers(0, 3)), c + 2 * k] = v
    # A target enclosed by walls (no free pixel within the band: fallback).
    if rng.random() < 0.3:
        v = int(rng.choice(FURNITURE))
        rh, rw = int(rng.integers(1, 6)), int(rng.integers(1, 6))
        t = int(rng.integers(3, 5))
        r, c = int(rng.integers(0, max(1, h - rh - 2 * t))), int(rng.integers(0, max(1, w - rw - 2 * t)))
        rect(m, r, c, r + rh + 2 * t, c + rw + 2 * t, WALL)
        rect(m, r + t, c + t, r + t + rh, c + t + rw, v)
    # A disconnected free pocket (maybe with furniture inside).
    if rng.random() < 0.35:
        ph, pw = int(rng.integers(6, s // 3)), int(rng.integers(6, s // 3))
        r, c = int(rng.integers(0, h - ph)), int(rng.integers(0, w - pw))
        rect(m, r, c, r + ph, c + pw, FLOOR)
        ring(m, r, c, r + ph, c + pw, int(rng.integers(1, 3)), WALL)
        if rng.random() < 0.5:
            v = int(rng.choice(FURNITURE))
            rect(m, r + ph // 2 - 1, c + pw // 2 - 1, r + ph // 2 + 1, c + pw // 2 + 1, v)
    if extra_sofa:
        r, c = int(rng.integers(0, h - 6)), int(rng.integers(0, w - 6))
        rect(m, r, c, r + int(rng.integers(2, 7)), c + int(rng.integers(2, 7)), EXTRA_SOFA)
    if not (m == FLOOR).any() and not (m == DOOR).any():
        m[h // 2, w // 2] = FLOOR
    return m


def cluttered_example(seed=7, h=224, w=224):
    """The map of --save-example: a 224x224 room split in four with ~30 pieces of furniture."""
    rng = np.random.default_rng(seed)
    m = np.full((h, w), FLOOR, dtype=np.int64)
    ring(m, 0, 0, h, w, 3, WALL)
    rect(m, 0, w // 2 - 2, h, w // 2 + 2, WALL)
    rect(m, h // 2 - 2, 0, h // 2 + 2, w, WALL)
    for r0, r1, c0, c1 in [(30, 44, w // 2 - 2, w // 2 + 2), (h - 60, h - 48, w // 2 - 2, w // 2 + 2),
                           (h // 2 - 2, h // 2 + 2, 40, 54), (h // 2 - 2, h // 2 + 2, w - 70, w - 58)]:
        m[r0:r1, c0:c1] = DOOR
    for _ in range(30):
        v = int(rng.choice(FURNITURE))
        r, c = int(rng.integers(8, h - 20)), int(rng.integers(8, w - 20))
        if rng.random() < 0.6:
            rect(m, r, c, r + int(rng.integers(3, 16)), c + int(rng.integers(3, 16)), v)
        else:
            disc(m, r, c, float(rng.integers(2, 7)), v)
    m[150:160, 150:172] = 10  # a sofa
    return m


def write_png(path, m, sixteen):
    if sixteen or m.max() > 255:
        Image.fromarray(m.astype(np.uint16)).save(path)
    else:
        Image.fromarray(m.astype(np.uint8), mode="L").save(path)


def write_labels(path, extra_sofa):
    shutil.copyfile(MPCAT40, path)
    if extra_sofa:
        with open(path, "a", encoding="utf-8") as f:
            f.write(f"{EXTRA_SOFA}\tsofa\tobstacle\tyes\t#2ca02c\n")


def hand_cases():
    """Deterministic edge cases: (name, map, extra_sofa, target, instance, side, start, params)."""
    out = []
    m = np.full((15, 15), FLOOR)
    m[3:12, 3:12] = WALL
    m[7, 7] = 18
    for side in (None, "right", "top"):
        out.append((f"enclosed-toilet-{side}", m.copy(), False, "toilet", None, side, (0.5, 0.05), {}))
    # Instance B's whole band lies inside instance A's band (no side): B has candidates, all
    # already sources of A; the README says B does not fall back.
    m = np.full((30, 30), FLOOR)
    m[10:21, 10:13] = 3  # chair A
    m[15, 15] = 3  # chair B
    for r, c in [(14, 15), (16, 15), (13, 15), (17, 15), (14, 16), (15, 16), (16, 16), (15, 17),
                 (13, 16), (17, 16), (14, 17), (16, 17)]:
        m[r, c] = WALL
    out.append(("shared-band", m, False, "chair", None, None, (0.9, 0.9), {}))
    # The same with a long walled-in instance B whose only band pixels are A's: a (wrong) fallback
    # would add the free pixel nearest B's centroid, (12, 25), which is no band pixel at all.
    m = np.full((40, 50), FLOOR)
    m[10:21, 10:13] = 3  # chair A
    m[13:18, 14:39] = WALL
    m[15, 15:36] = 3  # chair B, only its left tip touches free space
    out.append(("shared-band-far-centroid", m, False, "chair", None, None, (0.5, 0.9), {}))
    # No obstacle at all, a free target (door).
    m = np.full((40, 56), FLOOR)
    m[18:22, 30:40] = DOOR
    out.append(("no-obstacles-door", m, False, "door", None, None, (0.0, 0.0), {}))
    # Target touching the image border and a one-pixel target in a corner.
    m = np.full((48, 48), FLOOR)
    m[0:6, 20:30] = 10
    m[47, 47] = 10
    for side in ("top", "bottom", None):
        out.append((f"border-sofa-{side}", m.copy(), False, "sofa", None, side, (1.0, 1.0), {"band": 3.0}))
    # Start inside an obstacle and inside an unreachable pocket.
    m = np.full((64, 64), FLOOR)
    ring(m, 5, 5, 25, 25, 2, WALL)
    m[40:50, 40:50] = 5
    out.append(("start-in-pocket", m.copy(), False, "table", None, None, (0.2, 0.2), {}))
    out.append(("start-in-table", m.copy(), False, "table", None, "left", (0.7, 0.7), {"sigma": 0.0}))
    # Symmetric room: many exact ties.
    m = np.full((65, 65), FLOOR)
    ring(m, 0, 0, 65, 65, 1, WALL)
    m[30:35, 30:35] = 24
    out.append(("symmetric-column", m, False, "column", None, None, (0.1, 0.1), {"rho_safe": 0.0}))
    # Bad input: both must reject it.
    m = np.full((20, 20), FLOOR)
    m[5:8, 5:8] = 10
    out.append(("bad-absent-target", m.copy(), False, "bed", None, None, None, {}))
    out.append(("bad-instance", m.copy(), False, "sofa", 1, None, None, {}))
    out.append(("bad-not-targetable", m.copy(), False, "wall", None, None, None, {}))
    out.append(("bad-unknown-name", m.copy(), False, "spaceship", None, None, None, {}))
    out.append(("bad-start", m.copy(), False, "sofa", None, None, (1.5, 0.5), {}))
    out.append(("bad-band", m.copy(), False, "sofa", None, None, None, {"band": 0.5}))
    out.append(("bad-sigma", m.copy(), False, "sofa", None, None, None, {"sigma": -1.0}))
    m2 = m.copy()
    m2[0, 0] = 77
    out.append(("bad-label-value", m2, False, "sofa", None, None, None, {}))
    m3 = np.full((20, 20), WALL)
    m3[5:8, 5:8] = 10
    out.append(("bad-no-free-space", m3, False, "sofa", None, None, None, {}))
    return out


def random_case(rng, i):
    h, w = SIZES[i % len(SIZES)]
    extra = rng.random() < 0.15
    m = random_map(rng, h, w, extra)
    labels = ref.read_labels(MPCAT40)
    if extra:
        labels[EXTRA_SOFA] = ("sofa", "obstacle", True)
    names = sorted({labels[int(v)][0] for v in np.unique(m) if labels[int(v)][2]})
    if not names:
        m[h // 3:h // 3 + 4, w // 3:w // 3 + 4] = 3
        names = ["chair"]
    target = str(rng.choice(names))
    if rng.random() < 0.1:
        target = target.upper().replace("_", " ")  # names are case/underscore-insensitive
    idx = [k for k, (n, _, _) in labels.items() if ref.normalize_name(n) == ref.normalize_name(target)]
    n_inst = ndi.label(np.isin(m, idx), structure=ref.EIGHT)[1]
    instance = int(rng.integers(0, n_inst)) if (n_inst > 1 and rng.random() < 0.4) else None
    side = str(rng.choice(ref.SIDES)) if rng.random() < 0.5 else None
    start = None
    if rng.random() < 0.85:
        start = (float(rng.choice([rng.random(), 0.0, 1.0], p=[0.9, 0.05, 0.05])),
                 float(rng.choice([rng.random(), 0.0, 1.0], p=[0.9, 0.05, 0.05])))
    params = {}
    if rng.random() < 0.7:
        params = {
            "lambda_safe": float(rng.choice([0.0, 0.5, 1.0, 2.5])),
            "rho_safe": float(rng.choice([0.0, 2.0, 5.0, 7.5])),
            "w_goal": float(rng.choice([0.5, 1.0, 2.0])),
            "w_obs": float(rng.choice([2.0, 10.0, 25.0])),
            "sigma": float(rng.choice([0.0, 0.7, 1.0, 2.0, 3.5])),
            "band": float(rng.choice([1.0, 1.5, 2.0, 3.0, 4.5])),
            "points": int(rng.choice([2, 17, 100])),
        }
    return (f"rand{i:03d}-{h}x{w}", m, extra, target, instance, side, start, params)


# ----------------------------------------------------------------------------------------------
# Running both
# ----------------------------------------------------------------------------------------------


def argv_for(png, tsv, target, instance, side, start, params, out):
    a = ["--semantic", png, "--labels", tsv, "--target", target, "--out", out]
    if instance is not None:
        a += ["--instance", str(instance)]
    if side is not None:
        a += ["--side", side]
    if start is not None:
        a += ["--start", f"{start[0]!r},{start[1]!r}"]
    for k, v in params.items():
        a += ["--" + k.replace("_", "-"), repr(v)]
    return a


def load(d):
    out = {}
    for f in ["flow", "dist_to_go_px", "geodesic_cost", "free", "goal_sources", "trajectory"]:
        p = os.path.join(d, f + ".npy")
        if os.path.exists(p):
            out[f] = np.load(p)
    with open(os.path.join(d, "annotation.json"), encoding="utf-8") as fh:
        out["json"] = json.load(fh)
    return out


# ----------------------------------------------------------------------------------------------
# Tie analysis
# ----------------------------------------------------------------------------------------------


def shifted(a, dr, dc, fill):
    """b[r, c] = a[r + dr, c + dc] (fill outside)."""
    h, w = a.shape
    b = np.full_like(a, fill)
    rs, re = max(0, -dr), min(h, h - dr)
    cs, ce = max(0, -dc), min(w, w - dc)
    b[rs:re, cs:ce] = a[rs + dr:re + dr, cs + dc:ce + dc]
    return b


def tight_edges(res):
    """[8, H, W] bool: the step p -> p + OFFS[k] lies on a shortest path under the reference."""
    d, c, free = res["d_w"], res["cost"], res["free"]
    tol = 1e-6 * np.where(np.isfinite(d), d, 0.0) + 1e-9
    out = []
    for dr, dc in OFFS:
        dq = shifted(d, dr, dc, np.inf)
        cq = shifted(np.where(free, c, np.inf), dr, dc, np.inf)
        e = 0.5 * (c + cq) * math.hypot(dr, dc)
        with np.errstate(invalid="ignore"):
            out.append(np.isfinite(dq) & np.isfinite(d) & (np.abs(dq + e - d) <= tol))
    return np.array(out)


def dpix_forest_violations(dpix_rust, res, tight):
    """Reachable non-source pixels where the Rust D_pix is not D_pix(q) + |p-q| for a tight q."""
    dp = dpix_rust.astype(np.float64)
    ok = np.zeros(dp.shape, dtype=bool)
    tol = 3e-7 * np.where(np.isfinite(dp), dp, 0.0) + 1e-6
    for k, (dr, dc) in enumerate(OFFS):
        dq = shifted(dp, dr, dc, np.inf)
        with np.errstate(invalid="ignore"):
            ok |= tight[k] & (np.abs(dq + math.hypot(dr, dc) - dp) <= tol)
    need = np.isfinite(res["d_w"]) & ~res["sources"]
    return need & ~ok


def find_tie_path(points, start, res, tight, limit=200000):
    """A shortest path (tight edges) from `start` whose resampling equals `points`, or None."""
    h, w = res["free"].shape
    pts = points.astype(np.float64)
    k_total = len(pts)
    sources = res["sources"]
    xy = lambda cell: np.array([cell[1] / w, cell[0] / h])  # noqa: E731
    if np.abs(pts[0] - xy(start)).max() > TOL_ABS:
        return None
    budget = [limit]
    failed = set()
    seg_tol = 2e-5

    def on_segment(p, a, b):
        ab = b - a
        t = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
        return np.abs(a + t * ab - p).max() <= seg_tol

    # Once point 1 is matched its arc position is the spacing; a path that has run past the arc
    # position of its next unmatched point without meeting it is abandoned.
    slack = 1e-4

    def dfs(path, k, arc, delta):
        budget[0] -= 1
        if budget[0] < 0:
            raise TimeoutError
        cell = path[-1]
        if sources[cell]:
            poly = [xy(c) for c in path]
            if np.abs(ref.resample(poly, k_total) - pts).max() <= TOL_ABS:
                return list(path)
            return None
        key = (cell, k, round(arc, 9))
        if key in failed:
            return None
        a = xy(cell)
        for j, (dr, dc) in enumerate(OFFS):
            if not tight[j][cell]:
                continue
            nxt = (cell[0] + dr, cell[1] + dc)
            b = xy(nxt)
            seg = float(np.hypot(*(b - a)))
            kk, dd = k, delta
            while kk < k_total and on_segment(pts[kk], a, b):
                if kk == 1 and dd is None:
                    dd = arc + float(np.hypot(*(pts[kk] - a)))
                kk += 1
            if dd is not None and kk < k_total and arc + seg > kk * dd + slack:
                continue
            path.append(nxt)
            found = dfs(path, kk, arc + seg, dd)
            path.pop()
            if found is not None:
                return found
        failed.add(key)
        return None

    sys.setrecursionlimit(max(10000, 4 * (h + w) * 4))
    try:
        return dfs([start], 1, 0.0, None)
    except TimeoutError:
        return None


# ----------------------------------------------------------------------------------------------
# Comparison of one case
# ----------------------------------------------------------------------------------------------


class Stats:
    FILES = ["free", "goal_sources", "geodesic_cost", "dist_to_go_px", "flow", "trajectory", "json"]

    def __init__(self):
        self.rows = {f: {"cases": 0, "exact": 0, "tie": 0, "fp": 0, "mismatch": 0, "max_err": 0.0,
                         "max_err_nontie": 0.0} for f in self.FILES}
        self.failures = []

    def add(self, f, status, err=0.0, err_nontie=None):
        r = self.rows[f]
        r["cases"] += 1
        r[status] += 1
        r["max_err"] = max(r["max_err"], float(err))
        r["max_err_nontie"] = max(r["max_err_nontie"], float(err if err_nontie is None else err_nontie))


def rel_err(a, b):
    a, b = a.astype(np.float64), b.astype(np.float64)
    fin = np.isfinite(b)
    e = np.zeros(a.shape)
    e[fin] = np.abs(a[fin] - b[fin]) / np.maximum(1.0, np.abs(b[fin]))
    return e


def describe(arr_r, arr_p, mask, limit=3):
    idx = np.argwhere(mask)[:limit]
    return "; ".join(f"{tuple(int(v) for v in i)}: rust={arr_r[tuple(i)]!r} ref={arr_p[tuple(i)]!r}" for i in idx)


def flow_matches_f32(a, rust, r32, bad):
    """Whether the Rust flow at `bad` pixels equals the f32-rounded reference's (Rust D_pix)."""
    h, w = a.shape[:2]
    dp = rust["dist_to_go_px"].astype(np.float64)
    alt = r32["flow"].astype(np.float64).copy()
    reach = r32["free"] & np.isfinite(dp)
    alt[reach, 0] = r32["u"][reach, 0] * dp[reach] / w
    alt[reach, 1] = r32["u"][reach, 1] * dp[reach] / h
    return bool((np.abs(a - alt).max(axis=-1)[bad] <= TOL_ABS).all())


def compare_case(name, rust, pyf, res, stats, verbose, res32=None):
    """Compare one case's files; `res32()` gives the reference run with f32-rounded inputs."""
    fails = []

    def fail(f, msg):
        fails.append(f"{name}: {f}: {msg}")

    # free / goal_sources: exact.
    for f in ["free", "goal_sources"]:
        a, b = rust[f], pyf[f]
        if a.shape != b.shape or a.dtype != b.dtype:
            stats.add(f, "mismatch", np.inf)
            fail(f, f"shape/dtype rust {a.shape} {a.dtype} vs ref {b.shape} {b.dtype}")
            continue
        bad = a != b
        if bad.any():
            stats.add(f, "mismatch", int(bad.sum()))
            fail(f, f"{int(bad.sum())} pixels differ, e.g. {describe(a, b, bad)}")
        else:
            stats.add(f, "exact")

    # geodesic_cost.
    a, b = rust["geodesic_cost"], pyf["geodesic_cost"]
    if a.shape != b.shape or a.dtype != np.float32:
        stats.add("geodesic_cost", "mismatch", np.inf)
        fail("geodesic_cost", f"shape/dtype {a.shape} {a.dtype}")
    else:
        inf_bad = np.isinf(a) != np.isinf(b)
        e = rel_err(a, b)
        bad = inf_bad | (e > TOL_REL) | np.isnan(a)
        if bad.any():
            stats.add("geodesic_cost", "mismatch", e.max() if not inf_bad.any() else np.inf)
            fail("geodesic_cost", f"{int(bad.sum())} pixels, max rel {e.max():.3g}, "
                 f"{int(inf_bad.sum())} inf differ; e.g. {describe(a, b, bad)}")
        else:
            stats.add("geodesic_cost", "exact", e.max())

    # dist_to_go_px (+ tie analysis).
    tight = None
    a, b = rust["dist_to_go_px"], pyf["dist_to_go_px"]
    dpix_ok = False  # exact or explained by ties
    if a.shape != b.shape or a.dtype != np.float32:
        stats.add("dist_to_go_px", "mismatch", np.inf)
        fail("dist_to_go_px", f"shape/dtype {a.shape} {a.dtype}")
    else:
        inf_bad = np.isinf(a) != np.isinf(b)
        e = rel_err(a, b)
        bad = inf_bad | (e > TOL_REL) | np.isnan(a)
        if not bad.any():
            dpix_ok = True
            stats.add("dist_to_go_px", "exact", e.max())
        else:
            tight = tight_edges(res)
            viol = dpix_forest_violations(a, res, tight) if not inf_bad.any() else inf_bad
            src_bad = res["sources"] & (a != 0)
            if not viol.any() and not src_bad.any():
                dpix_ok = True
                stats.add("dist_to_go_px", "tie", e.max(), 0.0)
                if verbose:
                    print(f"  {name}: dist_to_go_px differs at {int(bad.sum())} px (max rel "
                          f"{e.max():.3g}), all explained by Dijkstra ties")
            else:
                stats.add("dist_to_go_px", "mismatch", e.max())
                fail("dist_to_go_px", f"{int(viol.sum())} px not the pred length of any shortest-path"
                     f" forest, e.g. {describe(a, b, viol | src_bad)}")

    # flow.
    a, b = rust["flow"], pyf["flow"]
    if a.shape != b.shape or a.dtype != np.float32:
        stats.add("flow", "mismatch", np.inf)
        fail("flow", f"shape/dtype {a.shape} {a.dtype}")
    else:
        e = np.abs(a.astype(np.float64) - b).max(axis=-1)
        bad = (e > TOL_ABS) | ~np.isfinite(a).all(axis=-1)
        if not bad.any():
            stats.add("flow", "exact", e.max())
        else:
            # The direction is the reference's; the magnitude uses the Rust D_pix.
            h, w = b.shape[:2]
            dp = rust["dist_to_go_px"].astype(np.float64)
            reach = res["free"] & np.isfinite(dp)
            alt = b.astype(np.float64).copy()
            alt[reach, 0] = res["u"][reach, 0] * dp[reach] / w
            alt[reach, 1] = res["u"][reach, 1] * dp[reach] / h
            e2 = np.abs(a - alt).max(axis=-1)
            bad2 = (e2 > TOL_ABS) | ~np.isfinite(a).all(axis=-1)
            if not bad2.any() and dpix_ok:
                stats.add("flow", "tie", e.max(), e2.max())
            elif dpix_ok and flow_matches_f32(a, rust, res32(), bad2):
                # Only ill-conditioned pixels (tiny |grad Phi|) differ, and they agree with the
                # reference run on f32-rounded D_free / cost / D_obs, as the Rust crate stores them.
                stats.add("flow", "fp", e.max(), e2.max())
                if verbose:
                    print(f"  {name}: flow differs at {int(bad2.sum())} px by <= {e2.max():.3g}, "
                          f"where |grad| <= {res['grad'][bad2].max():.3g}; matches the f32-rounded "
                          "reference")
            else:
                stats.add("flow", "mismatch", e.max(), e2.max())
                g = res["grad"]
                fail("flow", f"{int(bad2.sum())} px beyond 1e-5 (max {e2.max():.3g} after ties), e.g. "
                     + "; ".join(f"{tuple(int(v) for v in i)} rust={a[tuple(i)].tolist()} "
                                 f"ref={b[tuple(i)].tolist()} free={bool(res['free'][tuple(i)])} "
                                 f"|grad|={g[tuple(i)]:.3g}" for i in np.argwhere(bad2)[:3]))

    # trajectory.
    if ("trajectory" in rust) != ("trajectory" in pyf):
        stats.add("trajectory", "mismatch", np.inf)
        fail("trajectory", f"written by rust: {'trajectory' in rust}, by ref: {'trajectory' in pyf}")
    elif "trajectory" in pyf:
        a, b = rust["trajectory"], pyf["trajectory"]
        if a.shape != b.shape or a.dtype != np.float32:
            stats.add("trajectory", "mismatch", np.inf)
            fail("trajectory", f"shape/dtype {a.shape} {a.dtype} vs {b.shape}")
        else:
            e = np.abs(a.astype(np.float64) - b).max()
            if e <= TOL_ABS:
                stats.add("trajectory", "exact", e)
            else:
                if tight is None:
                    tight = tight_edges(res)
                cell = res["trajectory"][2]
                path = find_tie_path(a, cell, res, tight)
                if path is not None:
                    stats.add("trajectory", "tie", e, 0.0)
                    if verbose:
                        print(f"  {name}: trajectory differs by {e:.3g}; the Rust one follows another"
                              f" shortest path ({len(path)} px vs {len(res['trajectory'][1])} px)")
                else:
                    stats.add("trajectory", "mismatch", e)
                    j = int(np.abs(a.astype(np.float64) - b).max(axis=1).argmax())
                    fail("trajectory", f"max err {e:.3g} at point {j}: rust={a[j].tolist()} "
                         f"ref={b[j].tolist()}; no shortest path from {cell} reproduces it")

    # annotation.json: counts and flags.
    rj, pj = rust["json"], pyf["json"]
    problems = []

    def get(d, *keys):
        for k in keys:
            if not isinstance(d, dict) or k not in d:
                return None
            d = d[k]
        return d

    checks = [
        ("instances", len(get(rj, "instances") or []), len(pj["instances"])),
        ("fallback_instances", get(rj, "fallback_instances"), pj["fallback_instances"]),
        ("goal_sources", get(rj, "counts", "goal_sources"), pj["counts"]["goal_sources"]),
        ("reachable", get(rj, "counts", "reachable"), pj["counts"]["reachable"]),
    ]
    if "start" in pj:
        checks += [("start.cell", get(rj, "start", "cell"), pj["start"]["cell"]),
                   ("start.snapped", get(rj, "start", "snapped"), pj["start"]["snapped"])]
    for key, rv, pv in checks:
        if rv != pv:
            problems.append(f"{key}: rust={rv!r} ref={pv!r}")
    rb = get(rj, "b_obs")
    if rb is None or abs(rb - pj["b_obs"]) > TOL_REL * max(1.0, abs(pj["b_obs"])):
        problems.append(f"b_obs: rust={rb!r} ref={pj['b_obs']!r}")
    if problems:
        stats.add("json", "mismatch", 1.0)
        detail = ""
        if any(p.startswith("fallback") for p in problems):
            detail = "; per instance (rust fallback/sources vs ref): " + ", ".join(
                f"#{pi['index']}: {ri.get('fallback')}/{ri.get('sources')} vs "
                f"{pi['fallback']}/{pi['sources']}"
                for ri, pi in zip(get(rj, "instances") or [], pj["instances"])
                if ri.get("fallback") != pi["fallback"])
        fail("annotation.json", "; ".join(problems) + detail)
    else:
        stats.add("json", "exact")
    return fails


# ----------------------------------------------------------------------------------------------
# Main
# ----------------------------------------------------------------------------------------------


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cofl", default=os.path.join(ROOT, "target", "release", "cofl"),
                    help="the Rust binary (default target/release/cofl)")
    ap.add_argument("--cases", type=int, default=60, help="random cases (plus the hand-made ones)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--keep", help="keep every case's inputs and outputs under this directory")
    ap.add_argument("--no-hand", action="store_true", help="skip the hand-made edge cases")
    ap.add_argument("--save-example", metavar="DIR",
                    help="only write the cluttered 224x224 example map (semantic.png, labels.tsv)")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args()

    if a.save_example:
        os.makedirs(a.save_example, exist_ok=True)
        write_png(os.path.join(a.save_example, "semantic.png"), cluttered_example(), False)
        write_labels(os.path.join(a.save_example, "labels.tsv"), False)
        print(f"wrote {a.save_example}/semantic.png and labels.tsv (target e.g. sofa, chair, table)")
        return 0
    if not os.access(a.cofl, os.X_OK):
        print(f"error: {a.cofl} is not an executable (cargo build --release -p cofl-cli)",
              file=sys.stderr)
        return 2

    work = a.keep or tempfile.mkdtemp(prefix="check_annotate_")
    os.makedirs(work, exist_ok=True)
    rng = np.random.default_rng(a.seed)
    cases = ([] if a.no_hand else hand_cases()) + [random_case(rng, i) for i in range(a.cases)]
    stats = Stats()
    failures = []
    both_err = 0
    t_rust = t_ref = 0.0
    for ci, (name, m, extra, target, instance, side, start, params) in enumerate(cases):
        d = os.path.join(work, name)
        os.makedirs(d, exist_ok=True)
        png, tsv = os.path.join(d, "semantic.png"), os.path.join(d, "labels.tsv")
        write_png(png, m, sixteen=extra or (ci % 4 == 3))
        write_labels(tsv, extra)
        out_r, out_p = os.path.join(d, "rust"), os.path.join(d, "ref")
        for o in (out_r, out_p):
            shutil.rmtree(o, ignore_errors=True)
        args_r = argv_for(png, tsv, target, instance, side, start, params, out_r)
        args_p = argv_for(png, tsv, target, instance, side, start, params, out_p)
        t0 = time.perf_counter()
        pr = subprocess.run([a.cofl, "annotate"] + args_r, capture_output=True, text=True)
        t1 = time.perf_counter()
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            rc_p = ref.main(args_p)
        t2 = time.perf_counter()
        t_rust += t1 - t0
        t_ref += t2 - t1
        desc = (f"{name}: target={target!r} instance={instance} side={side} start={start} "
                f"params={params}")
        if a.verbose:
            print(desc)
        if pr.returncode != 0 or rc_p != 0:
            if pr.returncode != 0 and rc_p != 0:
                both_err += 1
                if a.verbose:
                    print(f"  both reject: rust: {pr.stderr.strip()} | ref: {err.getvalue().strip()}")
                continue
            failures.append(f"{desc}\n    rust rc={pr.returncode} {pr.stderr.strip()!r}; "
                            f"ref rc={rc_p} {err.getvalue().strip()!r}")
            continue
        labels = ref.read_labels(tsv)
        res = ref.annotate(ref.read_semantic(png), labels, target, instance=instance, side=side,
                           start=start, **params)
        memo = {}

        def res32():
            if "r" not in memo:
                memo["r"] = ref.annotate(ref.read_semantic(png), labels, target, instance=instance,
                                         side=side, start=start, round_f32=True, **params)
            return memo["r"]

        fails = compare_case(name, load(out_r), load(out_p), res, stats, a.verbose, res32)
        if fails:
            failures.append(desc + "\n    " + "\n    ".join(fails))
        if not a.keep:
            shutil.rmtree(d, ignore_errors=True)
    if not a.keep:
        shutil.rmtree(work, ignore_errors=True)

    print(f"\n{len(cases)} cases ({len(cases) - a.cases} hand-made, {a.cases} random, seed {a.seed});"
          f" {both_err} rejected by both; time rust {t_rust:.1f} s (process), ref {t_ref:.1f} s")
    print(f"{'file':<15} {'cases':>5} {'exact':>6} {'tie':>5} {'fp':>4} {'mismatch':>8} "
          f"{'max err':>11} {'max err (ties removed)':>23}")
    for f, r in stats.rows.items():
        print(f"{f:<15} {r['cases']:>5} {r['exact']:>6} {r['tie']:>5} {r['fp']:>4} "
              f"{r['mismatch']:>8} {r['max_err']:>11.3g} {r['max_err_nontie']:>23.3g}")
    print("(errors: relative for geodesic_cost / dist_to_go_px, absolute for flow / trajectory, "
          "pixel count for free / goal_sources, 1 per case for json; tie = explained by an "
          "equal-cost Dijkstra tie; fp = flow differs only at ill-conditioned pixels (tiny "
          "|grad Phi|) and matches the reference run on f32-rounded D_free / cost / D_obs)")
    if failures:
        print(f"\n{len(failures)} case(s) with real mismatches:")
        for f in failures:
            print(" - " + f)
        return 1
    print("\nOK: every output agrees (up to Dijkstra ties)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
