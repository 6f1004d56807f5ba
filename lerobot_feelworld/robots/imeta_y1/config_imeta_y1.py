"""`imeta_y1` robot config (LeRobot `RobotConfig` subclass, registered on plugin import).

    lerobot-record --robot.type=imeta_y1 --robot.backend=sim --robot.task=chip \
        --teleop.type=imeta_y1_scripted ...
    lerobot-rollout --robot.type=imeta_y1 --robot.backend=sdk --robot.can_id=can0 \
        --robot.cameras='{cam_high: {type: opencv, index_or_path: 0, width: 640, height: 480, fps: 30}}' \
        --policy.path=CKPT ...
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.cameras import CameraConfig
from lerobot.robots import RobotConfig

from lerobot_feelworld import features as F
from lerobot_feelworld.sim.model import TWIN_CAMERAS, TWIN_IMAGE_HEIGHT, TWIN_IMAGE_WIDTH

BACKENDS = ("sim", "sdk")
TASKS = ("chip", "fruit", "usb")


@RobotConfig.register_subclass("imeta_y1")
@dataclass
class ImetaY1Config(RobotConfig):
    # "sim": the MuJoCo twin (lerobot_feelworld/sim); "sdk": the arm on CAN through the vendor
    # `y1_sdk` and the DM sensors through `dmrobotics`.
    backend: str = "sim"

    # Safety (both backends; the twin's one safety module, `sim/safety.py`). Limits in the state
    # layout (joints 1-6 in rad, gripper opening in mm), the defaults are the data contract's and
    # equal the policy's `action_low/high` and `action_max_delta` (change per control step).
    action_low: list[float] = field(default_factory=lambda: list(F.IMETA_Y1_ACTION_LOW))
    action_high: list[float] = field(default_factory=lambda: list(F.IMETA_Y1_ACTION_HIGH))
    max_step_delta: list[float] = field(default_factory=lambda: list(F.IMETA_Y1_MAX_STEP_DELTA))
    # An action that arrives more than this after the observation it answers (seconds, on the
    # robot's clock) is dropped and the arm holds; None disables the check. 1/6 s = one control
    # step at 6 fps.
    planner_deadline_s: float | None = 1 / 6
    # Where `disconnect` moves the arm slowly (bounded per tick) before leaving it holding, in
    # the state layout; None = hold where it is.
    safe_pose: list[float] | None = None
    # Control steps spent moving to `safe_pose` at most.
    safe_pose_steps: int = 60

    # Tactile sensors (names in the data contract) and the grid their cloud is sampled on:
    # N = rows * cols points per sensor. On the sim the taxel grid of the pads is this grid.
    tactile_sensors: list[str] = field(default_factory=lambda: list(F.DEFAULT_TACTILE_SENSORS))
    tactile_grid: list[int] = field(default_factory=lambda: [16, 16])

    # sim backend
    task: str = "chip"
    seed: int = 0  # the first episode's scene; episode k uses seed + k
    # The twin's one default image size and cameras (sim/model.py), those of its demos and env.
    sim_cameras: list[str] = field(default_factory=lambda: list(TWIN_CAMERAS))
    image_height: int = TWIN_IMAGE_HEIGHT
    image_width: int = TWIN_IMAGE_WIDTH

    # sdk backend
    can_id: str = "can0"
    urdf_path: str | None = None
    arm_end_type: int = 1  # y1_sdk end type (gripper)
    gripper_velocity_ratio: int = 5  # SetGripperStroke's velocity_ratio
    cameras: dict[str, CameraConfig] = field(default_factory=dict)
    # DM sensor serial / device id per tactile sensor name (sdk only).
    dm_devices: dict[str, str] = field(default_factory=dict)
    pad_size_mm: list[float] = field(default_factory=lambda: [16.0, 12.0])

    def __post_init__(self):
        super().__post_init__()
        if self.backend not in BACKENDS:
            raise ValueError(f"robot.backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.task not in TASKS:
            raise ValueError(f"robot.task must be one of {TASKS}, got {self.task!r}")
        for name in ("action_low", "action_high", "max_step_delta"):
            if len(getattr(self, name)) != F.ACTION_DIM:
                raise ValueError(f"robot.{name} must have {F.ACTION_DIM} values, got {getattr(self, name)}")
        if self.safe_pose is not None and len(self.safe_pose) != F.ACTION_DIM:
            raise ValueError(f"robot.safe_pose must have {F.ACTION_DIM} values, got {self.safe_pose}")
        if self.planner_deadline_s is not None and self.planner_deadline_s <= 0:
            raise ValueError(f"robot.planner_deadline_s must be > 0 or None, got {self.planner_deadline_s}")
        if len(self.tactile_grid) != 2 or min(self.tactile_grid) < 1:
            raise ValueError(f"robot.tactile_grid must be [rows, cols] >= 1, got {self.tactile_grid}")
        bad = [c for c in self.sim_cameras if c not in F.IMETA_CAMERAS]
        if bad:
            raise ValueError(f"robot.sim_cameras must be among {list(F.IMETA_CAMERAS)}, got {bad}")
        if self.backend == "sim" and list(self.tactile_sensors) != list(F.DEFAULT_TACTILE_SENSORS):
            raise ValueError(
                f"the sim backend has the pads {list(F.DEFAULT_TACTILE_SENSORS)}, got {self.tactile_sensors}"
            )

    @property
    def n_points(self) -> int:
        return int(self.tactile_grid[0]) * int(self.tactile_grid[1])

    @property
    def camera_names(self) -> list[str]:
        return list(self.sim_cameras) if self.backend == "sim" else list(self.cameras)
