#!/usr/bin/env bash
# The main job end to end on an embedded default, on CPU, offline:
#   synthetic Imeta-Y1 recordings (30 Hz HDF5 + tactile extension)
#   -> feelworld-convert: a LeRobot dataset at 6 fps
#   -> stock lerobot-train --policy.type=feelworld (tiny preset, random-initialised encoders)
#   -> feelworld-plan: contact-aware CEM from a dataset frame toward the episode's last frame.
# Each run writes into a new folder demo_out/run-<time>/ (or the folder given as $1).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
OUT="${1:-demo_out/run-$(date +%Y%m%d-%H%M%S)}"
STEPS="${DEMO_STEPS:-100}"
mkdir -p "$OUT"
echo "== 1/4 synthetic raw recordings -> $OUT/raw"
feelworld-synth --out "$OUT/raw" --episodes 6 --frames 120 --height 96 --width 128
echo "== 2/4 convert to a LeRobot dataset at 6 fps -> $OUT/dataset"
feelworld-convert --raw-dir "$OUT/raw" --repo-id local/feelworld_demo --root "$OUT/dataset" --cameras cam_high,cam_left_wrist
echo "== 3/4 lerobot-train --policy.type=feelworld ($STEPS steps, tiny preset) -> $OUT/train"
lerobot-train \
  --policy.type=feelworld --policy.preset=tiny '--policy.cameras=["cam_high","cam_left_wrist"]' \
  --policy.device=cpu --policy.push_to_hub=false \
  --dataset.repo_id=local/feelworld_demo --dataset.root="$OUT/dataset" \
  --output_dir="$OUT/train" --steps="$STEPS" --batch_size=8 --num_workers=1 \
  --save_freq="$STEPS" --log_freq=25 --wandb.enable=false
echo "== 4/4 plan with contact-aware CEM -> $OUT/plan"
feelworld-plan --policy-path "$OUT/train/checkpoints/last/pretrained_model" \
  --dataset-root "$OUT/dataset" --repo-id local/feelworld_demo --episode 0 --frame 8 --out "$OUT/plan"
python - "$OUT/plan/plan.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
c = r["cost_per_iteration"]
print(f"CEM best cost per iteration: {[round(x, 3) for x in c['best_so_far']]}")
print(f"predicted contact gate over the horizon: {r['gate_over_horizon']}")
print(f"mean |planned - demonstrated action| (normalised): {r['action_l1_planned_vs_demonstrated_normalised']:.3f}")
PY
echo "Done: dataset $OUT/dataset, checkpoint $OUT/train/checkpoints/last, plan $OUT/plan/plan.png"
