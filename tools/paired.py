#!/usr/bin/env python3
"""Paired comparison of two `cofl eval --episodes` files over the episodes they share.

    python3 tools/paired.py A.jsonl B.jsonl [A2.jsonl B2.jsonl ...] [--method NAME]

For each metric, the mean per-episode difference B - A and its standard error (sample standard
deviation of the differences / sqrt(n)): FGE, success (FGE <= 0.1, in points), CR, Curv, PLR, AE
and, when both files carry a predicted goal, whether the top cell lies on the goal. Episodes are
matched by id (and method, when a file holds several methods, chosen with --method). With more
than one pair of files (e.g. one pair per evaluation set, whose ids may collide), episodes are
matched within each pair and the differences pooled over all pairs. Standard library only.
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
    p.add_argument("files", nargs="+", metavar="A B", help="pairs of episode files: A then B")
    p.add_argument("--method", default=None)
    args = p.parse_args()
    if len(args.files) % 2:
        sys.exit(f"{len(args.files)} files: give them in pairs (A B [A2 B2 ...])")
    a, b = {}, {}
    for k in range(0, len(args.files), 2):
        for key, e in load(args.files[k], args.method).items():
            a[(k, key)] = e
        for key, e in load(args.files[k + 1], args.method).items():
            b[(k, key)] = e
    ids = sorted(set(a) & set(b))
    if len(ids) < 2:
        sys.exit(f"{len(ids)} shared episodes: nothing to compare")
    pairs = len(args.files) // 2
    where = "" if pairs == 1 else f" over {pairs} pairs of files"
    print(f"{len(ids)} shared episodes{where} ({len(a)} in A, {len(b)} in B); B - A:")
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
