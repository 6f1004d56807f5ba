"""Can a visual encoder's latents rank a planner's candidates at all? The "perfect model" row.

    python diagnostics/probe_latent_cost.py --dataset-root runs/chip/dataset --repo-id local/feelworld_closed_loop_chip \
        --tactile-encoder runs/chip/tactile/tactile_encoder.safetensors --vision-encoder random enc_vjepa

For each visual encoder (`random` = the preset's random initialisation, or a `feelworld-pretrain-
visual` folder), a policy of the preset with that encoder and the given tactile encoder (raw
latents, `normalize_latents=False`, so that no fitted statistics enter; the dataset gives the
action statistics and features) goes through `feelworld-ranking-probe`'s states: candidates drawn
as the CEM's first iteration, each rolled out in the twin, its true frames encoded, its true
latent cost (Eq. 15, true contact as the gate) against the task progress (the oracle's privileged
state cost toward the goal's state). Reported: the mean Spearman of true latent cost vs progress
(`true_vs_progress`; a perfect model of the twin ranks as well as this, no better). The model's
own ranks are of an untrained dynamics here and are not reported.

Seen on this 2-core CPU (chip; the closed-loop CPU recipe's dataset, 24 demos at 96 px, for the
action statistics and its pretrained tactile encoder; realtime_cpu preset, 64 px encoder input;
seeds 500000-500001 at control steps 5, 15, 25, 30; 56 candidates, H 6). The goal is the
expert's last observation, or with `--goal-ahead 3` its observation 3 steps after each state
(what an `every:3` schedule gives the planner):

| visual encoder, cameras, token grid (`--pool-grid`) | goal: last | goal: 3 ahead |
| --- | --- | --- |
| random-initialised, both, 2 x 2 (the preset's) | 0.472 [0.266, 0.663] | 0.586 [0.327, 0.883] |
| random-initialised, both, 4 x 4 (unpooled) | 0.485 [0.262, 0.795] | |
| random-initialised, cam_right_wrist, 4 x 4 | 0.441 [0.186, 0.642] | 0.603 [0.377, 0.781] |
| feelworld-pretrain-visual, vjepa, 1000 steps on 36 chip demos | | 0.578 [0.316, 0.897] |
| feelworld-pretrain-visual, sigreg, 1000 steps | | 0.283 [0.054, 0.546] |

No setting reaches the issue's 0.7; pretraining does not beat the random initialisation.

The probe now also ranks the true cost's visual term alone (`true_visual_vs_progress`: D_v of
Eq. 15 without the gated tactile and slip terms). Rerun on seeds 400000-400001 (neither
evaluation nor demonstration seeds), goal 3 ahead, same states and sizes:

| visual encoder, token grid | Eq. 15, w_tau = w_s = 1 | visual term alone |
| --- | --- | --- |
| random-initialised, 2 x 2 | 0.705 [0.464, 0.825] | 0.791 [0.701, 0.858] |
| random-initialised, 4 x 4 | 0.735 [0.450, 0.915] | 0.814 [0.732, 0.915] |
| feelworld-pretrain-visual vjepa, 2 x 2 | 0.672 [0.451, 0.818] | 0.759 [0.664, 0.858] |
| feelworld-pretrain-visual vjepa, 4 x 4 | 0.704 [0.440, 0.884] | 0.784 [0.687, 0.885] |

The gap between the two columns is at the states near the grasp (steps 25 and 30), where true
contact switches the tactile term on: it costs a touching candidate its distance to the goal's
touch and a candidate that does not touch nothing, which reverses part of the visual ranking. On
the z-scored latents of the closed-loop recipe's checkpoint the effect is larger (seeds
500000-500001, `feelworld-ranking-probe`): 0.302 with w 1, 0.708 with w 0.1, 0.761 visual only;
at steps 25 and 30 the w-1 values are -0.40 to 0.18, the visual-only ones 0.62 to 0.82. Earlier
figures from this script (0.358 random, 0.315 vjepa, 0.096 sigreg, negative near the grasp) were
measured while the probe imagined in the probed episode's own twin, which made that episode leave
the expert's trajectory after the first probed state (`eval/ranking.py` now imagines in a second
twin); they are not comparable.
"""

from __future__ import annotations

import argparse
import json
import logging

import numpy as np
import torch

import lerobot_policy_feelworld  # noqa: F401
from lerobot_feelworld import features as F
from lerobot_feelworld.eval import ranking as R


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset-root", required=True)
    ap.add_argument("--repo-id", required=True)
    ap.add_argument("--tactile-encoder", required=True)
    ap.add_argument(
        "--vision-encoder", nargs="+", default=["random"], help="random or feelworld-pretrain-visual folders"
    )
    ap.add_argument("--preset", default="realtime_cpu")
    ap.add_argument("--task", default="chip")
    ap.add_argument("--seeds", default="500000,500001")
    ap.add_argument("--steps", default="5,15,25,30")
    ap.add_argument("--candidates", type=int, default=56)
    ap.add_argument("--top-k", type=int, default=8)
    ap.add_argument("--image-size", type=int, default=96)
    ap.add_argument("--taxels", default="16x16")
    ap.add_argument(
        "--goal-ahead", type=int, default=None, help="goal K steps ahead of each state (default: final)"
    )
    ap.add_argument(
        "--cameras", default=None, help="comma-separated cameras (default: every camera of the dataset)"
    )
    ap.add_argument(
        "--pool-grid",
        type=int,
        nargs="+",
        default=[None],
        help="visual_pool_grid values to sweep (default: the preset's)",
    )
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    logging.basicConfig(level=logging.WARNING)
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_feelworld.configuration_feelworld import FeelWorldConfig

    meta = LeRobotDatasetMetadata(args.repo_id, root=args.dataset_root)
    cams = [F.camera_of(k) for k in meta.features if k.startswith("observation.images.")]
    if args.cameras:
        cams = args.cameras.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    steps = [int(s) for s in args.steps.split(",")]
    taxels = tuple(int(x) for x in args.taxels.split("x"))
    out = {}
    runs = [(enc, g) for enc in args.vision_encoder for g in args.pool_grid]
    for enc, grid in runs:
        torch.manual_seed(0)
        extra = {} if grid is None else {"visual_pool_grid": grid}
        cfg = FeelWorldConfig(
            preset=args.preset, device="cpu", cameras=cams, tactile_encoder=args.tactile_encoder,
            vision_encoder=None if enc == "random" else enc, normalize_latents=False, **extra,
        )  # fmt: skip
        policy = make_policy(cfg, ds_meta=meta).eval()
        pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
        rep = R.run(policy, pre, args.task, seeds, steps, args.candidates, args.top_k,
                    (args.image_size, args.image_size), cams, taxels, args.goal_ahead)  # fmt: skip
        rows = [r["true_vs_progress"] for r in rep["per_state"] if np.isfinite(r["true_vs_progress"])]
        name = enc if grid is None else f"{enc} grid {grid}"
        out[name] = {
            "true_vs_progress": rep["overall"]["true_vs_progress"],
            "true_visual_vs_progress": rep["overall"]["true_visual_vs_progress"],
            "per_state": [round(x, 3) for x in rows],
            "per_state_visual": [round(r["true_visual_vs_progress"], 3) for r in rep["per_state"]],
        }
        print(name, json.dumps(out[name]), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
