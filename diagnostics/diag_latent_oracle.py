"""Where does the latent-cost planner take the tool? One episode of a checkpoint's own planner with
the twin as its dynamics in the checkpoint's latent space (`eval.oracle.LatentTwinOracle`, as
`feelworld-oracle --cost latent` runs it), with the tool point, gripper opening and object
tracked against the scripted expert's run on the same seed, one JSON line per control step.

    python diagnostics/diag_latent_oracle.py --policy-path CKPT --seed 500000 --out diag.json \\
        [--policy.planner_cost=visual_only] [--policy.cem_return=mean]

The protocol is `twin_oracle --policy.cost=latent`'s (`Protocol.latent_knobs()`: N 48 / K 8 / I 4 /
H 4, every:3 goals, budget 0 = the spacing, cost visual_only); `--policy.<field>=<value>` overrides
any config field. Lengths are in cm (tool point, object,
gripper opening).

Seen on the 2-core CPU (chip, 96 px, about 6 min per episode; 2026-12-18):

| checkpoint | seed | lowest tool height (cm; the chip's grasp height 3.2) | contact |
| --- | --- | --- | --- |
| closed-loop CPU recipe's, cost set to visual_only (z-scored latents, 2 x 2 grid) | 500000 | 12.5 (best), 12.4 (mean) | none |
| random encoder, raw latents, 2 x 2 grid, visual_only | 500000 | 9.5 | none |
| random encoder, raw latents, 4 x 4 grid (`--policy.visual_pool_grid=4`), visual_only | 500000 | 3.9; chip lifted 1.9 cm at step 50 | steps 44, 48-50 |
| same | 500001 | 4.2; stayed 1-2 cm short of the chip | none |
| same, contact_aware (w 0.1) | 400000 | 4.3 | none |
| random encoder, z-scored latents, 4 x 4 grid, visual_only | 400000 | 3.7; chip lifted 1.8 cm at step 50 | steps 29, 45-50 |
| same, contact_aware (w 0.1) | 400000 | 4.5 | none |
| same, contact_aware, `--policy.goal_budget=2` | 400000 | 4.7 | none |
| `--pixel-tokens 4` (4 x 4 patches of each view's pixels), visual_only | 400000 | success, lifted at step 43 | from step 34 |
| same | 400001 | success at step 48 | from step 44 |
| same, `--policy.goal_budget=2` | 400001 | success at step 34 | from step 29 |

Held out (chip seeds 510000-510009; tuned on 500000-500004; `--pixel-tokens 4` on the random
encoder's raw 4 x 4 checkpoint; 2-core CPU, shared):

| cost | seeds | success | Wilson 95% | commit | s / episode | failures |
| --- | --- | --- | --- | --- | --- | --- |
| contact_aware (w 0.1, the checkpoint's) | 510000-510009 | 3/10 | 11-60% | 4c49d7e (working tree) | 113-237 (2 at once) | 3 missed, 4 dropped |
| visual_only | 500000-500004 (tuning) | 5/5 | 57-100% | 489789d | 111-140 | none |
| visual_only (the protocol's default now) | 510000-510009 | 9/10 | 60-98% | 489789d | 113-205 (mean 149) | 510004 missed |

The random `realtime_cpu` ViT's 4 x 4 checkpoint, z-scored (no `--pixel-tokens`), same seeds:
contact_aware 0/2 (510000-510001, no contact; 4c49d7e); visual_only 9/10 (60-98%; 67fe112,
113-192 s, mean 138; 510006 missed: lifted, held 5.1-6.0 cm, as 510004 above). So the bar of
issue 31 (>= 80% with a CPU encoder) is met by this untrained encoder once the cost is visual-only.

Under contact_aware the gripper had closed 0.5-1.3 cm less than the expert's by step 25 (the
gated tactile term charges only candidates that touch), first contact came at steps 24-34 (none on
510008), and in the failures the tool was 0.6-1.2 cm above the chip's centre when the opening
reached it: it held the plate by its top edge and lost it. Under visual_only the lag at step 25
was 0.2-0.7 cm, contact came at steps 24-26 on every seed, and the tool was within 0.5 cm of the
chip's centre; the one miss (510004) held the chip at 5.6-6.1 cm, short of the 6.19 cm that
counts as lifted (the expert's last entry lifts it 3.15 cm, 1.5 mm over the bar). Both runs
still move the tool 0.4-0.5 cm per step while closing, where the expert holds still.

The checkpoints below the first row of the first table were trained 3 steps on the recipe's dataset only to carry
their encoders and latent settings: the twin is the dynamics here, the model is never called.
A budget of 3 acts as 4: the goal advances only at a replan, every `n_action_steps` (2) steps.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

import lerobot_policy_feelworld  # noqa: F401  (registers the env and policies)
from lerobot_feelworld.cli_common import policy_overrides
from lerobot_feelworld.eval import oracle as O

PROTOCOL = O.Protocol().latent_knobs()  # what `twin_oracle --policy.cost=latent` runs


def pixel_tokens(grid: int, dim: int):
    """images (B, 3, H, W) in [0, 1] -> (B, grid^2, dim): RGB patches of 4 x (dim / 12) pixels of
    the view resized to 4*grid x (dim / 12)*grid (the encoder's token width, so that the goal
    buffers fit)."""
    if dim % 12:
        raise SystemExit(f"--pixel-tokens needs an encoder width divisible by 12, got {dim}")
    ph, pw = 4, dim // 12

    def forward(images):
        x = torch.nn.functional.interpolate(images.float(), size=(ph * grid, pw * grid), mode="area")
        b = x.shape[0]
        x = x.reshape(b, 3, grid, ph, grid, pw).permute(0, 2, 4, 1, 3, 5)
        return x.reshape(b, grid * grid, dim)

    return forward


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy-path", required=True)
    ap.add_argument("--task", default="chip")
    ap.add_argument("--seed", type=int, default=500000)
    ap.add_argument("--image-size", type=int, default=96)
    ap.add_argument("--episode-length", type=int, default=50)
    ap.add_argument("--out", required=True)
    ap.add_argument(
        "--pixel-tokens",
        type=int,
        default=0,
        help="replace the visual encoder by its input's pixels, this many x this many RGB patches per "
        "view (needs normalize_latents=false and the checkpoint's grid): does the protocol succeed "
        "with a pixel metric",
    )
    args, extra = ap.parse_known_args()
    torch.set_num_threads(1)
    from lerobot.configs.policies import PreTrainedConfig

    overrides = {**PROTOCOL, **policy_overrides(extra, PreTrainedConfig.from_pretrained(args.policy_path))}
    setup = O.latent_setup(args.policy_path, args.task, args.image_size, overrides)
    policy, pre, post, env = setup.policy, setup.pre, setup.post, setup.env
    if args.pixel_tokens:
        if policy.config.normalize_latents:
            raise SystemExit("--pixel-tokens needs a checkpoint with normalize_latents=false")
        policy.world.vision_encoder.forward = pixel_tokens(args.pixel_tokens, policy.world.vision_encoder.dim)
    cm = O.StateWeights(1.0, 1.0, 1.0)  # privileged state in cm, unweighted
    expert, _ = O.expert_states(env.sim, args.seed, weights=cm)
    rows, t0 = [], time.perf_counter()

    def on_step(step: int, info: dict) -> None:
        s = O.privileged(env.sim, cm).astype(np.float64)
        e = expert[min(step - 1, len(expert) - 1)].astype(np.float64)
        rows.append({
            "step": step, "tool": s[:3].round(2).tolist(), "expert_tool": e[:3].round(2).tolist(),
            "opening": round(float(s[3]), 2), "expert_opening": round(float(e[3]), 2),
            "object": s[4:7].round(2).tolist(), "tool_to_expert": round(float(np.linalg.norm(s[:3] - e[:3])), 2),
            "contact": bool(env.sim.contact()), "outcome": info["outcome"], "goal_index": policy.goal.index,
            "seconds": round(time.perf_counter() - t0, 1),
        })  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)

    O.run_latent_episode(policy, pre, post, env, args.seed, args.episode_length, on_step=on_step)
    with open(args.out, "w") as f:
        json.dump(
            {
                "policy_path": args.policy_path,
                "seed": args.seed,
                "overrides": overrides,
                "pixel_tokens": args.pixel_tokens,
                "steps": rows,
            },  # fmt: skip
            f,
            indent=1,
        )


if __name__ == "__main__":
    main()
