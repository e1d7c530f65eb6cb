#!/usr/bin/env python3
"""Per task, from a `wam eval --swap` run's trials.jsonl: progress of the first rollouts (orig /
new), and over all rollouts (the swap ones too) how many performed the shown variant, another,
or none that a rubric tells apart; and the swap pairs whose two rollouts both followed.

usage: scripts/eval-breakdown.py EVAL_DIR [EVAL_DIR ...]
"""
import collections
import json
import sys

TASKS = ["transfer-bottle", "table-bussing", "deliver-drink", "swap-place", "stamp-paper"]

for d in sys.argv[1:]:
    trials = [json.loads(line) for line in open(f"{d}/trials.jsonl")]
    prog = collections.defaultdict(list)
    shown = collections.defaultdict(collections.Counter)
    pairs = collections.defaultdict(dict)
    for t in trials:
        k = t["key"]
        if not k["swap"]:
            prog[(k["task"], k["setting"])].append(t["progress"])
        what = "none" if t["performed"] is None else ("shown" if t["performed"] == t["shown"] else "another")
        shown[k["task"]][what] += 1
        pairs[(k["task"], k["setting"], k["index"], k["method"])][k["swap"]] = what == "shown"
    both = collections.Counter(key[0] for key, p in pairs.items() if p.get(False) and p.get(True))
    print(d)
    total = collections.Counter()
    for task in TASKS:
        if task not in shown:
            continue
        o, n = (100 * sum(prog[(task, s)]) / max(1, len(prog[(task, s)])) for s in ("orig", "new"))
        c = shown[task]
        total.update(c)
        print(f"  {task:16} progress {o:5.1f} / {n:5.1f}   shown / another / none {c['shown']:3} / {c['another']:3} / {c['none']:3}   swap pairs both {both[task]}")
    print(f"  all: shown / another / none {total['shown']} / {total['another']} / {total['none']}, swap pairs both {sum(both.values())}")
