#!/usr/bin/env bash
# Runs the cofl-annotate criterion benches (mimalloc and the system allocator) and the
# straightforward Python implementation (tools/annotate_reference.py: numpy, scipy, scikit-image) on
# the same 224x224 map and targets, and prints the Markdown table that BENCHMARKS.md records.
#
#   pip install numpy scipy scikit-image pillow
#   tools/bench_annotate.sh
set -euo pipefail
cd "$(dirname "$0")/.."
maps=target/bench-maps
mkdir -p "$maps"
COFL_BENCH_MAPS="$PWD/$maps" cargo bench -p cofl-annotate --bench annotate --bench annotate_system_alloc \
    -- --noplot >"$maps/annotate_criterion.log"
python3 - "$maps" <<'PY'
import json, sys, time
import numpy as np
sys.path.insert(0, "tools")
from annotate_reference import annotate, read_labels

maps = sys.argv[1]
semantic = np.load(f"{maps}/apartment224.npy").astype(np.int64)
labels = read_labels("cofl-annotate/data/mpcat40.tsv")
kw = dict(instance=None, side=None, start=None, lambda_safe=1.0, rho_safe=5.0, w_goal=1.0,
          w_obs=10.0, sigma=1.0, band=2.0, points=100, epsilon=1e-6)

def crit(group, bench):
    est = json.load(open(f"target/criterion/{group}/{bench}/new/estimates.json"))
    return est["median"]["point_estimate"] * 1e-6  # ms

print("| map, target | cofl (mimalloc) | cofl (system malloc) | Python reference | speed-up (mimalloc) |")
print("|---|---:|---:|---:|---:|")
for target in ["sofa", "chair"]:
    annotate(semantic, labels, target, **kw)  # warm up
    runs = []
    for _ in range(15):
        t = time.perf_counter()
        annotate(semantic, labels, target, **kw)
        runs.append((time.perf_counter() - t) * 1e3)
    ref = float(np.median(runs))
    mi = crit("annotate224_mimalloc", f"single_thread_{target}")
    sy = crit("annotate224_system", f"single_thread_{target}")
    print(f"| apartment224, {target} | {mi:.2f} ms | {sy:.2f} ms | {ref:.1f} ms | {ref / mi:.1f}× |")
for alloc in ["mimalloc", "system"]:
    import glob
    for d in glob.glob(f"target/criterion/annotate224_{alloc}/rayon_batch*"):
        name = d.split("/")[-1]
        ms = crit(f"annotate224_{alloc}", name)
        n = int(name.split("_")[1].replace("batch", ""))
        print(f"| batch of {n} (map, target) pairs, rayon, {name.split('_')[-2]} threads, {alloc} | {ms:.1f} ms | {ms / n:.2f} ms per pair | {n / ms * 1e3:.0f} pairs/s | |")
PY
