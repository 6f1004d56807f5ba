"""Teleoperator configs for the `imeta_y1` robot (registered on plugin import).

- `imeta_y1_scripted` (sim only): replays the twin's scripted expert (`sim.expert.Expert`) on
  the scene of the connected `imeta_y1` sim robot with the same `id`.
- `imeta_y1_leader` (sdk): a Y1 leader arm in gravity-compensation mode; its joint positions are
  the follower's commands.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators import TeleoperatorConfig


@TeleoperatorConfig.register_subclass("imeta_y1_scripted")
@dataclass
class ImetaY1ScriptedConfig(TeleoperatorConfig):
    # `id` of the sim robot to drive (`--robot.id`); None matches a robot without an id.
    robot_id: str | None = None
    # A known failure of the expert: weak / strong / off_centre (chip, fruit), misaligned (usb).
    perturbation: str | None = None
    # Actions per episode: after this many, the robot resets its scene before its next
    # observation (a new episode). 0 = never (one scene per connection). With stock
    # `lerobot-record` set it to fps x --dataset.episode_time_s.
    episode_steps: int = 0

    def __post_init__(self):
        if self.episode_steps < 0:
            raise ValueError(f"teleop.episode_steps must be >= 0, got {self.episode_steps}")


@TeleoperatorConfig.register_subclass("imeta_y1_leader")
@dataclass
class ImetaY1LeaderConfig(TeleoperatorConfig):
    can_id: str = "can1"
    urdf_path: str | None = None
    arm_end_type: int = 1
