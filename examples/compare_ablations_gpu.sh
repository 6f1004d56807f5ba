#!/usr/bin/env bash
# The paper's setting on GPUs: the four Table I ablations on one dataset (a twin's or your own
# Imeta-Y1 recordings converted with feelworld-convert), V-JEPA 2 ViT-L (`base` preset), then
# feelworld-eval with the 1-80 step horizons of Fig. 4. Documented, not run in CI: it needs the
# V-JEPA 2 weights (facebook/vjepa2-vitl-fpc64-256, from the Hub or a local copy), GPUs, and
# for LPIPS / FID / FVD the backbone files named by `feelworld-eval --help`.
#
#   DATA=data/imeta_grasp REPO=me/imeta_grasp bash examples/compare_ablations_gpu.sh [OUT]
set -euo pipefail
OUT="${1:-ablations_gpu}"
DATA="${DATA:?set DATA to a FeelWorld LeRobot dataset folder}"
REPO="${REPO:?set REPO to its repo id}"
GPUS="${GPUS:-8}"
STEPS="${STEPS:-100000}"
WEIGHTS="${WEIGHTS:-$HOME/.cache/torch/hub/checkpoints}"  # alexnet-owt-7be5be79.pth, inception_v3_google-0cc3c7bd.pth, i3d_torchscript.pt
CAMS='["cam_high","cam_left_wrist"]'
mkdir -p "$OUT"
source "$(dirname "${BASH_SOURCE[0]}")/ablations.sh"  # train_ablations, ckpt, eval_ablations

# base preset: tactile_dim 256, tactile_hidden 256.
feelworld-pretrain-tactile --dataset-root "$DATA" --repo-id "$REPO" --out "$OUT/tactile" \
  --latent-dim 256 --hidden 256 --steps 20000 --batch-size 256 --device cuda
TAC="$OUT/tactile/tactile_encoder.safetensors"

train() {
  local name="$1"; shift
  # Paper: 8 GPUs, batch 64 in total -> 8 per process.
  accelerate launch --multi_gpu --num_processes "$GPUS" "$(which lerobot-train)" \
    --policy.type=feelworld --policy.preset=base "--policy.cameras=$CAMS" --policy.ablation="$name" \
    --policy.device=cuda --policy.push_to_hub=false --dataset.repo_id="$REPO" --dataset.root="$DATA" \
    --output_dir="$OUT/train_$name" --steps="$STEPS" --batch_size=8 --num_workers=8 \
    --wandb.enable=false "$@"
}
train_ablations

feelworld-train-decoder --policy-path "$(ckpt full)" --dataset-root "$DATA" --repo-id "$REPO" \
  --out "$OUT/decoder/visual_decoder.safetensors" --image-size 224x224 --patch 16 --dim 512 --depth 8 \
  --heads 8 --steps 50000 --batch-size 64 --device cuda

eval_ablations "$DATA" --horizons 1 5 10 20 40 80 --stride 4 --device cuda \
  --lpips-weights "$WEIGHTS/alexnet-owt-7be5be79.pth" --fid-weights "$WEIGHTS/inception_v3_google-0cc3c7bd.pth" \
  --fvd-weights "$WEIGHTS/i3d_torchscript.pt"
