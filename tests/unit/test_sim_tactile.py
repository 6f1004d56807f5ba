"""The twin's tactile pads against a fixed box: contact and indentation, a flat grid in free
space, slip when dragged along the box in contact."""

import numpy as np
import pytest

import lerobot_feelworld.sim  # noqa: E402,F401  (chooses the GL backend before mujoco loads)

pytest.importorskip("mujoco")

from lerobot_feelworld.sim import tactile as T  # noqa: E402
from lerobot_feelworld.sim.core import TOOL_DOWN, TwinSim  # noqa: E402
from lerobot_feelworld.sim.tasks import Task  # noqa: E402

BOX = np.array([0.33, 0.0, 0.06])  # centre of the fixed box (m)
BOX_HALF_Y = 0.010  # half width across the fingers: 20 mm


class FixedBox(Task):
    """A box welded to the world between the fingers (no joint)."""

    def __init__(self):
        super().__init__("probe", "press the pads on a fixed box")

    def objects_xml(self):
        x, y, z = BOX
        return f'<body name="box" pos="{x} {y} {z}"><geom name="box" type="box" size="0.03 {BOX_HALF_Y} 0.03"/></body>'

    def bind(self, model):
        super().bind(model)
        self.obj_geoms = {model.geom("box").id}

    def reset(self, model, data, rng, sim, overrides=None):
        sim.place_gripper(BOX + np.array([0, 0, 0.0]), opening_mm=60.0)

    def outcome(self, model, data):
        return "missed"


@pytest.fixture(scope="module")
def sim():
    s = TwinSim(FixedBox(), taxels=(16, 16))
    yield s
    s.close()


def _squeeze(sim, opening_mm, steps=6):
    target = sim.command.copy()
    target[6] = opening_mm
    for _ in range(steps):
        sim.step(target)


def test_free_space_is_flat_and_without_contact(sim):
    sim.reset(0)
    _squeeze(sim, 60.0, steps=2)
    for name, r in sim.tactile().items():
        pad = sim.pads[name]
        assert not r.contact and not r.slip, name
        np.testing.assert_array_equal(r.points, pad.grid)
    grid = sim.pads["left_finger"].grid
    assert grid.shape == (256, 3) and grid.dtype == np.float32
    # The grid covers the pad, in mm, centred on the pad (x along the tool axis, y across).
    assert np.allclose(grid[:, :2].min(axis=0), [-7.5, -5.625]) and np.allclose(grid[:, 2], 0)


def test_pressed_pad_reports_contact_and_indentation(sim):
    sim.reset(0)
    _squeeze(sim, 2 * BOX_HALF_Y * 1000 - 6.0)  # 3 mm past the box faces per finger: ~3 N
    for name, r in sim.tactile().items():
        pad = sim.pads[name]
        assert r.contact, name
        assert 1.0 < r.normal_force < 10.0, (name, r.normal_force)
        dz = r.points[:, 2] - pad.grid[:, 2]
        # Indentation is negative z (into the gel), by MuJoCo's penetration (a fraction of a mm).
        assert dz.min() < -0.05 and dz.max() <= 1e-6, (name, dz.min(), dz.max())
        # The whole pad lies on the box face: most taxels are indented.
        assert (dz < -0.01).mean() > 0.5
        assert not r.slip
    assert sim.contact() and not sim.slip()


def test_harder_press_indents_deeper(sim):
    depths = []
    for squeeze_mm in (2.0, 8.0):
        sim.reset(0)
        _squeeze(sim, 2 * BOX_HALF_Y * 1000 - squeeze_mm)
        r = sim.tactile()["left_finger"]
        depths.append((r.normal_force, -float(r.points[:, 2].min())))
    assert depths[1][0] > depths[0][0] * 2 and depths[1][1] > depths[0][1]


def test_dragging_along_the_box_in_contact_is_slip(sim):
    sim.reset(0)
    _squeeze(sim, 2 * BOX_HALF_Y * 1000 - 4.0)
    assert sim.contact() and not sim.slip()
    pos = sim.tcp()[0]
    slips, shear = [], []
    q = sim.command[:6].copy()
    for k in range(1, 6):  # drag along world x (along the pad's y) at 30 mm/s
        q = sim.ik(pos + np.array([0.005 * k, 0, 0]), TOOL_DOWN, q0=q)
        target = np.concatenate([q, [sim.command[6]]])

        def on_tick(s, cmd):
            slips.append(s.slip())
            shear.append(s.tactile()["left_finger"].tangential_force)

        sim.step(target, on_tick)
    assert sim.contact()
    assert np.mean(slips) > 0.5, slips
    r = sim.tactile()["left_finger"]
    assert r.slip_speed > T.SLIP_SPEED_MM_S
    # Friction shears the gel: taxels move along the pad, not only into it.
    assert np.abs(r.points[:, :2] - sim.pads["left_finger"].grid[:, :2]).max() > 0.05
    assert max(shear) > 0.5
