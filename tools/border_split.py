#!/usr/bin/env python3
"""Episodes split by the goal's distance to the view's border, from `cofl eval --episodes` files.

    python3 tools/border_split.py EPISODES.jsonl [MORE.jsonl ...] [--method NAME]

The goal is the reference path's last point (`"goal"`, normalized), its distance to the border
min(u, 1 - u, v, 1 - v). For each file and each band (< 0.04, 0.04-0.08, 0.08-0.15, >= 0.15):
episodes, the share within 0.1 of the goal (FGE <= 0.1) and, where the file carries a predicted
goal (`"grounding"`), how often the grounder's top cell lies on the goal. With two or more files,
each later file is also compared with the first over the episodes they share (matched by id and
method), per band: the mean difference in within 0.1 and in top cell, in points, with its
standard error. Standard library only.
"""
import argparse
import math
import sys

from episodes import episodes

BANDS = [(0.0, 0.04, "< 0.04"), (0.04, 0.08, "0.04-0.08"), (0.08, 0.15, "0.08-0.15"),
         (0.15, 1.0, ">= 0.15")]


def load(path, method):
    rows = {}
    for n, e in episodes(path, method):
        goal = e.get("goal")
        if not goal or len(goal) != 2:
            sys.exit(f"{path}: line {n}: no \"goal\" point")
        rows[(e["id"], e.get("method"), e.get("seed"))] = e
    if not rows:
        sys.exit(f"{path}: no episodes")
    return rows


def band(e):
    u, v = e["goal"]
    d = min(u, 1.0 - u, v, 1.0 - v)
    for lo, hi, name in BANDS:
        if lo <= d < hi:
            return name
    return BANDS[-1][2]


def success(e):
    return 100.0 * (e["metrics"]["fge"] <= 0.1)


def top_hit(e):
    g = e.get("grounding")
    return None if g is None else 100.0 * bool(g["top1_hit"])


def mean_se(xs):
    n = len(xs)
    if n == 0:
        return float("nan"), float("nan")
    m = sum(xs) / n
    if n < 2:
        return m, float("nan")
    var = sum((x - m) ** 2 for x in xs) / (n - 1)
    return m, math.sqrt(var / n)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("episodes", nargs="+")
    ap.add_argument("--method")
    a = ap.parse_args()
    files = [(p, load(p, a.method)) for p in a.episodes]
    print("| file | goal to the border | episodes | within 0.1 | top cell on the goal |")
    print("|---|---|---:|---:|---:|")
    for path, rows in files:
        for _, _, name in BANDS:
            es = [e for e in rows.values() if band(e) == name]
            if not es:
                continue
            hits = [h for h in map(top_hit, es) if h is not None]
            top = f"{sum(hits) / len(hits):.0f} %" if hits else "-"
            print(f"| {path} | {name} | {len(es)} | {sum(map(success, es)) / len(es):.0f} % | {top} |")
    if len(files) < 2:
        return
    base_path, base = files[0]
    print(f"\nPaired against {base_path} (later minus first, points, ± standard error):\n")
    print("| file | goal to the border | shared episodes | within 0.1 | top cell on the goal |")
    print("|---|---|---:|---:|---:|")
    for path, rows in files[1:]:
        shared = [k for k in rows if k in base]
        for _, _, name in BANDS + [(0, 0, "all")]:
            ks = [k for k in shared if name == "all" or band(base[k]) == name]
            if not ks:
                continue
            ds = [success(rows[k]) - success(base[k]) for k in ks]
            th = [(top_hit(rows[k]), top_hit(base[k])) for k in ks]
            th = [x - y for x, y in th if x is not None and y is not None]
            m, se = mean_se(ds)
            tm, tse = mean_se(th)
            top = f"{tm:+.1f} ± {tse:.1f}" if th else "-"
            print(f"| {path} | {name} | {len(ks)} | {m:+.1f} ± {se:.1f} | {top} |")


if __name__ == "__main__":
    main()
