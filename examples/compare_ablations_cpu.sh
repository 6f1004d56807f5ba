#!/usr/bin/env bash
# The four Table I ablations trained on the same synthetic data and compared with feelworld-eval,
# at the `tiny` size on CPU (random-initialised visual encoder: this exercises the workflow, the
# numbers carry no meaning). Writes everything under $1 (default: ablations_cpu/).
#
#   bash examples/compare_ablations_cpu.sh [OUT]   # STEPS=200 TAC_STEPS=500 DEC_STEPS=500 PRESET=tiny
#
# Steps: synthetic Imeta-Y1 recordings -> LeRobot dataset (6 fps) -> pretrained tactile
# autoencoder -> lerobot-train x 4 ablations -> one visual decoder -> feelworld-eval.
set -euo pipefail
OUT="${1:-ablations_cpu}"
STEPS="${STEPS:-200}"
PRESET="${PRESET:-tiny}"
# The tactile encoder's sizes must match the preset's tactile_dim / tactile_hidden (tiny: 16 / 32).
TAC_DIM="${TAC_DIM:-16}"
TAC_HIDDEN="${TAC_HIDDEN:-32}"
REPO=local/feelworld_ablations
CAMS='["cam_high","cam_left_wrist"]'
mkdir -p "$OUT"
source "$(dirname "${BASH_SOURCE[0]}")/ablations.sh"  # train_ablations, ckpt, eval_ablations

feelworld-synth --out "$OUT/raw" --episodes 8 --frames 180 --height 64 --width 64
feelworld-convert --raw-dir "$OUT/raw" --repo-id "$REPO" --root "$OUT/dataset" --cameras cam_high,cam_left_wrist

feelworld-pretrain-tactile --dataset-root "$OUT/dataset" --repo-id "$REPO" --out "$OUT/tactile" \
  --latent-dim "$TAC_DIM" --hidden "$TAC_HIDDEN" --steps "${TAC_STEPS:-500}" --batch-size 32
TAC="$OUT/tactile/tactile_encoder.safetensors"

train() {  # train <ablation> <extra flags...>
  local name="$1"; shift
  lerobot-train --policy.type=feelworld --policy.preset="$PRESET" "--policy.cameras=$CAMS" \
    --policy.ablation="$name" --policy.device=cpu --policy.push_to_hub=false \
    --dataset.repo_id="$REPO" --dataset.root="$OUT/dataset" --output_dir="$OUT/train_$name" \
    --steps="$STEPS" --save_freq="$STEPS" --batch_size=8 --num_workers=0 --log_freq=50 \
    --wandb.enable=false "$@"
}
train_ablations

# One decoder for all four: they share the visual encoder (the decoder file records which).
feelworld-train-decoder --policy-path "$(ckpt full)" --dataset-root "$OUT/dataset" --repo-id "$REPO" \
  --out "$OUT/decoder/visual_decoder.safetensors" --steps "${DEC_STEPS:-500}"

eval_ablations "$OUT/dataset" --horizons 1 5 10 20 --stride 2
echo "Report: $OUT/eval/report.md (figures next to it)"
