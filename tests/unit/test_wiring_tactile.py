"""The twin's contact / slip label rules (`sim/tactile.py`) on one hand-set MuJoCo contact: contact
reads the *normal* force against the noise floor, slip needs that contact and a patch speed (mm/s)
above its threshold. MuJoCo's contact list, contact force and Jacobian are replaced by fixed
values, so that each rule is tested alone (the physics is tested in test_sim_tactile.py)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

mujoco = pytest.importorskip("mujoco")

from lerobot_feelworld.sim import tactile as T  # noqa: E402

XML = """<mujoco><worldbody>
  <body name="finger"><joint type="slide" axis="1 0 0"/>
    <geom name="left_pad" type="box" size="0.0075 0.0056 0.001"/><site name="left_pad"/></body>
  <body name="object" pos="0 0 0.02"><joint type="slide" axis="1 0 0"/>
    <geom name="ball" type="sphere" size="0.01"/></body>
</worldbody></mujoco>"""


@pytest.fixture
def pad(monkeypatch):
    model = mujoco.MjModel.from_xml_string(XML)
    pad = T.TactilePad(model, "left", (4, 4), (7.5, 5.6))
    state = {"force": np.zeros(6)}
    obj_body = model.body("object").id

    def contact_force(m, data, i, out):
        out[:] = state["force"]

    def jac(m, data, jacp, jacr, point, body):
        jacp[:] = 0.0
        if body == obj_body:
            jacp[0, 0] = 1.0  # the object's point moves along world x at qvel[0] m/s

    monkeypatch.setattr(T.mujoco, "mj_contactForce", contact_force)
    monkeypatch.setattr(T.mujoco, "mj_jac", jac)

    def read(normal_n: float, tangential_n: float, speed_mm_s: float):
        # One contact, pad = geom1; contact frame rows: normal (world z = pad z), two tangents.
        state["force"] = np.array([normal_n, tangential_n, 0.0, 0.0, 0.0, 0.0])
        c = SimpleNamespace(
            geom1=pad.geom, geom2=model.geom("ball").id, pos=np.zeros(3), dist=-1e-4,
            frame=np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]]).ravel(),
        )  # fmt: skip
        data = SimpleNamespace(
            ncon=1, contact=[c], site_xmat=np.eye(3).reshape(1, 9), site_xpos=np.zeros((1, 3)),
            qvel=np.array([speed_mm_s / 1000.0, 0.0]),
        )  # fmt: skip
        return pad.read(data)

    return read


def test_contact_is_the_normal_force_above_the_noise_floor(pad):
    assert pad(1.0, 0.0, 0.0).contact
    assert not pad(0.5 * T.CONTACT_FORCE_N, 0.0, 0.0).contact
    # A tangential force does not make contact: the pad's normal force is under the floor.
    r = pad(0.5 * T.CONTACT_FORCE_N, 1.0, 0.0)
    assert not r.contact and r.normal_force == pytest.approx(0.5 * T.CONTACT_FORCE_N)


def test_slip_needs_contact_and_a_patch_speed_in_mm_s_above_the_threshold(pad):
    fast, slow = 10 * T.SLIP_SPEED_MM_S, 0.5 * T.SLIP_SPEED_MM_S
    r = pad(1.0, 0.2, fast)
    assert r.contact and r.slip and r.slip_speed == pytest.approx(fast)
    assert not pad(1.0, 0.2, slow).slip
    # Fast, but below the contact noise floor: no slip label.
    r = pad(0.5 * T.CONTACT_FORCE_N, 0.0, fast)
    assert not r.contact and not r.slip
