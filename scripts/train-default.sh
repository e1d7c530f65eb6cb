#!/usr/bin/env bash
# Reproduces the model files shipped in assets/ on a 2-core CPU, in order: the data, the frame
# autoencoder, the pretrained WAM, the meta-trained WAM and the baselines. Every step is seeded.
# Wall times measured on this machine (2 cores) are in the comments; about 6.6 h in all.
# Usage: scripts/train-default.sh [PRETRAIN_STEPS]   (wam-pretrain's steps; default 12000)
set -euo pipefail
cd "$(dirname "$0")/.."
PRE=${1:-12000}
W=scripts/wam
mkdir -p out data
[ -f data/ae/manifest.json ] || $W datagen --episodes 2 --seed 500 --out data/ae
# 26 min
$W train-ae --data data/ae --steps 2500 --warmup 100 --seed 0 --out assets/ae.safetensors \
  --log out/ae-train.jsonl --samples docs/ae_samples.png
# 576 robot + 576 paired human episodes (24 per task × variant × setting), 5 min.
[ -f data/train/manifest.json ] || $W datagen --episodes 24 --seed 20000 --out data/train
# Pretraining (`wam-pretrain`, the no-ttt and no-meta baselines): proprioception standardised
# from the data (heights relative to the table top), 12 000 steps of batch 16 with half the
# examples from the first 16 steps of their episode, the proprioception token also reading the
# arms' path (`--motion-history`): the recipe of wam's backbone below without its variant
# vectors (docs/results.md §17, §31). 2 993 s (50 min) with the machine shared part of the time;
# the shipped file is this line's run (session 26, fingerprint 4b2505199c203165).
$W pretrain --motion-history --data data/train --steps "$PRE" --early-frac 0.5 --seed 0 --out assets/wam-pretrain.safetensors --log out/pretrain.jsonl
# The method, `wam` (docs/results.md §12–§16): first a policy pretrained with the variant where
# a memory's read-out enters (`--variant-at-ttt`: a learned vector per task × variant added to the
# video tokens after each TTT block; privileged labels in pretraining only — the paper's
# pretraining has none; this intermediate is not shipped), 12 000 steps (§15: 3 000 left the
# policy undertrained), with the oracle's draws (§34–§35): a quarter of the examples from the first
# 16 steps of their episode, a quarter from the 16 steps from where the variants part
# (`--decision-frac`), half uniform. 2 835 s (47 min) here, fingerprint 216c3912160a80dc. Then
# meta-training (algorithm 1) from it with the vectors dropped, so only the memory, written from
# the human video, can tell the policy what they told it: the inner loop the memory is written
# with at test time too (the checkpoint records it): N = 1, η = 1, λ = 10, no L_vg step, 4 clips
# spread over the paired human video, normalised keys and queries; the WAM outside the TTT branch
# learns at 1e-4, the branch 10× faster; the same draws. The policy's proprioception token also
# reads the arms' path, where each hand was 8 to 128 steps ago (`--motion-history`, results
# §30–§31; it carries over into meta-training). The dropped vectors still teach
# (`--variant-teacher`, results §32): a training-only term, weight 0.1, pulls each TTT block's
# read-out of the adapted memory on the robot clip towards the vector of the variant the example
# performs, on the TTT branch alone; at test time the memory is written from the human video
# alone. 2 183 s (36 min) here; the shipped file is this line's run (session 30, fingerprint
# 003871045adfee26).
$W pretrain --oracle --variant-at-ttt --motion-history --data data/train --steps 12000 --early-frac 0.25 --decision-frac 0.25 --seed 0 \
  --out out/wam-variant-at-ttt.safetensors --log out/pretrain-variant-at-ttt.jsonl
$W meta-train --data data/train --init out/wam-variant-at-ttt.safetensors --steps 3000 --seed 0 \
  --eta 1 --lambda 10 --vg off --human-clips 4 --qk-norm --early-frac 0.25 --decision-frac 0.25 --lr 1e-4 --ttt-lr-scale 10 \
  --variant-teacher out/wam-variant-at-ttt.safetensors --teacher-weight 0.1 \
  --out assets/wam.safetensors --log out/meta-train.jsonl
# The no-kvm baseline (paper Table 2, λ = 0): wam's meta-training from wam's backbone (above), with
# the KVM term dropped, so the inner step is the L_vg step alone (`--vg first-order`; with
# `--vg off` and λ = 0 it would write nothing, results §14's N0), and without the variant
# teacher (its term pulls the read-out of the memory the KVM step writes). 3 000 steps with
# wam's draws: 85 min at 1.7 s a step with the machine shared with evaluations and another
# training run throughout, in two parts (resumed at step 500 with --resume; each step's batch
# and noise come from the seed and the step). The shipped file is this line's run (session 31,
# fingerprint c5db49cb557a9c55).
$W meta-train --data data/train --init out/wam-variant-at-ttt.safetensors --steps 3000 --seed 0 \
  --eta 1 --lambda 0 --vg first-order --human-clips 4 --qk-norm --early-frac 0.25 --decision-frac 0.25 --lr 1e-4 --ttt-lr-scale 10 \
  --out assets/wam-no-kvm.safetensors --log out/meta-train-no-kvm.jsonl
# The oracle diagnostic (the variant in the goal; not a method of the paper): pretrained from
# scratch with one goal per task × variant (a 600-step fine-tune of wam-pretrain,
# `train-baseline oracle`, learns to ignore its goal: results §5). 12 000 steps (docs/results.md
# §15: 3 000 left the policy undertrained). Its proprioception token also reads the arms' path,
# where each hand was 8 to 128 steps ago (`--motion-history`, §30: stamp-paper no longer puts
# the stamp back where it found it, and comes down at the shown mark). A quarter of its
# examples come from the first 16 steps of their episode, where three of the five tasks are
# decided, a quarter from the 16 steps from where the episode's variant parts from its task's
# others (`--decision-frac`: stamp-paper's press, deliver-drink's pad, transfer-bottle's box),
# and half uniformly (§34: the press at the mark and the ink both become precise). 2 739 s
# (46 min) on this machine, 0.23 s a step, sharing it with evaluations part of the time; the
# shipped file is this line's run (session 29, fingerprint 4437878b0a024ded).
$W pretrain --oracle --motion-history --data data/train --steps 12000 --early-frac 0.25 --decision-frac 0.25 --seed 0 \
  --out assets/wam-oracle.safetensors --log out/train-oracle.jsonl
# The paper's other baselines, from wam-pretrain with wam's meta-training settings: 3 000 steps,
# half the examples from the first 16 steps, the WAM at 1e-4 (lora's adapter, in the TTT branch,
# 10× faster; docs/results.md §22, §33, §34). The shipped files are these lines' runs, the
# machine shared with evaluations: cotrain 919 s (15 min) and lora 1 319 s (22 min) in session
# 28, icl 2 415 s (40 min, 0.80 s a step) in session 29 (fingerprint ce130d49ad198fac).
for m in cotrain icl lora; do
  $W train-baseline $m --data data/train --init assets/wam-pretrain.safetensors --steps 3000 --seed 0 \
    --early-frac 0.5 --lr 1e-4 --ttt-lr-scale 10 --out assets/wam-$m.safetensors --log out/train-$m.jsonl
done
