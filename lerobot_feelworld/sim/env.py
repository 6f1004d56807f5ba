"""The gymnasium environment of the Imeta-Y1 twin (`imeta_y1_sim` in LeRobot).

One `step` is one control step at 6 fps (1/6 s): five 30 Hz ticks toward the action, which
the safety module checks (a NaN, inf or wrongly shaped action raises `UnsafeActionError` and
the arm holds), clips to the joint limits and the gripper stroke, and bounds per tick. The
per-step bound defaults to the data contract's (`IMETA_Y1_MAX_STEP_DELTA`), the same as
LeRobot's env config and the policy's `action_max_delta`; `max_step_delta=None` lifts it.

Observation (what LeRobot's `preprocess_observation` turns into the data contract's keys):

    pixels/<camera>        uint8 (H, W, 3)   -> observation.images.<camera>
    agent_pos              float32 (7,)      -> observation.state
    tactile.<sensor>       float32 (N, 3)    -> observation.tactile.<sensor> (mm, pad frame)
    contact, slip          float32 (1,)      -> observation.contact, observation.slip (OR of the pads)

`info` holds `outcome` (success, broken, bruised, dropped, jammed, missed), `is_success`, the
grip force in N. The episode terminates on success and on broken, bruised or jammed.

Two options serve the closed-loop benchmark (both off by default):

    episode_log     path of a JSON-lines file: one line per step with the twin's seed, the step,
                    the outcome, contact, slip and grip force (LeRobot's eval_info.json keeps only
                    success, not the kind of failure)
    expert_action   adds `expert_action` float32 (7,) -> observation.expert_action: the scripted
                    expert's next action, computed from the privileged simulation state (poses,
                    contact forces). Only the `twin_expert` reference policy reads it; a learned
                    policy's features never include it.
    twin_state      adds `twin_state` float32 (L,) -> observation.twin_state: the twin's full physics
                    state with the episode's seed and task (`sim.snapshot`, 16-bit words that survive
                    LeRobot's float32 cast exactly). Only the `twin_oracle` reference policy reads it
                    (the twin as its world model).
    goal_from_expert  the task subgoal of each episode: at reset, the scripted expert runs the
                    episode's own seed privately until it succeeds (at most GOAL_MAX_STEPS), its
                    last observation becomes the goal, and the twin is reset to the same seed.
                    Adds `goal_image.<camera>` float32 (3, H, W) in [0, 1] and
                    `goal_tactile.<sensor>` (N, 3) -> observation.goal_image.* / goal_tactile.*,
                    which `FeelWorldPolicy` takes as its goal at the start of each episode.
    goal_schedule   with goal_from_expert: "final" (the default: the expert's last observation) or
                    "every:K": its observations after control steps K, 2K, ... and its last, stacked
                    as goal_image.<camera> (E, 3, H, W) and goal_tactile.<sensor> (E, N, 3) with
                    E = GOAL_MAX_STEPS // K + 1, the last observation repeated to fill E (the
                    policy's schedule holds its last entry anyway); the policy plans through them
                    in order (`goal_budget`, `goal_reach`).
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_feelworld.features import (
    DEFAULT_TACTILE_SENSORS,
    IMETA_Y1_ACTION_HIGH,
    IMETA_Y1_ACTION_LOW,
    IMETA_Y1_MAX_STEP_DELTA,
)

from .core import TwinSim
from .model import TWIN_CAMERAS, TWIN_IMAGE_HEIGHT, TWIN_IMAGE_WIDTH, RenderSize, expert_schedule_step
from .safety import SafetyLimits
from .snapshot import channel_size, encode_channel
from .tasks import BROKEN, BRUISED, JAMMED, SUCCESS

TERMINAL = (SUCCESS, BROKEN, BRUISED, JAMMED)
GOAL_MAX_STEPS = 80  # control steps the expert gets to reach the goal (it lifts the chip in about 32)


class ImetaY1SimEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 6}

    def __init__(
        self,
        task: str = "chip",
        image_height: int = TWIN_IMAGE_HEIGHT,
        image_width: int = TWIN_IMAGE_WIDTH,
        cameras: tuple[str, ...] = TWIN_CAMERAS,
        taxels: tuple[int, int] = (16, 16),
        render_camera: str = "cam_high",
        action_low: tuple[float, ...] = IMETA_Y1_ACTION_LOW,
        action_high: tuple[float, ...] = IMETA_Y1_ACTION_HIGH,
        max_step_delta: tuple[float, ...] | None = IMETA_Y1_MAX_STEP_DELTA,
        render_mode: str = "rgb_array",
        episode_log: str | None = None,
        expert_action: bool = False,
        goal_from_expert: bool = False,
        goal_schedule: str = "final",
        twin_state: bool = False,
    ):
        self.goal_every = expert_schedule_step(goal_schedule)
        limits = SafetyLimits(
            tuple(action_low), tuple(action_high), None if max_step_delta is None else tuple(max_step_delta)
        )
        self.sim = TwinSim(
            task, image_size=RenderSize(image_height, image_width), taxels=tuple(taxels), limits=limits
        )
        self.cameras = tuple(cameras)
        self.render_camera = render_camera
        self._frame: np.ndarray | None = None  # the render camera's frame of the last observation
        self.render_mode = render_mode
        self.task = task
        self.task_description = self.sim.task.description
        self.episode_log = episode_log
        self.expert_action = bool(expert_action)
        self.goal_from_expert = bool(goal_from_expert)
        self.twin_state = bool(twin_state)
        self._expert = None
        self._goal: dict[str, np.ndarray] = {}
        self._goal_outcome: str | None = None
        self._seed: int | None = None
        self._step = 0
        n = int(taxels[0]) * int(taxels[1])
        img = spaces.Box(0, 255, (image_height, image_width, 3), np.uint8)
        obs = {
            "pixels": spaces.Dict({cam: img for cam in self.cameras}),
            "agent_pos": spaces.Box(-np.inf, np.inf, (7,), np.float32),
            "contact": spaces.Box(0.0, 1.0, (1,), np.float32),
            "slip": spaces.Box(0.0, 1.0, (1,), np.float32),
        }
        for sensor in DEFAULT_TACTILE_SENSORS:
            obs[f"tactile.{sensor}"] = spaces.Box(-np.inf, np.inf, (n, 3), np.float32)
        if self.expert_action:
            obs["expert_action"] = spaces.Box(-np.inf, np.inf, (7,), np.float32)
        if self.twin_state:
            obs["twin_state"] = spaces.Box(0, 65535, (channel_size(self.sim),), np.float32)
        if self.goal_from_expert:
            lead = () if not self.goal_every else (GOAL_MAX_STEPS // self.goal_every + 1,)
            for cam in self.cameras:
                obs[f"goal_image.{cam}"] = spaces.Box(0.0, 1.0, (*lead, 3, image_height, image_width), np.float32)
            for sensor in DEFAULT_TACTILE_SENSORS:
                obs[f"goal_tactile.{sensor}"] = spaces.Box(-np.inf, np.inf, (*lead, n, 3), np.float32)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Box(
            np.asarray(action_low, np.float32), np.asarray(action_high, np.float32), dtype=np.float32
        )

    def _observation(self) -> dict:
        sim = self.sim
        pixels = {cam: sim.render(cam) for cam in self.cameras}
        # The frame `render()` (lerobot-eval's video) would draw again: the same camera, the same
        # physics state; kept until the next reset or step moves the twin.
        self._frame = pixels.get(self.render_camera)
        obs = {
            "pixels": pixels,
            "agent_pos": sim.state(),
            "contact": np.array([float(sim.contact())], np.float32),
            "slip": np.array([float(sim.slip())], np.float32),
        }
        for sensor, r in sim.tactile().items():
            obs[f"tactile.{sensor}"] = r.points
        if self._expert is not None:
            # The expert plans its next command from the state it sees now (as in feelworld-sim-demos).
            obs["expert_action"] = np.asarray(self._expert.act(), np.float32)
        if self.twin_state:
            obs["twin_state"] = encode_channel(sim, self._seed)
        obs.update(self._goal)
        return obs

    def _expert_goal(self, seed: int) -> dict[str, np.ndarray]:
        """The observation the scripted expert reaches from `seed` (see `goal_from_expert`)."""
        from .expert import Expert

        sim = self.sim
        sim.reset(seed)
        expert = Expert(sim, None, np.random.default_rng(seed))
        entries = []
        for step in range(1, GOAL_MAX_STEPS + 1):
            sim.step(expert.act())
            done = sim.outcome() in TERMINAL
            if done or (self.goal_every and step % self.goal_every == 0):
                entries.append(self._goal_entry())
            if done:
                break
        if not entries or (sim.outcome() not in TERMINAL):
            entries.append(self._goal_entry())  # the expert's last observation
        self._goal_outcome = sim.outcome()
        if not self.goal_every:
            return entries[-1]
        size = GOAL_MAX_STEPS // self.goal_every + 1
        entries = (entries + [entries[-1]] * size)[:size]
        return {key: np.stack([e[key] for e in entries]) for key in entries[0]}

    def _goal_entry(self) -> dict[str, np.ndarray]:
        sim = self.sim
        goal = {
            f"goal_image.{cam}": np.ascontiguousarray(sim.render(cam).transpose(2, 0, 1), np.float32) / 255.0
            for cam in self.cameras
        }
        for sensor, r in sim.tactile().items():
            goal[f"goal_tactile.{sensor}"] = np.asarray(r.points, np.float32)
        return goal

    def _info(self) -> dict:
        outcome = self.sim.outcome()
        return {
            "outcome": outcome,
            "is_success": outcome == SUCCESS,
            "grip_force_n": self.sim.task.grip_force(self.sim.model, self.sim.data),
        }

    def reset(self, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._frame = None
        # The twin's own seed: from `seed` when given, else drawn from the env's generator.
        self._seed = int(seed) if seed is not None else int(self.np_random.integers(2**31))
        if self.goal_from_expert:
            self._goal = self._expert_goal(self._seed)
        self.sim.reset(self._seed)
        self._step = 0
        if self.expert_action:
            from .expert import Expert

            self._expert = Expert(self.sim, None, np.random.default_rng(self._seed))
        return self._observation(), self._info()

    def step(self, action):
        self._frame = None
        self.sim.step(action)  # raises UnsafeActionError before any tick: the arm holds
        self._step += 1
        info = self._info()
        terminated = info["outcome"] in TERMINAL
        if self.episode_log is not None:
            self._log_step(info, terminated)
        return self._observation(), float(info["is_success"]), terminated, False, info

    def _log_step(self, info: dict, terminated: bool) -> None:
        line = {
            "seed": self._seed,
            "step": self._step,
            "outcome": info["outcome"],
            "terminated": bool(terminated),
            "contact": bool(self.sim.contact()),
            "slip": bool(self.sim.slip()),
            "grip_force_n": round(float(info["grip_force_n"]), 4),
        }
        if self.goal_from_expert:
            line["goal_outcome"] = self._goal_outcome
        with open(self.episode_log, "a") as f:
            f.write(json.dumps(line) + "\n")

    def render(self):
        if self._frame is not None:
            return self._frame.copy()  # rendered for this state's observation (one render saved)
        return self.sim.render(self.render_camera)

    def close(self):
        self.sim.close()
