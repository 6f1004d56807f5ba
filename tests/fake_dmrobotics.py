"""A fake `dmrobotics` (Daimon DM tactile SDK) with the signatures public integrations use
(DESIGN.md): `SensorOptions(...)` keyword fields, `Mode`, `Sensor(options)` with `getEvents`,
`getDevStatus`, `wait_for_new(last_frame_id, timeout_ms=...)`, the map getters, `reset` and
`disconnect`. `tuples=True` makes every getter return `(frame_id, value)`, `tuples=False` the
value alone: the two conventions seen. Every call is logged in `Sensor.calls`.

The sensor streams: each `wait_for_new` finds a new frame unless `stalled` is set; `advance_mid_read`
makes the frame change between two getters of one read (a torn read)."""

from __future__ import annotations

import enum
import types

import numpy as np

H, W = 240, 320  # the public calibration's map: 20 px per mm on a 16 x 12 mm pad

OPTION_FIELDS = (
    "dev_id",
    "backend",
    "mode",
    "show_fps",
    "max_fps",
    "enable_raw",
    "enable_deformation",
    "enable_depth",
    "enable_shear",
    "enable_force",
    "remote_addr",
    "pc_host",
    "pc_port",
)


class Mode(enum.Enum):
    STANDARD = 0
    HIGH = 1


class SensorOptions:
    def __init__(self, **kw):
        unknown = set(kw) - set(OPTION_FIELDS)
        if unknown:
            raise TypeError(f"SensorOptions got unexpected keyword(s) {sorted(unknown)}")
        for k in OPTION_FIELDS:
            setattr(self, k, kw.get(k))
        self.given = dict(kw)


def press(h: int = H, w: int = W, depth_mm: float = 0.5) -> np.ndarray:
    """A flat indenter pressed `depth_mm` into the middle of the pad (image orientation)."""
    d = np.zeros((h, w))
    d[100:140, 140:180] = depth_mm
    return d


class Sensor:
    instances: list[Sensor] = []

    def __init__(self, options: SensorOptions):
        if not isinstance(options, SensorOptions):
            raise TypeError(f"Sensor expects SensorOptions, got {type(options).__name__}")
        self.options = options
        self.calls: list[tuple] = [("Sensor", options.given)]
        self.tuples = True
        self.status = 0
        self.stalled = False
        self.advance_mid_read = False
        self.frame_id = 0
        self.depth = press()
        self.deformation = np.zeros((H, W, 2))
        self.shear = np.zeros((H, W, 2))
        self.force = np.arange(6.0)
        self.contact_area = 12.0
        Sensor.instances.append(self)

    def _ret(self, value, getter: str):
        self.calls.append((getter,))
        fid = self.frame_id
        if self.advance_mid_read:
            self.frame_id += 1
        return (fid, value) if self.tuples else value

    def getEvents(self):
        self.calls.append(("getEvents",))
        return None, None

    def getDevStatus(self):
        self.calls.append(("getDevStatus",))
        return self.status

    def wait_for_new(self, last_frame_id, timeout_ms=500):
        self.calls.append(("wait_for_new", last_frame_id, timeout_ms))
        if self.stalled:
            return False
        if self.frame_id <= last_frame_id:
            self.frame_id = last_frame_id + 1
        return True

    def getDepth(self):
        return self._ret(self.depth.copy(), "getDepth")

    def getDeformation2D(self):
        return self._ret(self.deformation.copy(), "getDeformation2D")

    def getShear(self):
        return self._ret(self.shear.copy(), "getShear")

    def getForce(self):
        return self._ret(self.force.copy(), "getForce")

    def getContactArea(self):
        return self._ret(self.contact_area, "getContactArea")

    def reset(self):
        self.calls.append(("reset",))

    def disconnect(self):
        self.calls.append(("disconnect",))


def module() -> types.ModuleType:
    """A fresh `dmrobotics` module (its `Sensor.instances` list emptied)."""
    Sensor.instances = []
    m = types.ModuleType("dmrobotics")
    m.Sensor, m.SensorOptions, m.Mode = Sensor, SensorOptions, Mode
    return m
