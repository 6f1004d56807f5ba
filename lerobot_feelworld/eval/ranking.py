"""`feelworld-ranking-probe`: does a checkpoint rank a planner's candidates as the world does?

At real states of twin episodes (the scripted expert run on each seed, its context fed to the
policy as `lerobot-eval` would), candidates are drawn as the CEM's first iteration draws them
(the policy's initial mean and sigma_0, clipped to its bounds and per-step limit). Each is
scored twice: by the checkpoint (`policy.world`: imagine, then its own Eq. 15 cost) and by the
twin (the candidate rolled out in the twin, its true frames encoded by the checkpoint's own
frozen encoders, the same Eq. 15 with the true contact as the gate and the true slip). Reported
per state and overall: Spearman's rank correlation, the top-K overlap (chance K / N), and how
often the model's gate agrees with true contact on the imagined steps.

    python -m lerobot_feelworld.eval.ranking --policy-path CKPT --task chip --seeds 500000:500002 \\
        --steps 5,15,25,30 --candidates 56 --out ranking.json

Seeds should be ones the checkpoint never saw in training. The goal of each episode is the
expert's final observation on its seed (`--env.goal_from_expert`'s goal).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from lerobot_feelworld import features as F
from lerobot_feelworld.cli_common import log_to_console, one_line_errors
from lerobot_feelworld.eval.oracle import env_batch
from lerobot_feelworld.planning.costs import planning_cost

logger = logging.getLogger(__name__)


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation (average ranks for ties)."""
    from scipy.stats import spearmanr

    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)


def top_k_overlap(a: np.ndarray, b: np.ndarray, k: int) -> float:
    """|lowest k of a & lowest k of b| / k."""
    return len(set(np.argsort(a, kind="stable")[:k]) & set(np.argsort(b, kind="stable")[:k])) / k


def candidate_spread(visual: Tensor) -> float:
    """How far apart candidates' visual latents are: the std across candidates (N, H, S, D) ->
    over the N axis, averaged over steps, tokens and channels."""
    return float(visual.float().std(dim=0, unbiased=False).mean())


def draw_candidates(policy, n: int, generator: torch.Generator) -> tuple[Tensor, Tensor, Tensor]:
    """Candidates (1, n, H, A) as the CEM's first iteration draws them, and the context: in the
    policy's own action space (`policy.search_space`: tool or joint, its mu_0, sigma_0, bounds
    and per-step limit), as commands."""
    context, past, last = policy.observed_context()
    space, mean, std, _ = policy.search_space(context, last)
    noise = torch.randn(1, n, *mean.shape[1:], generator=generator)
    std = torch.as_tensor(std, dtype=mean.dtype)
    cand = space.to_command(space.clip(mean.unsqueeze(1) + std * noise))
    return cand, context, past


@torch.no_grad()
def probe_state(
    policy, pre, env, cand: Tensor, context, past, settings, k: int, goal_state: Tensor | None = None
) -> dict:
    """One state's ranks. With `goal_state` (STATE_DIM,), the privileged state the goal shows,
    also the task progress of each candidate (the oracle's state cost toward it) against the
    true latent cost ("perfect model": can these latents rank at all?) and the model's."""
    from lerobot_feelworld.eval.oracle import LatentTwinOracle

    world, goal = policy.world, policy.goal.get()
    pred = world.imagine(world.prepare_context(context, past), cand[0])
    model_cost, _ = world.cost(pred, 1, goal, settings)
    twin = LatentTwinOracle(world, env, pre, policy.action_mean, policy.action_std)
    truth_pred = twin.imagine(twin.prepare_context(context, past), cand[0])
    true_cost, true_parts = twin.cost(truth_pred, 1, goal, settings)
    m, t = model_cost[0].numpy(), true_cost[0].numpy()
    row = {"spearman": spearman(m, t), "top_k_overlap": top_k_overlap(m, t, k)}
    # Action sensitivity: do the model's predictions differ across candidates as much as the
    # twin's true frames do? A model that ignores the actions predicts one future for all.
    row["predicted_spread"] = candidate_spread(pred.visual)
    row["true_spread"] = candidate_spread(truth_pred.visual)
    row["spread_ratio"] = (
        row["predicted_spread"] / row["true_spread"] if row["true_spread"] > 0 else float("nan")
    )
    if goal_state is not None:
        progress, _ = planning_cost(
            truth_pred.privileged[None].unsqueeze(-2), goal_state.view(1, -1), mode="visual_only"
        )
        p = progress[0].numpy()
        row["true_vs_progress"] = spearman(t, p)
        row["model_vs_progress"] = spearman(m, p)
        # The visual term alone (D_v of Eq. 15): what the gated tactile and slip terms add or take.
        row["true_visual_vs_progress"] = spearman(true_parts["visual"][0].numpy(), p)
    if pred.contact_logit is not None:
        gate = torch.sigmoid(pred.contact_logit.float()) >= settings.gate_threshold
        truth = truth_pred.contact >= 0.5
        row["gate_agreement"] = float((gate == truth).float().mean())
        row["model_gate_on"] = float(gate.float().mean())
        row["true_contact"] = float(truth.float().mean())
    return row


def _expert_observations(env, pre, seed: int, steps: int) -> list[tuple[dict, np.ndarray]]:
    """The scripted expert's pre-processed observation and privileged state at control steps
    0..`steps` on `seed` (fewer where it ends earlier)."""
    from lerobot_feelworld.eval.oracle import privileged
    from lerobot_feelworld.sim.expert import Expert

    obs, _ = env.reset(seed=seed)
    expert = Expert(env.sim, None, np.random.default_rng(seed))
    out = []
    for _ in range(steps + 1):
        batch = env_batch(obs, pre)
        out.append(
            ({k: v for k, v in batch.items() if not k.startswith("observation.goal_")}, privileged(env.sim))
        )
        obs, _, terminated, _, _ = env.step(expert.act())
        if terminated:
            break
    return out


def run(
    policy,
    pre,
    task: str,
    seeds: list[int],
    steps_at: list[int],
    n: int,
    k: int,
    image_hw,
    cameras,
    taxels=(16, 16),
    goal_ahead: int | None = None,
) -> dict:
    """The probe at control steps `steps_at` of the scripted expert's episodes on `seeds`. The goal
    is the expert's last observation (the env's final goal), or with `goal_ahead` K the expert's
    observation K steps after each probed state (clamped to its last): the near subgoal a goal
    schedule gives the planner (`every:K`), reachable within one plan."""
    from lerobot_feelworld.eval.oracle import expert_states, privileged
    from lerobot_feelworld.sim.env import ImetaY1SimEnv
    from lerobot_feelworld.sim.expert import Expert
    from lerobot_feelworld.sim.snapshot import TwinSnapshot

    env = ImetaY1SimEnv(
        task, image_height=image_hw[0], image_width=image_hw[1], cameras=tuple(cameras), taxels=tuple(taxels),
        goal_from_expert=True,
    )  # fmt: skip
    # The candidates are imagined in a second twin set to the probed state, so that the episode
    # probed runs on untouched (a restore refreshes MuJoCo's derived quantities, which the expert
    # reads: a run restored in place was seen to drift from the same run unprobed).
    imag = ImetaY1SimEnv(
        task, image_height=image_hw[0], image_width=image_hw[1], cameras=tuple(cameras), taxels=tuple(taxels),
    )  # fmt: skip
    settings = policy.planner_settings()
    generator = torch.Generator().manual_seed(0)
    rows = []
    try:
        for seed in seeds:
            # The goal's privileged state: the scripted expert's last on this seed (the env's goal),
            # or with goal_ahead its state K steps after each probed one (set below).
            ahead = _expert_observations(env, pre, seed, max(steps_at) + goal_ahead) if goal_ahead else None
            goal_state = None if ahead else torch.from_numpy(expert_states(env.sim, seed)[0][-1])
            obs, _ = env.reset(seed=seed)
            policy.reset()
            policy._goal_from_observation(env_batch(obs, pre))
            expert = Expert(env.sim, None, np.random.default_rng(seed))
            for t in range(max(steps_at) + 1):
                policy.observe(env_batch(obs, pre))
                if t in steps_at and ahead is not None:
                    goal_obs, goal_priv = ahead[min(t + goal_ahead, len(ahead) - 1)]
                    if not np.array_equal(ahead[t][1], privileged(env.sim)):
                        raise RuntimeError(
                            f"seed {seed} step {t}: the probed run left the goal run's trajectory"
                        )
                    policy.set_goal(goal_obs)
                    goal_state = torch.from_numpy(goal_priv)
                if t in steps_at:
                    cand, context, past = draw_candidates(policy, n, generator)
                    TwinSnapshot.take(env.sim).restore(imag.sim)
                    row = probe_state(policy, pre, imag, cand, context, past, settings, k, goal_state)
                    rows.append({"seed": seed, "step": t, **row})
                    logger.info("seed %d step %d: %s", seed, t, {a: round(b, 3) for a, b in row.items()})
                action = expert.act()
                policy.record_action(
                    (torch.as_tensor(action, dtype=torch.float32)[None] - policy.action_mean)
                    / policy.action_std
                )
                obs, _, terminated, _, _ = env.step(action)
                if terminated:
                    break
    finally:
        env.close()
        imag.close()

    def mean(key):
        vals = [r[key] for r in rows if key in r and np.isfinite(r[key])]
        return (
            {"mean": float(np.mean(vals)), "min": float(np.min(vals)), "max": float(np.max(vals))}
            if vals
            else None
        )

    return {
        "task": task,
        "states": len(rows),
        "candidates": n,
        "top_k": k,
        "chance_top_k_overlap": k / n,
        "overall": {
            key: mean(key)
            for key in (
                "spearman",
                "top_k_overlap",
                "gate_agreement",
                "model_gate_on",
                "true_contact",
                "true_vs_progress",
                "true_visual_vs_progress",
                "model_vs_progress",
                "predicted_spread",
                "true_spread",
                "spread_ratio",
            )
        },
        "per_state": rows,
    }


def main(argv: list[str] | None = None) -> None:
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    log_to_console()
    logging.getLogger("lerobot_feelworld.sim.safety").setLevel(logging.WARNING)
    ap = argparse.ArgumentParser(prog="feelworld-ranking-probe", description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy-path", required=True)
    ap.add_argument("--task", required=True, choices=("chip", "fruit", "usb"))
    ap.add_argument("--seeds", default="500000:500002", help="A:B (range) or a,b,c")
    ap.add_argument("--steps", default="5,15,25,30", help="control steps of each episode to probe at")
    ap.add_argument("--candidates", type=int, default=56)
    ap.add_argument("--top-k", type=int, default=8)
    ap.add_argument("--taxels", default="16x16", help="the twin's tactile grid (the checkpoint's N points)")
    ap.add_argument(
        "--goal-ahead",
        type=int,
        default=None,
        help="the goal: the expert's observation this many steps after each probed state (default: its last)",
    )
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    with one_line_errors("feelworld-ranking-probe: error", ValueError, KeyError, FileNotFoundError):
        policy = FeelWorldPolicy.from_pretrained(args.policy_path).eval()
        pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(args.policy_path))
        cams = [F.camera_of(k) for k in policy.camera_keys]
        hw = (
            tuple(policy.config.input_features[policy.camera_keys[0]].shape[-2:])
            if policy.camera_keys[0] in policy.config.input_features
            else (policy.config.sizes.image_size,) * 2
        )
        a, _, b = args.seeds.partition(":")
        seeds = list(range(int(a), int(b))) if b else [int(x) for x in args.seeds.split(",")]
        taxels = tuple(int(x) for x in args.taxels.split("x"))
        steps = [int(s) for s in args.steps.split(",")]
        report = run(
            policy,
            pre,
            args.task,
            seeds,
            steps,
            args.candidates,
            args.top_k,
            hw,
            cams,
            taxels,
            args.goal_ahead,
        )
    report = {
        "policy_path": str(args.policy_path),
        "goal_ahead": args.goal_ahead,
        **report,
    }  # feelworld-eval --gates checks it
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    logger.info("ranking probe: %s", json.dumps(report["overall"]))


if __name__ == "__main__":
    main()
