#!/usr/bin/env bash
# The navigation-quality study at equal budget: every tools/study/NAME.toml trains for the same
# wall-clock budget on the same data (one core each, two rows at a time on a 2-core machine), then
# each is evaluated on the same validation episodes and the same fresh scenes, and one Markdown
# row per configuration is printed (the table TRAINING.md records).
#
#   tools/study_nav.sh DATA FRESH OUT BUDGET NAME...
#   e.g. tools/study_nav.sh data/train data/fresh runs/study 25m baseline grounding
#
# DATA: `cofl data synth --config models/cofl-tiny/data.toml`; FRESH: `cofl data synth --scenes 12
# --size 224 --seed S` with a seed no training set uses. Rerunning resumes unfinished rows.
set -euo pipefail
cd "$(dirname "$0")/.."
data=$1 fresh=$2 out=$3 budget=$4
shift 4
cargo build --release -p cofl-cli
cofl=target/release/cofl
mkdir -p "$out"
pids=()
for name in "$@"; do
    RAYON_NUM_THREADS=1 "$cofl" train --data "$data" --config "tools/study/$name.toml" \
        --out "$out/$name" --budget "$budget" --quiet >"$out/$name.train.log" 2>&1 &
    pids+=($!)
    if [ "${#pids[@]}" -ge 2 ]; then
        wait "${pids[@]}"
        pids=()
    fi
done
[ "${#pids[@]}" -eq 0 ] || wait "${pids[@]}"
for name in "$@"; do
    RAYON_NUM_THREADS=1 "$cofl" eval --data "$data" --split val --limit 300 --quiet \
        --checkpoint "$out/$name/best" --methods cofl --json "$out/$name.val.json" >/dev/null
    RAYON_NUM_THREADS=1 "$cofl" eval --data "$fresh" --split all --limit 300 --quiet \
        --checkpoint "$out/$name/best" --methods cofl --json "$out/$name.fresh.json" >/dev/null
done
python3 - "$out" "$@" <<'PY'
import json, sys
out, names = sys.argv[1], sys.argv[2:]
print("| row | samples | samples/s | val loss | set | FGE | within 0.1 | CR | AE | AE obstacles | AE path | AE goal | goal loc. |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
for n in names:
    st = json.load(open(f"{out}/{n}/state.json"))
    val = st.get("best_val_loss")
    sps = st["samples"] / max(st["elapsed_s"], 1e-9)
    for kind in ("val", "fresh"):
        m = json.load(open(f"{out}/{n}.{kind}.json"))["methods"]["cofl"]
        f = lambda v, p=1: "--" if v is None else f"{v:.{p}f}"
        print(f"| {n} | {st['samples']} | {sps:.1f} | {f(val, 4)} | {kind} ({m['episodes']}) | {m['fge']:.3f} | "
              f"{100 * m['success_01']:.0f}% | {m['cr']:.3f} | {f(m['ae'])}° | {f(m['ae_obstacle'])}° | "
              f"{f(m['ae_path'])}° | {f(m['ae_goal'])}° | {f(m['goal_loc'], 3)} |")
PY
