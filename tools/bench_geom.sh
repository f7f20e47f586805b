#!/usr/bin/env bash
# Runs the cofl-geom criterion benches and the Python peers on the same maps in one go, and prints
# the Markdown table that BENCHMARKS.md records.
#
#   pip install numpy scipy scikit-image
#   tools/bench_geom.sh
set -euo pipefail
cd "$(dirname "$0")/.."
maps=target/bench-maps
mkdir -p "$maps"
COFL_BENCH_MAPS="$PWD/$maps" cargo bench -p cofl-geom --bench geom -- --noplot >"$maps/criterion.log"
python3 tools/bench_geom_peers.py "$maps" >"$maps/peers.json"
python3 - "$maps/peers.json" <<'PY'
import json, sys
peers = json.load(open(sys.argv[1]))
peer_name = {"edt": "scipy distance_transform_edt", "dijkstra": "skimage MCP_Geometric",
             "gaussian_sobel": "scipy gaussian_filter + 2× sobel"}
print("| map | kernel | cofl-geom | Python peer | peer | speed-up |")
print("|---|---|---:|---:|---|---:|")
for name, kernels in peers.items():
    for k, peer_s in kernels.items():
        est = json.load(open(f"target/criterion/{name}/{k}/new/estimates.json"))
        ours = est["median"]["point_estimate"] * 1e-9
        print(f"| {name} | {k} | {ours*1e3:.3f} ms | {peer_s*1e3:.3f} ms | {peer_name[k]} | {peer_s/ours:.1f}× |")
PY
