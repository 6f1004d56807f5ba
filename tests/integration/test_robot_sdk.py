"""The `sdk` backend without hardware: the error when the vendor packages are missing, and the
call mapping on fake `y1_sdk` / `dmrobotics` modules that record every call (the names are
DESIGN.md's, from the public SDKs and their integrations; `dmrobotics` is `fake_dmrobotics.py`)."""

import sys
import types

import fake_dmrobotics
import numpy as np
import pytest

import lerobot_policy_feelworld  # noqa: F401
from lerobot_feelworld import features as F
from lerobot_feelworld.robots.imeta_y1 import ImetaY1, ImetaY1Config, sdk_backend
from lerobot_feelworld.sim.safety import UnsafeActionError
from lerobot_feelworld.teleoperators import ImetaY1Leader, ImetaY1LeaderConfig

START = [0.1, -1.0, 1.2, -0.5, 0.0, 0.3, 40.0]


class FakeArm:
    def __init__(self, log, codes, **kw):
        self.log, self.codes, self.q = log, codes, list(START)
        log.append(("Y1SDKInterface", kw))

    def Init(self):
        self.log.append(("Init",))
        return True

    def GetJointErrorCode(self):
        return list(self.codes)

    def SetArmControlMode(self, mode):
        self.log.append(("SetArmControlMode", mode))

    def GetJointPosition(self):
        return list(self.q)

    def SetArmJointPosition(self, q):
        self.log.append(("SetArmJointPosition", list(q)))
        self.q = list(q)

    def SetGripperStroke(self, mm, velocity_ratio=5):
        self.log.append(("SetGripperStroke", mm, velocity_ratio))

    def SetEnableArm(self, on):
        self.log.append(("SetEnableArm", on))


@pytest.fixture
def vendor(monkeypatch):
    log: list = []
    codes = [1] * 7
    y1 = types.ModuleType("y1_sdk")
    y1.ControlMode = types.SimpleNamespace(
        GRAVITY_COMPENSATION="GRAVITY_COMPENSATION", NRT_JOINT_POSITION="NRT_JOINT_POSITION"
    )
    y1.Y1SDKInterface = lambda **kw: FakeArm(log, codes, **kw)
    dm = fake_dmrobotics.module()
    monkeypatch.setitem(sys.modules, "y1_sdk", y1)
    monkeypatch.setitem(sys.modules, "dmrobotics", dm)
    monkeypatch.setattr(sdk_backend.time, "sleep", lambda s: log.append(("sleep", s)))
    return log, codes


def sdk_robot(clock=None, **kw):
    cfg = ImetaY1Config(
        backend="sdk", can_id="can3", dm_devices={"left_finger": "DM-1", "right_finger": "DM-2"}, **kw
    )
    return ImetaY1(cfg, clock=clock)


def test_missing_sdk_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "y1_sdk", None)  # import fails as if not installed
    r = sdk_robot()
    with pytest.raises(ImportError, match="needs the package `y1_sdk`.*y1_sdk_python"):
        r.connect()
    monkeypatch.setitem(sys.modules, "y1_sdk", types.ModuleType("y1_sdk"))
    monkeypatch.setitem(sys.modules, "dmrobotics", None)
    with pytest.raises(ImportError, match="`dmrobotics`"):
        sdk_robot().connect()


def test_connect_reads_and_sends_through_the_sdk(vendor):
    log, _ = vendor
    t = [0.0]
    r = sdk_robot(clock=lambda: t[0])
    r.connect()
    assert log[0] == (
        "Y1SDKInterface",
        {"can_id": "can3", "urdf_path": None, "arm_end_type": 1, "enable_arm": True},
    )
    assert ("SetArmControlMode", "NRT_JOINT_POSITION") in log
    obs = r.get_observation()
    assert [obs[k] for k in F.JOINT_NAMES] == pytest.approx(START)
    assert obs["contact.pos"] == 1.0 and obs["slip.pos"] == 0.0
    assert min(obs[k] for k in obs if k.startswith("tactile.left_finger.") and k.endswith(".z.pos")) == -0.5
    del log[:]
    target = np.array(START) + np.array([1.0, 0, 0, 0, 0, 0, 30.0])
    r.send_action(dict(zip(F.JOINT_NAMES, target, strict=True)))
    sent = [c[1] for c in log if c[0] == "SetArmJointPosition"]
    assert len(sent) == 5  # one control step over five ticks ...
    assert [c for c in log if c[0] == "sleep"] == [("sleep", 1 / 30)] * 4  # ... 1/30 s apart
    np.testing.assert_allclose(np.diff(np.array([START, *sent])[:, 0]), 0.05)  # 0.25 rad / 5 ticks
    assert sent[-1][6] == pytest.approx(56.0)  # +16 mm per step
    strokes = [c for c in log if c[0] == "SetGripperStroke"]
    assert strokes[-1][1] == pytest.approx(56.0) and strokes[-1][2] == 5
    # Refused and late actions hold: the held command is sent again, nothing new.
    del log[:]
    bad = dict(zip(F.JOINT_NAMES, target, strict=True))
    bad["joint_1.pos"] = float("nan")
    r.get_observation()
    with pytest.raises(UnsafeActionError):
        r.send_action(bad)
    assert [c[1] for c in log if c[0] == "SetArmJointPosition"] == [sent[-1]]
    # Disconnect holds; the arm is never disabled (it would fall).
    del log[:]
    r.disconnect()
    assert [c[1] for c in log if c[0] == "SetArmJointPosition"] == [sent[-1]]
    assert not any(c[0] == "SetEnableArm" for c in log)


def test_joint_errors_refuse_to_connect(vendor):
    _, codes = vendor
    codes[2] = 5
    with pytest.raises(RuntimeError, match="3: 'over-current'"):
        sdk_robot().connect()


def test_missing_dm_device_named(vendor):
    r = ImetaY1(ImetaY1Config(backend="sdk", dm_devices={"left_finger": "DM-1"}))
    with pytest.raises(ValueError, match="right_finger"):
        r.connect()


def test_leader_arm_in_gravity_compensation(vendor):
    log, _ = vendor
    t = ImetaY1Leader(ImetaY1LeaderConfig(can_id="can1"))
    t.connect()
    assert ("SetArmControlMode", "GRAVITY_COMPENSATION") in log
    assert list(t.get_action().values()) == pytest.approx(START)


# ---------------------------------------------------------------- DM sensors (dmrobotics)
def sensors():
    """The fake DM sensors the last connect built, by dev_id."""
    return {s.options.dev_id: s for s in fake_dmrobotics.Sensor.instances}


def test_sensor_options_from_the_config(vendor):
    r = sdk_robot(
        dm_backend="Flux",
        dm_mode="high",
        dm_max_fps=60,
        dm_enable_shear=True,
        dm_enable_force=True,
        dm_remote_addr={"left_finger": "192.168.127.10:50051"},
        dm_pc_host="192.168.127.100",
        dm_pc_port={"left_finger": 60000},
    )
    r.connect()
    left, right = sensors()["DM-1"], sensors()["DM-2"]
    assert left.calls[0] == (
        "Sensor",
        {
            "dev_id": "DM-1",
            "backend": "Flux",
            "mode": fake_dmrobotics.Mode.HIGH,
            "show_fps": False,
            "max_fps": 60,
            "enable_raw": False,
            "enable_depth": True,
            "enable_deformation": True,
            "enable_shear": True,
            "enable_force": True,
            "remote_addr": "192.168.127.10:50051",
            "pc_host": "192.168.127.100",
            "pc_port": 60000,
        },
    )
    assert "remote_addr" not in right.calls[0][1]  # a sensor without remote_addr gets none
    r.get_observation()
    # The Flux backend streams over the network: getEvents each cycle, before the status.
    names = [c[0] for c in left.calls]
    assert names[1:4] == ["getEvents", "getDevStatus", "wait_for_new"]
    assert {"getShear", "getForce"} <= set(names)
    np.testing.assert_array_equal(r.backend.dm["left_finger"].wrench, np.arange(6.0))
    r.disconnect()
    assert left.calls[-1] == ("disconnect",) and right.calls[-1] == ("disconnect",)


def test_local_sensor_defaults(vendor):
    r = ImetaY1(ImetaY1Config(backend="sdk", dm_devices={"left_finger": "0", "right_finger": "S2508080077"}))
    r.connect()
    opts = sensors()[0].calls[0][1]  # an index becomes an int dev_id, a serial stays a string
    assert "S2508080077" in sensors()
    assert (
        opts["backend"] == "cpu" and opts["mode"] is fake_dmrobotics.Mode.STANDARD and opts["max_fps"] == 30
    )
    assert not opts["enable_shear"] and not opts["enable_force"] and "pc_host" not in opts
    r.get_observation()
    calls = [c[0] for c in sensors()[0].calls]
    assert "getEvents" not in calls and "getShear" not in calls and "getForce" not in calls
    assert ("wait_for_new", -1, 200) in sensors()[0].calls


def test_networked_sensor_needs_the_pc_side():
    with pytest.raises(ValueError, match="dm_pc_port.*left_finger"):
        ImetaY1Config(backend="sdk", dm_remote_addr={"left_finger": "h:1"}, dm_pc_host="pc")


@pytest.mark.parametrize("tuples", [True, False], ids=["frame_id_and_value", "value_alone"])
def test_both_return_conventions_give_the_same_observation(vendor, tuples):
    r = sdk_robot()
    r.connect()
    for s in sensors().values():
        s.tuples = tuples
        s.depth = np.zeros((240, 320))
        s.depth[100:140, 0:40] = 0.7  # image columns 0-40 of 320: the pad's x edge, -8 .. -6 mm
    obs = r.get_observation()
    pts = np.array([obs[k] for k in obs if k.startswith("tactile.left_finger.")]).reshape(-1, 3)
    deepest = pts[np.argmin(pts[:, 2])]
    assert deepest[2] == pytest.approx(-0.7)
    # The map's long side (W = 320 px) is the pad's x (16 mm), its rows the pad's y (12 mm).
    assert -8.0 < deepest[0] < -6.0 and abs(deepest[1]) < 1.0
    assert obs["contact.pos"] == 1.0
    if tuples:
        assert r.backend.dm["left_finger"].last_frame_id == 0


@pytest.mark.parametrize("tuples", [True, False], ids=["frame_id_and_value", "value_alone"])
def test_a_stale_frame_is_refused_and_the_arm_holds(vendor, tuples):
    log, _ = vendor
    r = sdk_robot()
    r.connect()
    left = sensors()["DM-1"]
    left.tuples = tuples
    r.get_observation()
    left.stalled = True  # the sensor stops: the frame in its buffer was read already
    del log[:]
    with pytest.raises(
        sdk_backend.TactileSensorError, match="'left_finger' \\(device DM-1\\).*never recorded twice"
    ):
        r.get_observation()
    waits = [c for c in left.calls if c[0] == "wait_for_new"]
    assert len(waits) == 3 and waits[-1] == waits[-2]  # one wait on connect's read, two on the stale one
    assert [c[1] for c in log if c[0] == "SetArmJointPosition"] == [START]  # the held command, nothing new
    left.stalled = False
    r.get_observation()  # a new frame is read again


def test_frame_ids_that_change_mid_read_are_refused(vendor):
    r = sdk_robot()
    r.connect()
    sensors()["DM-2"].advance_mid_read = True
    with pytest.raises(sdk_backend.TactileSensorError, match="'right_finger'.*different frame ids"):
        r.get_observation()


def test_device_fault_names_the_sensor(vendor):
    log, _ = vendor
    r = sdk_robot()
    r.connect()
    sensors()["DM-2"].status = 3
    del log[:]
    with pytest.raises(
        sdk_backend.TactileSensorError, match="'right_finger' \\(device DM-2\\): getDevStatus\\(\\) is 3"
    ):
        r.get_observation()
    assert [c[1] for c in log if c[0] == "SetArmJointPosition"] == [START]
    assert not any(c[0] == "wait_for_new" for c in sensors()["DM-2"].calls)


def test_short_wrench_is_refused(vendor):
    r = sdk_robot(dm_enable_force=True)
    r.connect()
    sensors()["DM-1"].force = np.zeros(3)
    with pytest.raises(sdk_backend.TactileSensorError, match="getForce\\(\\) gave 3 values"):
        r.get_observation()


def test_deformation_in_pixels_and_slip(vendor, monkeypatch):
    t = [0.0]
    r = sdk_robot(dm_map_units="px")
    r.connect()
    for d in r.backend.dm.values():
        d.clock = lambda: t[0]
    left = sensors()["DM-1"]
    left.deformation[..., 0] = 20.0  # 20 px along the image's x = 1 mm along the pad's x
    left.contact_area = 4000.0  # pixels: 10 mm^2 at 20 px per mm, in contact
    obs = r.get_observation()
    still = r.get_observation()
    assert obs["slip.pos"] == 0.0 and still["slip.pos"] == 0.0  # in contact, not moving
    pts = np.array([obs[k] for k in obs if k.startswith("tactile.left_finger.")]).reshape(16, 16, 3)
    xs = (np.floor((np.arange(16) + 0.5) * 20) + 0.5) / 320 * 16 - 8  # the sampled pixels' centres
    np.testing.assert_allclose(pts[:, 0, 0], xs + 1.0, atol=1e-5)
    # The gel's surface moves under the contact: 2.4 px = 0.12 mm along y in 1/30 s, 3.6 mm/s > 3 mm/s.
    t[0] += 1 / 30
    left.deformation[..., 1] += 2.4
    assert r.get_observation()["slip.pos"] == 1.0
    t[0] += 1 / 30
    left.deformation[..., 1] += 1.2  # 0.06 mm in 1/30 s = 1.8 mm/s: held, not slipping
    assert r.get_observation()["slip.pos"] == 0.0
    left.contact_area = 12.0  # 0.03 mm^2: a pixel count under the 1 mm^2 contact threshold
    assert r.get_observation()["contact.pos"] == 0.0
