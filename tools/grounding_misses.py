#!/usr/bin/env python3
"""Where a grounded pipeline's goal predictions land, from one `cofl eval --episodes` file.

    python3 tools/grounding_misses.py EPISODES.jsonl [--method NAME] [--top 10]

Prints, for the episodes that carry a predicted goal (`"grounding"`):
- by where the grounder's top cell fell (on a goal cell, near the goal, the right object's wrong
  side, another instance of the category, off the category): episodes and the share that ended
  within 0.1 of the goal (FGE <= 0.1);
- for the off-category misses, the semantic label under the top cell (`top_label`: `floor` means
  open floor, another name a confused category);
- per instructed category (`category`): episodes and how often the top cell was on the goal.
Standard library only.
"""
import argparse
import collections
import sys

from episodes import episodes


def load(path, method):
    return [e for _, e in episodes(path, method) if e.get("grounding") is not None]


def pct(a, b):
    return f"{100.0 * a / b:.0f} %" if b else "--"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("episodes")
    ap.add_argument("--method", default=None, help="only this method's lines")
    ap.add_argument("--top", type=int, default=10, help="rows of the label table")
    a = ap.parse_args()
    rows = load(a.episodes, a.method)
    if not rows:
        sys.exit(f"{a.episodes}: no episode with a predicted goal (\"grounding\")")
    where = collections.Counter()
    success = collections.Counter()
    for e in rows:
        g = e["grounding"]
        k = "on a goal cell" if g["top1_hit"] else str(g.get("miss"))
        where[k] += 1
        success[k] += e["metrics"]["fge"] <= 0.1
    print(f"{len(rows)} episodes with a predicted goal")
    print("| top cell | episodes | within 0.1 |\n|---|---:|---:|")
    for k, n in where.most_common():
        print(f"| {k} | {n} | {pct(success[k], n)} |")
    off = [e for e in rows if e["grounding"].get("miss") == "off_category"]
    labels = collections.Counter(e.get("top_label") or "--" for e in off)
    if off:
        print(f"\nlabel under the top cell of the {len(off)} off-category misses")
        print("| label | misses |\n|---|---:|")
        for k, n in labels.most_common(a.top):
            print(f"| {k} | {n} |")
    cats = collections.Counter(e.get("category") or "--" for e in rows)
    hits = collections.Counter(e.get("category") or "--" for e in rows if e["grounding"]["top1_hit"])
    print("\nper instructed category, fewest hits first")
    print("| category | episodes | top cell on the goal |\n|---|---:|---:|")
    for k in sorted(cats, key=lambda c: (hits[c] / cats[c], -cats[c])):
        print(f"| {k} | {cats[k]} | {pct(hits[k], cats[k])} |")


if __name__ == "__main__":
    main()
