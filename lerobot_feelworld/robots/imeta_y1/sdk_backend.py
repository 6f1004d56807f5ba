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

Calls made on `dmrobotics` (Daimon DM sensors; the calls public integrations make, DESIGN.md):

| robot step | call                                                                              |
| ---------- | --------------------------------------------------------------------------------- |
| connect    | `Sensor(SensorOptions(dev_id, backend, mode=Mode.STANDARD | Mode.HIGH, show_fps,   |
|            | max_fps, enable_raw=False, enable_depth=True, enable_deformation, enable_shear,   |
|            | enable_force[, remote_addr, pc_host, pc_port]))` per sensor (`--robot.dm_*`);     |
|            | `reset()` (tare) only with `--robot.dm_reset_on_connect=true`                     |
| read       | `getEvents()` (networked sensors: a `remote_addr` or the `Flux` / `x5` backend),  |
|            | `getDevStatus()` (non-zero: `TactileSensorError` naming the sensor),               |
|            | `wait_for_new(last_frame_id, timeout_ms)`, `getDepth()` (H, W) mm,                |
|            | `getDeformation2D()` / `getShear()` (H, W, 2), `getForce()` (>= 6), and           |
|            | `getContactArea()`; each getter may return `(frame_id, value)` or the value alone  |
| disconnect | `disconnect()`                                                                    |

Frame ids: a frame whose id was already read (or, where the SDK gives no ids, a `wait_for_new`
that timed out) is never returned again. The backend waits once more (`wait_for_new` with the
same id), then refuses the observation with `TactileSensorError`; as the observation is refused,
no action follows and the arm holds its command. Getters that report different ids within one
read (the sensor moved on mid-read) are read again, within the same two tries.
"""

from __future__ import annotations

import importlib
import logging
import time

import numpy as np

from .backend import Backend, Reading
from .config_imeta_y1 import ImetaY1Config
from .dm_maps import SLIP_SPEED_MM_S, DMMaps, deformation_speed_mm_s, pad_maps, tactile_frame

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


class TactileSensorError(RuntimeError):
    """A DM sensor that is faulty or gives no new frame: the observation is refused."""


# Backends that stream over the network and need `getEvents()` each cycle (public integrations).
NETWORKED_BACKENDS = ("flux", "x5")
READ_TRIES = 2


def split_frame(result) -> tuple[int | None, object]:
    """A getter's result -> (frame id or None, value): both SDK return conventions."""
    if (
        isinstance(result, (tuple, list))
        and len(result) == 2
        and isinstance(result[0], (int, np.integer))
        and not isinstance(result[0], bool)
    ):
        return int(result[0]), result[1]
    return None, result


def device_id(device: str):
    """`--robot.dm_devices` value -> SensorOptions.dev_id: an index as int, a serial as str."""
    return int(device) if str(device).isdigit() else str(device)


class DMSensor:
    """One DM sensor through `dmrobotics`: options from the robot config, one fresh frame per read."""

    def __init__(self, dm, name: str, config: ImetaY1Config, clock=time.monotonic):
        self.name, self.config, self.clock = name, config, clock
        self.device = config.dm_devices[name]
        c = config
        options = dict(
            dev_id=device_id(self.device),
            backend=c.dm_backend,
            mode=dm.Mode.HIGH if c.dm_mode == "high" else dm.Mode.STANDARD,
            show_fps=c.dm_show_fps,
            max_fps=c.dm_max_fps,
            enable_raw=False,
            enable_depth=True,
            enable_deformation=c.dm_enable_deformation,
            enable_shear=c.dm_enable_shear,
            enable_force=c.dm_enable_force,
        )
        if name in c.dm_remote_addr:
            options.update(
                remote_addr=c.dm_remote_addr[name], pc_host=c.dm_pc_host, pc_port=c.dm_pc_port[name]
            )
        self.networked = name in c.dm_remote_addr or c.dm_backend.lower() in NETWORKED_BACKENDS
        self.sensor = dm.Sensor(dm.SensorOptions(**options))
        if c.dm_reset_on_connect:
            self.sensor.reset()
        self.last_frame_id = -1  # the public scripts' "nothing read yet"
        self.wrench: np.ndarray | None = None  # the last getForce() (>= 6 values), with dm_enable_force
        self._previous: tuple[float, np.ndarray | None] | None = None  # (time, deformation) for slip
        self._no_ids_logged = False

    def _label(self) -> str:
        return f"DM sensor {self.name!r} (device {self.device})"

    def _check_status(self) -> None:
        if self.networked:
            self.sensor.getEvents()
        status = self.sensor.getDevStatus()
        if int(status) != 0:
            raise TactileSensorError(
                f"{self._label()}: getDevStatus() is {status}, expected 0 (healthy); the observation is "
                "refused and the arm holds. Check the sensor's cable / network (--robot.dm_remote_addr) and "
                "restart it"
            )

    def _read(self) -> tuple[set[int], dict]:
        s, c = self.sensor, self.config
        getters = {"depth": s.getDepth, "contact_area": s.getContactArea}
        if c.dm_enable_deformation:
            getters["deformation"] = s.getDeformation2D
        if c.dm_enable_shear:
            getters["shear"] = s.getShear
        if c.dm_enable_force:
            getters["force"] = s.getForce
        ids, values = set(), {}
        for key, get in getters.items():
            fid, values[key] = split_frame(get())
            if fid is not None:
                ids.add(fid)
        return ids, values

    def maps(self) -> DMMaps:
        """The next frame not read before, as `DMMaps` (pad orientation, mm), slip included."""
        why = ""
        for _ in range(READ_TRIES):
            self._check_status()
            got_new = self.sensor.wait_for_new(self.last_frame_id, timeout_ms=self.config.dm_wait_timeout_ms)
            ids, values = self._read()
            missing = [k for k, v in values.items() if v is None]
            if len(ids) > 1:
                why = f"its getters reported different frame ids {sorted(ids)} within one read"
            elif ids and ids == {self.last_frame_id}:
                why = f"frame {self.last_frame_id} again (already read)"
            elif not ids and got_new is False:
                why = f"no new frame within {self.config.dm_wait_timeout_ms} ms (the SDK gives no frame ids)"
            elif missing:
                why = f"no value yet from {missing}"
            else:
                break
            logger.debug("%s: %s; waiting again", self._label(), why)
        else:
            raise TactileSensorError(
                f"{self._label()}: {why} after {READ_TRIES} tries of wait_for_new(timeout_ms="
                f"{self.config.dm_wait_timeout_ms}); the observation is refused (a stale frame is never "
                "recorded twice) and the arm holds"
            )
        if ids:
            self.last_frame_id = ids.pop()
        elif not self._no_ids_logged:
            self._no_ids_logged = True
            logger.warning(
                "%s gives no frame ids: only wait_for_new's timeout tells a stale frame", self._label()
            )
        return self._frame(values)

    def _frame(self, values: dict) -> DMMaps:
        c = self.config
        depth = np.asarray(values["depth"], dtype=np.float64)
        if "shear" in values and np.asarray(values["shear"]).shape != (*depth.shape, 2):
            raise TactileSensorError(
                f"{self._label()}: getShear() gave shape {np.asarray(values['shear']).shape}, "
                f"expected {(*depth.shape, 2)}"
            )
        if "force" in values:
            wrench = np.asarray(values["force"], dtype=np.float64).reshape(-1)
            if wrench.size < 6:
                raise TactileSensorError(
                    f"{self._label()}: getForce() gave {wrench.size} values, expected a wrench of at least 6"
                )
            self.wrench = wrench
        try:
            maps = pad_maps(
                depth,
                values.get("deformation"),
                values["contact_area"],
                pad_size_mm=tuple(c.pad_size_mm),
                units=c.dm_map_units,
            )
        except ValueError as e:
            raise TactileSensorError(f"{self._label()}: {e}") from e
        now = self.clock()
        if self._previous is not None:
            t0, previous = self._previous
            speed = deformation_speed_mm_s(previous, maps.deformation_mm, maps.depth_mm, now - t0)
            maps.slip = speed > SLIP_SPEED_MM_S
        self._previous = (now, maps.deformation_mm)
        return maps

    def close(self) -> None:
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
        self.dm = {s: DMSensor(dm, s, config) for s in config.tactile_sensors}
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
        try:
            frames = {s: tactile_frame(d.maps(), grid=grid, pad_size_mm=pad) for s, d in self.dm.items()}
        except TactileSensorError:
            self.hold()  # no observation, no action: the arm keeps its command
            raise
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
            try:
                d.close()
            except Exception:  # noqa: BLE001 - one sensor failing to close must not skip the others
                logger.exception("%s: disconnect failed", d._label())
