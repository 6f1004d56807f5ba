#!/usr/bin/env bash
# Issue 22, item 3: does more data (demonstrations mixed with play episodes) make the world model
# rank a planner's candidates? One dataset of EPISODES twin episodes (chip, 96 px, PLAY share play
# episodes, 30 % of the others perturbed), one latent cache (realtime_cpu, random-initialised
# visual encoder, the tactile encoder TAC), then for each size N in SIZES: lerobot-train on
# episodes 0..N-1 (full model, in-memory latents, STEPS steps at batch 8, seed 1000), the ranking
# probe (seeds 500000-500001, steps 5, 15, 25, 30, 56 candidates, final goal and goal 3 ahead) and
# feelworld-eval --gates on held-out episodes 220-225. Stock commands only; a rerun skips what is done.
#
#   TAC=runs/chip/tactile/tactile_encoder.safetensors bash benchmarks/sweep_data_size.sh OUT
#
# Seen on the 2-core CPU (one thread per process, two processes at a time), EPISODES 240,
# PLAY 0.5, STEPS 800, the tactile encoder of the closed-loop CPU recipe's chip run:
#
# | train episodes | ranking Spearman, final goal (top-8 overlap, chance 0.14) | goal 3 ahead | contact F1 | latent L1 at +1 / +5 / +20 (copy-last 0.166 / 0.340 / 0.572) |
# | --- | --- | --- | --- | --- |
# | 24  | 0.040 (0.109) | -0.086 (0.078) | 0.964 | 0.249 / 0.362 / 0.478 |
# | 96  | 0.080 (0.172) | 0.106 (0.234)  | 0.976 | 0.245 / 0.349 / 0.444 |
# | 220 | 0.082 (0.188) | 0.051 (0.234)  | 0.968 | 0.240 / 0.346 / 0.461 |
# | 220, STEPS 4000 (about 9 min) | 0.146 (0.281) | 0.114 (0.188) | 0.967 | 0.192 / 0.302 / 0.394 |
#
# At a fixed 800 steps more data does not lift the ranking from chance, and the one-step latent
# error stays above copying the last frame. Five times the steps on 220 episodes helps a little
# (latent error below copy-last from +2 on, ranking 0.15), far from the gate's 0.6. The model's gate was on for every candidate at steps
# 25 and 30 and off at 5 and 15 (agreement with true contact 0.62): its contact follows the
# context, not the candidate's actions.
set -euo pipefail
OUT="${1:?usage: sweep_data_size.sh OUT}"
TAC="${TAC:?set TAC to a feelworld-pretrain-tactile encoder (tactile_encoder.safetensors)}"
EPISODES="${EPISODES:-240}" PLAY="${PLAY:-0.5}" STEPS="${STEPS:-800}" SIZES="${SIZES:-24 96 220}"
HELD_OUT="${HELD_OUT:-220 221 222 223 224 225}"
export HF_HUB_OFFLINE=1 WANDB_MODE=disabled OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" MUJOCO_GL="${MUJOCO_GL:-egl}"
REPO=local/sweep_chip CAMS=cam_high,cam_right_wrist
mkdir -p "$OUT"; cd "$OUT"
[ -f raw/sim_demos.json ] || { rm -rf raw; python -m dataset_tools.sim_demos --task chip --episodes "$EPISODES" --steps 60 \
  --failure-share 0.3 --play-share "$PLAY" --seed 0 --height 96 --width 96 --cameras $CAMS --out raw --no-progress > raw.log 2>&1; }
[ -f dataset/meta/info.json ] || { rm -rf dataset; python -m dataset_tools.convert --raw-dir raw --repo-id $REPO --root dataset \
  --vcodec h264 --no-progress > dataset.log 2>&1; }
[ -f latents/meta/info.json ] || { rm -rf latents; python -m dataset_tools.cache_latents --repo-id $REPO --root dataset \
  --out-root latents --out-repo-id ${REPO}_latents --preset realtime_cpu --tactile-encoder "$TAC" --cameras $CAMS \
  --device cpu --no-progress > latents.log 2>&1; }
for N in $SIZES; do
  T="train_${N}_${STEPS}"
  eps=$(python -c "import json; print(json.dumps(list(range($N))))")
  [ -d "$T/checkpoints/last" ] || { rm -rf "$T"; python -m lerobot.scripts.lerobot_train --policy.type=feelworld \
    --policy.preset=realtime_cpu '--policy.cameras=["cam_high", "cam_right_wrist"]' --policy.ablation=full \
    --policy.planner_cost=contact_aware --policy.n_context=9 --policy.rollout_steps=4 --policy.device=cpu \
    --policy.push_to_hub=false --policy.in_memory_latents=true --dataset.repo_id=${REPO}_latents --dataset.root=latents \
    "--dataset.episodes=$eps" --output_dir="$T" --steps="$STEPS" --save_freq="$STEPS" --batch_size=8 --num_workers=0 \
    --log_freq=100 --seed=1000 --wandb.enable=false --policy.tactile_encoder="$TAC" > "$T.log" 2>&1; }
  CK="$T/checkpoints/last/pretrained_model"
  for G in final 3; do
    extra=(); [ "$G" = 3 ] && extra=(--goal-ahead 3)
    [ -f "rank_${T}_$G.json" ] || python -m lerobot_feelworld.eval.ranking --policy-path "$CK" --task chip \
      --seeds 500000:500002 --steps 5,15,25,30 --candidates 56 --top-k 8 "${extra[@]}" --out "rank_${T}_$G.json" \
      > "rank_${T}_$G.log" 2>&1
  done
  # shellcheck disable=SC2086
  [ -f "gates_$T/report.json" ] || python -m lerobot_feelworld.eval.cli --policy-path "$CK" --names "full_$N" \
    --dataset-root dataset --repo-id $REPO --out "gates_$T" --episodes $HELD_OUT --horizons 1 2 5 10 20 --table-horizon 4 \
    --device cpu --gates --ranking-report "full_$N=rank_${T}_final.json" > "gates_$T.log" 2>&1
  echo "N=$N steps=$STEPS: rank_${T}_final.json rank_${T}_3.json gates_$T/report.md"
done
