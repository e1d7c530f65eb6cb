#!/usr/bin/env python3
"""Where stamp-paper's press misses, from `wam rollout --task stamp-paper --variant V --trace T`.

The rubric's last milestone ("stamping successful", half the task) wants the stamp within 2 cm
of the mark in x-y and its bottom within 1 cm of the mark's top. For every episode this prints
the step after the ink (from step 40) nearest to passing both, max(xy / 2 cm, gap / 1 cm) (< 1:
pressed), the two distances there, and the hand's x-y error from the mark at that step, which
says whether the stamp came down short of the mark, past it, or beside it.

usage: scripts/stamp-press.py left_mark|right_mark TRACE.jsonl [TRACE.jsonl ...]
"""
import collections
import json
import math
import sys

STAMP_HALF_HEIGHT = 0.015  # Shape::Stamp { h: 0.03 }: its body's origin is h / 2 above its bottom
MARK_HEIGHT = 0.003  # the marks' thickness (sim/tasks.rs)

mark_name = sys.argv[1]
for path in sys.argv[2:]:
    episodes = collections.defaultdict(list)
    for line in open(path):
        step = json.loads(line)
        episodes[step["episode"]].append(step)
    print(path)
    for e, steps in sorted(episodes.items()):
        mark = steps[0]["fixtures"][mark_name]
        top = mark[2] + MARK_HEIGHT

        def miss(s):
            p = s["objects"]["stamp"]
            xy = math.dist(p[:2], mark[:2])
            gap = p[2] - STAMP_HALF_HEIGHT - top
            return max(xy / 0.02, gap / 0.01), xy, gap

        best = min((s for s in steps if s["step"] >= 40), key=lambda s: miss(s)[0])
        score, xy, gap = miss(best)
        # observation.state: left hand x, y, z, yaw, grip, then the right hand's (it holds the stamp).
        hand = [best["state"][5] - mark[0], best["state"][6] - mark[1]]
        print(f"  episode {e} (seed {steps[0]['seed']}): progress {steps[-1]['progress']:.2f}; nearest press at step {best['step']}: "
              f"{score:.2f} (xy {100 * xy:.1f} cm, bottom {100 * gap:+.1f} cm above the mark); hand - mark x {100 * hand[0]:+.1f} cm, y {100 * hand[1]:+.1f} cm")
