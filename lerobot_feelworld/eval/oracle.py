"""`feelworld-oracle`: the twin itself as the world model, to measure the planning protocol.

A perfect model of the twin is the twin: `TwinOracle` has the verbs of `world.WorldModel`
(`prepare_context`, `imagine`, `cost`, `chunk`), so the project's own planner
(`planning.latent_planner.plan`: the same `cem`, bounds, per-step limit, sampling and return
choices) plans through it unchanged. `prepare_context` snapshots the full physics state;
`imagine` restores it for every candidate and steps the twin through the candidate's actions,
recording the privileged state the cost reads; the real episode is untouched.

The cost is the `state` cost: the privileged state s = (tool point, gripper opening, object
position, each in cm, and the tool's orientation), compared with the goal entry's by the planner's own visual-only Eq. 15
(mean absolute distance, summed over the horizon). The goal schedule is the scripted expert's
states on the episode's own seed, through the policy's own `GoalStore` (every K-th control
step, a budget per entry, the last entry holds).

    python -m lerobot_feelworld.eval.oracle --task chip --seeds 500000:500010 \
        --policy.goal_schedule=every:3 --policy.goal_budget=4 --policy.cem_init_std=0.3 --out oracle_chip.json

The protocol's knobs take the policy config's names (`--policy.<field>=<value>`, see `Protocol`).

`--cost latent --policy-path CKPT`: the checkpoint's own planner with the twin as its dynamics in
its latent space (`LatentTwinOracle`: each candidate rendered and encoded by the checkpoint's
frozen encoders), costed by its Eq. 15 in the protocol's mode (`Protocol.planner_cost`); the
`twin_oracle` policy type runs both costs under `lerobot-eval`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from lerobot_feelworld import features as F
from lerobot_feelworld.cli_common import (
    add_policy_override_help,
    log_to_console,
    one_line_errors,
    policy_overrides,
)
from lerobot_feelworld.eval.protocol import ALIGN_MM, GOAL_PACE, TOOL_SCALES, Protocol, StateWeights
from lerobot_feelworld.goals import GoalStore, parse_schedule, resolve_budget, schedule_frames
from lerobot_feelworld.planning import action_space
from lerobot_feelworld.planning.costs import planning_cost
from lerobot_feelworld.planning.latent_planner import PlannerSettings, plan
from lerobot_feelworld.sim.snapshot import TwinSnapshot
from lerobot_feelworld.world import Goal
from lerobot_feelworld.world_model.model import Frames

logger = logging.getLogger(__name__)

# tool point (3), gripper opening (1), object position (3) in cm, and the tool's x and z axes (6),
# weighted (`StateWeights`): 1 cm of the tool point weighs 3, of the opening 10, of the object 1,
# 0.1 rad of tilt or yaw 0.3. Measured on chip (N48 K8 I4 H4, every:3, budget 4, reach 0.25):
# with weights 3 / 3 / 3 the opening lagged the expert's closing by 1-2 cm for several replans
# (the arm's noise in the tool and orientation terms picks the elites; the gripper dimension
# drifts; see the project notes); opening 10 succeeded on the five seeds where 3 had failed.
STATE_DIM = 13
TERMINAL = ("success", "broken", "bruised", "jammed")
# Outcomes a candidate must not reach: the state cost cannot see them (a jammed plug sits where an
# inserting one would), so each imagined step spent in one costs `FAILURE_COST` on top.
FAILURES = ("broken", "bruised", "jammed", "dropped")
FAILURE_COST = 100.0
DEFAULT_WEIGHTS = StateWeights()  # the measured weights (`StateWeights`'s defaults)


def privileged(sim, w: StateWeights = DEFAULT_WEIGHTS) -> np.ndarray:
    """s = (tool point, gripper opening, object position, the tool's orientation), weighted (13,)."""
    tcp, rot = sim.tcp()
    opening_cm = 0.1 * w.opening * float(sim.state()[-1])
    obj = sim.task.object_pos(sim.data)
    axes = w.orientation * np.concatenate([rot[:, 0], rot[:, 2]])
    return np.concatenate([100.0 * w.tool * tcp, [opening_cm], 100.0 * np.asarray(obj), axes]).astype(
        np.float32
    )


@dataclass
class OraclePrediction:
    visual: Tensor  # (N, H, 1, STATE_DIM): the privileged state after each imagined step
    failed: Tensor | None = None  # (N, H): 1 where the twin's outcome is one of `FAILURES`
    contact_logit: None = None
    slip_logit: None = None
    tactile: None = None


class TwinOracle:
    """The twin as a world model with the planner's verbs (see the module notes).

    Plans arrive in normalised action units, as the policy's planner works: `action_mean` and
    `action_std` (A,) map them back to the twin's (joint rad, gripper mm); None is the identity."""

    sensors: list[str] = []

    def __init__(
        self,
        sim,
        action_mean: Tensor | None = None,
        action_std: Tensor | None = None,
        weights: StateWeights = DEFAULT_WEIGHTS,
    ):
        self.sim = sim
        self.weights = weights
        self.action_mean = torch.zeros(7) if action_mean is None else action_mean.float()
        self.action_std = torch.ones(7) if action_std is None else action_std.float()
        self.n_imagined = 0  # control steps imagined (for the timing report)

    def to_twin(self, plan: Tensor) -> Tensor:
        """Normalised actions (..., A) in the twin's units."""
        return plan * self.action_std.to(plan.dtype) + self.action_mean.to(plan.dtype)

    def to_normalised(self, action: Tensor) -> Tensor:
        return (action - self.action_mean.to(action.dtype)) / self.action_std.to(action.dtype)

    def prepare_context(self, context: Frames, past_actions: Tensor) -> TwinSnapshot:
        return TwinSnapshot.take(self.sim)

    def imagine(self, snapshot: TwinSnapshot, plan: Tensor) -> OraclePrediction:
        actions = self.to_twin(plan.detach().cpu()).double().numpy()
        out = np.empty((actions.shape[0], actions.shape[1], 1, STATE_DIM), np.float32)
        failed = np.zeros(actions.shape[:2], np.float32)
        for i, seq in enumerate(actions):
            snapshot.restore(self.sim)
            for k, action in enumerate(seq):
                self.sim.step(action)
                out[i, k, 0] = privileged(self.sim, self.weights)
                failed[i, k] = self.sim.outcome() in FAILURES
        self.n_imagined += actions.shape[0] * actions.shape[1]
        snapshot.restore(self.sim)
        return OraclePrediction(visual=torch.from_numpy(out), failed=torch.from_numpy(failed))

    def imagine_reference(self, context: Frames, past_actions: Tensor, plan: Tensor) -> OraclePrediction:
        return self.imagine(self.prepare_context(context, past_actions), plan)

    def cost(
        self, pred: OraclePrediction, rows: int, goal: Goal, settings
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """The planner's own Eq. 15 in its visual-only form on the privileged state, plus
        `FAILURE_COST` for every imagined step spent broken, bruised, jammed or dropped."""
        visual = pred.visual.view(rows, -1, *pred.visual.shape[1:])
        total, parts = planning_cost(visual, goal.visual, mode="visual_only")
        if pred.failed is not None:
            failure = FAILURE_COST * pred.failed.view(rows, -1, pred.failed.shape[-1]).sum(-1)
            total, parts = total + failure, {**parts, "failure": failure}
        return total, parts

    def chunk(self, samples: int, device_type: str) -> int:
        return samples


def env_batch(obs: dict, pre) -> dict[str, Tensor]:
    """One env observation -> the policy's pre-processed batch of one (as `lerobot-eval`)."""
    from lerobot.envs.utils import preprocess_observation

    batched = {
        k: (np.asarray(v)[None] if not isinstance(v, dict) else {c: x[None] for c, x in v.items()})
        for k, v in obs.items()
    }
    return pre(preprocess_observation(batched))


@dataclass
class LatentPrediction:
    """What the twin shows for each candidate, in a checkpoint's latent space: visual latents
    (N, H, S, D), tactile latents (N, H, M, d) or None, true contact and slip (N, H) in {0, 1},
    and the privileged state after each step (N, H, STATE_DIM; `privileged`, default weights)."""

    visual: Tensor
    tactile: Tensor | None
    contact: Tensor
    slip: Tensor
    privileged: Tensor | None = None


class LatentTwinOracle:
    """The twin as the dynamics of a checkpoint's latent space: each candidate (normalised actions)
    is stepped in the env's twin from a snapshot, its true observations rendered and encoded by the
    checkpoint's own frozen encoders (`world.encode`, the pre-processor `pre` first, as the policy
    sees them), and costed by the checkpoint's Eq. 15 with the true contact as the gate and the
    true slip. A perfect model of the twin in those latents: set as `policy.planning_world`, the
    policy's own planner (goal schedule, bounds, sampling) plans through it."""

    def __init__(self, world, env, pre, action_mean: Tensor, action_std: Tensor):
        self.world, self.env, self.pre = world, env, pre
        self.action_mean, self.action_std = action_mean.float(), action_std.float()
        self.n_imagined = 0

    def prepare_context(self, context: Frames, past_actions: Tensor) -> TwinSnapshot:
        return TwinSnapshot.take(self.env.sim)

    @torch.no_grad()
    def imagine(self, snapshot: TwinSnapshot, plan: Tensor) -> LatentPrediction:
        sim = self.env.sim
        actions = plan.detach().cpu().float() * self.action_std + self.action_mean  # dataset units
        visual, tactile, contact, slip, states = [], [], [], [], []
        for seq in actions:
            snapshot.restore(sim)
            frames = []
            for action in seq:
                sim.step(action.double().numpy())
                states.append(privileged(sim))
                frames.append(env_batch(self.env._observation(), self.pre))
            batch = {
                k: torch.cat([f[k] for f in frames]).unsqueeze(0)
                for k in frames[0]
                if isinstance(frames[0][k], Tensor)
            }
            enc = self.world.encode(batch)
            visual.append(enc.visual[0])
            tactile.append(None if enc.tactile is None else enc.tactile[0])
            contact.append(batch[F.CONTACT_KEY].reshape(-1).float())
            slip.append(
                batch[F.SLIP_KEY].reshape(-1).float() if F.SLIP_KEY in batch else torch.zeros(len(seq))
            )
        snapshot.restore(sim)
        self.n_imagined += actions.shape[0] * actions.shape[1]
        return LatentPrediction(
            visual=torch.stack(visual),
            tactile=None if tactile[0] is None else torch.stack(tactile),
            contact=torch.stack(contact),
            slip=torch.stack(slip),
            privileged=torch.from_numpy(np.stack(states)).view(actions.shape[0], actions.shape[1], STATE_DIM),
        )

    def imagine_reference(self, context: Frames, past_actions: Tensor, plan: Tensor) -> LatentPrediction:
        return self.imagine(self.prepare_context(context, past_actions), plan)

    def cost(
        self, pred: LatentPrediction, rows: int, goal: Goal, settings
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """The checkpoint's Eq. 15 on the true latents, gated by the true contact."""

        def view(x):
            return None if x is None else x.view(rows, -1, *x.shape[1:])

        return planning_cost(
            view(pred.visual), goal.visual, mode=settings.planner_cost, tactile=view(pred.tactile),
            goal_tactile=goal.tactile, contact_prob=view(pred.contact), slip_prob=view(pred.slip),
            w_tactile=settings.w_tactile, w_slip=settings.w_slip, threshold=settings.gate_threshold,
            before_contact=settings.tactile_before_contact, free_tactile=self.world.free_tactile,
        )  # fmt: skip

    def chunk(self, samples: int, device_type: str) -> int:
        return samples


def run_latent_episode(
    policy, pre, post, env, seed: int, episode_length: int = 50, on_step: Callable | None = None
) -> dict:
    """One closed-loop episode of `policy`'s own planner with the twin as its dynamics in the
    checkpoint's latent space (`LatentTwinOracle`): the policy encodes the env's observations and
    its goal (the env's `goal_from_expert` schedule) and plans as under `lerobot-eval`.
    `on_step(step, info)`, where given, is called after each executed control step (1-based)."""
    obs, _ = env.reset(seed=seed)
    policy.reset()
    oracle = LatentTwinOracle(policy.world, env, pre, policy.action_mean, policy.action_std)
    policy.planning_world = oracle
    t0, outcome, steps, actions = time.perf_counter(), "running", 0, []
    try:
        for step in range(episode_length):
            action = post(policy.select_action(env_batch(obs, pre))).reshape(-1).double().numpy()
            actions.append(action)
            obs, _, terminated, _, info = env.step(action)
            steps, outcome = step + 1, info["outcome"]
            if on_step is not None:
                on_step(steps, info)
            if terminated:
                break
    finally:
        policy.planning_world = None
    return {
        "seed": seed,
        "outcome": outcome,
        "steps": steps,
        "imagined_steps": oracle.n_imagined,
        "seconds": time.perf_counter() - t0,
        "peak_grip_n": float(env.sim.task.events.get("peak_grip_n", 0.0)),
        "actions": [a.tolist() for a in actions],
    }


def expert_run(
    sim, seed: int, max_steps: int = 80, weights: StateWeights = DEFAULT_WEIGHTS
) -> tuple[list[np.ndarray], list[np.ndarray], str]:
    """The privileged state after each control step of the scripted expert on `seed`, its actions
    and its outcome."""
    from lerobot_feelworld.sim.expert import Expert

    sim.reset(seed)
    expert = Expert(sim, None, np.random.default_rng(seed))
    states, actions = [], []
    for _ in range(max_steps):
        actions.append(np.asarray(expert.act(), dtype=np.float64))
        sim.step(actions[-1])
        states.append(privileged(sim, weights))
        if sim.outcome() in TERMINAL:
            break
    return states, actions, sim.outcome()


def expert_states(
    sim, seed: int, max_steps: int = 80, weights: StateWeights = DEFAULT_WEIGHTS
) -> tuple[list[np.ndarray], str]:
    """The privileged state after each control step of the scripted expert on `seed`."""
    states, _, outcome = expert_run(sim, seed, max_steps, weights)
    return states, outcome


def expert_step_scale(sim, seeds: list[int]) -> action_space.ToolStepScale:
    """The tool space's unit from the scripted expert's actions on `seeds`: what a dataset of its
    demonstrations gives the policy as `tool_step_scale` (`step_stats.tool_step_scale`)."""
    from lerobot_feelworld.step_stats import tool_step_scale

    return tool_step_scale([np.stack(expert_run(sim, s)[1]) for s in seeds])


def action_stats(sim, seeds: list[int]) -> tuple[Tensor, Tensor]:
    """Per-dimension mean and std (A,) of the scripted expert's actions on `seeds`: what a
    dataset of its demonstrations gives the policy as `action` statistics (std floored at 1e-8,
    as the policy floors it)."""
    acts = np.concatenate([np.stack(expert_run(sim, s)[1]) for s in seeds])
    mean, std = torch.from_numpy(acts.mean(0)).float(), torch.from_numpy(acts.std(0)).float()
    return mean, std.clamp(min=1e-8)


class OraclePlanner:
    """The receding-horizon loop of the oracle on one episode of `sim`: the goal schedule from the
    scripted expert's run on the episode's `seed`, then one CEM plan through `TwinOracle` every
    `n_action_steps` control steps. Building it runs the expert on `sim` and resets `sim` to the
    episode's start. `act()` gives the next action (twin units) from the twin's state as it is
    now. `feelworld-oracle` and the `twin_oracle` policy both drive it."""

    def __init__(
        self,
        sim,
        seed: int,
        p: Protocol,
        stats: tuple[Tensor, Tensor] | None = None,
        weights: StateWeights = DEFAULT_WEIGHTS,
        scale: action_space.ToolStepScale | None = None,
    ):
        self.sim, self.p, self.weights = sim, p, weights
        self.scale = scale if scale is not None else action_space.ToolStepScale()
        self.kind = action_space.resolve_kind(p.planner_action_space, 7)
        self.expert_states, self.expert_outcome = expert_states(sim, seed, weights=weights)
        sim.reset(seed)  # after the expert's private run: the episode's start
        # Frame f of the expert's run is its state after f control steps (frame 0: the start), as a
        # dataset's frames and the env's `goal_from_expert` schedule index them.
        self.expert_frames = [privileged(sim, weights), *self.expert_states]
        self.frames = schedule_frames(p.goal_schedule, len(self.expert_frames))
        self.store = GoalStore((1, STATE_DIM), [], 0, capacity=len(self.frames))
        self.store.set_schedule(
            [Goal(torch.from_numpy(self.expert_frames[f]).view(1, STATE_DIM)) for f in self.frames]
        )
        self.oracle = TwinOracle(sim, *(stats or (None, None)), weights=weights)
        self.settings = PlannerSettings(
            cem_samples=p.cem_samples, cem_horizon=p.cem_horizon, cem_elites=p.cem_elites,
            cem_iterations=p.cem_iterations, cem_init_std=p.cem_init_std, cem_min_std=p.cem_min_std,
            planner_cost="visual_only", w_tactile=0.0, w_slip=0.0, gate_threshold=0.5,
        )  # fmt: skip
        oracle = self.oracle
        self.step_bound = torch.tensor(F.IMETA_Y1_MAX_STEP_DELTA, dtype=torch.float32) / oracle.action_std
        self.low = oracle.to_normalised(torch.tensor(F.IMETA_Y1_ACTION_LOW, dtype=torch.float32))
        self.high = oracle.to_normalised(torch.tensor(F.IMETA_Y1_ACTION_HIGH, dtype=torch.float32))
        unit = self.step_bound if p.cem_init_std_unit == "step" else torch.ones_like(oracle.action_std)
        self.init_std = p.cem_init_std * unit
        self.generator = torch.Generator().manual_seed(seed)
        self.queue: list[Tensor] = []
        self.warm: Tensor | None = None
        self.last: Tensor | None = None
        self.steps = 0
        self.goal_index: list[int] = []
        self.held = False  # the schedule waits for alignment at this replan (`misaligned`)
        # per replan: |tool - goal tool| cm, opening - goal's cm, |object - goal's| cm
        self.tracking: list[list[float]] = []

    def local_scale(self) -> action_space.ToolStepScale:
        """The tool space's unit at this replan (`Protocol.tool_scale_from_goal`); while the
        schedule waits for alignment (`misaligned`), the pace of the current entry alone."""
        p = self.p
        kind = (
            p.tool_scale
            if p.tool_scale != "auto"
            else ("goal" if self.sim.task.name in GOAL_PACE else "data")
        )
        if kind == "data":
            return self.scale
        i, k = self.store.index, max(resolve_budget(p.goal_budget, p.goal_schedule), 1)
        if self.held:
            k = float("inf")  # the next entry's step does not count while held
        tool = slice(0, 3)  # the tool point in cm x the weight (`privileged`)
        to_m = 0.01 / self.weights.tool
        current = self.store.get(i).visual.view(-1)[tool].numpy()
        following = self.store.get(min(i + 1, len(self.store) - 1)).visual.view(-1)[tool].numpy()
        now = privileged(self.sim, self.weights)[tool]
        pace = max(
            float(np.linalg.norm(following - current)) / k,
            float(np.linalg.norm(current - now)) / p.cem_horizon,
        )
        position = float(np.clip(pace * to_m, p.tool_min_scale_mm / 1000.0, self.scale.position_m))
        return action_space.ToolStepScale(position, self.scale.yaw_rad, self.scale.gripper_mm)

    def misaligned(self) -> bool:
        """Whether the next entry lowers the object straight down (by more than 0.5 mm, moving it
        less than 1 mm horizontally: an insertion's descent) while the object is further than
        `goal_align_mm` (horizontal) from the current entry's (`Protocol`)."""
        align = self.p.goal_align_mm if self.p.goal_align_mm >= 0 else ALIGN_MM.get(self.sim.task.name, 0.0)
        i = self.store.index
        if not align or i + 1 >= len(self.store):
            return False
        obj = slice(4, 7)  # the object's position in cm (weight 1), `privileged`
        current = self.store.get(i).visual.view(-1)[obj].numpy()
        following = self.store.get(i + 1).visual.view(-1)[obj].numpy()
        if following[2] > current[2] - 0.05 or np.linalg.norm(following[:2] - current[:2]) > 0.1:
            return False
        now = privileged(self.sim, self.weights)[obj]
        return float(np.linalg.norm(now[:2] - current[:2])) * 10.0 > align

    def replan(self) -> None:
        p, sim, weights, oracle = self.p, self.sim, self.weights, self.oracle
        self.held = self.steps > 0 and self.misaligned()
        if self.steps and not self.held:
            now = torch.from_numpy(privileged(sim, weights)).view(1, 1, STATE_DIM)
            self.store.advance(
                now, p.n_action_steps, resolve_budget(p.goal_budget, p.goal_schedule), p.goal_reach
            )
        self.goal_index.append(self.store.index)
        now, target = privileged(sim, weights), self.store.get().visual.view(-1).numpy()
        self.tracking.append([round(float(np.linalg.norm(now[:3] - target[:3]) / weights.tool), 2),
                              round(float(now[3] - target[3]) / weights.opening, 2),
                              round(float(np.linalg.norm(now[4:7] - target[4:7])), 2)])  # fmt: skip
        hold = oracle.to_normalised(torch.from_numpy(sim.command.astype(np.float32))).view(1, 7)
        start = hold if self.last is None else self.last
        space, init_std, min_std = action_space.build_space(
            self.kind, start, oracle.action_mean, oracle.action_std, low=self.low, high=self.high,
            max_delta=self.step_bound, scale=self.local_scale(), tool=action_space.ToolSettings.from_config(p),
            joint_init_std=self.init_std, joint_min_std=p.cem_min_std,
        )  # fmt: skip
        mean = self.warm if self.warm is not None else space.hold(1, p.cem_horizon, start)
        dummy = Frames(visual=torch.zeros(1, 1, 1, 1), tactile=None, state=torch.zeros(1, 1, 7), contact=None)
        result = plan(
            oracle, dummy, torch.zeros(1, 0, 7), self.store.get(), self.settings, low=self.low, high=self.high,
            generator=self.generator, init_mean=mean, start=start, max_delta=self.step_bound,
            init_std=init_std, min_std=min_std, space=space,
        )  # fmt: skip
        chosen = result.best if p.cem_return == "best" else result.mean
        if p.cem_warm_start:
            mean_z = result.mean_variables
            tail = mean_z[:, -1:].expand(-1, p.n_action_steps, -1)
            if self.kind == "tool":
                tail = torch.zeros_like(tail)  # hold: no displacement after the plan's end
            self.warm = torch.cat([mean_z[:, p.n_action_steps :], tail], dim=1)
        self.queue = [a for a in chosen[0, : p.n_action_steps]]

    def act(self) -> np.ndarray:
        """The next action (7,) float64 in the twin's units; the caller steps the twin with it."""
        if not self.queue:
            self.replan()
        action = self.queue.pop(0)
        self.last = action.view(1, 7)
        self.steps += 1
        return self.oracle.to_twin(action).double().numpy()


def run_episode(
    task: str,
    seed: int,
    p: Protocol,
    sim=None,
    stats: tuple[Tensor, Tensor] | None = None,
    weights: StateWeights = DEFAULT_WEIGHTS,
    scale: action_space.ToolStepScale | None = None,
) -> dict:
    """One closed-loop episode of the oracle planner on the twin's `seed`.

    The planner works in normalised action units, as the policy's does: `stats` is the action
    (mean, std) of the demonstrations (`action_stats`); None plans in the twin's own units."""
    from lerobot_feelworld.sim.core import TwinSim

    sim = sim or TwinSim(task)
    planner = OraclePlanner(sim, seed, p, stats, weights, scale)
    t0 = time.perf_counter()
    outcome, actions = "running", []
    for _ in range(p.episode_length):
        actions.append(planner.act())
        sim.step(actions[-1])
        outcome = sim.outcome()
        if outcome in TERMINAL:
            break
    return {
        "seed": seed,
        "outcome": outcome,
        "steps": planner.steps,
        "expert_outcome": planner.expert_outcome,
        "expert_steps": len(planner.expert_states),
        "schedule_frames": planner.frames,
        "goal_index_per_replan": planner.goal_index,
        "tracking_per_replan": planner.tracking,
        "peak_grip_n": float(sim.task.events.get("peak_grip_n", 0.0)),
        "imagined_steps": planner.oracle.n_imagined,
        "seconds": time.perf_counter() - t0,
        "actions": [a.tolist() for a in actions],
    }


def _episode(job: tuple) -> dict:
    """`run_episode` in a worker process (its own twin)."""
    torch.set_num_threads(1)
    logging.getLogger("lerobot_feelworld.sim.safety").setLevel(logging.WARNING)
    task, seed, protocol, stats, weights, scale = job
    return run_episode(task, seed, protocol, None, stats, weights, scale)


@contextlib.contextmanager
def _pool(jobs: int):
    """A process pool of `jobs` workers (spawned: MuJoCo and torch do not survive a fork), or None."""
    if jobs == 1:
        yield None
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        yield pool


def _seeds(spec: str) -> list[int]:
    if ":" in spec:
        a, b = (int(x) for x in spec.split(":"))
        return list(range(a, b))
    return [int(x) for x in spec.split(",")]


@dataclass
class LatentSetup:
    """A checkpoint ready to plan through the twin in its latent space: the policy (eval mode), its
    processors, and a private env rendering what it was trained on, with the scripted expert's goal
    schedule (`goal_from_expert`)."""

    policy: object
    pre: object
    post: object
    env: object

    def close(self) -> None:
        self.env.close()


def latent_setup(policy_path, task: str, image_size: int | None, overrides: dict) -> LatentSetup:
    """Load the checkpoint at `policy_path`, set its config fields `overrides` (the protocol), and
    open an env of `task` that renders its cameras at its input size (`image_size` to choose) and
    its taxel grid, giving the expert's goals under the checkpoint's `goal_schedule`."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy
    from lerobot_feelworld.sim.env import ImetaY1SimEnv

    policy = FeelWorldPolicy.from_pretrained(policy_path).eval()
    for name, value in overrides.items():
        setattr(policy.config, name, value)
    cfg = policy.config
    if cfg.goal_schedule not in ("final",) and not cfg.goal_schedule.startswith("every:"):
        raise ValueError(
            f"the latent cost takes the expert's goals: goal_schedule final or every:K, got {cfg.goal_schedule!r}"
        )
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(policy_path))
    key = policy.camera_keys[0]
    if image_size:
        hw = (image_size, image_size)
    elif key in cfg.input_features:  # trained on images: their size
        hw = tuple(cfg.input_features[key].shape[-2:])
    else:  # trained on a latent cache: the encoder's input size (give an image size for the data's)
        hw = (cfg.sizes.image_size, cfg.sizes.image_size)
    n = next(iter(policy.world.tactile_points.values()), 256)  # points per pad: the twin's taxels
    side = int(round(np.sqrt(n)))
    if side * side != n:
        raise ValueError(
            f"the latent cost: the twin's pads are square taxel grids; checkpoint {policy_path} has {n} points per pad"
        )
    env = ImetaY1SimEnv(
        task, image_height=hw[0], image_width=hw[1], cameras=tuple(F.camera_of(k) for k in policy.camera_keys),
        taxels=(side, side), goal_from_expert=True, goal_schedule=cfg.goal_schedule,
    )  # fmt: skip
    return LatentSetup(policy, pre, post, env)


def latent_episodes(args, extra: list[str], seeds: list[int]) -> tuple[dict, list[dict]]:
    """`--cost latent`: the checkpoint `--policy-path` plans with its own planner through the twin
    in its latent space, toward the scripted expert's goal schedule on each seed (the env's
    `goal_from_expert`), with the protocol's knobs (`Protocol.latent_knobs`, as `twin_oracle
    --policy.cost=latent` runs it) overridden by `--policy.<field>=<value>`; the checkpoint's own
    settings hold for the rest."""
    from lerobot_feelworld.configuration_feelworld import FeelWorldConfig

    if args.policy_path is None:
        raise ValueError("--cost latent needs --policy-path (the checkpoint whose encoders and cost to use)")
    cfg0 = FeelWorldConfig.from_pretrained(args.policy_path)
    knobs = {**Protocol().latent_knobs(), **policy_overrides(extra, cfg0)}
    setup = latent_setup(args.policy_path, args.task, args.image_size, knobs)
    cfg = setup.policy.config
    settings = {f: getattr(cfg, f) for f in Protocol.__dataclass_fields__ if hasattr(cfg, f)}
    settings |= {"planner_cost": cfg.planner_cost, "policy_path": str(args.policy_path)}
    rows = []
    try:
        for seed in seeds:
            rows.append(
                run_latent_episode(setup.policy, setup.pre, setup.post, setup.env, seed, args.episode_length)
            )
            r = rows[-1]
            logger.info("seed %d: %s in %d steps (%.0f s)", seed, r["outcome"], r["steps"], r["seconds"])
    finally:
        setup.close()
    return settings, rows


def main(argv: list[str] | None = None) -> None:
    from tqdm import tqdm

    log_to_console()
    torch.set_num_threads(1)  # the work is the twin's stepping; tiny tensor ops only contend
    # Candidates clipped in float32 by the CEM meet the twin's float64 bound within rounding: the
    # safety module's per-step "binds" notes would flood the log.
    logging.getLogger("lerobot_feelworld.sim.safety").setLevel(logging.WARNING)
    ap = argparse.ArgumentParser(prog="feelworld-oracle", description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", required=True, choices=("chip", "fruit", "usb"))
    ap.add_argument("--seeds", default="500000:500010", help="A:B (range) or a,b,c")
    ap.add_argument("--out", type=Path, required=True, help="JSON report")
    ap.add_argument("--stats-seeds", default="0:8",
                    help="seeds of the scripted expert's runs whose action statistics normalise the plan "
                         "(as a demonstration dataset's do the policy's); keep them apart from --seeds")  # fmt: skip
    ap.add_argument("--jobs", type=int, default=1, help="episodes run at once, each in its own process")
    ap.add_argument("--weights", default=None, metavar="TOOL,OPENING,ORIENTATION",
                    help="the state cost's weights per cm of tool point and opening and per rad of tool axes "
                         "(default 3,10,3)")  # fmt: skip
    ap.add_argument("--cost", choices=("state", "latent"), default="state",
                    help="state: the privileged state (default); latent: a checkpoint's own Eq. 15 on the twin's "
                         "true frames encoded by its frozen encoders, with the true contact as the gate "
                         "(needs --policy-path; its planner settings apply)")  # fmt: skip
    ap.add_argument("--policy-path", default=None, help="checkpoint for --cost latent")
    ap.add_argument(
        "--episode-length", type=int, default=50, help="control steps per episode (--cost latent)"
    )
    ap.add_argument("--image-size", type=int, default=0,
                    help="--cost latent: the twin's camera size in px (default: the checkpoint's image features, or "
                         "its encoder's input size for a checkpoint trained on a latent cache)")  # fmt: skip
    add_policy_override_help(ap)
    args, extra = ap.parse_known_args(argv)
    if args.cost == "latent":
        with one_line_errors("feelworld-oracle: error", ValueError, KeyError, FileNotFoundError):
            settings, rows = latent_episodes(args, extra, _seeds(args.seeds))
        write_report(args, "latent", settings, None, None, rows)
        return
    with one_line_errors("feelworld-oracle: error", ValueError):
        weights = StateWeights.parse(args.weights) if args.weights else StateWeights()
        if args.jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
        protocol = Protocol(**policy_overrides(extra, Protocol()))
        parse_schedule(protocol.goal_schedule)
        if protocol.cem_init_std_unit not in ("normalised", "step"):
            raise ValueError(
                f"--policy.cem_init_std_unit must be normalised or step, got {protocol.cem_init_std_unit!r}"
            )
        if protocol.cem_return not in ("best", "mean"):
            raise ValueError(f"--policy.cem_return must be best or mean, got {protocol.cem_return!r}")
        if protocol.tool_scale not in TOOL_SCALES:
            raise ValueError(f"--policy.tool_scale must be one of {TOOL_SCALES}, got {protocol.tool_scale!r}")
    from lerobot_feelworld.sim.core import TwinSim

    sim = TwinSim(args.task)
    stats = action_stats(sim, _seeds(args.stats_seeds))
    scale = expert_step_scale(sim, _seeds(args.stats_seeds))
    seeds = _seeds(args.seeds)
    rows = []
    with _pool(args.jobs) as pool:
        runs = pool.map(_episode, [(args.task, s, protocol, stats, weights, scale) for s in seeds]) if pool else (
            run_episode(args.task, s, protocol, sim, stats, weights, scale) for s in seeds)  # fmt: skip
        for row in tqdm(runs, total=len(seeds), desc=f"oracle {args.task}"):
            rows.append(row)
            logger.info(
                "seed %d: %s in %d steps (%.0f s)", row["seed"], row["outcome"], row["steps"], row["seconds"]
            )
    stats_record = {"seeds": args.stats_seeds, "mean": stats[0].tolist(), "std": stats[1].tolist(),
                    "tool_step_scale": scale.__dict__}  # fmt: skip
    write_report(args, "state", protocol.__dict__, weights.__dict__, stats_record, rows)


def write_report(
    args, cost: str, protocol: dict, weights: dict | None, stats: dict | None, rows: list[dict]
) -> None:
    from lerobot_feelworld.eval.closed_loop_report import wilson_interval

    wins = sum(r["outcome"] == "success" for r in rows)
    lo, hi = wilson_interval(wins, len(rows))
    outcomes: dict[str, int] = {}
    for r in rows:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    report = {
        "task": args.task,
        "cost": cost,
        "state_weights": weights,
        "protocol": protocol,
        "action_stats": stats,
        "n": len(rows),
        "successes": wins,
        "success_rate": wins / len(rows),
        "ci95": [lo, hi],
        "outcomes": outcomes,
        "episodes": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    logger.info(
        "%s: %d / %d success (95%% CI %.2f-%.2f), outcomes %s", args.task, wins, len(rows), lo, hi, outcomes
    )


if __name__ == "__main__":
    main()
