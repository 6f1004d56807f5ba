"""The `sdk` backend without hardware: the error when the vendor packages are missing, and the
call mapping on fake `y1_sdk` / `dmrobotics` modules that record every call (the SDK's names
are DESIGN.md's; the `dmrobotics` names are this project's assumption, see sdk_backend.py)."""

import sys
import types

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


class FakeSensor:
    def __init__(self, device):
        self.device = device

    def getDepth(self):
        d = np.zeros((240, 320))
        d[100:140, 140:180] = 0.5
        return d

    def getDeformation2D(self):
        return np.zeros((240, 320, 2))

    def getContactArea(self):
        return 12.0

    def getSlip(self):
        return False


@pytest.fixture
def vendor(monkeypatch):
    log: list = []
    codes = [1] * 7
    y1 = types.ModuleType("y1_sdk")
    y1.ControlMode = types.SimpleNamespace(
        GRAVITY_COMPENSATION="GRAVITY_COMPENSATION", NRT_JOINT_POSITION="NRT_JOINT_POSITION"
    )
    y1.Y1SDKInterface = lambda **kw: FakeArm(log, codes, **kw)
    dm = types.ModuleType("dmrobotics")
    dm.Sensor = FakeSensor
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
