#!/usr/bin/env python3
"""Fail when a workspace crate depends upward (or sideways) in the tier table of ARCHITECTURE.md,
when a crate outside the table appears, or when candle is used outside cofl-model.

    python3 .ci/check_layering.py

Reads `cargo metadata`: normal and build dependencies must point to a strictly lower tier;
dev-dependencies (tests, benches, examples) may also use crates of the same tier, never a higher
one. Only `cofl-model` may depend on `candle-*` directly, and no crate below tier 2 may pull
candle in transitively.
"""
import json
import subprocess
import sys

TIERS = {
    "cofl-geom": 0,
    "cofl-annotate": 1,
    "cofl-rollout": 1,
    "cofl-metrics": 1,
    "cofl-data": 2,
    "cofl-model": 2,
    "cofl": 3,
    "cofl-cli": 4,
}
CANDLE_OWNER = "cofl-model"


def main():
    meta = json.loads(subprocess.check_output(["cargo", "metadata", "--format-version", "1", "--locked"]))
    members = {p["id"]: p for p in meta["packages"] if p["id"] in meta["workspace_members"]}
    errors = []
    for pkg in members.values():
        name = pkg["name"]
        if name not in TIERS:
            errors.append(f"{name}: not in the tier table (add it to .ci/check_layering.py and ARCHITECTURE.md)")
            continue
        tier = TIERS[name]
        for dep in pkg["dependencies"]:
            dname, kind = dep["name"], dep["kind"] or "normal"
            if dname.startswith("candle") and name != CANDLE_OWNER:
                errors.append(f"{name}: depends on {dname} ({kind}); only {CANDLE_OWNER} may use candle")
            if dname in TIERS:
                dtier = TIERS[dname]
                if kind == "dev":
                    if dtier > tier:
                        errors.append(f"{name} (tier {tier}) dev-depends upward on {dname} (tier {dtier})")
                elif dtier >= tier:
                    errors.append(f"{name} (tier {tier}) depends on {dname} (tier {dtier}): dependencies point down only")
    # Transitive check: nothing below tier 2 may reach candle through normal dependencies.
    nodes = {n["id"]: n for n in meta["resolve"]["nodes"]}
    names = {p["id"]: p["name"] for p in meta["packages"]}
    for pid, pkg in members.items():
        if TIERS.get(pkg["name"], 99) >= 2:
            continue
        seen, stack = set(), [pid]
        while stack:
            cur = stack.pop()
            for d in nodes[cur]["deps"]:
                if any(k["kind"] in (None, "build") for k in d["dep_kinds"]) and d["pkg"] not in seen:
                    seen.add(d["pkg"])
                    stack.append(d["pkg"])
        bad = sorted({names[s] for s in seen if names[s].startswith("candle")})
        if bad:
            errors.append(f"{pkg['name']}: pulls in {', '.join(bad)} transitively")
    for e in errors:
        print(f"layering: {e}", file=sys.stderr)
    if errors:
        sys.exit(1)
    print(f"layering: {len(members)} workspace crates, all dependencies point down")


if __name__ == "__main__":
    main()
