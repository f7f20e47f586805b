#!/usr/bin/env python3
"""Candle vs PyTorch on the paper-configuration CoFL network, in alternating rounds.

A shared VM's speed drifts by several per cent from minute to minute, so one Candle run and one
PyTorch run minutes apart do not give a ratio to trust. This script runs, ROUNDS times, the
criterion bench (`cargo bench -p cofl-model --bench model`) and then its PyTorch peer
(`tools/bench_model_torch.py`) back to back with the same thread count, and prints each round's
times, each round's ratio, and the median over rounds.

    python3 tools/bench_model_pair.py [--threads 2] [--rounds 5]

Needs torch (`pip install torch`). Candle's number per round is criterion's point estimate; the
PyTorch one is the median of 10 runs after warm-up. Besides the medians, the best (minimum) time
of each side is compared: on a shared machine noise only ever slows a run down, so the ratio of
the minima is the steadier estimate.
"""

import argparse
import json
import os
import re
import statistics
import subprocess
import sys

PARTS = [
    ("fusion stack", "cofl_paper/fusion/nv196_nt64", "fusion/nv196_nt64"),
    ("head, 100 × 100 grid", "cofl_paper/head/decode/q10000", "head/q10000"),
]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def candle(threads, measurement):
    """(median, min) per iteration in ms of each bench, from criterion's raw samples."""
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    subprocess.run(
        ["cargo", "bench", "-q", "-p", "cofl-model", "--bench", "model", "--",
         "fusion|head/decode/", "--measurement-time", str(measurement)],
        env=env, capture_output=True, text=True, check=True, cwd=ROOT)
    times = {}
    for _, name, _ in PARTS:
        group, rest = name.split("/", 1)
        path = os.path.join(ROOT, "target", "criterion", group, rest.replace("/", "_"), "new",
                            "sample.json")
        with open(path) as f:
            sample = json.load(f)
        per_iter = [t / n / 1e6 for t, n in zip(sample["times"], sample["iters"])]
        times[name] = (statistics.median(per_iter), min(per_iter))
    return times


def torch(threads):
    here = os.path.dirname(os.path.abspath(__file__))
    out = subprocess.run(
        [sys.executable, os.path.join(here, "bench_model_torch.py"), "--threads", str(threads)],
        capture_output=True, text=True, check=True).stdout
    times = {}
    for _, _, name in PARTS:
        m = re.search(r"^" + re.escape(name) + r"\s+median\s+(\S+) ms\s+\(min (\S+),", out,
                      re.M)
        if not m:
            sys.exit(f"bench_model_pair: no time for {name} in the PyTorch output:\n{out}")
        times[name] = (float(m.group(1)), float(m.group(2)))
    return times


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--measurement-time", type=int, default=10,
                    help="criterion's measurement time per bench, seconds")
    args = ap.parse_args()
    subprocess.run(["cargo", "bench", "-q", "-p", "cofl-model", "--bench", "model", "--no-run"],
                   check=True, cwd=ROOT)
    ratios = {label: [] for label, _, _ in PARTS}
    best = {label: [float("inf"), float("inf")] for label, _, _ in PARTS}
    for r in range(1, args.rounds + 1):
        c, t = candle(args.threads, args.measurement_time), torch(args.threads)
        for label, cn, tn in PARTS:
            (cm, cmin), (tm, tmin) = c[cn], t[tn]
            ratios[label].append(cm / tm)
            best[label] = [min(best[label][0], cmin), min(best[label][1], tmin)]
            print(f"round {r}: {label:22} Candle {cm:9.2f} ms (min {cmin:.2f})  "
                  f"PyTorch {tm:9.2f} ms (min {tmin:.2f})  ratio {cm / tm:.3f}", flush=True)
    print(f"\n{args.threads} thread(s), {args.rounds} rounds: Candle / PyTorch")
    for label, _, _ in PARTS:
        rs, (cb, tb) = ratios[label], best[label]
        print(f"  {label:22} median of the rounds' ratios {statistics.median(rs):.3f} "
              f"(min {min(rs):.3f}, max {max(rs):.3f}); best times {cb:.2f} / {tb:.2f} ms = "
              f"{cb / tb:.3f}")


if __name__ == "__main__":
    main()
