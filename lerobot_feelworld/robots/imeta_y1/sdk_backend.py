"""`--robot.backend=sdk`: the real arm through IMETA's `y1_sdk` (CAN) and the DM sensors through
Daimon's `dmrobotics`. Neither is on PyPI; both are imported only here, when the backend is used.

Calls made on `y1_sdk` (public `IMETA-Robotics/y1_sdk_python`, see DESIGN.md):

| robot step         | call                                                                      |
| ------------------ | ------------------------------------------------------------------------- |
| connect            | `Y1SDKInterface(can_id, urdf_path, arm_end_type, enable_arm=True)`,       |
|                    | `Init()` (False -> error), `GetJointErrorCode()` (all must be 1, enabled),|
|                    | `SetArmControlMode(ControlMode.NRT_JOINT_POSITION)`                       |
| read               | `GetJointPosition()` (7 values: 6 joints in rad + gripper in mm)          |
| execute (per tick) | `SetArmJointPosition([6 joints, gripper])`, `SetGripperStroke(mm, v)`    |
|                    | when the gripper command changes; ticks 1/30 s apart (wall clock)         |
| hold / disconnect  | `SetArmJointPosition(held)`; the arm is never disabled (`SetEnableArm`    |
|                    | is not called: a disabled arm falls)                                      |

The DM sensor calls are an assumption (the `dmrobotics` API is not public): `DMSensor` wraps
`dmrobotics.Sensor(device)` with `getDepth()` (H, W) mm, `getDeformation2D()` (H, W, 2) mm,
`getContactArea()` mm^2 and `getSlip()` bool. Adapt `DMSensor` if the installed SDK differs.
"""

from __future__ import annotations

import importlib
import logging
import time

import numpy as np

from .backend import Backend, Reading
from .config_imeta_y1 import ImetaY1Config
from .dm_maps import DMMaps, tactile_frame

logger = logging.getLogger(__name__)

TICK_S = 1 / 30
ERROR_CODES = {
    0: "disabled",
    1: "enabled",
    2: "motor disconnected",
    3: "over-voltage",
    4: "under-voltage",
    5: "over-current",
    6: "MOS over-temperature",
    7: "rotor over-temperature",
    8: "overload",
}
INSTALL = {
    "y1_sdk": "the IMETA Y1 Python SDK: build it from https://github.com/IMETA-Robotics/y1_sdk_python "
    "(its build_sdk.md; the prebuilt extension is for CPython 3.10)",
    "dmrobotics": "the Daimon DM tactile SDK `dmrobotics` (from the vendor, `pip install .` in its folder)",
}


def import_vendor(name: str):
    """Import a vendor SDK, or say what to install."""
    try:
        return importlib.import_module(name)
    except ImportError as e:
        raise ImportError(
            f"--robot.backend=sdk needs the package `{name}`, which is not installed: install {INSTALL[name]}"
        ) from e


class DMSensor:
    """One DM sensor through `dmrobotics` (assumed call names, see the module doc)."""

    def __init__(self, dm, device: str):
        self.device = device
        self.sensor = dm.Sensor(device)

    def maps(self) -> DMMaps:
        s = self.sensor
        return DMMaps(
            depth_mm=np.asarray(s.getDepth()),
            deformation_mm=np.asarray(s.getDeformation2D()),
            contact_area_mm2=float(s.getContactArea()),
            slip=bool(s.getSlip()),
        )

    def close(self) -> None:
        if hasattr(self.sensor, "disconnect"):
            self.sensor.disconnect()


class SdkBackend(Backend):
    def __init__(self, config: ImetaY1Config):
        self.config = config
        y1 = import_vendor("y1_sdk")
        dm = import_vendor("dmrobotics") if config.tactile_sensors else None
        missing = [s for s in config.tactile_sensors if s not in config.dm_devices]
        if missing:
            raise ValueError(f"--robot.dm_devices has no device for the tactile sensor(s) {missing}")
        self.arm = y1.Y1SDKInterface(
            can_id=config.can_id,
            urdf_path=config.urdf_path,
            arm_end_type=config.arm_end_type,
            enable_arm=True,
        )
        if not self.arm.Init():
            raise RuntimeError(f"y1_sdk: Init() failed on CAN interface {config.can_id!r} (is it up?)")
        codes = list(self.arm.GetJointErrorCode())
        bad = {i + 1: ERROR_CODES.get(int(c), f"code {c}") for i, c in enumerate(codes) if int(c) != 1}
        if bad:
            raise RuntimeError(f"y1_sdk: joints not ready: {bad}")
        self.arm.SetArmControlMode(y1.ControlMode.NRT_JOINT_POSITION)
        self.dm = {s: DMSensor(dm, config.dm_devices[s]) for s in config.tactile_sensors}
        from lerobot.cameras.utils import make_cameras_from_configs

        self.cameras = make_cameras_from_configs(config.cameras)
        for cam in self.cameras.values():
            cam.connect()
        self._command = self._joint_positions()
        self._gripper_sent: float | None = None

    def _joint_positions(self) -> np.ndarray:
        q = np.asarray(self.arm.GetJointPosition(), dtype=np.float64)
        if q.shape != (7,):
            raise RuntimeError(
                f"y1_sdk: GetJointPosition() gave {q.shape[0]} values, expected 7 (with gripper)"
            )
        return q

    def read(self) -> Reading:
        grid = tuple(self.config.tactile_grid)
        pad = tuple(self.config.pad_size_mm)
        frames = {s: tactile_frame(d.maps(), grid=grid, pad_size_mm=pad) for s, d in self.dm.items()}
        return Reading(
            state=self._joint_positions().astype(np.float32),
            images={name: cam.read() for name, cam in self.cameras.items()},
            tactile={s: f.points for s, f in frames.items()},
            contact=any(f.contact for f in frames.values()),
            slip=any(f.slip for f in frames.values()),
        )

    def command(self) -> np.ndarray:
        return self._command.copy()

    def _send(self, cmd: np.ndarray) -> None:
        self.arm.SetArmJointPosition([float(v) for v in cmd])
        if self._gripper_sent is None or abs(float(cmd[6]) - self._gripper_sent) > 1e-6:
            self.arm.SetGripperStroke(float(cmd[6]), velocity_ratio=self.config.gripper_velocity_ratio)
            self._gripper_sent = float(cmd[6])
        self._command = np.asarray(cmd, dtype=np.float64).copy()

    def execute(self, ticks: np.ndarray) -> None:
        for i, cmd in enumerate(ticks):
            if i:
                time.sleep(TICK_S)
            self._send(cmd)

    def hold(self) -> None:
        self._send(self._command)

    def reset(self, seed: int) -> None:
        pass  # a person resets the real scene; the arm holds

    def close(self) -> None:
        for cam in self.cameras.values():
            try:
                cam.disconnect()
            except Exception:  # noqa: BLE001 - a camera failing to close must not keep the arm busy
                logger.exception("camera disconnect failed")
        for d in self.dm.values():
            d.close()
