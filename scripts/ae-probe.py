"""What the frame autoencoder keeps of the small objects, on the frames that
`cargo run --release -p wam-core --example ae_probe -- AE.safetensors DIR` writes (swap-place expert
episodes in `orig`, every 5th frame, scene seeds 250000-250007):

1. whether the red and blue cubes survive reconstruction: of the frames whose original shows a
   cube's colour (>= 2 pixels), in how many the reconstruction shows none, and how far the colour's
   centroid moved where it does;
2. linear (ridge) probes of 3-D positions from the latent and, for reference, from the pixels:
   trained on seeds 250000-250005, tested on 250006-250007 (lambda: the best of four on those
   seeds, so slightly optimistic), RMSE in cm against predicting the training mean.

Usage: python3 scripts/ae-probe.py DIR   (numpy from PyPI)
"""
import json, sys
import numpy as np

d = sys.argv[1]
M = [json.loads(l) for l in open(f'{d}/frames.jsonl')]
n = len(M)
P = np.fromfile(f'{d}/frames.u8', np.uint8).reshape(n, 2, 64, 64, 3).astype(int)
Z = np.fromfile(f'{d}/latents.f32', np.float32).reshape(n, -1)


def mask(im, colour):
    r, g, b = im[..., 0], im[..., 1], im[..., 2]
    return (r > 140) & (g < 90) & (b < 90) if colour == 'red' else (b > 140) & (r < 90) & (g < 130)


print('1. the cubes in the reconstructions')
for colour in ('red', 'blue'):
    seen, gone, moved = 0, 0, []
    for i in range(n):
        mo, mr = mask(P[i, 0], colour), mask(P[i, 1], colour)
        if mo.sum() < 2:
            continue
        seen += 1
        if mr.sum() == 0:
            gone += 1
        else:
            moved.append(np.hypot(*(np.argwhere(mo).mean(0) - np.argwhere(mr).mean(0))))
    med = f'{np.median(moved):.2f} px' if moved else '-'
    print(f'   {colour:<5} in {seen} originals, gone from {gone} reconstructions ({100 * gone / max(seen, 1):.0f} %); centroid moved (median) {med}')

X = P[:, 0].reshape(n, -1) / 255.0
tr = np.array([m['seed'] < 250006 for m in M])
te = ~tr
T = {
    'red cube': np.array([m['objects'][0] for m in M]),
    'blue cube': np.array([m['objects'][1] for m in M]),
    'left hand': np.array([m['ee'][0] for m in M]),
    'right hand': np.array([m['ee'][1] for m in M]),
    'left hand - red': np.array([np.subtract(m['ee'][0], m['objects'][0]) for m in M]),
}


def ridge(F, y, lam):
    mu, sd = F[tr].mean(0), F[tr].std(0) + 1e-6
    A = (F - mu) / sd
    ym = y[tr].mean(0)
    K = A[tr] @ A[tr].T  # dual form: fewer frames than features
    alpha = np.linalg.solve(K + lam * np.eye(len(K)), y[tr] - ym)
    return A[te] @ (A[tr].T @ alpha) + ym


rms = lambda p, y: np.sqrt(((p - y) ** 2).sum(1).mean()) * 100
print(f'2. linear probes, {tr.sum()} train / {te.sum()} test frames: RMSE of the 3-D position (cm)')
print(f"   {'target':<16} {'mean':>6} {'latent':>7} {'pixels':>7}")
for k, y in T.items():
    base = rms(np.broadcast_to(y[tr].mean(0), y[te].shape), y[te])
    lat = min(rms(ridge(Z, y, lam), y[te]) for lam in (1, 10, 100, 1000))
    pix = min(rms(ridge(X, y, lam), y[te]) for lam in (10, 100, 1000, 10000))
    print(f'   {k:<16} {base:6.2f} {lat:7.2f} {pix:7.2f}')
