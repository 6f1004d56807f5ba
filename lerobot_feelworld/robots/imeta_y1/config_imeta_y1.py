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

from .dm_maps import MAP_UNITS

BACKENDS = ("sim", "sdk")
DM_MODES = ("standard", "high")
TASKS = ("chip", "fruit", "usb")


@RobotConfig.register_subclass("imeta_y1")
@dataclass
class ImetaY1Config(RobotConfig):
    # "sim": the MuJoCo twin (lerobot_feelworld/sim); "sdk": the arm on CAN through the vendor
    # `y1_sdk` and the DM sensors through `dmrobotics`.
    backend: str = "sim"

    # Safety (both backends; the twin's one safety module, `sim/safety.py`). Limits in the state
    # layout (joints 1-6 in rad, gripper opening in mm), the defaults are the data contract's and
    # equal the policy's `action_low/high`; the policy's per-step bound (from its training data by
    # default) lies within `max_step_delta` (change per control step).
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
    # DM sensors through `dmrobotics` (sdk only): each becomes
    # `Sensor(SensorOptions(dev_id, backend, mode, show_fps, max_fps, enable_raw=False,
    # enable_depth=True, enable_deformation, enable_shear, enable_force[, remote_addr, pc_host,
    # pc_port]))`, see sdk_backend.py. Depth is always on: the cloud is made from it.
    # Device id per tactile sensor name: a serial ("S2508080077") or an index ("0", passed as int).
    dm_devices: dict[str, str] = field(default_factory=dict)
    dm_backend: str = "cpu"  # SensorOptions.backend: "cpu", "cuda", "Flux" (networked), ...
    dm_mode: str = "standard"  # SensorOptions.mode: "standard" (Mode.STANDARD) or "high" (Mode.HIGH)
    dm_max_fps: int = 30  # SensorOptions.max_fps (the device gives up to 120 Hz)
    dm_show_fps: bool = False
    dm_enable_deformation: bool = True  # in-plane displacement: moves the cloud's x, y; slip
    dm_enable_shear: bool = False  # read and shape-checked only (not in the data contract)
    dm_enable_force: bool = False  # the wrench (>= 6 values), kept as `DMSensor.wrench` only
    # Networked sensors: sensor name -> "host:port" of the sensor's server, and the PC's address
    # the frames stream back to (one pc_port per sensor). Empty: a local (USB) sensor.
    dm_remote_addr: dict[str, str] = field(default_factory=dict)
    dm_pc_host: str | None = None
    dm_pc_port: dict[str, int] = field(default_factory=dict)
    # How long one `wait_for_new` waits for a frame newer than the last one read (ms). A frame
    # whose id was already read is never returned twice: the backend waits once more, then
    # refuses the observation (`TactileSensorError`; no action follows, the arm holds).
    dm_wait_timeout_ms: int = 200
    # Units of the SDK's deformation / shear maps and contact area, see `dm_maps.MAP_UNITS`.
    dm_map_units: str = "mm"
    # Tare each sensor (`reset()`) on connect; only with nothing touching the pads.
    dm_reset_on_connect: bool = False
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
        if self.dm_mode not in DM_MODES:
            raise ValueError(f"robot.dm_mode must be one of {DM_MODES}, got {self.dm_mode!r}")
        if self.dm_map_units not in MAP_UNITS:
            raise ValueError(f"robot.dm_map_units must be one of {MAP_UNITS}, got {self.dm_map_units!r}")
        if self.dm_max_fps < 1 or self.dm_wait_timeout_ms < 1:
            raise ValueError(
                f"robot.dm_max_fps and robot.dm_wait_timeout_ms must be >= 1, got {self.dm_max_fps}, "
                f"{self.dm_wait_timeout_ms}"
            )
        no_port = [s for s in self.dm_remote_addr if s not in self.dm_pc_port]
        if no_port or (self.dm_remote_addr and not self.dm_pc_host):
            raise ValueError(
                "robot.dm_remote_addr (networked DM sensors) needs robot.dm_pc_host and a robot.dm_pc_port "
                f"per sensor; missing: {no_port or 'dm_pc_host'}"
            )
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
