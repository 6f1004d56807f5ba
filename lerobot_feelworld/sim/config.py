"""LeRobot environment config `imeta_y1_sim` for the Imeta-Y1 twin, and its gymnasium ids.

    lerobot-eval --policy.path=CKPT --env.type=imeta_y1_sim --env.task=chip \
        --eval.n_episodes=10 --eval.batch_size=1

Imported by `lerobot_policy_feelworld` (the plugin LeRobot imports), which registers both; the
MuJoCo model is only built when the env is made. The planning goal is not given by the env: it
comes from the policy (`--policy.goal_dataset_root` / `--policy.goal_dataset_repo_id`, e.g. the
last frame of a successful demonstration converted with `feelworld-convert`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from lerobot_feelworld import features as F

from .model import TWIN_CAMERAS, TWIN_IMAGE_HEIGHT, TWIN_IMAGE_WIDTH, expert_schedule_step
from .tasks import TASKS

ENV_TYPE = "imeta_y1_sim"
# The scripted expert's next action (privileged state), only with `expert_action=True`.
EXPERT_ACTION_KEY = "observation.expert_action"
# The twin's full physics state (`sim.snapshot`), only with `twin_state=True`.
TWIN_STATE_KEY = "observation.twin_state"
GYM_NAMESPACE = "feelworld"


def gym_id(task: str) -> str:
    return f"{GYM_NAMESPACE}/{ENV_TYPE}_{task}-v0"


def register_gym_envs() -> None:
    for task in TASKS:
        if gym_id(task) not in gym.registry:
            gym.register(
                id=gym_id(task),
                entry_point="lerobot_feelworld.sim.env:ImetaY1SimEnv",
                kwargs={"task": task},
                max_episode_steps=50,
            )


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class ImetaY1SimEnvConfig(EnvConfig):
    task: str | None = "chip"
    # The model and the planner act at 6 fps: one env step is 1/6 s (five 30 Hz ticks).
    fps: int = 6
    # Control steps per evaluation episode, as in the paper.
    episode_length: int = 50
    # The twin's one default image size and cameras (sim/model.py), those of the demos too.
    image_height: int = TWIN_IMAGE_HEIGHT
    image_width: int = TWIN_IMAGE_WIDTH
    cameras: list[str] = field(default_factory=lambda: list(TWIN_CAMERAS))
    taxels: list[int] = field(default_factory=lambda: [16, 16])
    render_camera: str = "cam_high"  # what LeRobot's eval videos show
    # Command limits and per-step change bound, in the state layout (rad, mm); the defaults are
    # the data contract's, the same the planner clips with.
    action_low: list[float] = field(default_factory=lambda: list(F.IMETA_Y1_ACTION_LOW))
    action_high: list[float] = field(default_factory=lambda: list(F.IMETA_Y1_ACTION_HIGH))
    max_step_delta: list[float] | None = field(default_factory=lambda: list(F.IMETA_Y1_MAX_STEP_DELTA))
    # Closed-loop benchmark (see `env.ImetaY1SimEnv`): a JSON-lines file with one line per step
    # (seed, step, outcome, contact), and the scripted expert's next action as an observation.
    episode_log: str | None = None
    expert_action: bool = False
    # The twin's full physics state as an observation, for the `twin_oracle` reference policy.
    twin_state: bool = False
    # Each episode's planning goal: the scripted expert's final observation on the same seed.
    goal_from_expert: bool = False
    # With goal_from_expert: "final" or "every:K", the expert's observations every K control steps
    # and its last, stacked (the policy plans through them in order; see `env.ImetaY1SimEnv`).
    goal_schedule: str = "final"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        expert_schedule_step(self.goal_schedule)  # refuses a bad schedule by name
        if self.goal_schedule != "final" and not self.goal_from_expert:
            raise ValueError("goal_schedule needs goal_from_expert=true (the schedule is the expert's run)")
        if self.task not in TASKS:
            raise ValueError(
                f"unknown task {self.task!r} for env {ENV_TYPE}; known tasks: {', '.join(sorted(TASKS))}"
            )
        if len(self.taxels) != 2 or min(self.taxels) < 1:
            raise ValueError(f"taxels must be [rows, cols] >= 1, got {self.taxels}")
        bad = [c for c in self.cameras if c not in F.IMETA_CAMERAS]
        if bad or not self.cameras:
            raise ValueError(f"cameras must be among {list(F.IMETA_CAMERAS)}, got {self.cameras}")
        n = self.taxels[0] * self.taxels[1]
        self.features = {
            "action": PolicyFeature(type=FeatureType.ACTION, shape=(F.ACTION_DIM,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(F.STATE_DIM,)),
            "contact": PolicyFeature(type=FeatureType.STATE, shape=(1,)),
            "slip": PolicyFeature(type=FeatureType.STATE, shape=(1,)),
        }
        self.features_map = {
            "action": F.ACTION_KEY,
            "agent_pos": F.STATE_KEY,
            "contact": F.CONTACT_KEY,
            "slip": F.SLIP_KEY,
        }
        if self.expert_action:
            self.features["expert_action"] = PolicyFeature(type=FeatureType.STATE, shape=(F.ACTION_DIM,))
            self.features_map["expert_action"] = EXPERT_ACTION_KEY
        if self.twin_state:
            from .core import TwinSim
            from .snapshot import channel_size

            # The channel's length is the task's model's; one twin is built here to measure it.
            sim = TwinSim(self.task, taxels=tuple(self.taxels))
            try:
                self.features["twin_state"] = PolicyFeature(type=FeatureType.STATE, shape=(channel_size(sim),))
            finally:
                sim.close()
            self.features_map["twin_state"] = TWIN_STATE_KEY
        for cam in self.cameras:
            self.features[f"pixels/{cam}"] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(self.image_height, self.image_width, 3)
            )
            self.features_map[f"pixels/{cam}"] = F.image_key(cam)
        for sensor in F.DEFAULT_TACTILE_SENSORS:
            self.features[f"tactile.{sensor}"] = PolicyFeature(type=FeatureType.STATE, shape=(n, 3))
            self.features_map[f"tactile.{sensor}"] = F.tactile_key(sensor)

    @property
    def package_name(self) -> str:
        return "lerobot_feelworld.sim.config"  # importing it registers the gym ids

    @property
    def gym_id(self) -> str:
        return gym_id(self.task)

    @property
    def gym_kwargs(self) -> dict:
        return {
            "image_height": self.image_height,
            "image_width": self.image_width,
            "cameras": tuple(self.cameras),
            "taxels": tuple(self.taxels),
            "render_camera": self.render_camera,
            "action_low": tuple(self.action_low),
            "action_high": tuple(self.action_high),
            "max_step_delta": None if self.max_step_delta is None else tuple(self.max_step_delta),
            "max_episode_steps": self.episode_length,
            "episode_log": self.episode_log,
            "expert_action": self.expert_action,
            "goal_from_expert": self.goal_from_expert,
            "goal_schedule": self.goal_schedule,
            "twin_state": self.twin_state,
        }


register_gym_envs()
