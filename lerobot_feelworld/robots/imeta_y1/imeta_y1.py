"""`imeta_y1`: the Imeta-Y1 arm with DM tactile sensors, as a LeRobot `Robot`.

Features (what `get_observation` returns and `send_action` takes):

- `joint_1.pos` .. `joint_6.pos` (rad) and `gripper.pos` (opening, mm): the state and the action;
- one (H, W, 3) uint8 image per camera;
- each tactile sensor's cloud as 3 N floats `tactile.<sensor>.pNNN.{x,y,z}.pos` (mm, pad frame,
  points row-major over the grid), plus `contact.pos` and `slip.pos` (0.0 / 1.0). Stock
  `lerobot-record` / `lerobot-rollout` pass only camera tuples and `.pos` / `.vel` floats: they
  fold these floats into `observation.state` (7 + 6 N + 2 values, this order), and the
  feelworld pre-processor's `feelworld_split_state` step splits them back into the data
  contract's keys. `feelworld-record` stores them as (N, 3) clouds directly.

Safety (`send_action`, both backends), through the twin's one safety module (`sim/safety.py`):

1. only the seven joint / gripper keys are read; other keys (LeRobot's return-to-initial-position
   sends every `.pos` observation key, tactile ones included) are ignored, a missing key refuses;
2. a NaN / inf value, or one that is not a number (None, a string, a bool, several values),
   refuses the action (`UnsafeActionError`, counted in `n_refused`): the arm holds;
3. an action arriving more than `planner_deadline_s` after the observation it answers is dropped
   (never executed later) and the arm holds; each miss is logged and counted (`n_missed`);
4. the command is clipped to the joint limits and the 0-80 mm stroke and moves toward the target
   by at most `max_step_delta` per control step, spread over the step's five 30 Hz ticks;
5. `disconnect` (also reached on Ctrl-C and on an exception in the policy, through LeRobot's
   `finally` blocks) leaves the arm holding its last command, or moves it there slowly to
   `safe_pose` first. The arm is never disabled by software: a disabled arm falls.
"""

from __future__ import annotations

import logging
import numbers
import time
from collections.abc import Callable
from functools import cached_property

import numpy as np
from lerobot.robots import Robot

from lerobot_feelworld import features as F
from lerobot_feelworld import plan_timing
from lerobot_feelworld.sim.safety import ActionSafety, SafetyLimits, UnsafeActionError

from .config_imeta_y1 import ImetaY1Config

logger = logging.getLogger(__name__)

# The folded names (the data contract's `features.folded_state_names`), kept here by their old names.
CONTACT_NAME = F.FOLDED_CONTACT_NAME
SLIP_NAME = F.FOLDED_SLIP_NAME
AXES = F.FOLDED_AXES


def tactile_names(sensor: str, n_points: int) -> list[str]:
    """The 3 N float names of one sensor's cloud, point-major: p000.x, p000.y, p000.z, p001.x, ..."""
    return F.folded_tactile_names(sensor, n_points)


def flat_state_layout(sensors: list[str], n_points: int) -> list[str]:
    """Names of the folded `observation.state` stock LeRobot builds from this robot's floats."""
    return F.folded_state_names(sensors, n_points)


def deadline_hint(late_s: float, deadline_s: float) -> str:
    """What to do when the first timed action missed the planner deadline: the measured time,
    the factor a replan must shrink by, the knobs that scale it and, when a FeelWorld policy
    planned in this process (`plan_timing`), the sample count or preset that would fit. The
    deadline stays."""
    factor = deadline_s / late_s
    return (
        f"the first timed action came {late_s:.3f} s after its observation, over the planner deadline of "
        f"{deadline_s:.3f} s: on this machine every replan will miss it and its action will be dropped (the arm "
        f"holds; the deadline is not lifted). A replan must take {factor:.2f}x its time or less: the CEM's time "
        f"is about linear in --policy.cem_samples and --policy.cem_iterations (benchmarks/bench_plan.py "
        f"--sweep-samples measures it), so scale them by {factor:.2f} or below, or use a smaller "
        "--policy.preset (realtime_cpu on a CPU) or a GPU; a longer --robot.planner_deadline_s only if "
        "the task tolerates acting on older observations." + plan_timing.advice(late_s, deadline_s)
    )


def action_value(key: str, value) -> float:
    """One action value as a float, or `UnsafeActionError` (the arm holds) for anything that is
    not a real number: None, a string (even "1.0"), a bool, a sequence or a tensor of several
    values. A Python / NumPy number or a one-value array / tensor is accepted."""
    v = value
    if isinstance(v, (np.ndarray, np.generic)) or hasattr(v, "numel"):  # NumPy or torch
        n = int(v.numel()) if hasattr(v, "numel") else int(v.size)
        v = v.item() if n == 1 else v
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise UnsafeActionError(
            f"action {key} is not a number (got {type(value).__name__} {value!r:.60}); holding"
        )
    return float(v)


class ImetaY1(Robot):
    config_class = ImetaY1Config
    name = "imeta_y1"

    def __init__(self, config: ImetaY1Config, clock: Callable[[], float] | None = None):
        super().__init__(config)
        self.config = config
        # The clock of the deadline rule: the wall clock by default; tests pass a controllable one.
        self.clock = time.monotonic if clock is None else clock
        self.safety = ActionSafety(
            SafetyLimits(
                low=tuple(config.action_low),
                high=tuple(config.action_high),
                max_step_delta=tuple(config.max_step_delta),
            )
        )
        self.backend = None
        self.cameras: dict = {}
        self._obs_time: float | None = None
        self._held: np.ndarray | None = None
        self._ignored_logged: set[str] = set()
        self.n_missed = 0  # actions dropped for missing the deadline
        self._slow_planner_logged = False  # the hint of the first timed miss, said once
        self.n_refused = 0  # actions refused (NaN / inf / not a number / missing key)
        self.n_actions = 0  # actions executed
        self.episode = 0
        self._reset_pending = False

    # ---------------------------------------------------------------- features
    @cached_property
    def observation_features(self) -> dict:
        c = self.config
        feats: dict = dict.fromkeys(F.JOINT_NAMES, float)
        for cam in c.camera_names:
            feats[cam] = self._camera_shape(cam)
        for s in c.tactile_sensors:
            feats.update(dict.fromkeys(tactile_names(s, c.n_points), float))
        feats[CONTACT_NAME] = float
        feats[SLIP_NAME] = float
        return feats

    def _camera_shape(self, cam: str) -> tuple[int, int, int]:
        c = self.config
        if c.backend == "sim":
            return (c.image_height, c.image_width, 3)
        cc = c.cameras[cam]
        return (cc.height, cc.width, 3)

    @cached_property
    def action_features(self) -> dict:
        return dict.fromkeys(F.JOINT_NAMES, float)

    # ---------------------------------------------------------------- connection
    @property
    def is_connected(self) -> bool:
        return self.backend is not None

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass  # joint zeros are the vendor's; nothing to calibrate here

    def configure(self) -> None:
        pass

    def connect(self, calibrate: bool = True) -> None:
        if self.is_connected:
            raise RuntimeError(f"{self} is already connected")
        if self.config.backend == "sim":
            from .sim_backend import LIVE, SimBackend

            self.backend = SimBackend(self.config)
            LIVE[self.config.id] = self
        else:
            from .sdk_backend import SdkBackend

            self.backend = SdkBackend(self.config)
        self.cameras = getattr(self.backend, "cameras", {})
        self._held = self.backend.command()
        self._obs_time = None
        logger.info("%s connected (backend %s)", self, self.config.backend)

    def reset_scene(self, seed: int | None = None) -> None:
        """Start a new episode: the sim resets its scene (seed `config.seed + episode` by default);
        the real arm just holds (a person resets the scene)."""
        self._require()
        self.episode += 1
        seed = self.config.seed + self.episode if seed is None else int(seed)
        self.backend.reset(seed)
        self._held = self.backend.command()
        self._obs_time = None

    def request_reset(self) -> None:
        """Reset the scene before the next observation (the current action still runs on the old
        one): how the scripted teleoperator ends an episode inside stock `lerobot-record`."""
        self._reset_pending = True

    def _require(self) -> None:
        if not self.is_connected:
            raise RuntimeError(f"{self} is not connected; call connect() first")

    # ---------------------------------------------------------------- observation
    def get_observation(self) -> dict:
        self._require()
        if self._reset_pending:
            self._reset_pending = False
            self.reset_scene()
        reading = self.backend.read()
        obs: dict = {name: float(v) for name, v in zip(F.JOINT_NAMES, reading.state, strict=True)}
        obs.update(reading.images)
        for s in self.config.tactile_sensors:
            pts = np.asarray(reading.tactile[s], dtype=np.float32)
            if pts.shape != (self.config.n_points, 3):
                raise ValueError(
                    f"tactile sensor {s}: expected a ({self.config.n_points}, 3) cloud, found {pts.shape}"
                )
            obs.update(zip(tactile_names(s, self.config.n_points), pts.reshape(-1).tolist(), strict=True))
        obs[CONTACT_NAME] = float(reading.contact)
        obs[SLIP_NAME] = float(reading.slip)
        self._obs_time = self.clock()
        return obs

    # ---------------------------------------------------------------- action
    def _to_vector(self, action: dict) -> np.ndarray:
        missing = [k for k in F.JOINT_NAMES if k not in action]
        if missing:
            raise UnsafeActionError(f"action is missing {missing} (expected {list(F.JOINT_NAMES)}); holding")
        ignored = sorted(set(action) - set(F.JOINT_NAMES))
        new = [k for k in ignored if k not in self._ignored_logged]
        if new:
            self._ignored_logged.update(new)
            logger.info("send_action ignores %d non-joint key(s), e.g. %s", len(new), new[:3])
        return self.safety.check([action_value(k, action[k]) for k in F.JOINT_NAMES])

    def _as_dict(self, vec: np.ndarray) -> dict:
        return {k: float(v) for k, v in zip(F.JOINT_NAMES, vec, strict=True)}

    def hold(self) -> dict:
        """Hold the last command for one control step; returns what was sent."""
        self._require()
        self.backend.hold()
        return self._as_dict(self._held)

    def send_action(self, action: dict) -> dict:
        """Check, bound and execute one control step toward `action`; returns the command reached.

        Refusals (NaN / inf, not a number, missing key) hold the arm and raise `UnsafeActionError`; a missed
        deadline holds the arm and returns the held command.
        """
        self._require()
        try:
            target = self._to_vector(action)
        except UnsafeActionError as e:
            self.n_refused += 1
            self.backend.hold()
            logger.error("action refused (%d so far): %s", self.n_refused, e)
            raise
        deadline = self.config.planner_deadline_s
        if deadline is not None:
            late = None if self._obs_time is None else self.clock() - self._obs_time
            if late is None or late > deadline:
                self.n_missed += 1
                why = (
                    "stale action (no new observation since the last action)"
                    if late is None
                    else f"planner deadline missed ({late:.3f} s after the observation > {deadline:.3f} s)"
                )
                logger.warning("%s: action dropped, holding (%d so far)", why, self.n_missed)
                if late is not None and not self._slow_planner_logged:
                    self._slow_planner_logged = True
                    logger.error(deadline_hint(late, deadline))
                self.backend.hold()
                return self._as_dict(self._held)
        ticks = self.safety.ticks(self._held, target)
        self.backend.execute(ticks)
        self._held = ticks[-1].copy()
        self.n_actions += 1
        # One action answers one observation: a second action on the same observation is stale.
        self._obs_time = None
        return self._as_dict(self._held)

    # ---------------------------------------------------------------- teardown
    def disconnect(self) -> None:
        if not self.is_connected:
            return
        try:
            if self.config.safe_pose is not None:
                target = self.safety.clip(self.safety.check(self.config.safe_pose))
                for _ in range(self.config.safe_pose_steps):
                    ticks = self.safety.ticks(self._held, target)
                    self.backend.execute(ticks)
                    self._held = ticks[-1].copy()
                    if np.allclose(self._held, target):
                        break
                logger.info("moved to the safe pose %s", np.round(self._held, 4).tolist())
            self.backend.hold()
            logger.info(
                "%s disconnected, holding %s (%d actions, %d deadline misses, %d refused)",
                self,
                np.round(self._held, 4).tolist(),
                self.n_actions,
                self.n_missed,
                self.n_refused,
            )
        finally:
            self.backend.close()
            self.backend = None
            if self.config.backend == "sim":
                from .sim_backend import LIVE

                if LIVE.get(self.config.id) is self:
                    del LIVE[self.config.id]
