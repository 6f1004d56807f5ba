"""Exploration on the twin: the planner's own candidates executed from the expert's states, for
world-model training data (`feelworld-sim-demos --explore-share`).

The demonstrations are deterministic: the context already predicts the next command, so a model
trained on them alone can ignore its action input, and the tool-space planner then asks it to
rank candidates it has never seen. `ExploreExpert` runs the nominal `Expert` and, at random
control steps, hands the arm to a burst of tool-space steps drawn the way the planner draws its
first CEM iteration (`planning.action_space.ToolSpace`, the same code): per step a displacement
of the tool point and a gripper change, in units of the data's per-step change (12 mm, 4 mm:
the expert's, `ToolStepScale`'s defaults), from N(0, sigma) with sigma drawn per burst around the
planner's `tool_init_std`, clipped to its ball of `tool_step_bound`, the orientation held, the
IK from the last command; some steps hold still (the planner's zero candidate). After a burst the
tool returns toward where the expert left off at the expert's speed and the gripper to the
expert's opening, and the expert goes on: the episode recovers or fails, and its outcome is
recorded. Bursts are more likely with the tool near the object, where contact starts and ends.

Every command stays inside the twin's command limits and within one control step's bound of the
command held, so the safety module never clips an exploration command. Given the twin's seed
and the generator's, an episode is deterministic. `events` lists the bursts (control step, kind,
length, sigma).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch

from lerobot_feelworld.planning.action_space import ToolSettings, ToolSpace, ToolStepScale

from .core import TwinSim
from .expert import SPEED, Expert

EXPLORE = "explore"  # the `perturbation` of an exploration episode in the raw files and the dataset


@dataclass(frozen=True)
class ExploreConfig:
    # A burst starts with this probability per control step (`near_p` with the tool within
    # `near_object_m` of the object, where contact starts and ends), and lasts this many control
    # steps (inclusive).
    burst_p: float = 0.04
    near_p: float = 0.3
    burst_steps: tuple[int, int] = (2, 6)
    near_object_m: float = 0.05
    # Each burst's sigma, in units of the per-step change: the planner's tool_init_std times a
    # factor drawn uniformly from this range (the CEM's later iterations sample narrower).
    sigma_factor: tuple[float, float] = (0.5, 2.0)
    hold_p: float = 0.2  # a step of a burst that holds still
    gripper_rate_mm: float = 4.0  # the return's gripper speed per control step

    def __post_init__(self):
        for name in ("burst_p", "near_p", "hold_p"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"ExploreConfig.{name} must be in [0, 1], got {v}")
        lo, hi = self.burst_steps
        if not 1 <= lo <= hi:
            raise ValueError(f"ExploreConfig.burst_steps must be 1 <= low <= high, got {self.burst_steps}")


class ExploreExpert:
    """The expert with exploration bursts (see the module docstring); `act()` as `Expert.act()`."""

    def __init__(self, sim: TwinSim, rng: np.random.Generator, config: ExploreConfig | None = None):
        self.sim = sim
        self.rng = rng
        self.cfg = ExploreConfig() if config is None else config
        self.expert = Expert(sim, None, np.random.default_rng(int(rng.integers(2**63))))
        limits = sim.safety.limits
        self._low, self._high = np.asarray(limits.low), np.asarray(limits.high)
        self._delta = None if limits.max_step_delta is None else np.asarray(limits.max_step_delta)
        self.scale = ToolStepScale()
        self.tool = ToolSettings()
        self._burst: Iterator[np.ndarray] | None = None
        self.step_index = 0
        self.events: list[dict] = []  # {"step", "kind": "burst", "steps", "sigma"}

    def act(self) -> np.ndarray:
        if self._burst is None and self.rng.random() < self._burst_p():
            self._burst = self._run_burst()
        command = None
        if self._burst is not None:
            command = next(self._burst, None)
            if command is None:
                self._burst = None
        if command is None:
            command = np.asarray(self.expert.act(), dtype=np.float64)
        self.step_index += 1
        return self._bounded(command)

    def _burst_p(self) -> float:
        task = self.sim.task
        if hasattr(task, "object_pos"):
            if np.linalg.norm(self.sim.tcp()[0] - task.object_pos(self.sim.data)) < self.cfg.near_object_m:
                return self.cfg.near_p
        return self.cfg.burst_p

    def _bounded(self, a: np.ndarray) -> np.ndarray:
        held = np.asarray(self.sim.command, dtype=np.float64)
        a = np.clip(a, self._low, self._high)
        if self._delta is not None:
            a = held + np.clip(a - held, -self._delta, self._delta)
        return a if np.all(np.isfinite(a)) else held

    def _step(self, start: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The planner's command for one tool-space step z (D,) from the command `start` (7,)."""
        start_t = torch.as_tensor(start, dtype=torch.float64).view(1, 7)
        space = ToolSpace(
            start_t, torch.zeros(7, dtype=torch.float64), torch.ones(7, dtype=torch.float64),
            scale=self.scale, bound=self.tool.step_bound,
            joint_max_delta=None if self._delta is None else torch.as_tensor(self._delta[:6]),
            gripper_max_delta=None if self._delta is None else float(self._delta[6]),
            ik_iters=self.tool.ik_iters,
        )  # fmt: skip
        z_t = space.clip(torch.as_tensor(z, dtype=torch.float64).view(1, 1, 1, -1))
        return space.to_command(z_t).view(7).numpy().astype(np.float64)

    def _run_burst(self) -> Iterator[np.ndarray]:
        c = self.cfg
        steps = int(self.rng.integers(c.burst_steps[0], c.burst_steps[1] + 1))
        sigma = self.tool.init_std * float(self.rng.uniform(*c.sigma_factor))
        self.events.append(
            {"step": self.step_index, "kind": "burst", "steps": steps, "sigma": round(sigma, 3)}
        )
        dim = 4  # x, y, z, gripper (the planner's tool space without yaw)
        for _ in range(steps):
            z = np.zeros(dim) if self.rng.random() < c.hold_p else self.rng.normal(0.0, sigma, dim)
            yield self._step(np.asarray(self.sim.command, dtype=np.float64), z)
        yield from self._return()

    def _return(self) -> Iterator[np.ndarray]:
        """Back to where the expert left off: the tool at the expert's speed, the gripper at
        `gripper_rate_mm` per step; then the expert's own commands take over."""
        e = self.expert
        q = np.asarray(self.sim.command[:6], dtype=np.float64)
        pos = self.sim.tcp()[0]
        opening = float(self.sim.command[6])
        for _ in range(40):  # at most: the tool is never more than a few cm away
            d = e.pos - pos
            n = float(np.linalg.norm(d))
            pos = e.pos.copy() if n <= SPEED else pos + d / n * SPEED
            gap = e.opening - opening
            opening += float(np.clip(gap, -self.cfg.gripper_rate_mm, self.cfg.gripper_rate_mm))
            q = self.sim.ik(pos, e.rot, q0=q)
            yield np.concatenate([q, [opening]])
            if n <= SPEED and abs(gap) <= self.cfg.gripper_rate_mm:
                break
        e.q_cmd = q.copy()  # the expert's IK goes on from the command it is handed back
