"""Swap-place after object A is staged on the buffer: the first gripper close of each rollout in
`wam rollout --task swap-place --variant V --trace FILE` files: which hand closes, whether it is
the hand on B's side (the one that should fetch B next), and how far (xy) it is from B and from A's
original spot (empty by then).

Usage: python3 scripts/swap-after-staging.py TRACE.jsonl...   (the variant is read from the name:
a file name containing 'red-first' is red-first, any other blue-first)
"""
import collections, json, math, sys

BUFFER = (0.0, 0.16)
for path in sys.argv[1:]:
    A, B = ('red', 'blue') if 'red-first' in path else ('blue', 'red')
    b_side = 'R' if B == 'blue' else 'L'  # blue starts on the right, red on the left
    eps = collections.defaultdict(list)
    for line in open(path):
        r = json.loads(line)
        eps[r['seed']].append(r)
    for seed, rows in sorted(eps.items()):
        a0 = rows[0]['objects'][A]
        staged = next((r['step'] for r in rows if math.dist(r['objects'][A][:2], BUFFER) < 0.045 and r['state'][4] < 0.5 and r['state'][9] < 0.5), None)
        close = None
        for r in rows[staged:] if staged is not None else []:
            for o, hand in ((0, 'L'), (5, 'R')):
                if close is None and r['action'][o + 4] > 0.5 and r['state'][o + 4] < 0.5:
                    p = r['state'][o:o + 3]
                    close = (r['step'], hand, math.dist(p, r['objects'][B]), math.dist(p[:2], a0[:2]))
        name = path.split('/')[-1]
        if staged is None:
            print(f'{name}: seed {seed}: A never staged')
        elif close is None:
            print(f'{name}: seed {seed}: A staged at step {staged}, no close after it')
        else:
            s, hand, db, da = close
            side = 'B side' if hand == b_side else 'A side'
            print(f"{name}: seed {seed}: A staged at step {staged}; first close at {s} by {hand} ({side}): {100 * db:5.1f} cm from B{' (grasp)' if db < 0.03 else ''}, {100 * da:5.1f} cm (xy) from A's original spot")
