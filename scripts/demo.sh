#!/usr/bin/env bash
# The main job end to end on the MuJoCo twin of the Imeta-Y1, on CPU, offline:
#   feelworld-sim-demos: scripted chip demonstrations (30 Hz HDF5 + tactile extension, 30% failed attempts)
#   -> feelworld-convert: a LeRobot dataset at 6 fps
#   -> stock lerobot-train --policy.type=feelworld (tiny preset, random-initialised encoders)
#   -> feelworld-plan: contact-aware CEM from a dataset frame toward the episode's last frame
#   -> stock lerobot-eval on the twin (imeta_y1_sim, chip): one closed-loop episode, success rate, video
#   -> stock lerobot-eval with the twin as the world model (twin_oracle): the protocol's ceiling
#   -> pictures of a demonstration (cameras and tactile indentation at the grasp).
# Each run writes into a new folder demo_out/run-<time>/ (or the folder given as $1).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
OUT="${1:-demo_out/run-$(date +%Y%m%d-%H%M%S)}"
STEPS="${DEMO_STEPS:-40}"  # training steps; the tiny model learns nothing useful either way
SIZE=96
mkdir -p "$OUT"
echo "== 1/7 scripted twin demonstrations (chip) -> $OUT/raw"
feelworld-sim-demos --task chip --episodes 6 --steps 48 --failure-share 0.3 --seed 0 \
  --height $SIZE --width $SIZE --cameras cam_high,cam_right_wrist --out "$OUT/raw"
echo "== 2/7 convert to a LeRobot dataset at 6 fps -> $OUT/dataset"
feelworld-convert --raw-dir "$OUT/raw" --repo-id local/feelworld_demo --root "$OUT/dataset" --vcodec h264 --no-progress
echo "== 3/7 lerobot-train --policy.type=feelworld ($STEPS steps, tiny preset) -> $OUT/train"
lerobot-train \
  --policy.type=feelworld --policy.preset=tiny '--policy.cameras=["cam_high","cam_right_wrist"]' \
  --policy.device=cpu --policy.push_to_hub=false \
  --dataset.repo_id=local/feelworld_demo --dataset.root="$OUT/dataset" \
  --output_dir="$OUT/train" --steps="$STEPS" --batch_size=8 --num_workers=1 \
  --save_freq="$STEPS" --log_freq=25 --wandb.enable=false
CKPT="$OUT/train/checkpoints/last/pretrained_model"
echo "== 4/7 plan with contact-aware CEM -> $OUT/plan"
feelworld-plan --policy-path "$CKPT" \
  --dataset-root "$OUT/dataset" --repo-id local/feelworld_demo --episode 0 --frame 8 --out "$OUT/plan"
python - "$OUT/plan/plan.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
c = r["cost_per_iteration"]
print(f"CEM best cost per iteration: {[round(x, 3) for x in c['best_so_far']]}")
print(f"predicted contact gate over the horizon: {r['gate_over_horizon']}")
print(f"mean |planned - demonstrated action| (normalised): {r['action_l1_planned_vs_demonstrated_normalised']:.3f}")
PY
echo "== 5/7 lerobot-eval on the twin: one closed-loop chip episode (the default goal: the training dataset's first successful demo) -> $OUT/eval"
# No goal flag and no per-step bound: the checkpoint finds its training dataset and plans in tool
# space (bounded displacements at the data's step size, from the last command).
lerobot-eval --policy.path="$CKPT" \
  --policy.cem_samples=32 --policy.cem_iterations=2 --policy.device=cpu \
  --env.type=imeta_y1_sim --env.task=chip --env.image_height=$SIZE --env.image_width=$SIZE \
  --eval.n_episodes=1 --eval.batch_size=1 --output_dir="$OUT/eval" 2>&1 | tail -3
echo "== 6/7 the same CEM in tool space with the twin as the world model, under lerobot-eval (--policy.type=twin_oracle) -> $OUT/oracle"
# What a perfect model would do under the planning protocol (every:3 goals from the scripted
# expert's run on the seed, the privileged state cost); about two minutes on a 2-core CPU.
lerobot-eval --policy.type=twin_oracle --policy.device=cpu \
  --env.type=imeta_y1_sim --env.task=chip --env.twin_state=true --env.image_height=$SIZE --env.image_width=$SIZE \
  --env.episode_log="$OUT/oracle_episodes.jsonl" --eval.n_episodes=1 --eval.batch_size=1 --seed=500000 \
  --output_dir="$OUT/oracle" 2>&1 | tail -2
echo "== 7/7 success figure and pictures -> $OUT/sim_demo.png"
python - "$OUT" <<'PY'
import json, sys
from pathlib import Path

import cv2, h5py, matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

out = Path(sys.argv[1])
info = json.loads((out / "eval" / "eval_info.json").read_text())["overall"]
print(f"lerobot-eval on the twin: success {info['pc_success']:.0f}% over {info['n_episodes']} episode(s), "
      f"{info['eval_ep_s']:.0f} s per episode; video {info['video_paths'][0]}")
summary = json.loads((out / "raw" / "sim_demos.json").read_text())["episodes"]
print("demos:", ", ".join(f"{s['episode']}:{s['outcome']}({s['perturbation']})" for s in summary))
ep = next(s for s in summary if s["outcome"] == "success")
with h5py.File(out / "raw" / f"episode_{ep['episode']}.hdf5") as f:
    contact = f["/observation/tactile/left_finger/contact"][:]
    onset = int(np.argmax(contact > 0))
    times = [0, onset, len(contact) - 1]
    imgs = [cv2.imdecode(np.asarray(f["/observation/images/cam_high"][t]), cv2.IMREAD_COLOR) for t in times]
    pts = f["/observation/tactile/left_finger/points"][min(onset + 15, len(contact) - 1)]
fig, ax = plt.subplots(1, 5, figsize=(15, 3))
for a, im, t in zip(ax, imgs, times):
    a.imshow(im)  # cv2.imdecode of a recorder-convention JPEG gives RGB
    a.set_title(f"cam_high, frame {t}")
    a.axis("off")
sc = ax[3].scatter(pts[:, 1], pts[:, 0], c=pts[:, 2], cmap="viridis", s=12)
ax[3].set_title("left pad after the grasp: z (mm)")
ax[3].set_aspect("equal")
fig.colorbar(sc, ax=ax[3])
outcomes = {}
for s in summary:
    outcomes[s["outcome"]] = outcomes.get(s["outcome"], 0) + 1
n_eval = info["n_episodes"]
names = [f"demos: {k}" for k in outcomes] + ["eval: success", "eval: other"]
wins = round(info["pc_success"] * n_eval / 100)
oracle = json.loads((out / "oracle" / "eval_info.json").read_text())["overall"]
last = {}
for line in (out / "oracle_episodes.jsonl").read_text().splitlines():
    row = json.loads(line)
    last[row["seed"]] = row  # the last step logged of each episode
runs = ", ".join(f"seed {r['seed']}: {r['outcome']} in {r['step']} steps" for r in last.values())
o_wins = round(oracle["pc_success"] * oracle["n_episodes"] / 100)
print(f"twin_oracle under lerobot-eval: {o_wins} / {oracle['n_episodes']} success ({runs})")
names += ["oracle: success", "oracle: other"]
counts = [*outcomes.values(), wins, n_eval - wins, o_wins, oracle["n_episodes"] - o_wins]
ax[4].barh(names, counts, color=["tab:gray"] * len(outcomes) + ["tab:green", "tab:red"] * 2)
ax[4].set(title=f"success: eval {info['pc_success']:.0f}%\noracle {oracle['pc_success']:.0f}%", xlabel="episodes")
fig.tight_layout()
fig.savefig(out / "sim_demo.png", dpi=80)
PY
echo "Done: raw $OUT/raw, dataset $OUT/dataset, checkpoint $CKPT, plan $OUT/plan/plan.png, eval $OUT/eval, pictures $OUT/sim_demo.png"
