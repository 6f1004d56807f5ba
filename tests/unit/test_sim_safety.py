"""The twin's safety module: refusal of NaN / inf / wrong shapes (the arm holds), clipping to the
limits, the per-tick change bound and its log, and the config values reaching the env."""

import logging

import numpy as np
import pytest

import lerobot_feelworld.sim  # noqa: E402,F401  (chooses the GL backend before mujoco loads)

pytest.importorskip("mujoco")

from lerobot_feelworld import features as F  # noqa: E402
from lerobot_feelworld.sim.safety import ActionSafety, SafetyLimits, UnsafeActionError  # noqa: E402


def test_defaults_are_the_data_contracts_limits():
    lim = SafetyLimits()
    assert lim.low == F.IMETA_Y1_ACTION_LOW and lim.high == F.IMETA_Y1_ACTION_HIGH
    assert lim.max_step_delta == F.IMETA_Y1_MAX_STEP_DELTA and lim.ticks_per_step == 5


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_is_refused_naming_the_joint(bad):
    a = np.zeros(7)
    a[2] = bad
    with pytest.raises(UnsafeActionError, match="joint_3.pos"):
        ActionSafety().ticks(np.zeros(7), a)


def test_wrong_shape_is_refused():
    with pytest.raises(UnsafeActionError, match=r"shape \(7,\)"):
        ActionSafety().check(np.zeros(6))


def test_clipped_to_joint_limits_and_gripper_stroke():
    s = ActionSafety(SafetyLimits(max_step_delta=None))
    ticks = s.ticks(np.zeros(7), np.array([9.0, -9.0, 9.0, -9.0, 9.0, -9.0, 200.0]))
    np.testing.assert_allclose(ticks[-1], [3.0, -3.5, 4.1, -2.5, 2.0, -3.0, 80.0])
    assert s.ticks(np.zeros(7), np.full(7, -1.0))[-1][6] == 0.0  # the stroke starts at 0 mm


def test_per_tick_bound_and_its_log(caplog):
    s = ActionSafety()
    prev = np.zeros(7)
    prev[6] = 40.0
    target = prev.copy()
    target[0] = 1.0  # 1 rad in one step: four times the 0.25 rad bound
    target[6] = 41.0  # within the 16 mm bound
    with caplog.at_level(logging.INFO, logger="lerobot_feelworld.sim.safety"):
        ticks = s.ticks(prev, target)
    steps = np.diff(np.vstack([prev, ticks]), axis=0)
    np.testing.assert_allclose(steps[:, 0], 0.05)  # 0.25 / 5 per tick
    assert ticks[-1][0] == pytest.approx(0.25)
    assert ticks[-1][6] == pytest.approx(41.0)  # the unbound gripper reaches its target
    np.testing.assert_allclose(steps[:, 6], 0.2)  # evenly over the five ticks
    assert s.n_bound == 1
    assert "binds on ['joint_1.pos']" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="lerobot_feelworld.sim.safety"):
        s.ticks(prev, prev + 0.1)  # within the bound: silent
    assert "binds" not in caplog.text and s.n_bound == 1
    # A target planned at the bound in float32 lands a round-off over it: clipped, not reported.
    at_bound = prev + np.float32(0.25)
    at_bound[6] = prev[6] + 16.0 * (1 + 1e-7)
    with caplog.at_level(logging.INFO, logger="lerobot_feelworld.sim.safety"):
        ticks = s.ticks(prev, at_bound)
    assert "binds" not in caplog.text and s.n_bound == 1
    assert ticks[-1][6] == pytest.approx(56.0, abs=1e-5)
    # Just past the tolerance it is reported.
    over = prev.copy()
    over[6] = prev[6] + 16.0 * (1 + 1e-3)
    with caplog.at_level(logging.INFO, logger="lerobot_feelworld.sim.safety"):
        s.ticks(prev, over)
    assert "binds on ['gripper.pos']" in caplog.text and s.n_bound == 2


def test_env_refuses_nan_and_the_arm_holds():
    from lerobot_feelworld.sim.env import ImetaY1SimEnv

    env = ImetaY1SimEnv("chip", image_height=32, image_width=32, cameras=("cam_high",))
    try:
        obs, _ = env.reset(seed=0)
        cmd = env.sim.command.copy()
        qpos = env.sim.data.qpos.copy()
        bad = obs["agent_pos"].copy()
        bad[6] = np.nan
        with pytest.raises(UnsafeActionError, match="gripper.pos"):
            env.step(bad)
        np.testing.assert_array_equal(env.sim.command, cmd)  # the command held
        np.testing.assert_array_equal(env.sim.data.qpos, qpos)  # no tick ran
        env.step(cmd)  # a good action afterwards is taken
        assert env.sim.time_ticks == 5
    finally:
        env.close()


def test_config_bound_reaches_the_env_through_lerobot():
    """`--env.max_step_delta` and `--env.action_high` reach the twin's safety module."""
    from lerobot.envs.configs import EnvConfig
    from lerobot.envs.factory import make_env

    import lerobot_policy_feelworld  # noqa: F401  (registers the env)

    cls = EnvConfig.get_choice_class("imeta_y1_sim")
    high = list(F.IMETA_Y1_ACTION_HIGH)
    high[6] = 50.0
    cfg = cls(
        task="chip",
        image_height=32,
        image_width=32,
        cameras=["cam_high"],
        max_step_delta=[0.01] * 6 + [1.0],
        action_high=high,
    )
    vec = make_env(cfg, n_envs=1)["imeta_y1_sim"][0]
    try:
        obs, _ = vec.reset(seed=[0])
        before = obs["agent_pos"][0].copy()
        target = before.copy()
        target[0] += 0.5
        target[6] = 80.0
        vec.step(target[None])
        sim = vec.envs[0].unwrapped.sim
        assert sim.command[0] == pytest.approx(before[0] + 0.01, abs=1e-6)  # bounded at 0.01 rad
        # Asked to open to 80 mm from 70, it closes towards the configured 50 mm stroke, 1 mm per step.
        assert before[6] == pytest.approx(70.0, abs=0.5)
        assert sim.command[6] == pytest.approx(69.0)
    finally:
        vec.close()


def test_unknown_task_lists_the_known_ones():
    from lerobot.envs.configs import EnvConfig

    import lerobot_policy_feelworld  # noqa: F401
    from lerobot_feelworld.sim.tasks import make_task

    with pytest.raises(ValueError, match="known tasks: chip, fruit, usb"):
        EnvConfig.get_choice_class("imeta_y1_sim")(task="peg")
    with pytest.raises(ValueError, match="known tasks: chip, fruit, usb"):
        make_task("peg")
