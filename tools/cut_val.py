#!/usr/bin/env python3
"""Make a view of a `cofl data synth` dataset whose validation split is cut to a few scenes.

The Diffusion-Policy runs (issue 18) validate every epoch; on the full 16-scene split of the
training set (2 628 samples) that pass costs minutes of a 2-core machine per epoch, so they train
on a view of the same dataset whose validation split keeps only `--keep` scenes (default: the
first, `scene_00051` for the default training set). The training scenes are untouched; the other
validation scenes stay unseen and are the ones `cofl eval --split val` still reads from the full
dataset.

    python3 tools/cut_val.py /work/data/train /tmp/dp-data            # val = first val scene
    python3 tools/cut_val.py DATA OUT --keep scene_00051 scene_00070   # val = these scenes

OUT holds symbolic links to DATA's `scenes/` and `samples.jsonl` and a rewritten
`manifest.json` (written to a temporary name, then renamed). OUT must not exist, or be a view
made by this script (it is then replaced).
"""

import argparse
import json
import os
import sys
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path, help="dataset directory (manifest.json, samples.jsonl, scenes/)")
    ap.add_argument("out", type=Path, help="directory of the view to write")
    ap.add_argument("--keep", nargs="+", metavar="SCENE", help="validation scenes to keep (default: the first)")
    args = ap.parse_args()

    manifest_path = args.data / "manifest.json"
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        print(f"error: {manifest_path}: {e}", file=sys.stderr)
        return 1
    val = manifest.get("splits", {}).get("val")
    if not val:
        print(f"error: {manifest_path}: no validation split", file=sys.stderr)
        return 1
    keep = args.keep or val[:1]
    unknown = [s for s in keep if s not in val]
    if unknown:
        print(f"error: --keep: {', '.join(unknown)} not in the validation split of {args.data}", file=sys.stderr)
        return 1

    out = args.out
    if out.exists():
        marker = out / "cut_val.json"
        if not marker.is_file():
            print(f"error: {out} exists and was not made by this script", file=sys.stderr)
            return 1
        for name in ("scenes", "samples.jsonl", "manifest.json", "cut_val.json"):
            p = out / name
            if p.is_symlink() or p.is_file():
                p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    src = args.data.resolve()
    os.symlink(src / "scenes", out / "scenes")
    os.symlink(src / "samples.jsonl", out / "samples.jsonl")

    # Counts of the kept scenes, from the sample list (the manifest's per-split counts describe
    # the full split).
    samples, regions, views = 0, set(), set()
    with open(src / "samples.jsonl") as f:
        for line in f:
            if not line.strip():
                continue
            rec = json.loads(line)
            if rec["scene"] in keep:
                samples += 1
                regions.add((rec["scene"], rec["region"]))
                views.add((rec["scene"], rec["view"]))
    manifest["splits"]["val"] = [s for s in val if s in keep]
    if "split_counts" in manifest and "val" in manifest["split_counts"]:
        manifest["split_counts"]["val"]["scenes"] = len(keep)
        manifest["split_counts"]["val"]["regions"] = len(regions)
        manifest["split_counts"]["val"]["views"] = len(views)
        manifest["split_counts"]["val"]["samples"] = samples
    tmp = out / "manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=2))
    tmp.rename(out / "manifest.json")
    (out / "cut_val.json").write_text(json.dumps({"data": str(src), "val": manifest["splits"]["val"]}))
    print(f"wrote {out}: validation split {', '.join(manifest['splits']['val'])} ({samples} samples)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
