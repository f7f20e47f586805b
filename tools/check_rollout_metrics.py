#!/usr/bin/env python3
"""Independent numpy reference for ``cofl rollout`` and ``cofl metrics``.

The formulas are written from the CoFL paper (§III "Inference": eq. inv_schedule and eq. euler;
Table VII "rollout_time_param"; Appendix B "app:metrics") and from ../shared/docs/DESIGN.md
(coordinate conventions and the bilinear rule), not from the Rust code. The choices the paper
leaves open follow the documented ones of cofl-rollout / cofl-metrics:

* rollout: ``x_{k+1} = clip(x_k + ṽ_k / T, 0, 1)``, ``t_k = k/T``, ``k = 0..T-1``;
  stabilized ``ṽ = v / ((1 - t) + β t^α)`` (defaults α = 1, β = 0.01), inverse-time
  ``ṽ = v / (1 - t)``, unit-speed ``ṽ = v / ‖v‖`` (0 for v = 0). ``v`` is the bilinear sample of
  the ``[H, W, 2]`` raster with ``fx = u·W``, ``fy = v·H`` clamped to ``[0, W-1] × [0, H-1]``,
  ``x0 = floor(fx)``, ``x1 = min(x0 + 1, W - 1)`` (same in y).
* metrics: prediction and reference resampled to K points uniformly in arc length (piecewise
  linear, numpy.interp semantics; a zero-length trajectory becomes K copies); FGE against the
  reference's last point as given; CR on the K resampled predicted points, clamped to [0,1]²,
  cell ``(clip(floor(v·H), 0, H-1), clip(floor(u·W), 0, W-1))``; Curv with ε = 1e-8, degenerate
  segments dropped, WrapToPi, 0 for fewer than two valid segments; PLR = L(pred_K)/L(ref_K),
  null when L(ref_K) = 0; AE (degrees) with ε = 1e-8 and the clipped cosine; ME = mean
  |‖V̂‖ - ‖V*‖|, both over the full grid.

Three parts:

1. rollout: random fields (smooth analytic fields toward a goal, fields with zero regions, rough
   random fields, fields pushing out of the square, unit escape vectors in obstacle discs, plus
   hand cases: all-zero, constant and 1×1 fields) on grids such as 17×33, 33×17, 64×64,
   224×224, random and border starts, every mode, default and explicit (α, β), several T; the
   ``--start X,Y`` form and the ``--starts S.npy`` batch form. Criterion: max |Δ| ≤ 1e-5. Each
   trajectory is also checked one step at a time from the binary's own points ("local" error);
   a global mismatch whose local error passes is accepted only if the reference itself is
   ill-conditioned there (a 1e-12 perturbation of the start moves it by more than 1e-7), and is
   listed separately.
2. metrics: random walks, straight lines, right angles, zig-zags, U-turns, zero-length and
   single-point trajectories, points exactly on the border and on cell boundaries, different
   waypoint counts and ``--k``; masks made of random blobs and walls, as .npy (bool/u8/f32) and
   as 8- and 16-bit PNG; optional fields for AE/ME; hand cases with known values (cells of points
   on the border and on cell boundaries, right angle, U-turn, sub-ε zig-zag, AE of identical /
   opposite / perpendicular / zero fields). Criterion: each value within 1e-5 (absolute, relative
   above 1), ``cr`` exactly, ``plr`` null exactly when expected. A CR mismatch is only forgiven
   when a resampled point lies within 1e-9 of a cell boundary (listed separately).
3. bad inputs: the command must exit non-zero, print exactly one line on stderr, and leave no
   output file: float64 field, [H, W, 3] field, NaN/inf in a field, start outside [0,1]² (flag
   and file), NaN in a trajectory (pred and ref), mask shape ≠ field shape, and a few more.

Usage (from the repository root, after ``cargo build --release``)::

    python3 tools/check_rollout_metrics.py [--bin target/release/cofl] [--seed 0] [--quick]
                                           [--keep DIR] [--mutations] [-v]

It prints a summary table (cases and max error per quantity), every discrepancy with its inputs
and both values, and exits 1 on any mismatch (2 if the binary is missing). ``--keep DIR`` keeps
the generated files (otherwise a temporary directory is removed). ``--mutations`` also runs the
comparison against deliberately wrong references (pixel-centre bilinear, t_k = (k+1)/T, no clip,
another default β, PLR over the raw reference, CR with H/W swapped or round(), Curv without
WrapToPi, AE without ε, index-uniform resampling) and fails unless every one is caught.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import zlib

import numpy as np

TOL = 1e-5
CURV_EPS = 1e-8
AE_EPS = 1e-8
DEFAULT_ALPHA = 1.0
DEFAULT_BETA = 0.01
DEFAULT_STEPS = 100
DEFAULT_K = 100

# ----------------------------------------------------------------------------------------------
# Reference: rollout
# ----------------------------------------------------------------------------------------------


def bilinear(field: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Sample an [H, W, 2] raster at normalized points pts [N, 2] (DESIGN.md's rule)."""
    h, w = field.shape[:2]
    f = field.astype(np.float64)
    fx = np.clip(pts[:, 0] * w, 0.0, w - 1.0)
    fy = np.clip(pts[:, 1] * h, 0.0, h - 1.0)
    x0 = np.floor(fx).astype(np.int64)
    y0 = np.floor(fy).astype(np.int64)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    ax = (fx - x0)[:, None]
    ay = (fy - y0)[:, None]
    top = f[y0, x0] * (1.0 - ax) + f[y0, x1] * ax
    bot = f[y1, x0] * (1.0 - ax) + f[y1, x1] * ax
    return top * (1.0 - ay) + bot * ay


def rescale(v: np.ndarray, t: float, mode: str, alpha: float, beta: float) -> np.ndarray:
    """ṽ_k of eq. inv_schedule and its Table VII variants."""
    if mode == "stabilized":
        return v / ((1.0 - t) + beta * t**alpha)
    if mode == "inverse-time":
        return v / (1.0 - t)
    if mode == "unit-speed":
        n = np.hypot(v[:, 0], v[:, 1])[:, None]
        safe = np.where(n > 0.0, n, 1.0)
        return np.where(n > 0.0, v / safe, 0.0)
    raise ValueError(mode)


def euler_step(field, x, k, steps, mode, alpha, beta):
    t = k / steps
    v = bilinear(field, x)
    return np.clip(x + rescale(v, t, mode, alpha, beta) / steps, 0.0, 1.0)


def ref_rollout(field, starts, steps, mode, alpha, beta) -> np.ndarray:
    """[N, T+1, 2] forward Euler trajectories (eq. euler)."""
    x = np.asarray(starts, dtype=np.float64).reshape(-1, 2).copy()
    out = np.empty((x.shape[0], steps + 1, 2))
    out[:, 0] = x
    for k in range(steps):
        x = euler_step(field, x, k, steps, mode, alpha, beta)
        out[:, k + 1] = x
    return out


def local_error(field, traj, steps, mode, alpha, beta) -> float:
    """Max over k of |x_{k+1} - step(x_k)| using the binary's own (float32) points."""
    traj = traj.astype(np.float64).reshape(-1, steps + 1, 2)
    worst = 0.0
    for k in range(steps):
        nxt = euler_step(field, traj[:, k], k, steps, mode, alpha, beta)
        worst = max(worst, float(np.max(np.abs(nxt - traj[:, k + 1]))))
    return worst


def sensitivity(field, starts, steps, mode, alpha, beta, delta=1e-12) -> float:
    """How far the reference moves when each start moves by delta (in 4 directions)."""
    base = ref_rollout(field, starts, steps, mode, alpha, beta)
    worst = 0.0
    for d in ([delta, 0.0], [-delta, 0.0], [0.0, delta], [0.0, -delta]):
        s = np.clip(np.asarray(starts, dtype=np.float64).reshape(-1, 2) + d, 0.0, 1.0)
        worst = max(worst, float(np.max(np.abs(ref_rollout(field, s, steps, mode, alpha, beta) - base))))
    return worst


# ----------------------------------------------------------------------------------------------
# Reference: metrics (Appendix B)
# ----------------------------------------------------------------------------------------------


def resample(points: np.ndarray, k: int) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    d = np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1]))
    s = np.concatenate([[0.0], np.cumsum(d)])
    total = s[-1]
    if total == 0.0:
        return np.repeat(p[:1], k, axis=0)
    targets = np.linspace(0.0, total, k)
    return np.stack([np.interp(targets, s, p[:, 0]), np.interp(targets, s, p[:, 1])], axis=1)


def cells(points: np.ndarray, h: int, w: int):
    q = np.clip(points, 0.0, 1.0)
    px = np.clip(np.floor(q[:, 0] * w), 0, w - 1).astype(np.int64)
    py = np.clip(np.floor(q[:, 1] * h), 0, h - 1).astype(np.int64)
    return py, px


def wrap_to_pi(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def path_length(p):
    return float(np.sum(np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1]))))


def ref_metrics(pred, ref, mask, fields=None, k=DEFAULT_K) -> dict:
    pr = resample(pred, k)
    rr = resample(ref, k)
    out = {}
    end = np.asarray(ref, dtype=np.float64)[-1]
    out["fge"] = float(np.hypot(*(pr[-1] - end)))
    py, px = cells(pr, *mask.shape)
    out["cr"] = int(bool(np.any(mask[py, px])))
    seg = np.diff(pr, axis=0)
    valid = seg[np.hypot(seg[:, 0], seg[:, 1]) > CURV_EPS]
    if len(valid) < 2:
        out["curv"] = 0.0
    else:
        psi = np.arctan2(valid[:, 1], valid[:, 0])
        out["curv"] = float(np.mean(np.abs(wrap_to_pi(np.diff(psi)))))
    lref = path_length(rr)
    out["plr"] = None if lref == 0.0 else path_length(pr) / lref
    if fields is not None:
        a = fields[0].reshape(-1, 2).astype(np.float64)
        b = fields[1].reshape(-1, 2).astype(np.float64)
        na = np.hypot(a[:, 0], a[:, 1])
        nb = np.hypot(b[:, 0], b[:, 1])
        c = np.sum((a / (na + AE_EPS)[:, None]) * (b / (nb + AE_EPS)[:, None]), axis=1)
        c = np.clip(c, -1.0, 1.0)
        out["ae"] = float(np.mean(np.degrees(np.arccos(c))))
        out["me"] = float(np.mean(np.abs(na - nb)))
    return out


def cr_ambiguous(pred, mask, k, margin=1e-9) -> bool:
    """True if a resampled point is within margin of a cell boundary whose cells differ."""
    pr = resample(pred, k)
    h, w = mask.shape
    base = cells(pr, h, w)
    for dx in (-margin, margin):
        for dy in (-margin, margin):
            py, px = cells(pr + [dx, dy], h, w)
            if np.any(py != base[0]) or np.any(px != base[1]):
                if bool(np.any(mask[py, px])) != bool(np.any(mask[base])):
                    return True
    return False


# ----------------------------------------------------------------------------------------------
# Generators
# ----------------------------------------------------------------------------------------------


def grid_points(h, w):
    """Normalized point of each raster cell: (px/W, py/H)."""
    py, px = np.mgrid[0:h, 0:w]
    return px / w, py / h


def field_goal(rng, h, w):
    u, v = grid_points(h, w)
    g = rng.uniform(0.1, 0.9, 2)
    vx, vy = g[0] - u, g[1] - v
    swirl = rng.uniform(-0.5, 0.5)
    return np.stack([vx - swirl * vy, vy + swirl * vx], -1).astype(np.float32)


def field_zero_regions(rng, h, w):
    f = field_goal(rng, h, w)
    u, v = grid_points(h, w)
    for _ in range(rng.integers(1, 4)):
        c = rng.uniform(0, 1, 2)
        r = rng.uniform(0.05, 0.3)
        f[(u - c[0]) ** 2 + (v - c[1]) ** 2 < r * r] = 0.0
    x0, x1 = sorted(rng.integers(0, w, 2))
    f[:, x0 : x1 + 1] = 0.0 if rng.random() < 0.5 else f[:, x0 : x1 + 1]
    return f


def field_rough(rng, h, w):
    return (rng.standard_normal((h, w, 2)) * rng.uniform(0.005, 0.05)).astype(np.float32)


def field_outward(rng, h, w):
    u, v = grid_points(h, w)
    s = rng.uniform(0.5, 3.0)
    return np.stack([(u - 0.5) * s, (v - 0.5) * s], -1).astype(np.float32)


def field_escape(rng, h, w):
    """Goal field whose obstacle discs hold a unit escape vector (like the annotator)."""
    f = field_goal(rng, h, w) * rng.uniform(0.2, 1.0)
    u, v = grid_points(h, w)
    c = rng.uniform(0.2, 0.8, 2)
    r = rng.uniform(0.05, 0.2)
    dx, dy = u - c[0], v - c[1]
    n = np.hypot(dx, dy) + 1e-12
    inside = n < r
    f[inside, 0] = (dx / n)[inside]
    f[inside, 1] = (dy / n)[inside]
    return f.astype(np.float32)


FIELD_KINDS = {
    "goal": field_goal,
    "zeros": field_zero_regions,
    "rough": field_rough,
    "outward": field_outward,
    "escape": field_escape,
}


def random_starts(rng, n):
    s = rng.uniform(0, 1, (n, 2))
    border = [
        [0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0],
        [0.0, rng.random()], [1.0, rng.random()], [rng.random(), 0.0], [rng.random(), 1.0],
        [0.5, 0.5],
    ]
    take = min(n, len(border))
    idx = rng.choice(len(border), take, replace=False)
    s[:take] = np.asarray(border)[idx]
    rng.shuffle(s)
    return s


def traj_random_walk(rng, n):
    return np.clip(rng.uniform(0.2, 0.8, 2) + np.cumsum(rng.normal(0, 0.03, (n, 2)), 0), 0, 1)


def traj_line(rng, n):
    a, b = rng.uniform(0, 1, 2), rng.uniform(0, 1, 2)
    t = np.linspace(0, 1, n)[:, None]
    return a + t * (b - a)


def traj_right_angle(rng, n):
    a = rng.uniform(0.1, 0.9, 2)
    c = np.array([rng.uniform(0.1, 0.9), a[1]])
    b = np.array([c[0], rng.uniform(0.1, 0.9)])
    m = max(n // 2, 2)
    return np.concatenate([np.linspace(a, c, m), np.linspace(c, b, max(n - m, 2))[1:]])


def traj_zigzag(rng, n):
    m = rng.integers(3, 9)
    xs = np.linspace(rng.uniform(0, 0.3), rng.uniform(0.7, 1), m)
    ys = np.where(np.arange(m) % 2 == 0, rng.uniform(0.1, 0.4), rng.uniform(0.6, 0.9))
    return np.stack([xs, ys], 1)


def traj_uturn(rng, n):
    a = rng.uniform(0.2, 0.8, 2)
    b = a + rng.uniform(-0.2, 0.2, 2)
    return np.stack([a, b, a + 0.5 * (b - a)])


def traj_zero(rng, n):
    return np.repeat(rng.uniform(0, 1, (1, 2)), n, 0)


def traj_single(rng, n):
    return rng.uniform(0, 1, (1, 2))


def traj_border(rng, n):
    """Points exactly on the border of the square and on cell boundaries (multiples of 1/8)."""
    choices = np.array([0.0, 0.125, 0.25, 0.5, 0.75, 1.0])
    return rng.choice(choices, (max(n, 2), 2))


def traj_outside(rng, n):
    """A prediction that leaves the square (only allowed for the prediction)."""
    return traj_line(rng, n) * 1.6 - 0.3


def traj_duplicates(rng, n):
    p = traj_random_walk(rng, n)
    return np.repeat(p, rng.integers(1, 4, len(p)), axis=0)


TRAJ_KINDS = {
    "walk": traj_random_walk,
    "line": traj_line,
    "right": traj_right_angle,
    "zigzag": traj_zigzag,
    "uturn": traj_uturn,
    "zero": traj_zero,
    "single": traj_single,
    "border": traj_border,
    "outside": traj_outside,
    "dups": traj_duplicates,
}


def mask_blobs(rng, h, w):
    u, v = grid_points(h, w)
    m = np.zeros((h, w), bool)
    for _ in range(rng.integers(1, 6)):
        c = rng.uniform(0, 1, 2)
        r = rng.uniform(0.03, 0.2)
        m |= (u - c[0]) ** 2 + (v - c[1]) ** 2 < r * r
    return m


def mask_walls(rng, h, w):
    m = np.zeros((h, w), bool)
    m[0, :] = m[-1, :] = m[:, 0] = m[:, -1] = True
    for _ in range(rng.integers(1, 4)):
        if rng.random() < 0.5:
            m[rng.integers(0, h), :] = True
        else:
            m[:, rng.integers(0, w)] = True
    return m


def mask_empty(rng, h, w):
    return np.zeros((h, w), bool)


def mask_cells_8(rng, h, w):
    """Checkerboard of 1/8 blocks: cell boundaries at multiples of 1/8 matter (8 | H, W)."""
    py, px = np.mgrid[0:h, 0:w]
    return ((py * 8 // h) + (px * 8 // w)) % 2 == 1


MASK_KINDS = {"blobs": mask_blobs, "walls": mask_walls, "empty": mask_empty, "check8": mask_cells_8}


def write_png_gray8(path, img: np.ndarray, depth=8):
    """Grayscale PNG (8- or 16-bit) with the standard library only."""
    img = np.ascontiguousarray(img.astype(np.uint8 if depth == 8 else ">u2"))
    h, w = img.shape
    raw = b"".join(b"\x00" + img[r].tobytes() for r in range(h))

    def chunk(tag, data):
        c = struct.pack(">I", len(data)) + tag + data
        return c + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, 0, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")
    with open(path, "wb") as f:
        f.write(png)


# ----------------------------------------------------------------------------------------------
# Runner
# ----------------------------------------------------------------------------------------------


class Report:
    def __init__(self, verbose=False, quiet=False):
        self.verbose = verbose
        self.quiet = quiet
        self.cases = {}  # group -> count
        self.maxerr = {}  # quantity -> max error
        self.failures = []  # (group, description)
        self.notes = []  # accepted-but-noteworthy cases
        self.coverage = {}  # label -> number of metrics cases where it held

    def tally(self, label, cond):
        self.coverage[label] = self.coverage.get(label, 0) + int(bool(cond))

    def count(self, group):
        self.cases[group] = self.cases.get(group, 0) + 1

    def err(self, quantity, e):
        self.maxerr[quantity] = max(self.maxerr.get(quantity, 0.0), e)

    def fail(self, group, text):
        self.failures.append((group, text))
        if not self.quiet:
            print(f"MISMATCH [{group}] {text}", flush=True)

    def note(self, text):
        self.notes.append(text)
        if self.verbose:
            print(f"note: {text}", flush=True)


def run(cmd):
    return subprocess.run(cmd, capture_output=True, text=True)


def fmt_point(p):
    return f"{float(p[0])!r},{float(p[1])!r}"


def rollout_case(binary, tmp, rep: Report, name, kind, field, starts, mode, steps=None,
                 alpha=None, beta=None, batch=False, starts_f32=False):
    """Run one `cofl rollout` call and compare it with the reference.

    mode is stabilized / inverse-time / unit-speed; alpha/beta None = the flags are not given
    (defaults); steps None = --steps not given.
    """
    h, w = field.shape[:2]
    fpath = os.path.join(tmp, f"field_{name}.npy")
    np.save(fpath, field)
    t = DEFAULT_STEPS if steps is None else steps
    extra = ["--mode", mode] if (mode != "stabilized" or alpha is not None) else []
    if alpha is not None:
        extra += ["--alpha", repr(alpha)]
    if beta is not None:
        extra += ["--beta", repr(beta)]
    alpha = DEFAULT_ALPHA if alpha is None else alpha
    beta = DEFAULT_BETA if beta is None else beta
    if steps is not None:
        extra += ["--steps", str(steps)]
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
    out = os.path.join(tmp, f"traj_{name}.npy")
    cmd = [binary, "rollout", "--field", fpath, "--out", out] + extra
    if batch:
        spath = os.path.join(tmp, f"starts_{name}.npy")
        if starts_f32:
            starts = starts.astype(np.float32).astype(np.float64)
            np.save(spath, starts.astype(np.float32))
        else:
            np.save(spath, starts)
        cmd += ["--starts", spath]
    else:
        cmd += ["--start", fmt_point(starts[0])]
    ab = f" alpha={alpha} beta={beta}" if mode == "stabilized" else ""
    desc = (f"[{name}] field={kind} {h}x{w} mode={mode}{ab} T={t} "
            f"{'batch N=' + str(len(starts)) if batch else 'start=' + fmt_point(starts[0])}")
    group = "rollout-batch" if batch else "rollout"
    rep.count(group)
    r = run(cmd)
    if r.returncode != 0:
        rep.fail(group, f"{desc}: exit {r.returncode}: {r.stderr.strip()} (field file {fpath})")
        return
    got = np.load(out)
    expect_shape = (len(starts), t + 1, 2) if batch else (t + 1, 2)
    if got.shape != expect_shape or got.dtype != np.float32:
        rep.fail(group, f"{desc}: output {got.dtype} {got.shape}, expected float32 {expect_shape}")
        return
    ref = ref_rollout(field, starts, t, mode, alpha, beta)
    g = got.astype(np.float64).reshape(ref.shape)
    e = float(np.max(np.abs(g - ref)))
    loc = local_error(field, g, t, mode, alpha, beta)
    rep.err("rollout max|Δx| (one step)", loc)
    if e <= TOL:
        rep.err("rollout max|Δx| (global)", e)
        return
    i, kk, c = np.unravel_index(np.argmax(np.abs(g - ref)), ref.shape)
    where = (f"start #{i} {fmt_point(starts[i])}, point {kk} comp {c}: "
             f"cofl {float(g[i, kk, c])!r} vs ref {float(ref[i, kk, c])!r} (|Δ|={e:.3g}, "
             f"one-step {loc:.3g})")
    sens = sensitivity(field, starts[i : i + 1], t, mode, alpha, beta)
    if loc <= TOL and sens > 1e-7:
        rep.note(f"rollout ill-conditioned, accepted on one-step error: {desc}; {where}; "
                 f"1e-12 start perturbation moves the reference by {sens:.3g}")
        rep.count("  of which ill-conditioned")
        return
    rep.err("rollout max|Δx| (global)", e)
    rep.fail(group, f"{desc}: {where}; field file {fpath}")


def check_rollout(binary, tmp, rng, rep: Report, quick: bool):
    # Fixed cases with known behaviour.
    zero = np.zeros((9, 13, 2), np.float32)
    const = np.zeros((17, 33, 2), np.float32)
    const[..., 0] = 1.0
    const[..., 1] = -0.25
    one = np.full((1, 1, 2), 0.3, np.float32)
    holes = field_goal(np.random.default_rng(7), 64, 64)
    holes[20:44, 20:44] = 0.0  # exact zeros: unit-speed must stop there (ṽ = 0)
    edge = np.zeros((8, 8, 2), np.float32)
    edge[:, -1, 0] = 1.0  # only the last column moves: reached at u = (W-1)/W and beyond
    edge[-1, :, 1] = -1.0
    fixed = [
        ("zero-unit", "zero", zero, [[0.3, 0.7]], "unit-speed", None),
        ("zero-inv", "zero", zero, [[1.0, 0.0]], "inverse-time", 3),
        ("const-stab", "const", const, [[0.3, 0.3]], "stabilized", None),
        ("const-inv", "const", const, [[0.0, 1.0]], "inverse-time", 10),
        ("const-unit", "const", const, [[0.5, 0.5]], "unit-speed", 1),
        ("one-cell", "1x1", one, [[0.9, 0.1]], "stabilized", 5),
        ("holes-unit", "holes", holes, [[0.5, 0.5], [0.3, 0.3], [0.1, 0.9], [0.69, 0.31]],
         "unit-speed", None),
        ("edge", "edge", edge, [[1.0, 1.0], [0.875, 0.5], [0.87, 0.99], [0.0, 1.0]],
         "stabilized", 20),
    ]
    for name, kind, field, starts, mode, steps in fixed:
        rollout_case(binary, tmp, rep, name, kind, field, starts, mode, steps,
                     batch=len(starts) > 1)
    rollout_case(binary, tmp, rep, "batch-one", "const", const, [[0.2, 0.9]], "stabilized", 4,
                 batch=True)

    shapes = [(17, 33), (33, 17), (64, 64), (224, 224), (1, 5), (2, 2), (100, 37)]
    modes = ["stabilized", "stabilized-default", "inverse-time", "unit-speed"]
    steps_choices = [None, 1, 2, 7, 50, 137]
    n_cases = 40 if quick else 160
    for case in range(n_cases):
        h, w = shapes[case % len(shapes)]
        kind = list(FIELD_KINDS)[(case // len(shapes)) % len(FIELD_KINDS)]
        field = FIELD_KINDS[kind](rng, h, w)
        mode = modes[case % len(modes)] if case % 3 else modes[rng.integers(0, len(modes))]
        steps = steps_choices[rng.integers(0, len(steps_choices))]
        alpha = beta = None
        if mode == "stabilized":
            alpha = float(rng.choice([0.0, 0.5, 1.0, 2.0, rng.uniform(0, 3)]))
            beta = float(rng.choice([1e-3, 0.01, 0.1, 1.0, rng.uniform(1e-3, 1)]))
        elif mode == "stabilized-default":
            mode = "stabilized"
        batch = case % 2 == 1
        starts = random_starts(rng, 12 if batch else 1)
        rollout_case(binary, tmp, rep, str(case), kind, field, starts, mode, steps, alpha, beta,
                     batch=batch, starts_f32=batch and case % 4 != 1)


def close(a, b):
    return abs(a - b) <= TOL * max(1.0, abs(b))


def metrics_case(binary, tmp, rep: Report, name, desc, pred, ref, mask, mform="npy-bool",
                 k=None, fields=None, f32=False, expected=None, rng=None):
    """Run one `cofl metrics` call and compare it with the reference (and with `expected`)."""
    h, w = mask.shape
    kk = DEFAULT_K if k is None else k
    ppath = os.path.join(tmp, f"pred_{name}.npy")
    rpath = os.path.join(tmp, f"ref_{name}.npy")
    if f32:  # float32 files: the reference reads the same rounded values
        pred = pred.astype(np.float32).astype(np.float64)
        ref = ref.astype(np.float32).astype(np.float64)
        np.save(ppath, pred.astype(np.float32))
        np.save(rpath, ref.astype(np.float32))
    else:
        np.save(ppath, np.asarray(pred, dtype=np.float64))
        np.save(rpath, np.asarray(ref, dtype=np.float64))
    level = 1 if rng is None else int(rng.integers(1, 256))
    mpath = os.path.join(tmp, f"mask_{name}." + ("png" if mform.startswith("png") else "npy"))
    if mform == "npy-bool":
        np.save(mpath, mask)
    elif mform == "npy-u8":
        np.save(mpath, mask.astype(np.uint8) * level)
    elif mform == "npy-f32":
        np.save(mpath, mask.astype(np.float32) * 0.5)
    elif mform == "png16":
        write_png_gray8(mpath, mask.astype(np.uint16) * (level * 257), depth=16)
    else:
        write_png_gray8(mpath, mask.astype(np.uint8) * level)
    cmd = [binary, "metrics", "--pred", ppath, "--ref", rpath, "--obstacles", mpath]
    if k is not None:
        cmd += ["--k", str(k)]
    if fields is not None:
        fpa = os.path.join(tmp, f"fpred_{name}.npy")
        fpb = os.path.join(tmp, f"fref_{name}.npy")
        np.save(fpa, fields[0])
        np.save(fpb, fields[1])
        cmd += ["--field-pred", fpa, "--field-ref", fpb]
    desc = (f"[{name}] {desc} pred[{len(pred)}] ref[{len(ref)}] mask {mform} {h}x{w} K={kk}"
            f"{' +fields' if fields is not None else ''} (files {ppath}, {rpath}, {mpath})")
    rep.count("metrics")
    exp = ref_metrics(pred, ref, mask, fields, kk)
    for q, v in (expected or {}).items():  # the reference itself against hand values
        ok = (exp[q] is None) if v is None else (exp[q] is not None and abs(exp[q] - v) < 1e-9)
        if not ok:
            rep.fail("self-test", f"{desc}: reference {q} = {exp[q]!r}, hand value {v!r}")
    rep.tally("cr = 1", exp["cr"] == 1)
    rep.tally("plr = null", exp["plr"] is None)
    rep.tally("curv > 0", exp["curv"] > 0)
    rep.tally("pred leaves [0,1]²", bool(np.any((pred < 0) | (pred > 1))))
    r = run(cmd)
    if r.returncode != 0:
        rep.fail("metrics", f"{desc}: exit {r.returncode}: {r.stderr.strip()}")
        return
    if r.stdout.count("\n") != 1 or not r.stdout.endswith("\n"):
        rep.fail("metrics", f"{desc}: stdout is not exactly one line: {r.stdout!r}")
    try:
        got = json.loads(r.stdout)
    except json.JSONDecodeError:
        rep.fail("metrics", f"{desc}: stdout is not one JSON object: {r.stdout!r}")
        return
    if set(got) != set(exp):
        rep.fail("metrics", f"{desc}: keys {sorted(got)} vs expected {sorted(exp)}")
    for q, ev in exp.items():
        gv = got.get(q)
        if q == "cr":
            if gv != ev or isinstance(gv, bool):
                if gv in (0, 1) and cr_ambiguous(pred, mask, kk):
                    rep.note(f"cr differs on a cell boundary (rounding): {desc}: cofl {gv} ref {ev}")
                else:
                    rep.fail("metrics", f"{desc}: cr cofl {gv!r} vs ref {ev!r}")
            continue
        if ev is None or gv is None:
            if ev is not gv:
                rep.fail("metrics", f"{desc}: {q} cofl {gv!r} vs ref {ev!r}")
            continue
        e = abs(gv - ev) / max(1.0, abs(ev))
        rep.err(f"metrics {q}", e)
        if not close(gv, ev):
            rep.fail("metrics", f"{desc}: {q} cofl {gv!r} vs ref {ev!r} (|Δ|={abs(gv - ev):.3g})")


def check_metrics(binary, tmp, rng, rep: Report, quick: bool):
    # Hand cases: exact cells on borders and boundaries, known Curv / PLR / AE.
    m64 = np.zeros((64, 64), bool)
    corner = m64.copy()
    corner[63, 63] = True
    centre = m64.copy()
    centre[32, 32] = True
    before = m64.copy()
    before[31, 31] = True
    wide = np.zeros((16, 48), bool)
    wide[15, 47] = True
    p = lambda *xy: np.array(xy, dtype=np.float64)  # noqa: E731
    line = p([0.1, 0.2], [0.7, 0.2])
    unit = np.zeros((4, 5, 2), np.float32)
    unit[..., 0] = 1.0
    perp = np.zeros((4, 5, 2), np.float32)
    perp[..., 1] = 2.0
    zero_f = np.zeros((4, 5, 2), np.float32)
    ae_same = math.degrees(math.acos(1.0 / (1.0 + AE_EPS) ** 2))
    hand = [
        ("h-corner", "point (1,1) hits cell (H-1,W-1)", p([1.0, 1.0]), line, corner, None, None,
         {"cr": 1, "plr": 0.0, "curv": 0.0}),
        ("h-beyond", "point (1.5,2) is clamped to (H-1,W-1)", p([1.5, 2.0], [1.5, 2.0]), line,
         corner, None, None, {"cr": 1}),
        ("h-centre", "point (0.5,0.5) is cell (32,32)", p([0.5, 0.5], [0.5, 0.5]), line, centre,
         None, None, {"cr": 1}),
        ("h-before", "point (0.5,0.5) is not cell (31,31)", p([0.5, 0.5]), line, before, None,
         None, {"cr": 0}),
        ("h-wide", "non-square: (1, 1) -> cell (15, 47)", p([0.0, 0.0], [1.0, 1.0]), line, wide,
         None, None, {"cr": 1, "fge": math.hypot(0.3, 0.8)}),
        ("h-line", "straight line", line, line, m64, None, None,
         {"cr": 0, "curv": 0.0, "plr": 1.0, "fge": 0.0}),
        ("h-right5", "right angle, corner on a sample", p([0.1, 0.1], [0.5, 0.1], [0.5, 0.5]),
         line, m64, 5, None, {"curv": math.pi / 6}),
        ("h-uturn3", "U-turn", p([0.2, 0.5], [0.8, 0.5], [0.2, 0.5]), line, m64, 3, None,
         {"curv": math.pi, "plr": 2.0}),
        ("h-zero-ref", "zero-length reference", line, p([0.3, 0.3], [0.3, 0.3]), m64, None, None,
         {"plr": None}),
        ("h-single", "one-point prediction", p([0.4, 0.4]), line, m64, 2, None,
         {"curv": 0.0, "plr": 0.0, "fge": math.hypot(0.3, 0.2)}),
        ("h-ae-same", "identical unit fields", line, line, np.zeros((4, 5), bool), None,
         (unit, unit), {"ae": ae_same, "me": 0.0}),
        ("h-ae-perp", "perpendicular fields", line, line, np.zeros((4, 5), bool), None,
         (unit, perp), {"ae": 90.0, "me": 1.0}),
        ("h-ae-zero", "zero field against unit", line, line, np.zeros((4, 5), bool), None,
         (zero_f, unit), {"ae": 90.0, "me": 1.0}),
        ("h-ae-opp", "opposite fields", line, line, np.zeros((4, 5), bool), None,
         (unit, -unit), {"ae": 180.0 - ae_same, "me": 0.0}),
    ]
    zz = p([0.0, 0.0], [1.0, 1.0], [2.0, 0.0], [3.0, 1.0], [4.0, 0.0])
    hand += [
        ("h-tiny-drop", "zig-zag of length 6e-8: every resampled segment ≤ ε",
         0.5 + 1e-8 * zz, line, m64, None, None, {"curv": 0.0}),
        ("h-tiny-keep", "zig-zag of length 6e-5: segments above ε", 0.5 + 1e-5 * zz, line, m64,
         None, None, None),
        ("h-tiny-ref", "reference of length 1e-9: huge PLR", line, p([0.3, 0.3], [0.3, 0.3 + 1e-9]),
         m64, None, None, None),
    ]
    for i, (name, desc, pred, ref, mask, k, fields, expected) in enumerate(hand):
        metrics_case(binary, tmp, rep, name, desc, pred, ref, mask,
                     ["npy-bool", "png", "npy-u8", "npy-f32"][i % 4], k, fields,
                     expected=expected)

    shapes = [(64, 64), (17, 33), (33, 17), (224, 224), (8, 16), (1, 1), (48, 40)]
    n_cases = 60 if quick else 260
    for case in range(n_cases):
        h, w = shapes[case % len(shapes)]
        mk = list(MASK_KINDS)[case % len(MASK_KINDS)]
        if mk == "check8" and (h % 8 or w % 8):
            mk = "blobs"
        mask = MASK_KINDS[mk](rng, h, w)
        pk = list(TRAJ_KINDS)[case % len(TRAJ_KINDS)]
        rk = list(TRAJ_KINDS)[(case // len(TRAJ_KINDS) + case) % len(TRAJ_KINDS)]
        if rk == "outside":
            rk = "walk"
        npred = int(rng.choice([1, 2, 3, 10, 100, 101, 257]))
        nref = int(rng.choice([2, 5, 100, 300]))
        pred = TRAJ_KINDS[pk](rng, npred)
        ref = np.clip(TRAJ_KINDS[rk](rng, nref), 0.0, 1.0)
        k = None if case % 4 else int(rng.choice([2, 3, 5, 37, 100, 500]))
        mform = ["npy-bool", "npy-u8", "npy-f32", "png", "png16"][case % 5]
        fields = None
        if case % 3 == 0:
            fa = FIELD_KINDS[list(FIELD_KINDS)[case % 5]](rng, h, w)
            fb = FIELD_KINDS[list(FIELD_KINDS)[(case + 2) % 5]](rng, h, w)
            if case % 9 == 0:
                fa = fb.copy()  # identical fields: AE = arccos(|v|²/(|v|+ε)²) per cell
            elif case % 9 == 3:
                fa = -fb
            fields = (fa, fb)
        metrics_case(binary, tmp, rep, str(case), f"pred={pk} ref={rk} mask={mk}", pred, ref,
                     mask, mform, k, fields, f32=case % 5 == 2, rng=rng)


def check_bad_inputs(binary, tmp, rng, rep: Report):
    good = field_goal(rng, 16, 24)
    gpath = os.path.join(tmp, "bad_good_field.npy")
    np.save(gpath, good)
    f64 = os.path.join(tmp, "bad_f64.npy")
    np.save(f64, good.astype(np.float64))
    f3 = os.path.join(tmp, "bad_c3.npy")
    np.save(f3, np.concatenate([good, good[..., :1]], -1))
    f2d = os.path.join(tmp, "bad_2d.npy")
    np.save(f2d, good[..., 0])
    fnan = os.path.join(tmp, "bad_nan_field.npy")
    g = good.copy()
    g[3, 5, 1] = np.nan
    np.save(fnan, g)
    finf = os.path.join(tmp, "bad_inf_field.npy")
    g = good.copy()
    g[0, 0, 0] = np.inf
    np.save(finf, g)
    sout = os.path.join(tmp, "bad_starts_out.npy")
    np.save(sout, np.array([[0.2, 0.3], [0.5, 1.0000001]]))
    snan = os.path.join(tmp, "bad_starts_nan.npy")
    np.save(snan, np.array([[0.2, np.nan]]))
    s3 = os.path.join(tmp, "bad_starts_3.npy")
    np.save(s3, np.zeros((4, 3)))
    traj = os.path.join(tmp, "bad_traj.npy")
    np.save(traj, traj_line(rng, 20))
    tnan = os.path.join(tmp, "bad_traj_nan.npy")
    t = traj_line(rng, 20)
    t[7, 0] = np.nan
    np.save(tnan, t)
    tnan32 = os.path.join(tmp, "bad_traj_nan32.npy")
    np.save(tnan32, t.astype(np.float32))
    tinf = os.path.join(tmp, "bad_traj_inf.npy")
    t = traj_line(rng, 20)
    t[-1, 1] = -np.inf
    np.save(tinf, t)
    tpix = os.path.join(tmp, "bad_traj_pixels.npy")
    np.save(tpix, traj_line(rng, 20) * 224)
    mask = os.path.join(tmp, "bad_mask.npy")
    np.save(mask, mask_blobs(rng, 16, 24))
    mask_t = os.path.join(tmp, "bad_mask_t.npy")
    np.save(mask_t, mask_blobs(rng, 24, 16))
    mask_png = os.path.join(tmp, "bad_mask_t.png")
    write_png_gray8(mask_png, mask_blobs(rng, 17, 24).astype(np.uint8))
    fnan_m = os.path.join(tmp, "bad_field_nan_metrics.npy")
    np.save(fnan_m, np.load(fnan))
    fsmall = os.path.join(tmp, "bad_field_small.npy")
    np.save(fsmall, good[:8])

    def ro(*args):
        return ["rollout", "--out", os.path.join(tmp, "bad_out.npy"), *args]

    def me(pred=traj, ref=traj, m=mask, *args):
        return ["metrics", "--pred", pred, "--ref", ref, "--obstacles", m, *args]

    cases = [
        ("rollout: float64 field", ro("--field", f64, "--start", "0.5,0.5")),
        ("rollout: [H,W,3] field", ro("--field", f3, "--start", "0.5,0.5")),
        ("rollout: [H,W] field", ro("--field", f2d, "--start", "0.5,0.5")),
        ("rollout: NaN in field", ro("--field", fnan, "--start", "0.5,0.5")),
        ("rollout: inf in field", ro("--field", finf, "--start", "0.5,0.5")),
        ("rollout: start x > 1", ro("--field", gpath, "--start", "1.5,0.2")),
        ("rollout: start y < 0", ro("--field", gpath, "--start", "0.5,-0.1")),
        ("rollout: start x just above 1", ro("--field", gpath, "--start", "1.0000000001,0.5")),
        ("rollout: start NaN", ro("--field", gpath, "--start", "NaN,0.5")),
        ("rollout: start not a point", ro("--field", gpath, "--start", "0.5")),
        ("rollout: starts file outside", ro("--field", gpath, "--starts", sout)),
        ("rollout: starts file NaN", ro("--field", gpath, "--starts", snan)),
        ("rollout: starts file [N,3]", ro("--field", gpath, "--starts", s3)),
        ("rollout: steps 0", ro("--field", gpath, "--start", "0.5,0.5", "--steps", "0")),
        ("rollout: beta 0", ro("--field", gpath, "--start", "0.5,0.5", "--beta", "0")),
        ("rollout: alpha with unit-speed",
         ro("--field", gpath, "--start", "0.5,0.5", "--mode", "unit-speed", "--alpha", "1")),
        ("rollout: unknown mode", ro("--field", gpath, "--start", "0.5,0.5", "--mode", "fast")),
        ("rollout: missing field file", ro("--field", os.path.join(tmp, "nope.npy"), "--start", "0.5,0.5")),
        ("metrics: NaN in pred (f64)", me(tnan, traj)),
        ("metrics: NaN in ref (f64)", me(traj, tnan)),
        ("metrics: NaN in pred (f32)", me(tnan32, traj)),
        ("metrics: inf in pred", me(tinf, traj)),
        ("metrics: reference in pixels", me(traj, tpix)),
        ("metrics: mask [24,16] vs fields [16,24]",
         me(traj, traj, mask_t, "--field-pred", gpath, "--field-ref", gpath)),
        ("metrics: mask PNG [17,24] vs fields [16,24]",
         me(traj, traj, mask_png, "--field-pred", gpath, "--field-ref", gpath)),
        ("metrics: fields of different shapes",
         me(traj, traj, mask, "--field-pred", fsmall, "--field-ref", gpath)),
        ("metrics: NaN in field-pred", me(traj, traj, mask, "--field-pred", fnan_m, "--field-ref", gpath)),
        ("metrics: NaN in field-ref", me(traj, traj, mask, "--field-pred", gpath, "--field-ref", fnan_m)),
        ("metrics: float64 field", me(traj, traj, mask, "--field-pred", f64, "--field-ref", gpath)),
        ("metrics: [H,W,3] field", me(traj, traj, mask, "--field-pred", f3, "--field-ref", f3)),
        ("metrics: K = 1", me(traj, traj, mask, "--k", "1")),
        ("metrics: only --field-pred", me(traj, traj, mask, "--field-pred", gpath)),
    ]
    out = os.path.join(tmp, "bad_out.npy")
    for name, args in cases:
        rep.count("bad input")
        if os.path.exists(out):
            os.remove(out)
        before = set(os.listdir(tmp))
        r = run([binary, *args])
        lines = r.stderr.splitlines()
        problems = []
        if r.returncode == 0:
            problems.append("exit code 0")
        if len(lines) != 1:
            problems.append(f"{len(lines)} stderr lines")
        if os.path.exists(out):
            problems.append("output file written")
        new = set(os.listdir(tmp)) - before
        if new:
            problems.append(f"new files {sorted(new)}")
        if args[0] == "metrics" and r.stdout.strip():
            problems.append(f"stdout {r.stdout.strip()!r}")
        if problems:
            rep.fail("bad input", f"{name}: {', '.join(problems)}; stderr={r.stderr!r}; "
                     f"args={' '.join(args)}")
        elif rep.verbose:
            print(f"ok  {name}: exit {r.returncode}: {lines[0]}")


def hand_checks(rep: Report):
    """Self-test of the reference on cases with known answers."""
    m = np.zeros((10, 10), bool)
    line = np.array([[0.1, 0.1], [0.9, 0.1]])
    r = ref_metrics(line, line, m)
    assert abs(r["fge"]) < 1e-12 and r["cr"] == 0 and abs(r["curv"]) < 1e-12
    assert abs(r["plr"] - 1) < 1e-12
    right = np.array([[0.1, 0.1], [0.5, 0.1], [0.5, 0.5]])
    r = ref_metrics(right, right, m, k=5)  # corner at s = L/2, a resampled point: one π/2 turn
    assert abs(r["curv"] - (np.pi / 2) / 3) < 1e-12, r
    z = np.array([[0.3, 0.3]] * 4)
    r = ref_metrics(z, z, m)
    assert r["plr"] is None and r["curv"] == 0.0
    m[9, 9] = True
    assert ref_metrics(np.array([[1.0, 1.0]]), line, m)["cr"] == 1
    f = np.zeros((4, 6, 2), np.float32)
    f[..., 0] = np.arange(6)
    v = bilinear(f, np.array([[0.5, 0.5], [1.0, 1.0], [0.0, 0.0], [0.25, 0.0]]))
    assert np.allclose(v[:, 0], [3.0, 5.0, 0.0, 1.5]), v
    rep.count("self-test")


def _mutations():
    """Deliberately wrong references; each must make the comparison fail (tests the tests)."""
    g = globals()
    orig = {n: g[n] for n in ("bilinear", "euler_step", "rescale", "resample", "cells",
                              "wrap_to_pi", "ref_metrics", "DEFAULT_BETA", "AE_EPS")}

    def bil_center(field, pts):
        return orig["bilinear"](field, pts - 0.5 / np.array(field.shape[1::-1]))

    def bil_wm1(field, pts):
        h, w = field.shape[:2]
        return orig["bilinear"](field, pts * np.array([(w - 1) / w, (h - 1) / h]))

    def step_shift(field, x, k, steps, mode, alpha, beta):
        return orig["euler_step"](field, x, min(k + 1, steps - 1), steps, mode, alpha, beta)

    def step_noclip(field, x, k, steps, mode, alpha, beta):
        v = bilinear(field, x)
        return x + rescale(v, k / steps, mode, alpha, beta) / steps

    def plr_raw_ref(pred, ref, mask, fields=None, k=DEFAULT_K):
        out = orig["ref_metrics"](pred, ref, mask, fields, k)
        lr = path_length(np.asarray(ref, dtype=np.float64))
        out["plr"] = None if lr == 0 else path_length(resample(pred, k)) / lr
        return out

    def cells_swapped(points, h, w):  # u scaled by H and v by W
        q = np.clip(points, 0.0, 1.0)
        px = np.clip(np.floor(q[:, 0] * h), 0, w - 1).astype(np.int64)
        py = np.clip(np.floor(q[:, 1] * w), 0, h - 1).astype(np.int64)
        return py, px

    def cells_round(points, h, w):
        q = np.clip(points, 0.0, 1.0)
        px = np.clip(np.round(q[:, 0] * w), 0, w - 1).astype(np.int64)
        py = np.clip(np.round(q[:, 1] * h), 0, h - 1).astype(np.int64)
        return py, px

    def resample_index(points, k):  # uniform in index instead of arc length
        p = np.asarray(points, dtype=np.float64)
        i = np.linspace(0, len(p) - 1, k)
        return np.stack([np.interp(i, np.arange(len(p)), p[:, c]) for c in (0, 1)], 1)

    return orig, [
        ("rollout", "bilinear on pixel centres (fx = u·W − 0.5)", {"bilinear": bil_center}),
        ("rollout", "bilinear with fx = u·(W−1)", {"bilinear": bil_wm1}),
        ("rollout", "t_k = (k+1)/T", {"euler_step": step_shift}),
        ("rollout", "no clip to [0,1]", {"euler_step": step_noclip}),
        ("rollout", "default beta 0.1", {"DEFAULT_BETA": 0.1}),
        ("metrics", "PLR over the raw reference", {"ref_metrics": plr_raw_ref}),
        ("metrics", "CR with H and W swapped", {"cells": cells_swapped}),
        ("metrics", "CR with round() instead of floor()", {"cells": cells_round}),
        ("metrics", "Curv without WrapToPi", {"wrap_to_pi": lambda a: a}),
        ("metrics", "AE without epsilon", {"AE_EPS": 0.0}),
        ("metrics", "resampling uniform in index", {"resample": resample_index}),
    ]


def run_mutations(binary, tmp, seed):
    orig, muts = _mutations()
    g = globals()
    caught = 0
    for part, name, patch in muts:
        g.update(patch)
        rep = Report(quiet=True)
        try:
            with np.errstate(all="ignore"):
                rng = np.random.default_rng(seed)
                if part == "rollout":
                    check_rollout(binary, tmp, rng, rep, True)
                else:
                    check_metrics(binary, tmp, rng, rep, True)
        finally:
            g.update(orig)
        ok = len(rep.failures) > 0
        caught += ok
        print(f"mutation {'caught' if ok else 'MISSED'}: {name} ({len(rep.failures)} mismatches)")
    return caught == len(muts)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bin", default="target/release/cofl", help="the cofl binary")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="fewer random cases")
    ap.add_argument("--keep", metavar="DIR", help="write the generated files here and keep them")
    ap.add_argument("-v", "--verbose", action="store_true")
    ap.add_argument("--mutations", action="store_true",
                    help="also check that deliberately wrong references are caught")
    a = ap.parse_args()
    if not (os.path.isfile(a.bin) and os.access(a.bin, os.X_OK)):
        print(f"error: {a.bin} is not an executable (run cargo build --release)", file=sys.stderr)
        return 2
    binary = os.path.abspath(a.bin)
    rng = np.random.default_rng(a.seed)
    rep = Report(a.verbose)
    if a.keep:
        os.makedirs(a.keep, exist_ok=True)
        tmp = a.keep
    else:
        tmp = tempfile.mkdtemp(prefix="cofl_check_")
    try:
        hand_checks(rep)
        check_rollout(binary, tmp, rng, rep, a.quick)
        check_metrics(binary, tmp, rng, rep, a.quick)
        bad = os.path.join(tmp, "bad")
        os.makedirs(bad, exist_ok=True)
        check_bad_inputs(binary, bad, rng, rep)
        if a.mutations:
            mdir = os.path.join(tmp, "mutations")
            os.makedirs(mdir, exist_ok=True)
            if not run_mutations(binary, mdir, a.seed):
                rep.fail("self-test", "a deliberately wrong reference was not caught")
    finally:
        if not a.keep and not rep.failures:
            shutil.rmtree(tmp, ignore_errors=True)
        elif not a.keep:
            print(f"(inputs of the mismatches kept in {tmp})")
    print()
    print(f"{'group':<28}{'cases':>8}{'failures':>10}")
    for g, n in rep.cases.items():
        nf = sum(1 for fg, _ in rep.failures if fg == g)
        print(f"{g:<28}{n:>8}{nf:>10}")
    print()
    print(f"{'quantity':<32}{'max error':>12}   (tolerance {TOL:g})")
    for q, e in rep.maxerr.items():
        print(f"{q:<32}{e:>12.3e}")
    if rep.coverage:
        print("\nmetrics coverage: " + ", ".join(f"{k}: {v}" for k, v in rep.coverage.items()))
    if rep.notes:
        print(f"\n{len(rep.notes)} accepted notes (ill-conditioned rollouts / CR on a boundary):")
        for n in rep.notes:
            print(f"  - {n}")
    if rep.failures:
        print(f"\nFAILED: {len(rep.failures)} mismatch(es)")
        return 1
    print("\nOK: cofl rollout and cofl metrics agree with the reference")
    return 0


if __name__ == "__main__":
    sys.exit(main())
