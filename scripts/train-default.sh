#!/usr/bin/env bash
# Reproduces the model files shipped in assets/ on a 2-core CPU, in order: the data, the frame
# autoencoder, the pretrained WAM, the meta-trained WAM and the baselines. Every step is seeded.
# Wall times measured on this machine (2 cores) are in the comments; about 2 h in all.
# Usage: scripts/train-default.sh [PRETRAIN_STEPS] [META_STEPS]
set -euo pipefail
cd "$(dirname "$0")/.."
PRE=${1:-6000}
META=${2:-600}
W=scripts/wam
mkdir -p out data
[ -f data/ae/manifest.json ] || $W datagen --episodes 2 --seed 500 --out data/ae
# 26 min
$W train-ae --data data/ae --steps 2500 --warmup 100 --seed 0 --out assets/ae.safetensors \
  --log out/ae-train.jsonl --samples docs/ae_samples.png
# 576 robot + 576 paired human episodes (24 per task × variant × setting), 5 min.
[ -f data/train/manifest.json ] || $W datagen --episodes 24 --seed 20000 --out data/train
# Pretraining: proprioception standardised from the data (heights relative to the table top),
# 6000 steps of batch 16, 30 min.
$W pretrain --data data/train --steps "$PRE" --seed 0 --out assets/wam-pretrain.safetensors --log out/pretrain.jsonl
# Meta-training (algorithm 1, first order): the inner loop the memory is written with at test
# time too (the checkpoint records it). η = 1, λ = 10 (the paper's 0.1 and 0.04 leave the KVM
# loss rising at this scale: docs/results.md §3). 600 steps, 11 min.
$W meta-train --data data/train --init assets/wam-pretrain.safetensors --steps "$META" --seed 0 \
  --eta 1 --lambda 10 --out assets/wam.safetensors --log out/meta-train.jsonl
# The no-kvm baseline (paper Table 2): the same meta-training with λ = 0. 9 min.
$W meta-train --data data/train --init assets/wam-pretrain.safetensors --steps "$META" --seed 0 \
  --eta 0.1 --lambda 0 --out assets/wam-no-kvm.safetensors --log out/meta-train-no-kvm.jsonl
# The oracle diagnostic (the variant in the goal; not a method of the paper): pretrained from
# scratch with one goal per task × variant and half the examples from the first 16 steps of
# their episode, where three of the five tasks are decided. 3000 steps, 15 min (a 600-step
# fine-tune of wam-pretrain, `train-baseline oracle`, learns to ignore its goal: results §5).
$W pretrain --oracle --data data/train --steps 3000 --early-frac 0.5 --seed 0 \
  --out assets/wam-oracle.safetensors --log out/train-oracle.jsonl
# The paper's other baselines, from the same pretrained WAM, data and step budget.
for m in cotrain lora icl; do
  $W train-baseline $m --data data/train --init assets/wam-pretrain.safetensors --steps "$META" --seed 0 \
    --out assets/wam-$m.safetensors --log out/train-$m.jsonl
done
