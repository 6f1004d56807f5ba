#!/usr/bin/env bash
# The closed-loop benchmark in the MuJoCo twin (the paper's Table III and Fig. 6), for one task, into
# one output folder; a rerun reuses every finished stage (a stage is done when <stage>/stage.json exists).
#
#   bash scripts/closed_loop.sh chip runs/chip --jobs 2    # CPU recipe (realtime_cpu preset, paper CEM, 20 episodes per planner)
#   RECIPE=gpu bash scripts/closed_loop.sh chip runs/chip  # paper-size recipe (base preset, 40 episodes per planner)
#   bash scripts/closed_loop.sh chip runs/chip --policy.cem_samples=128 --eval-episodes 30   # any size override (policy settings by their config names)
#
# It runs `feelworld-closed-loop` (lerobot_feelworld/eval/closed_loop.py), which drives the stock commands,
# one per stage (logs in <out>/logs/<stage>.log):
#   raw              feelworld-sim-demos --task T --episodes 24 --steps 60 --failure-share 0.3 --seed 0
#   dataset          feelworld-convert --raw-dir raw --root dataset --vcodec h264
#   tactile          feelworld-pretrain-tactile --latent-dim 32 --hidden 64 --steps 200 (held-out: the last episodes)
#   latents          feelworld-cache-latents --preset realtime_cpu --tactile-encoder tactile/tactile_encoder.safetensors
#   train_<ablation> lerobot-train --policy.type=feelworld --policy.ablation={full,no_gate,no_hierarchical,visual_only}
#                    on the latent cache's training episodes, same seed, 400 steps at batch 8
#   offline          feelworld-eval on the held-out demonstrations (Tables I, II, IV, Fig. 4)
#   eval_<planner>   lerobot-eval --env.type=imeta_y1_sim --env.task=T --eval.n_episodes=20 --seed 500000
#                    (episodes on the twin seeds 500000..500019, 50 control steps each; CEM N=400 / K=8 / I=8 /
#                    H=6; each episode's goal: the scripted expert's final observation on its seed) for
#                    contact_aware and naive (full model), visual_only (visual_only ablation),
#                    expert (--policy.type=twin_expert --env.expert_action=true) and
#                    random (--policy.type=random_actions)
#   report           report.md, report.json, report.png
#
# The paper-size recipe (RECIPE=gpu; needs the V-JEPA 2 ViT-L weights, `facebook/vjepa2-vitl-fpc64-256`,
# in the Hugging Face cache or given with --policy.vision_encoder through a preset): base preset,
# 200 demonstrations of 96 steps at 224x224, tactile autoencoder 4000 steps (d_tau 256), 30000 training
# steps at batch 32, CEM N=400 / I=8 / K=8 / H=6, 40 episodes per planner, device cuda:
#   feelworld-closed-loop --task chip --out runs/chip_gpu --recipe gpu
# and the same for fruit and usb.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
TASK="${1:?usage: closed_loop.sh TASK OUT [overrides...]}"
OUT="${2:?usage: closed_loop.sh TASK OUT [overrides...]}"
shift 2
python -m lerobot_feelworld.eval.closed_loop --task "$TASK" --out "$OUT" --recipe "${RECIPE:-cpu}" "$@"
