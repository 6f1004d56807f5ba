"""`feelworld-ranking-probe`: does a checkpoint rank a planner's candidates as the world does?

At real states of twin episodes (the scripted expert run on each seed, its context fed to the
policy as `lerobot-eval` would), candidates are taken from every iteration of the policy's own
CEM (its search space, mu_0, sigma_0, N, K, I, toward its current goal; `--iterations first`:
as the first iteration draws them). Each is
scored twice: by the checkpoint (`policy.world`: imagine, then its own Eq. 15 cost) and by the
twin (the candidate rolled out in the twin, its true frames encoded by the checkpoint's own
frozen encoders, the same Eq. 15 with the true contact as the gate and the true slip). Reported
per state and overall: Spearman's rank correlation, the top-K overlap (chance K / N), how
often the model's gate agrees with true contact on the imagined steps, and the spread of the
model's predicted latents across the candidates over the twin's true spread (action
sensitivity: a model that ignores the actions predicts one future for all).

    python -m lerobot_feelworld.eval.ranking --policy-path CKPT --task chip --seeds 500000:500002 \\
        --steps 5,15,25,30 --candidates 56 --goal-schedule every:3 --out ranking.json

Seeds should be ones the checkpoint never saw in training. The goals are the planner's: the
expert's observations on each seed as `--goal-schedule` takes them (`--env.goal_from_expert`
with `--env.goal_schedule`), advanced as the planner advances them. The twin renders at the size
of the checkpoint's training frames (`training_image_hw`; refused where unknown).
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


class _RecordingWorld:
    """The policy's world model as the planner sees it, keeping every candidate it imagines."""

    def __init__(self, world):
        self.world = world
        self.plans: list[Tensor] = []

    def __getattr__(self, name):
        return getattr(self.world, name)

    def imagine(self, context, plan: Tensor):
        self.plans.append(plan.detach().clone())
        return self.world.imagine(context, plan)


def cem_candidates(policy, n: int, generator: torch.Generator) -> tuple[Tensor, Tensor, Tensor, np.ndarray]:
    """Candidates (1, n, H, A) from every iteration of the policy's own CEM (`latent_planner.plan`
    with its search space, mu_0, sigma_0, N, K and I, toward its current goal), n // I of each
    iteration's N drawn at random (the remainder to the first), and the context, past actions and
    the iteration of each candidate (n,). The first iteration's are what `draw_candidates` draws;
    the later ones are where the planner's elites lead, the candidates its choice is made among."""
    from lerobot_feelworld.planning import latent_planner

    context, past, last = policy.observed_context()
    space, mean, std, min_std = policy.search_space(context, last)
    settings = policy.planner_settings()
    world = _RecordingWorld(policy.world)
    latent_planner.plan(
        world, context, past, policy.goal.get(), settings,
        generator=generator, init_mean=mean, init_std=std, min_std=min_std, space=space,
    )  # fmt: skip
    i, big_n = settings.cem_iterations, settings.cem_samples
    seen = torch.cat(world.plans).view(i, big_n, *world.plans[0].shape[1:])  # (I, N, H, A), one context row
    counts = [n // i + (1 if it < n % i else 0) for it in range(i)]
    picked, iteration = [], []
    for it, k in enumerate(counts):
        k = min(k, big_n)
        picked.append(seen[it, torch.randperm(big_n, generator=generator)[:k]])
        iteration += [it] * k
    return torch.cat(picked)[None].clone(), context, past, np.asarray(iteration)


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
    policy,
    pre,
    env,
    cand: Tensor,
    context,
    past,
    settings,
    k: int,
    goal_state: Tensor | None = None,
    iteration: np.ndarray | None = None,
) -> dict:
    """One state's ranks. With `goal_state` (STATE_DIM,), the privileged state the goal shows,
    also the task progress of each candidate (the oracle's state cost toward it) against the
    true latent cost ("perfect model": can these latents rank at all?) and the model's. With
    `iteration` (N,), the CEM iteration each candidate came from, also the Spearman among the
    first and among the last iteration's candidates."""
    from lerobot_feelworld.eval.oracle import LatentTwinOracle

    world, goal = policy.world, policy.goal.get()
    pred = world.imagine(world.prepare_context(context, past), cand[0])
    model_cost, _ = world.cost(pred, 1, goal, settings)
    twin = LatentTwinOracle(world, env, pre, policy.action_mean, policy.action_std)
    truth_pred = twin.imagine(twin.prepare_context(context, past), cand[0])
    true_cost, true_parts = twin.cost(truth_pred, 1, goal, settings)
    m, t = model_cost[0].numpy(), true_cost[0].numpy()
    row = {"spearman": spearman(m, t), "top_k_overlap": top_k_overlap(m, t, k)}
    if iteration is not None:
        for name, it in (("first", iteration.min()), ("last", iteration.max())):
            sel = iteration == it
            row[f"spearman_{name}_iteration"] = spearman(m[sel], t[sel]) if sel.sum() >= 3 else float("nan")
    # Action sensitivity: do the model's predictions differ across candidates as much as the
    # twin's true frames do? A model that ignores the actions predicts one future for all.
    row["predicted_spread"] = candidate_spread(pred.visual)
    row["true_spread"] = candidate_spread(truth_pred.visual)
    row["spread_ratio"] = (
        row["predicted_spread"] / row["true_spread"] if row["true_spread"] > 0 else float("nan")
    )
    if goal_state is not None:
        p = privileged_progress(truth_pred, goal_state)
        row["true_vs_progress"] = spearman(t, p)
        row["model_vs_progress"] = spearman(m, p)
        # The visual term alone (D_v of Eq. 15): what the gated tactile and slip terms add or take.
        row["true_visual_vs_progress"] = spearman(true_parts["visual"][0].numpy(), p)
    row.update(before_contact_rows(policy, world, twin, pred, truth_pred, goal, settings, goal_state, m, t))
    if pred.contact_logit is not None:
        gate = torch.sigmoid(pred.contact_logit.float()) >= settings.gate_threshold
        truth = truth_pred.contact >= 0.5
        row["gate_agreement"] = float((gate == truth).float().mean())
        row["model_gate_on"] = float(gate.float().mean())
        row["true_contact"] = float(truth.float().mean())
    return row


def _rounded(row: dict) -> dict:
    """A probed state's row for the log: numbers to 3 decimals, nested entries alike."""
    return {k: _rounded(v) if isinstance(v, dict) else round(v, 3) for k, v in row.items()}


def privileged_progress(truth_pred, goal_state: Tensor) -> np.ndarray:
    """Each candidate's task progress toward the goal's privileged state (N,): the oracle's
    state cost of its true imagined states (lower is closer)."""
    progress, _ = planning_cost(
        truth_pred.privileged[None].unsqueeze(-2), goal_state.view(1, -1), mode="visual_only"
    )
    return progress[0].numpy()


def before_contact_rows(policy, world, twin, pred, truth_pred, goal, settings, goal_state, m, t) -> dict:
    """The contact-aware cost under each `tactile_before_contact` mode ("zero": Eq. 15; "free_pad"
    where the checkpoint measured an untouched pad): the model's Spearman against the true cost
    and, with `goal_state`, the true and the model's cost against task progress, as
    `before_contact_<mode>` entries; `m`, `t` are the costs already computed in `settings`' mode."""
    from dataclasses import replace

    from lerobot_feelworld.planning.costs import BEFORE_CONTACT

    if settings.planner_cost != "contact_aware":
        return {}
    progress = None if goal_state is None else privileged_progress(truth_pred, goal_state)
    out = {}
    saved = world.free_tactile
    try:
        for mode in BEFORE_CONTACT:
            if mode == "free_pad" and not float(policy.free_pad_frames):
                continue
            if mode == settings.tactile_before_contact:
                mc, tc = m, t
            else:
                world.free_tactile = policy.free_pad_tactile if mode == "free_pad" else saved
                other = replace(settings, tactile_before_contact=mode)
                mc = world.cost(pred, 1, goal, other)[0][0].numpy()
                tc = twin.cost(truth_pred, 1, goal, other)[0][0].numpy()
            entry = {"spearman": spearman(mc, tc)}
            if progress is not None:
                entry["true_vs_progress"] = spearman(tc, progress)
                entry["model_vs_progress"] = spearman(mc, progress)
            out[f"before_contact_{mode}"] = entry
    finally:
        world.free_tactile = saved
    return out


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
    goal_schedule: str = "final",
    goal_budget: int | None = None,
    iterations: str = "all",
) -> dict:
    """The probe at control steps `steps_at` of the scripted expert's episodes on `seeds`.

    The goal: with `goal_schedule` "final", the expert's last observation (the env's final goal);
    with "every:K", the planner's own subgoals: the expert's observations after K, 2K, ... steps
    and its last (`goals.schedule_frames`, as the env's `goal_schedule` and a dataset give them),
    set as the policy's goal schedule and advanced along the probed run as `predict_action_chunk`
    advances it (every `n_action_steps`, by the budget `goal_budget`, default the checkpoint's,
    and `goal_reach`); the goal of a probed state is the entry current there. `goal_ahead` K
    instead takes the expert's observation K steps after each probed state (clamped to its
    last), an approximation of the schedule's subgoal. Candidates come from every iteration of
    the policy's CEM (`iterations="all"`, `cem_candidates`) or its first (`"first"`,
    `draw_candidates`)."""
    from lerobot_feelworld.eval.oracle import expert_states, privileged
    from lerobot_feelworld.goals import parse_schedule, resolve_budget, schedule_frames
    from lerobot_feelworld.sim.env import GOAL_MAX_STEPS, ImetaY1SimEnv
    from lerobot_feelworld.sim.expert import Expert
    from lerobot_feelworld.sim.snapshot import TwinSnapshot

    kind, _ = parse_schedule(goal_schedule)
    if kind == "phases":
        raise ValueError("the ranking probe follows goal schedules 'final' and 'every:K', not 'phases'")
    if goal_ahead and kind != "final":
        raise ValueError(f"goal_ahead {goal_ahead} and goal_schedule {goal_schedule!r}: choose one")
    if iterations not in ("all", "first"):
        raise ValueError(f"iterations must be 'all' or 'first', got {iterations!r}")
    cfg = policy.config
    budget = resolve_budget(cfg.goal_budget if goal_budget is None else goal_budget, goal_schedule)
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
            # The expert's run on this seed (frame f: after f control steps), where a goal comes from it.
            run_to = GOAL_MAX_STEPS if kind == "every" else (max(steps_at) + goal_ahead if goal_ahead else 0)
            ahead = _expert_observations(env, pre, seed, run_to) if run_to else None
            frames = schedule_frames(goal_schedule, len(ahead)) if kind == "every" else None
            goal_state = None if ahead else torch.from_numpy(expert_states(env.sim, seed)[0][-1])
            obs, _ = env.reset(seed=seed)
            policy.reset()
            policy._goal_from_observation(env_batch(obs, pre))
            if frames is not None:
                policy.set_goal_schedule([ahead[f][0] for f in frames])
            expert = Expert(env.sim, None, np.random.default_rng(seed))
            for t in range(max(steps_at) + 1):
                policy.observe(env_batch(obs, pre))
                if frames is not None and t > 0 and t % cfg.n_action_steps == 0:
                    # A replan step: the schedule moves on as the planner's does (`predict_action_chunk`).
                    policy.advance_goal(cfg.n_action_steps, budget)
                where = {}
                if t in steps_at and ahead is not None:
                    if not np.array_equal(ahead[t][1], privileged(env.sim)):
                        raise RuntimeError(
                            f"seed {seed} step {t}: the probed run left the goal run's trajectory"
                        )
                    if frames is not None:
                        entry = policy.goal.index
                        goal_state = torch.from_numpy(ahead[frames[entry]][1])
                        where = {"goal_entry": entry, "goal_frame": frames[entry]}
                    else:
                        goal_obs, goal_priv = ahead[min(t + goal_ahead, len(ahead) - 1)]
                        policy.set_goal(goal_obs)
                        goal_state = torch.from_numpy(goal_priv)
                if t in steps_at:
                    if iterations == "all":
                        cand, context, past, it = cem_candidates(policy, n, generator)
                    else:
                        (cand, context, past), it = draw_candidates(policy, n, generator), None
                    TwinSnapshot.take(env.sim).restore(imag.sim)
                    row = probe_state(policy, pre, imag, cand, context, past, settings, k, goal_state, it)
                    rows.append({"seed": seed, "step": t, **where, **row})
                    logger.info("seed %d step %d: %s", seed, t, _rounded(row))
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

    def mean_of(values):
        vals = [v for v in values if np.isfinite(v)]
        return (
            {"mean": float(np.mean(vals)), "min": float(np.min(vals)), "max": float(np.max(vals))}
            if vals
            else None
        )

    def mean(key):
        return mean_of([r[key] for r in rows if key in r])

    return {
        "task": task,
        "states": len(rows),
        "candidates": n,
        "top_k": k,
        "chance_top_k_overlap": k / n,
        # What the candidates and goals were: the planner's own, or the older probe's approximations.
        "iterations": iterations,
        "cem": {
            "samples": settings.cem_samples,
            "iterations": settings.cem_iterations,
            "elites": settings.cem_elites,
        },
        "goal": {
            "schedule": goal_schedule,
            "budget": budget if kind == "every" else None,
            "goal_ahead": goal_ahead,
        },
        "image_hw": list(image_hw),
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
                "spearman_first_iteration",
                "spearman_last_iteration",
            )
        },
        # The contact-aware cost under each tactile_before_contact mode (`before_contact_rows`).
        "before_contact": {
            name[len("before_contact_") :]: {
                key: mean_of([r[name][key] for r in rows if name in r and key in r[name]])
                for key in ("spearman", "true_vs_progress", "model_vs_progress")
            }
            for name in sorted({k for r in rows for k in r if k.startswith("before_contact_")})
        },
        "per_state": rows,
    }


def _frame_hw(feature: dict, where: str) -> tuple[int, int]:
    """(H, W) of a LeRobot image / video feature ({"shape", "names"})."""
    shape, names = list(feature["shape"]), feature.get("names")
    if isinstance(names, list) and "height" in names and "width" in names:
        return int(shape[names.index("height")]), int(shape[names.index("width")])
    if len(shape) == 3:  # (3, H, W) or (H, W, 3)
        return (int(shape[1]), int(shape[2])) if shape[0] == 3 else (int(shape[0]), int(shape[1]))
    raise ValueError(f"{where}: cannot read (H, W) from shape {shape}")


def training_image_hw(policy, policy_path: str | Path) -> tuple[tuple[int, int], str]:
    """The frame size the checkpoint's training frames had, and where it was read: its camera
    input feature when it trained on frames; for a checkpoint trained on a latent cache, the
    frames of the dataset the cache was made from (its `train_config.json` -> the cache's
    provenance `source.root` -> that dataset's `meta/info.json`). The twin must render at this
    size: frames rendered smaller and resized by the encoder are not what it was trained on.
    Unknown is refused, naming what is missing."""
    from lerobot_feelworld import latent_cache
    from lerobot_feelworld.goals import training_dataset

    key = policy.camera_keys[0]
    if key in policy.config.input_features:
        return tuple(int(x) for x in policy.config.input_features[key].shape[-2:]), f"the checkpoint's {key}"
    why = (
        f"checkpoint {policy_path} reads no frames of {key} (trained on a latent cache) and the size its "
        "training frames had is unknown"
    )
    try:
        source = training_dataset(policy_path)
    except (FileNotFoundError, ValueError) as e:
        raise ValueError(f"{why}: {e}") from None
    if source.root is None:
        raise ValueError(
            f"{why}: its training dataset {source.repo_id} has no local root to read the cache's provenance"
        )
    try:
        made_from = (latent_cache.read_info(source.root).get("source") or {}).get("root")
    except FileNotFoundError as e:
        raise ValueError(f"{why}: {e}") from None
    if not made_from:
        raise ValueError(f"{why}: {latent_cache.info_path(source.root)} names no source dataset root")
    info = Path(made_from) / "meta" / "info.json"
    if not info.is_file():
        raise ValueError(f"{why}: the cache was made from {made_from}, whose {info} is not on this machine")
    feature = json.loads(info.read_text()).get("features", {}).get(key)
    if feature is None:
        raise ValueError(f"{why}: {info} has no feature {key}")
    return _frame_hw(
        feature, str(info)
    ), f"{key} of {made_from}, the dataset latent cache {source.root} was made from"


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
        "--goal-schedule",
        default=None,
        help="the planner's goal schedule, final or every:K (the expert's observations after K, 2K, ... steps, "
        "advanced as the planner advances it); default: the checkpoint's goal_schedule",
    )
    ap.add_argument(
        "--goal-budget", type=int, default=None, help="control steps per entry (default: the checkpoint's)"
    )
    ap.add_argument(
        "--goal-ahead",
        type=int,
        default=None,
        help="instead of a schedule: the expert's observation this many steps after each probed state",
    )
    ap.add_argument(
        "--iterations",
        choices=("all", "first"),
        default="all",
        help="candidates from every iteration of the policy's CEM (default) or as its first draws them",
    )
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    with one_line_errors("feelworld-ranking-probe: error", ValueError, KeyError, FileNotFoundError):
        policy = FeelWorldPolicy.from_pretrained(args.policy_path).eval()
        pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(args.policy_path))
        cams = [F.camera_of(k) for k in policy.camera_keys]
        hw, hw_source = training_image_hw(policy, args.policy_path)
        logger.info("rendering at %dx%d px: %s", *hw, hw_source)
        schedule = args.goal_schedule or ("final" if args.goal_ahead else policy.config.goal_schedule)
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
            schedule,
            args.goal_budget,
            args.iterations,
        )
    report = {
        "policy_path": str(args.policy_path),
        "goal_ahead": args.goal_ahead,
        "image_hw_source": hw_source,
        **report,
    }  # feelworld-eval --gates checks it
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    logger.info("ranking probe: %s", json.dumps(report["overall"]))


if __name__ == "__main__":
    main()
