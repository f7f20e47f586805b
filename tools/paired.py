#!/usr/bin/env python3
"""Paired comparison of two `cofl eval --episodes` files over the episodes they share.

    python3 tools/paired.py A.jsonl B.jsonl [--method NAME]

For each metric, the mean per-episode difference B - A and its standard error (sample standard
deviation of the differences / sqrt(n)): FGE, success (FGE <= 0.1, in points), CR, Curv, PLR, AE
and, when both files carry a predicted goal, whether the top cell lies on the goal. Episodes are
matched by id (and method, when a file holds several methods, chosen with --method). Standard
library only.
"""
import argparse
import math
import sys

from episodes import episodes


def load(path, method):
    rows = {}
    for _, e in episodes(path, method):
        key = e["id"]
        if key in rows:
            sys.exit(f"{path}: episode {key} appears twice (name the method with --method)")
        rows[key] = e
    return rows


METRICS = [
    ("FGE", lambda e: e["metrics"]["fge"], 1.0, "{:+.4f} ± {:.4f}"),
    ("within 0.1 (points)", lambda e: float(e["metrics"]["fge"] <= 0.1), 100.0, "{:+.1f} ± {:.1f}"),
    ("CR", lambda e: e["metrics"]["cr"], 1.0, "{:+.4f} ± {:.4f}"),
    ("Curv", lambda e: e["metrics"]["curv"], 1.0, "{:+.4f} ± {:.4f}"),
    ("PLR", lambda e: e["metrics"].get("plr"), 1.0, "{:+.3f} ± {:.3f}"),
    ("AE (deg)", lambda e: e["metrics"].get("ae"), 1.0, "{:+.2f} ± {:.2f}"),
    ("top cell on the goal (points)",
     lambda e: None if not e.get("grounding") else float(e["grounding"]["top1_hit"]), 100.0,
     "{:+.1f} ± {:.1f}"),
]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--method", default=None)
    args = p.parse_args()
    a, b = load(args.a, args.method), load(args.b, args.method)
    ids = sorted(set(a) & set(b))
    if len(ids) < 2:
        sys.exit(f"{len(ids)} shared episodes: nothing to compare")
    print(f"{len(ids)} shared episodes ({len(a)} in A, {len(b)} in B); B - A:")
    for name, f, scale, fmt in METRICS:
        d = []
        for i in ids:
            x, y = f(a[i]), f(b[i])
            if x is not None and y is not None and math.isfinite(x) and math.isfinite(y):
                d.append((y - x) * scale)
        if len(d) < 2:
            continue
        m = sum(d) / len(d)
        sd = math.sqrt(sum((v - m) ** 2 for v in d) / (len(d) - 1))
        print(f"  {name}: " + fmt.format(m, sd / math.sqrt(len(d))) + f"  (n = {len(d)})")


if __name__ == "__main__":
    main()
