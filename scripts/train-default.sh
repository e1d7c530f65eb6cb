#!/usr/bin/env bash
# Reproduces the model files shipped in assets/ on a 2-core CPU, in order: the data, the frame
# autoencoder, the pretrained WAM, the meta-trained WAM. Every step is seeded.
# Usage: scripts/train-default.sh [PRETRAIN_STEPS] [META_STEPS]
set -euo pipefail
cd "$(dirname "$0")/.."
PRE=${1:-3000}
META=${2:-600}
W=scripts/wam
mkdir -p out data
[ -f data/ae/manifest.json ] || $W datagen --episodes 2 --seed 500 --out data/ae
$W train-ae --data data/ae --steps 2500 --warmup 100 --seed 0 --out assets/ae.safetensors \
  --log out/ae-train.jsonl --samples docs/ae_samples.png
[ -f data/paired/manifest.json ] || $W datagen --episodes 6 --seed 1000 --out data/paired
$W pretrain --data data/paired --steps "$PRE" --seed 0 --out assets/wam-pretrain.safetensors --log out/pretrain.jsonl
$W meta-train --data data/paired --init assets/wam-pretrain.safetensors --steps "$META" --seed 0 \
  --out assets/wam.safetensors --log out/meta-train.jsonl
# The no-kvm baseline (paper Table 2): the same meta-training with λ = 0.
$W meta-train --data data/paired --init assets/wam-pretrain.safetensors --steps "$META" --seed 0 --lambda 0 \
  --out assets/wam-no-kvm.safetensors --log out/meta-train-no-kvm.jsonl
# The other baselines of DESIGN §5.2, from the same pretrained WAM, data and step budget.
for m in cotrain lora icl; do
  $W train-baseline $m --data data/paired --init assets/wam-pretrain.safetensors --steps "$META" --seed 0 \
    --out assets/wam-$m.safetensors --log out/train-$m.jsonl
done
