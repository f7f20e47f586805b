#!/usr/bin/env python3
"""Where a grounded pipeline's goal predictions land, from one `cofl eval --episodes` file.

    python3 tools/grounding_misses.py EPISODES.jsonl [--method NAME] [--top 10]

Prints, for the episodes that carry a predicted goal (`"grounding"`):
- by where the grounder's top cell fell (on a goal cell, near the goal, the right object's wrong
  side, another instance of the category, off the category): episodes and the share that ended
  within 0.1 of the goal (FGE <= 0.1);
- for the off-category misses, the semantic label under the top cell (`top_label`: `floor` means
  open floor, another name a confused category);
- every episode by the label under its top cell (open floor, the instructed category, another
  object): episodes, top cell on the goal, within 0.1 and the collision rate;
- per instructed category (`category`): episodes and how often the top cell was on the goal;
- where the episodes carry the grounder's target mask (`"target_mask"`, from grounders with the
  target mask): by where the top cell fell, how often the instruction's category head named the
  instructed category, how often the mask's largest value lay on the
  instructed category and its mean recall (share of the category's cells where the mask is at
  least one half) — a miss whose mask found the category is grounding proper, one whose mask did
  not is recognition.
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
    # Every episode by what lies under its top cell: the floor, the instructed category, or another
    # object (the case the grounded pipeline's gate removes, round 18), with its collision rate.
    kinds = collections.defaultdict(list)
    for e in rows:
        t = e.get("top_label")
        if t is None:
            continue
        kinds["open floor" if t == "floor" else ("the instructed category" if t == e.get("category") else "another object")].append(e)
    if kinds:
        print("\nevery episode by the label under its top cell")
        print("| label under the top cell | episodes | top cell on the goal | within 0.1 | CR |\n|---|---:|---:|---:|---:|")
        for k, es in sorted(kinds.items(), key=lambda kv: -len(kv[1])):
            hit = sum(e["grounding"]["top1_hit"] for e in es)
            ok = sum(e["metrics"]["fge"] <= 0.1 for e in es)
            cr = sum(e["metrics"]["cr"] for e in es) / len(es)
            print(f"| {k} | {len(es)} | {pct(hit, len(es))} | {pct(ok, len(es))} | {cr:.3f} |")
    cats = collections.Counter(e.get("category") or "--" for e in rows)
    hits = collections.Counter(e.get("category") or "--" for e in rows if e["grounding"]["top1_hit"])
    print("\nper instructed category, fewest hits first")
    print("| category | episodes | top cell on the goal |\n|---|---:|---:|")
    for k in sorted(cats, key=lambda c: (hits[c] / cats[c], -cats[c])):
        print(f"| {k} | {cats[k]} | {pct(hits[k], cats[k])} |")
    masked = [e for e in rows if e.get("target_mask")]
    if masked:
        print("\nthe target mask, by where the top cell fell")
        print("| top cell | episodes | category head right | mask's top on the category | mask recall | within 0.1 if the mask's top is on it / not |")
        print("|---|---:|---:|---:|---:|---|")
        groups = collections.defaultdict(list)
        for e in masked:
            g = e["grounding"]
            groups["on a goal cell" if g["top1_hit"] else str(g.get("miss"))].append(e)
            groups["all"].append(e)
        for k, es in sorted(groups.items(), key=lambda kv: -len(kv[1])):
            on = [e for e in es if e["target_mask"]["top_on_category"]]
            off_ = [e for e in es if not e["target_mask"]["top_on_category"]]
            rec = [e["target_mask"]["recall"] for e in es if e["target_mask"].get("recall") is not None]
            mean_rec = f"{sum(rec) / len(rec):.2f}" if rec else "--"
            ok = lambda xs: pct(sum(x["metrics"]["fge"] <= 0.1 for x in xs), len(xs))
            heads = [e["target_mask"].get("category_hit") for e in es]
            heads = [h for h in heads if h is not None]
            head = pct(sum(heads), len(heads)) if heads else "--"
            print(f"| {k} | {len(es)} | {head} | {pct(len(on), len(es))} | {mean_rec} | {ok(on)} / {ok(off_)} |")


if __name__ == "__main__":
    main()
