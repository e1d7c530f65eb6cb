"""Stamp-paper rollouts, from `wam rollout --task stamp-paper --setting orig --variant V --trace FILE`
files (results §30). Per rollout:
- where it stopped (the rubric's last milestone, read from the trace's progress);
- whether it put the stamp back: down within 3 cm of where it stood, after lifting it, before
  the "reach to the ink paste" milestone (where the expert puts it at the end of its episode);
- after the ink: the mark nearer to where the stamp first comes down on the paper side (the
  marks stand at x = 0.09 and 0.21 in `orig`);
- for a rollout over the mark that did not stamp: the stamp's lowest point within 7 cm of the
  shown mark, its distance from the mark and its height above where it rested.

Usage: python3 scripts/stamp-trace.py TRACE.jsonl...   (the shown mark is read from the name: a
file name containing 'left' is left-mark, any other right-mark)
"""
import collections, json, math, sys

MARKS = {'left': (0.09, 0.09), 'right': (0.21, 0.09)}
STAGES = [(0.0, 'nothing'), (0.05, 'reached'), (0.2, 'grasped'), (0.25, 'over the ink'), (0.45, 'inked'), (0.5, 'over the mark'), (1.0, 'stamped')]
EPS = 1e-6
tally = collections.Counter()
for path in sys.argv[1:]:
    shown = 'left' if 'left' in path.split('/')[-1] else 'right'
    eps = collections.defaultdict(list)
    for line in open(path):
        r = json.loads(line)
        eps[r['seed']].append(r)
    for seed, rows in sorted(eps.items()):
        pos = lambda r: r['objects']['stamp']
        s0 = pos(rows[0])
        up = lambda r: pos(r)[2] - s0[2]
        first = lambda p: next((r['step'] for r in rows if r['progress'] >= p - EPS), None)
        progress = rows[-1]['progress']
        stage = [n for v, n in STAGES if progress >= v - EPS][-1]
        tally[stage] += 1
        notes = []
        lifted, at_ink = next((r['step'] for r in rows if up(r) > 0.02), None), first(0.25)
        if lifted is not None:
            back = next((r['step'] for r in rows if r['step'] > lifted and (at_ink is None or r['step'] < at_ink) and up(r) < 0.005 and math.dist(pos(r)[:2], s0[:2]) < 0.03), None)
            if back is not None:
                tally['put back'] += 1
                notes.append(f'put back at its start at step {back}')
        inked = first(0.45)
        if inked is not None:
            down = next((r for r in rows if r['step'] > inked + 3 and pos(r)[1] > 0.0 and pos(r)[0] > 0.03 and up(r) < 0.035), None)
            if down is not None:
                near = min(MARKS, key=lambda m: abs(pos(down)[0] - MARKS[m][0]))
                tally['came down at the shown mark' if near == shown else 'came down at the other mark'] += 1
                notes.append(f'comes down at the {near} mark (x {pos(down)[0]:.3f}, step {down["step"]})')
        if stage == 'over the mark':
            m = MARKS[shown]
            near = [r for r in rows if r['step'] >= first(0.5) - 3 and math.dist(pos(r)[:2], m) < 0.07]
            low = min(near, key=up)
            notes.append(f'lowest near the mark: {math.dist(pos(low)[:2], m):.3f} m from it, {up(low):+.3f} m above rest')
        print(f"{path.split('/')[-1]}: seed {seed}: {shown} shown, progress {progress:.2f}, {stage}" + ''.join(f'; {n}' for n in notes))
print(dict(tally))
