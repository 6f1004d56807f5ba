"""`feelworld-plan`: offline planning evaluation of a trained FeelWorld checkpoint.

Plans from a chosen dataset frame toward a goal frame and reports the CEM cost curves per
iteration (total and tactile, as in the paper's Fig. 6), the predicted contact gate over the
horizon, and the distance between the planned and the demonstrated actions. Writes
`plan.json` and `plan.png` into `--out`.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.cli_common import (
    add_dataset_args,
    add_policy_override_help,
    check_dataset_args,
    log_to_console,
    one_line_errors,
    policy_overrides,
)

logger = logging.getLogger(__name__)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="feelworld-plan", description=__doc__.split("\n\n")[0])
    p.add_argument("--policy-path", required=True, help="checkpoint folder (…/pretrained_model) or Hub id")
    add_dataset_args(p)
    p.add_argument("--episode", type=int, default=0)
    p.add_argument("--frame", type=int, default=None, help="frame to plan from (default: n_context - 1)")
    p.add_argument(
        "--goal-frame", type=int, default=-1, help="goal frame of the same episode (default: last)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, required=True, help="output folder for plan.json and plan.png")
    add_policy_override_help(p)
    args, args.policy_args = p.parse_known_args(argv)
    check_dataset_args(p, args)
    bad = [a for a in args.policy_args if not a.startswith("--policy.")]
    if bad:
        p.error(f"unrecognized arguments: {' '.join(bad)}")
    return args


def evaluate(args: argparse.Namespace) -> dict[str, Any]:
    from dataclasses import replace

    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy
    from lerobot_feelworld.video import video_backend

    policy = FeelWorldPolicy.from_pretrained(args.policy_path)
    overrides = policy_overrides(args.policy_args, policy.config)
    if overrides:
        policy.config = replace(policy.config, **overrides)
    policy.to(args.device).eval()
    cfg = policy.config
    c, h = cfg.n_context, cfg.cem_horizon
    repo_id = args.repo_id or Path(args.dataset_root).name
    meta_ds = LeRobotDataset(
        repo_id, root=args.dataset_root, episodes=[args.episode], video_backend=video_backend()
    )
    fps = meta_ds.fps
    n = meta_ds.num_frames
    has = set(meta_ds.meta.features)
    missing = [k for k in policy.camera_keys if k not in has]
    if missing and F.VISUAL_LATENT_KEY not in has:
        cams = sorted(F.camera_of(k) for k in has if k.startswith(F.IMAGE_PREFIX))
        raise ValueError(
            f"dataset {args.dataset_root or repo_id} has no camera {[F.camera_of(k) for k in missing]}, "
            f"which the checkpoint reads; the dataset has cameras {cams}"
        )
    missing = [k for k in policy.goal_keys if k.startswith(F.TACTILE_PREFIX) and k not in has]
    if missing:
        raise ValueError(
            f"dataset {args.dataset_root or repo_id} has no tactile feature {missing}, which the checkpoint "
            f"reads; the dataset has {sorted(k for k in has if k.startswith(F.TACTILE_PREFIX))}"
        )
    start = c - 1 if args.frame is None else args.frame
    if not 0 <= start < n:
        raise IndexError(f"--frame {start} is outside episode {args.episode} ({n} frames)")
    if not -n <= args.goal_frame < n:
        raise IndexError(f"--goal-frame {args.goal_frame} is outside episode {args.episode} ({n} frames)")
    goal = args.goal_frame % n
    obs_keys = [k for k in cfg.input_features if k.startswith(F.OBS_PREFIX)]
    delta = {k: [i / fps for i in range(-(c - 1), 1)] for k in obs_keys}
    delta[F.ACTION_KEY] = [i / fps for i in range(-(c - 1), h)]
    ds = LeRobotDataset(
        repo_id,
        root=args.dataset_root,
        episodes=[args.episode],
        delta_timestamps=delta,
        video_backend=video_backend(),
    )
    pre, _ = make_pre_post_processors(cfg, pretrained_path=str(args.policy_path))
    batch = pre(torch.utils.data.default_collate([ds[start]]))
    goal_item = meta_ds[goal]
    policy.set_goal({k: goal_item[k] for k in policy.goal_keys})
    with torch.no_grad():
        world = policy.world
        frames = world.encode(batch)
        actions = batch[F.ACTION_KEY]
        past, demo = actions[:, : c - 1], actions[:, c - 1 : c - 1 + h]
        demo_pad = batch.get(F.ACTION_KEY + F.PAD_SUFFIX)
        gen = torch.Generator(device=args.device).manual_seed(args.seed)
        last = past[:, -1] if past.shape[1] else None  # the demonstrated action before the frame
        result = policy.plan(frames, past, generator=gen, last_action=last)
        pred = world.imagine(world.prepare_context(frames, past), result.best)
    contact = torch.sigmoid(pred.contact_logit)[0].tolist() if pred.contact_logit is not None else None
    gate = [float(p >= cfg.gate_threshold) for p in contact] if contact is not None else None
    valid = (
        torch.ones(h, dtype=torch.bool) if demo_pad is None else ~demo_pad[0, c - 1 : c - 1 + h].bool().cpu()
    )
    diff = (result.best[0] - demo[0]).abs().cpu()[valid]
    report = {
        "policy_path": str(args.policy_path),
        "dataset": args.dataset_root or args.repo_id,
        "episode": args.episode,
        "frame": start,
        "goal_frame": goal,
        "planner_cost": cfg.planner_cost,
        "cem": {
            "samples": cfg.cem_samples,
            "horizon": h,
            "elites": cfg.cem_elites,
            "iterations": cfg.cem_iterations,
            "seed": args.seed,
        },
        "cost_per_iteration": {
            "best_so_far": [float(r["best_cost"][0]) for r in result.history],
            "iteration_best_total": [float(r["iteration_best_cost"][0]) for r in result.history],
            "iteration_best_tactile": [float(r["tactile"][0]) for r in result.history],
            "iteration_best_slip": [float(r["slip"][0]) for r in result.history],
            "iteration_best_gated_steps": [float(r["gate"][0]) for r in result.history],
        },
        "predicted_contact_over_horizon": contact,
        "gate_over_horizon": gate,
        "planned_actions_normalised": result.best[0].cpu().tolist(),
        "demonstrated_actions_normalised": demo[0].cpu().tolist(),
        "demonstrated_steps_compared": int(valid.sum()),
        "action_l1_planned_vs_demonstrated_normalised": float(diff.mean()) if diff.numel() else None,
    }
    return report


def plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    costs = report["cost_per_iteration"]
    it = list(range(1, len(costs["best_so_far"]) + 1))
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(it, costs["iteration_best_total"], "o-", label="iteration best")
    axes[0].plot(it, costs["best_so_far"], "k--", label="best so far")
    axes[0].set(title="total cost", xlabel="CEM iteration")
    axes[0].legend()
    axes[1].plot(it, costs["iteration_best_tactile"], "o-", color="tab:red")
    axes[1].set(title="tactile cost (gated)", xlabel="CEM iteration")
    if report["predicted_contact_over_horizon"] is not None:
        k = list(range(1, len(report["predicted_contact_over_horizon"]) + 1))
        axes[2].plot(k, report["predicted_contact_over_horizon"], "o-", label="predicted contact")
        axes[2].step(k, report["gate_over_horizon"], where="mid", color="gray", label="gate")
        axes[2].set_ylim(-0.05, 1.05)
        axes[2].legend()
    axes[2].set(title="contact gate over the horizon", xlabel="imagined step")
    dist = report["action_l1_planned_vs_demonstrated_normalised"]
    fig.suptitle(
        f"episode {report['episode']}: frame {report['frame']} -> goal {report['goal_frame']} "
        f"({report['planner_cost']}); mean |planned - demonstrated| = "
        + ("n/a" if dist is None else f"{dist:.3f}")
        + " (normalised units)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    log_to_console()
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    with one_line_errors("feelworld-plan: error", ValueError, KeyError, IndexError, FileNotFoundError):
        report = evaluate(args)
    (args.out / "plan.json").write_text(json.dumps(report, indent=2))
    plot(report, args.out / "plan.png")
    logger.info("Wrote %s and %s", args.out / "plan.json", args.out / "plan.png")


if __name__ == "__main__":
    main()
