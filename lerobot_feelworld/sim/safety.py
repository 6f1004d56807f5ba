"""The one safety module of the Imeta-Y1 twin and of the robot's `sim` backend.

Every command goes through `ActionSafety` before it reaches an actuator:

1. `check` refuses a command that is not a finite 7-vector (NaN, inf, wrong shape) with
   `UnsafeActionError`; the caller then keeps the previous command, so the arm holds.
2. `clip` clips it to the joint limits and the gripper stroke.
3. `ticks` spreads one control step (1/6 s) over its 30 Hz ticks, moving each tick's command
   toward the target by at most a `ticks_per_step`-th of the per-step bound; when the bound
   binds it says so in the log.

The defaults are the data contract's `IMETA_Y1_ACTION_LOW/HIGH` and `IMETA_Y1_MAX_STEP_DELTA`,
the same values the planner clips with, so what is executed is what was planned.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from lerobot_feelworld.features import (
    ACTION_DIM,
    IMETA_Y1_ACTION_HIGH,
    IMETA_Y1_ACTION_LOW,
    IMETA_Y1_MAX_STEP_DELTA,
    JOINT_NAMES,
)

logger = logging.getLogger(__name__)

# Relative excess over the per-tick bound below which a bind is not reported (round-off).
BIND_TOLERANCE = 1e-5


class UnsafeActionError(ValueError):
    """A command was refused (not finite, or of the wrong shape); the arm holds."""


@dataclass(frozen=True)
class SafetyLimits:
    """Command limits in the state / action layout (joints in rad, gripper opening in mm)."""

    low: tuple[float, ...] = IMETA_Y1_ACTION_LOW
    high: tuple[float, ...] = IMETA_Y1_ACTION_HIGH
    # Largest change of the command per control step (1/6 s); None = unbounded.
    max_step_delta: tuple[float, ...] | None = IMETA_Y1_MAX_STEP_DELTA
    ticks_per_step: int = 5  # 30 Hz ticks per 6 fps control step

    def __post_init__(self):
        for name in ("low", "high") + (("max_step_delta",) if self.max_step_delta is not None else ()):
            v = getattr(self, name)
            if len(v) != ACTION_DIM:
                raise ValueError(f"SafetyLimits.{name} must have {ACTION_DIM} values, got {len(v)}")
        if any(lo > hi for lo, hi in zip(self.low, self.high, strict=True)):
            raise ValueError(f"SafetyLimits: low {self.low} exceeds high {self.high}")
        if self.max_step_delta is not None and any(d <= 0 for d in self.max_step_delta):
            raise ValueError(f"SafetyLimits.max_step_delta must be positive, got {self.max_step_delta}")
        if self.ticks_per_step < 1:
            raise ValueError(f"SafetyLimits.ticks_per_step must be >= 1, got {self.ticks_per_step}")


@dataclass
class ActionSafety:
    limits: SafetyLimits = field(default_factory=SafetyLimits)

    def __post_init__(self):
        self._low = np.asarray(self.limits.low, dtype=np.float64)
        self._high = np.asarray(self.limits.high, dtype=np.float64)
        d = self.limits.max_step_delta
        self._tick_delta = None if d is None else np.asarray(d, dtype=np.float64) / self.limits.ticks_per_step
        self.n_bound = 0  # control steps in which the per-tick bound bound, since creation

    def check(self, action) -> np.ndarray:
        """`action` as a float64 7-vector, or `UnsafeActionError` naming what is wrong."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (ACTION_DIM,):
            raise UnsafeActionError(
                f"action must have shape ({ACTION_DIM},) [{', '.join(JOINT_NAMES)}], got {a.shape}; holding"
            )
        bad = ~np.isfinite(a)
        if bad.any():
            names = [JOINT_NAMES[i] for i in np.flatnonzero(bad)]
            raise UnsafeActionError(f"action is not finite at {names} ({a.tolist()}); holding")
        return a

    def clip(self, action: np.ndarray) -> np.ndarray:
        return np.clip(action, self._low, self._high)

    def ticks(self, previous: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Per-tick commands (ticks_per_step, 7) from the previous command to `target`.

        `target` is checked and clipped here; `previous` is the command now held.
        """
        target = self.clip(self.check(target))
        previous = np.asarray(previous, dtype=np.float64)
        n = self.limits.ticks_per_step
        out = np.empty((n, ACTION_DIM))
        cmd = previous.copy()
        bound = False
        for i in range(n):
            step = (target - cmd) / (n - i)  # reach the target evenly over the remaining ticks
            if self._tick_delta is not None:
                limited = np.clip(step, -self._tick_delta, self._tick_delta)
                # A bind counts when it exceeds float32 round-off of a target planned at the bound
                # (a plan clipped to the bound in normalised float32 units lands 1e-7 over it).
                bound |= bool(np.any(np.abs(limited - step) > BIND_TOLERANCE * self._tick_delta))
                step = limited
            cmd = cmd + step
            out[i] = cmd
        if bound:
            self.n_bound += 1
            over = np.abs(target - previous) > np.asarray(self.limits.max_step_delta)
            logger.info(
                "per-step change bound %s binds on %s: command moved to %s instead of %s",
                self.limits.max_step_delta,
                [JOINT_NAMES[i] for i in np.flatnonzero(over)],
                np.round(cmd, 4).tolist(),
                np.round(target, 4).tolist(),
            )
        return out
