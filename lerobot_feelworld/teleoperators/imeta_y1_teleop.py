"""Teleoperators of the `imeta_y1` robot: the twin's scripted expert and the Y1 leader arm."""

from __future__ import annotations

import logging

import numpy as np
from lerobot.teleoperators import Teleoperator

from lerobot_feelworld.features import JOINT_NAMES

from .config_imeta_y1_teleop import ImetaY1LeaderConfig, ImetaY1ScriptedConfig

logger = logging.getLogger(__name__)


class _ImetaY1Teleop(Teleoperator):
    """What both teleoperators share: the seven joint / gripper `.pos` actions of the data
    contract, no feedback, nothing to calibrate or configure."""

    @property
    def action_features(self) -> dict:
        return dict.fromkeys(JOINT_NAMES, float)

    @property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def send_feedback(self, feedback: dict) -> None:
        pass


class ImetaY1Scripted(_ImetaY1Teleop):
    """The twin's expert as a teleoperator: each `get_action` is the expert's next action."""

    config_class = ImetaY1ScriptedConfig
    name = "imeta_y1_scripted"

    def __init__(self, config: ImetaY1ScriptedConfig):
        super().__init__(config)
        self.config = config
        self._connected = False
        self.expert = None
        self.steps = 0
        self._episode = None

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self, calibrate: bool = True) -> None:
        self._connected = True

    def robot(self):
        from lerobot_feelworld.robots.imeta_y1.sim_backend import LIVE

        robot = LIVE.get(self.config.robot_id)
        if robot is None:
            raise RuntimeError(
                f"imeta_y1_scripted: no connected imeta_y1 sim robot with id {self.config.robot_id!r} "
                f"(connected: {list(LIVE)}); use --robot.backend=sim and the same --robot.id"
            )
        return robot

    def get_action(self) -> dict:
        from lerobot_feelworld.sim.expert import Expert

        robot = self.robot()
        if self.expert is None or self._episode != robot.episode:
            # A new scene (connect or reset_scene): a new expert from its start.
            self.expert = Expert(robot.backend.sim, perturbation=self.config.perturbation)
            self._episode = robot.episode
            self.steps = 0
        action = self.expert.act()
        self.steps += 1
        if self.config.episode_steps and self.steps >= self.config.episode_steps:
            robot.request_reset()  # the next observation starts a new episode
        # Rounded to float32, the dataset's dtype: what a recorder stores is exactly what was sent,
        # so a recorded episode replays bit for bit.
        return {k: float(v) for k, v in zip(JOINT_NAMES, np.asarray(action, np.float32), strict=True)}

    def disconnect(self) -> None:
        self._connected = False


class ImetaY1Leader(_ImetaY1Teleop):
    """A Y1 leader arm in gravity-compensation mode (`y1_sdk`, imported on connect)."""

    config_class = ImetaY1LeaderConfig
    name = "imeta_y1_leader"

    def __init__(self, config: ImetaY1LeaderConfig):
        super().__init__(config)
        self.config = config
        self.arm = None

    @property
    def is_connected(self) -> bool:
        return self.arm is not None

    def connect(self, calibrate: bool = True) -> None:
        from lerobot_feelworld.robots.imeta_y1.sdk_backend import import_vendor

        y1 = import_vendor("y1_sdk")
        arm = y1.Y1SDKInterface(
            can_id=self.config.can_id,
            urdf_path=self.config.urdf_path,
            arm_end_type=self.config.arm_end_type,
            enable_arm=True,
        )
        if not arm.Init():
            raise RuntimeError(f"y1_sdk: Init() failed on CAN interface {self.config.can_id!r} (leader arm)")
        arm.SetArmControlMode(y1.ControlMode.GRAVITY_COMPENSATION)
        self.arm = arm

    def get_action(self) -> dict:
        q = [float(v) for v in self.arm.GetJointPosition()]
        if len(q) != len(JOINT_NAMES):
            raise RuntimeError(f"y1_sdk leader: GetJointPosition() gave {len(q)} values, expected 7")
        return dict(zip(JOINT_NAMES, q, strict=True))

    def disconnect(self) -> None:
        self.arm = None  # left in gravity compensation: the operator holds it
