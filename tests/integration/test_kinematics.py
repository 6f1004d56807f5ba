"""The arm's pure kinematics (`lerobot_feelworld.kinematics`) against the MuJoCo twin, and the
tool-space action space (`planning.action_space.ToolSpace`) built on it."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from lerobot_feelworld import kinematics as K
from lerobot_feelworld.planning.action_space import ToolSettings, ToolSpace, ToolStepScale, build_space
from lerobot_feelworld.planning.cem import cem
from lerobot_feelworld.sim.core import READY_Q, TwinSim


@pytest.fixture(scope="module")
def sim():
    s = TwinSim("chip")
    yield s
    s.close()


def _twin_tcp(sim, q):
    d = sim._ik_data
    d.qpos[sim.arm_qadr] = q
    mujoco.mj_kinematics(sim.model, d)
    return sim.tcp(d)


def test_forward_kinematics_equals_the_twins(sim):
    rng = np.random.default_rng(0)
    for _ in range(12):
        q = READY_Q + rng.normal(0.0, 0.4, 6)
        p, r = _twin_tcp(sim, q)
        pk, rk = K.forward(torch.from_numpy(q))
        np.testing.assert_allclose(pk.numpy(), p, atol=1e-5)  # MuJoCo's frames are float quaternions
        np.testing.assert_allclose(rk.numpy(), r, atol=1e-5)


def test_jacobian_is_the_derivative_of_forward_kinematics():
    q = torch.from_numpy(READY_Q + 0.1)
    jac, p, r = K.jacobian(q)
    eps = 1e-6
    for i in range(6):
        dq = torch.zeros(6, dtype=torch.float64)
        dq[i] = eps
        p2, r2 = K.forward(q + dq)
        torch.testing.assert_close(jac[:3, i], (p2 - p) / eps, atol=1e-5, rtol=0)
        # angular part: the rotation's change r2 r^T = I + [w eps]_x
        w = r2 @ r.T
        omega = torch.stack([w[2, 1] - w[1, 2], w[0, 2] - w[2, 0], w[1, 0] - w[0, 1]]) / (2 * eps)
        torch.testing.assert_close(jac[3:, i], omega, atol=1e-5, rtol=0)


def test_ik_reaches_a_reachable_target_within_a_tenth_of_a_millimetre(sim):
    rng = np.random.default_rng(1)
    q0 = torch.from_numpy(np.asarray(sim.command[:6]))
    targets = q0 + torch.from_numpy(rng.normal(0.0, 0.15, (16, 6)))
    p, r = K.forward(targets)
    q = K.ik(p, r, q0.expand(16, 6))
    p2, r2 = K.forward(q)
    assert (p2 - p).norm(dim=-1).max() < 1e-4
    assert K.orientation_error(r2, r).norm(dim=-1).max() < 1e-3
    # the twin agrees with the solution
    for i in range(16):
        np.testing.assert_allclose(_twin_tcp(sim, q[i].numpy())[0], p[i].numpy(), atol=1e-4)


def test_the_twins_ik_is_the_pure_module(sim):
    """The twin (its experts, play, exploration) solves its IK with the pure module the planner's
    tool space and the real arm use, within the twin's own joint limits."""
    q0 = np.asarray(sim.command[:6], dtype=np.float64)
    p, r = K.forward(torch.from_numpy(q0 + 0.1))
    got = sim.ik(p.numpy(), r.numpy(), q0=q0)
    low, high = (tuple(v[:6]) for v in (sim.safety.limits.low, sim.safety.limits.high))
    want = K.ik(p, r, torch.from_numpy(q0), low=low, high=high).numpy()
    np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(_twin_tcp(sim, got)[0], p.numpy(), atol=1e-4)


def test_ik_holds_the_joint_limits():
    q0 = torch.tensor(READY_Q)
    p, r = K.forward(q0)
    low, high = q0 - 0.05, q0 + 0.05  # a target 10 cm away needs more than +-0.05 rad
    q = K.ik(p + torch.tensor([0.1, 0.0, -0.05], dtype=torch.float64), r, q0, iters=100, low=low, high=high)
    assert (q >= low - 1e-12).all() and (q <= high + 1e-12).all()
    assert ((q - low).abs() < 1e-9).any() or ((q - high).abs() < 1e-9).any()  # some limit binds
    full = K.ik(far := p + torch.tensor([0.1, 0.0, -0.05], dtype=torch.float64), r, q0)
    assert (K.forward(full)[0] - far).norm() < 1e-4  # with the URDF's limits it is reachable


def _space(sim, **kw):
    start = torch.tensor([*sim.command[:6], 30.0], dtype=torch.float32).view(1, 7)
    mean, std = torch.zeros(7), torch.ones(7)  # identity normalisation
    return ToolSpace(start, mean, std, **kw), start


def test_a_zero_displacement_gives_the_last_command(sim):
    space, start = _space(sim)
    z = space.hold(1, 4).unsqueeze(1).expand(1, 3, 4, space.dim)
    cmd = space.to_command(z)
    torch.testing.assert_close(cmd, start.view(1, 1, 1, 7).expand(1, 3, 4, 7), atol=1e-6, rtol=0)


def test_a_displacement_moves_the_tool_by_that_much_and_holds_its_orientation(sim):
    scale = ToolStepScale(position_m=0.01, yaw_rad=0.05, gripper_mm=4.0)
    space, start = _space(sim, scale=scale, ik_iters=10)
    z = torch.zeros(1, 1, 3, space.dim)
    z[..., 0] = 1.0  # +1 cm in x per step
    z[..., 2] = -0.5  # -5 mm in z per step
    z[..., -1] = -1.0  # close 4 mm per step
    cmd = space.to_command(z)[0, 0].double()
    p0, r0 = K.forward(start[0, :6].double())
    p, r = K.forward(cmd[:, :6])
    for k in range(3):
        expected = p0 + (k + 1) * torch.tensor([0.01, 0.0, -0.005], dtype=torch.float64)
        assert (p[k] - expected).norm() < 1e-4
        assert K.orientation_error(r[k], r0).norm() < 1e-3
    torch.testing.assert_close(
        cmd[:, 6], torch.tensor([26.0, 22.0, 18.0], dtype=torch.float64), atol=1e-5, rtol=0
    )


def test_tool_space_bounds_hold(sim):
    scale = ToolStepScale(position_m=0.01, yaw_rad=0.05, gripper_mm=4.0)
    joint_step = torch.full((6,), 0.02, dtype=torch.float64)
    space, start = _space(sim, scale=scale, bound=1.5, joint_max_delta=joint_step, gripper_max_delta=5.0)
    z = space.clip(torch.randn(1, 64, 5, space.dim, generator=torch.Generator().manual_seed(0)) * 4.0)
    assert (z[..., :3].norm(dim=-1) <= 1.5 + 1e-6).all()  # the displacement's ball
    assert (z[..., 3:].abs() <= 1.5 + 1e-6).all()
    cmd = space.to_command(z).double()
    steps = torch.cat([start.double().view(1, 1, 1, 7).expand(1, 64, 1, 7), cmd], dim=2).diff(dim=2)
    assert (steps[..., :6].abs() <= 0.02 + 1e-6).all()  # float32 commands
    assert (steps[..., 6].abs() <= 1.5 * 4.0 + 1e-5).all()
    assert (cmd[..., 6] >= 0).all() and (cmd[..., 6] <= 80).all()
    low, high = torch.tensor(K.JOINT_LOW), torch.tensor(K.JOINT_HIGH)
    assert (cmd[..., :6] >= low.double()).all() and (cmd[..., :6] <= high.double()).all()


def test_cem_in_tool_space_brings_the_tool_to_a_point(sim):
    """A quadratic in the tool point at the plan's end: the CEM, searching displacements, solves it."""
    scale = ToolStepScale(position_m=0.01, yaw_rad=0.05, gripper_mm=4.0)
    space, start = _space(sim, scale=scale)
    p0, _ = K.forward(start[0, :6].double())
    target = p0 + torch.tensor([0.02, -0.015, -0.01], dtype=torch.float64)

    def objective(cand):
        p, _ = K.forward(cand[..., -1, :6].double())
        return (p - target).norm(dim=-1).float()

    g = torch.Generator().manual_seed(0)
    out = cem(objective, batch=1, horizon=3, action_dim=7, samples=64, elites=8, iterations=6,
              init_std=1.0, min_std=0.01, init_mean=space.hold(1, 3), generator=g, space=space)  # fmt: skip
    assert out.best_cost.item() < 1.5e-3  # within 1.5 mm of a point 2.7 cm away
    p_best, _ = K.forward(out.best[0, -1, :6].double())
    assert (p_best - target).norm() < 1.5e-3
    assert out.best_variables.shape == (1, 3, space.dim) and out.best.shape == (1, 3, 7)


def test_build_space_floors_the_std_in_millimetres():
    start = torch.tensor([[*READY_Q, 30.0]], dtype=torch.float32)
    scale = ToolStepScale(position_m=0.01, yaw_rad=0.05, gripper_mm=4.0)
    tool = ToolSettings(init_std=0.7, min_std_mm=0.1, min_std_gripper_mm=0.2)
    space, init_std, min_std = build_space(
        "tool", start, torch.zeros(7), torch.ones(7), low=None, high=None, max_delta=None, scale=scale,
        tool=tool, joint_init_std=0.3, joint_min_std=0.05,
    )  # fmt: skip
    assert isinstance(space, ToolSpace) and init_std == 0.7
    torch.testing.assert_close(min_std, torch.tensor([0.01, 0.01, 0.01, 0.05]))  # 0.1 mm / 10 mm, 0.2 / 4
    with pytest.raises(ValueError, match="7 values"):
        ToolSpace(torch.zeros(1, 14), torch.zeros(14), torch.ones(14))


def test_centring_on_the_measured_state_lets_go_of_a_squeezed_chip():
    """Why the plan is centred on the last command: while the gripper squeezes, the measured
    opening is wider than the command; holding the measured state eases the grip."""
    from lerobot_feelworld.sim.expert import Expert
    from lerobot_feelworld.sim.snapshot import TwinSnapshot

    sim = TwinSim("chip")
    try:
        sim.reset(0)
        expert = Expert(sim, None, np.random.default_rng(0))
        for _ in range(80):
            sim.step(expert.act())
            if expert.phase == "lift":
                break
        assert expert.phase == "lift"
        snap = TwinSnapshot.take(sim)
        held = {}
        for name, action in (("command", sim.command.copy()), ("state", sim.state().astype(np.float64))):
            snap.restore(sim)
            for _ in range(2):
                sim.step(action)
            held[name] = sim.task.grip_force(sim.model, sim.data)
        assert held["command"] > 1.0  # still gripping
        assert held["state"] < 0.5 * held["command"]  # the measured opening lets go
    finally:
        sim.close()
