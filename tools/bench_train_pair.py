#!/usr/bin/env python3
"""Rust (Candle) vs PyTorch on one training step of the shipped stage-2 tiny model
(tools/study/hinted-more.toml), in alternating rounds.

A shared VM's speed drifts by several per cent from minute to minute, so one Rust run and one
PyTorch run minutes apart do not give a ratio to trust. This script builds the criterion bench
`cofl-model/benches/tiny_train.rs` once, then, ROUNDS times and for each thread count, runs it
and its PyTorch peer (`tools/bench_train_torch.py`) back to back on the same number of cores
(which of the two goes first alternates from round to round), and prints each round's numbers
and a Markdown table of the medians over rounds.

    python3 tools/bench_train_pair.py [--rounds 5] [--threads 1,2]
    python3 tools/bench_train_pair.py --rounds 1 --measurement-time 2 --warm-up-time 1 \\
        --torch-steps 3 --torch-warmup 1 --no-check        # a smoke run

At T threads the Rust step is `TinyTrainer::train_step_parts` with T slices (data parallelism on
rayon's pool, `RAYON_NUM_THREADS=T`, `CANDLE_NUM_THREADS=1`: how `cofl train` runs with
`grad_workers = 0`), the PyTorch step runs with `torch.set_num_threads(T)`. Both train batch 16
(128 queries, 128² images, 32 text tokens) and AdamW with clipping at 1.0; samples/s = 16 / step
time. The Rust number of a round is the median of criterion's samples (flat sampling: the same
number of steps in every sample), the PyTorch one the median of `--torch-steps` timed steps. The
ratio is Rust's step time over PyTorch's (below 1: Rust is faster), the median of the rounds'
ratios. Before the
first round the PyTorch model is checked against the Rust one (`bench_train_torch.py
--compare-rust`: the same first step on the same weights and batch) and to train (its loss falls
over 30 steps); `--no-check` skips both. Every round compares the two parameter counts. Needs
torch (`pip install torch`).
"""

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TORCH_SCRIPT = os.path.join(ROOT, "tools", "bench_train_torch.py")
BATCH = 16


def build_bench():
    """Builds the bench and returns its executable (so no round waits on a rebuild)."""
    out = subprocess.run(
        ["cargo", "bench", "-q", "-p", "cofl-model", "--bench", "tiny_train", "--no-run",
         "--message-format=json"],
        capture_output=True, text=True, check=True, cwd=ROOT).stdout
    for line in out.splitlines():
        try:
            msg = json.loads(line)
        except json.JSONDecodeError:
            continue
        if (msg.get("reason") == "compiler-artifact" and msg.get("executable")
                and msg.get("target", {}).get("name") == "tiny_train"):
            return msg["executable"]
    sys.exit("bench_train_pair: cargo did not report the tiny_train bench executable")


def rust(exe, threads, args, home):
    """(samples/s, best samples/s, parameters) of the Rust step with `threads` slices."""
    name = f"tiny_train/step/slices{threads}"
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads), CANDLE_NUM_THREADS="1",
               CRITERION_HOME=home)
    r = subprocess.run(
        [exe, "--bench", "--exact", name, "--measurement-time", str(args.measurement_time),
         "--warm-up-time", str(args.warm_up_time), "--sample-size", str(args.sample_size),
         "--noplot"],
        env=env, capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        sys.exit(f"bench_train_pair: the Rust bench failed:\n{r.stdout}\n{r.stderr}")
    m = re.search(r"^rust parameters: (\d+)$", r.stderr, re.M)
    params = int(m.group(1)) if m else None
    path = os.path.join(home, "tiny_train", name.split("/", 1)[1].replace("/", "_"), "new",
                        "sample.json")
    with open(path) as f:
        sample = json.load(f)
    per_iter = [t / n / 1e9 for t, n in zip(sample["times"], sample["iters"])]
    return BATCH / statistics.median(per_iter), BATCH / min(per_iter), params


def torch(threads, args):
    """(samples/s, best samples/s, parameters) of the PyTorch step at `threads` threads."""
    r = subprocess.run(
        [sys.executable, TORCH_SCRIPT, "--threads", str(threads), "--steps",
         str(args.torch_steps), "--warmup", str(args.torch_warmup), "--optimizer",
         args.torch_optimizer],
        capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"bench_train_pair: the PyTorch bench failed:\n{r.stdout}\n{r.stderr}")
    res = json.loads(r.stdout.strip().splitlines()[-1])
    return res["samples_per_s"], BATCH / res["min_s"], res["params"]


def check(exe, threads):
    """The PyTorch model computes the Rust step (same weights and batch: same losses, gradient
    norm and updated weights) and trains (its loss falls over 30 steps)."""
    with tempfile.TemporaryDirectory(prefix="bench_train_pair.dump.") as dump:
        env = dict(os.environ, RAYON_NUM_THREADS="1", CANDLE_NUM_THREADS="1",
                   COFL_TINY_TRAIN_DUMP=dump, CRITERION_HOME=dump)
        r = subprocess.run([exe, "--bench", "--list"], env=env, capture_output=True, text=True,
                           cwd=ROOT)
        if r.returncode != 0:
            sys.exit(f"bench_train_pair: the Rust bench failed:\n{r.stdout}\n{r.stderr}")
        for flag in (["--compare-rust", dump], ["--check"]):
            r = subprocess.run([sys.executable, TORCH_SCRIPT, "--threads", str(threads)] + flag,
                               capture_output=True, text=True)
            print("\n".join(line for line in r.stderr.strip().splitlines()
                            if not line.startswith("torch ")))
            if r.returncode != 0:
                sys.exit(f"bench_train_pair: {flag[0]} failed:\n{r.stdout}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    ap.add_argument("--measurement-time", type=float, default=15,
                    help="criterion's measurement time per Rust bench, seconds")
    ap.add_argument("--warm-up-time", type=float, default=3,
                    help="criterion's warm-up time, seconds")
    ap.add_argument("--sample-size", type=int, default=10, help="criterion's samples (≥ 10)")
    ap.add_argument("--torch-steps", type=int, default=20, help="timed PyTorch steps per round")
    ap.add_argument("--torch-warmup", type=int, default=3, help="untimed PyTorch steps first")
    ap.add_argument("--torch-optimizer", choices=["default", "foreach", "fused"],
                    default="default", help="torch.optim.AdamW implementation")
    ap.add_argument("--no-check", action="store_true",
                    help="skip the check that the PyTorch model trains")
    ap.add_argument("--bench-exe", help="an already built tiny_train bench (skips the cargo build)")
    args = ap.parse_args()
    threads = [int(t) for t in args.threads.split(",")]

    exe = args.bench_exe or build_bench()
    if not args.no_check:
        check(exe, max(threads))

    rust_sps = {t: [] for t in threads}
    torch_sps = {t: [] for t in threads}
    ratios = {t: [] for t in threads}
    best = {t: [0.0, 0.0] for t in threads}
    counts = set()
    with tempfile.TemporaryDirectory(prefix="bench_train_pair.") as home:
        for rnd in range(1, args.rounds + 1):
            for t in threads:
                # Alternate which side goes first, so neither always runs on a warmer machine.
                if rnd % 2:
                    rs, rbest, rp = rust(exe, t, args, home)
                    ts, tbest, tp = torch(t, args)
                else:
                    ts, tbest, tp = torch(t, args)
                    rs, rbest, rp = rust(exe, t, args, home)
                counts.add((rp, tp))
                if rp != tp:
                    sys.exit(f"bench_train_pair: parameter counts differ: Rust {rp}, "
                             f"PyTorch {tp}")
                rust_sps[t].append(rs)
                torch_sps[t].append(ts)
                ratios[t].append(ts / rs)  # Rust step time / PyTorch step time
                best[t] = [max(best[t][0], rbest), max(best[t][1], tbest)]
                print(f"round {rnd}, {t} thread(s): Rust {rs:6.1f} samples/s (best "
                      f"{rbest:.1f})  PyTorch {ts:6.1f} samples/s (best {tbest:.1f})  "
                      f"Rust/PyTorch step time {ts / rs:.3f}", flush=True)

    (rp, tp), = counts
    print(f"\nparameters: Rust {rp:,}, PyTorch {tp:,}; batch {BATCH}, {args.rounds} "
          f"round(s), medians over rounds\n")
    print("| threads | Rust (Candle) samples/s | PyTorch samples/s | Rust / PyTorch step time |")
    print("| --- | --- | --- | --- |")
    med = {}
    for t in threads:
        med[t] = (statistics.median(rust_sps[t]), statistics.median(torch_sps[t]))
        rs = ratios[t]
        spread = f" (min {min(rs):.3f}, max {max(rs):.3f})" if len(rs) > 1 else ""
        slices = f"{t} slice{'s' if t > 1 else ''}"
        print(f"| {t} | {med[t][0]:.1f} ({slices}; best {best[t][0]:.1f}) | {med[t][1]:.1f} "
              f"(best {best[t][1]:.1f}) | {statistics.median(rs):.3f}×{spread} |")
    if len(threads) > 1:
        lo, hi = min(threads), max(threads)
        print(f"| {hi} vs {lo} | {med[hi][0] / med[lo][0]:.2f}× | {med[hi][1] / med[lo][1]:.2f}× "
              f"| |")


if __name__ == "__main__":
    main()
