"""The `imeta_y1` robot on its sim backend: registration, features, and each safety rule
(limits and stroke, the per-step bound, the planner deadline with a controllable clock, no stale
action, NaN / inf refusal, non-joint keys, holding on disconnect / Ctrl-C / a policy exception),
scene resets, and the scripted teleoperator driving the twin exactly as the twin's own loop."""

import subprocess
import sys

import numpy as np
import pytest

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

pytest.importorskip("mujoco")

from lerobot.robots import RobotConfig  # noqa: E402
from lerobot.robots.utils import make_robot_from_config  # noqa: E402
from lerobot.teleoperators import TeleoperatorConfig  # noqa: E402
from lerobot.teleoperators.utils import make_teleoperator_from_config  # noqa: E402

import lerobot_policy_feelworld  # noqa: E402,F401  (registers the robot like LeRobot does)
from lerobot_feelworld import features as F  # noqa: E402
from lerobot_feelworld.robots.imeta_y1 import ImetaY1, ImetaY1Config  # noqa: E402
from lerobot_feelworld.robots.imeta_y1.imeta_y1 import flat_state_layout, tactile_names  # noqa: E402
from lerobot_feelworld.sim.core import TwinSim  # noqa: E402
from lerobot_feelworld.sim.expert import Expert  # noqa: E402
from lerobot_feelworld.sim.model import RenderSize  # noqa: E402
from lerobot_feelworld.sim.safety import UnsafeActionError  # noqa: E402
from lerobot_feelworld.teleoperators import ImetaY1Scripted, ImetaY1ScriptedConfig  # noqa: E402

GRID = [3, 4]
N = 12


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def make(clock=None, **kw) -> ImetaY1:
    kw.setdefault("image_height", 24)
    kw.setdefault("image_width", 32)
    kw.setdefault("tactile_grid", GRID)
    kw.setdefault("planner_deadline_s", 0.2)
    return ImetaY1(ImetaY1Config(**kw), clock=clock or Clock())


def joints(vec) -> dict:
    return {k: float(v) for k, v in zip(F.JOINT_NAMES, vec, strict=True)}


def state(obs) -> np.ndarray:
    return np.array([obs[k] for k in F.JOINT_NAMES])


def test_registered_on_plugin_import_and_made_by_lerobot():
    assert RobotConfig.get_choice_class("imeta_y1") is ImetaY1Config
    assert TeleoperatorConfig.get_choice_class("imeta_y1_scripted") is ImetaY1ScriptedConfig
    assert isinstance(make_robot_from_config(ImetaY1Config()), ImetaY1)
    assert isinstance(make_teleoperator_from_config(ImetaY1ScriptedConfig()), ImetaY1Scripted)


def test_light_package_import_does_not_load_lerobot_or_mujoco():
    code = "import sys, lerobot_feelworld; print('lerobot' in sys.modules, 'mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_config_refuses_bad_values():
    with pytest.raises(ValueError, match="backend"):
        ImetaY1Config(backend="ros")
    with pytest.raises(ValueError, match="task"):
        ImetaY1Config(task="pen")
    with pytest.raises(ValueError, match="safe_pose"):
        ImetaY1Config(safe_pose=[0.0] * 6)


def test_features_only_pos_floats_and_cameras():
    r = make()
    feats = r.observation_features
    floats = [k for k, v in feats.items() if v is float]
    assert floats == flat_state_layout(list(F.DEFAULT_TACTILE_SENSORS), N)
    assert len(floats) == 7 + 2 * 3 * N + 2 and all(k.endswith(".pos") for k in floats)
    assert feats["cam_high"] == (24, 32, 3) and feats["cam_right_wrist"] == (24, 32, 3)
    assert list(r.action_features) == list(F.JOINT_NAMES)


def test_observation_holds_the_twins_values():
    r = make()
    r.connect()
    try:
        obs = r.get_observation()
        sim = r.backend.sim
        np.testing.assert_array_equal(state(obs), sim.state().astype(np.float64))
        pts = np.array([obs[k] for k in tactile_names("left_finger", N)], np.float32).reshape(N, 3)
        np.testing.assert_array_equal(pts, sim.tactile()["left_finger"].points)
        right = sim.tactile()["right_finger"].points
        for i, axis in ((0, 0), (5, 1), (N - 1, 2)):  # point i's coordinate by its own name
            assert obs[f"tactile.right_finger.p{i:03d}.{'xyz'[axis]}.pos"] == float(right[i, axis])
        assert obs["contact.pos"] == float(sim.contact()) and obs["slip.pos"] == float(sim.slip())
        np.testing.assert_array_equal(obs["cam_high"], sim.render("cam_high"))
    finally:
        r.disconnect()


def test_limits_and_gripper_stroke_enforced():
    clock = Clock()
    r = make(clock)
    r.connect()
    try:
        far = np.array([2.9, 0.19, 1.0, 0.0, 0.0, 2.9, 200.0])
        for _ in range(30):
            r.get_observation()
            sent = r.send_action(joints(far))
        assert sent["gripper.pos"] == pytest.approx(80.0)  # clipped to the 0-80 mm stroke
        r.get_observation()
        sent = r.send_action(joints([9.0, 9.0, 9.0, 9.0, 9.0, 9.0, -5.0]))
        high = np.asarray(F.IMETA_Y1_ACTION_HIGH)
        assert np.all(np.array(list(sent.values())) <= high + 1e-9)
        np.testing.assert_allclose(r.backend.sim.command, list(sent.values()))
    finally:
        r.disconnect()


@pytest.mark.parametrize("delta", [None, 0.1])
def test_change_per_control_step_is_bounded(delta):
    kw = {} if delta is None else {"max_step_delta": [delta] * 6 + [4.0]}
    r = make(**kw)
    bound = np.asarray(F.IMETA_Y1_MAX_STEP_DELTA if delta is None else [delta] * 6 + [4.0])
    r.connect()
    try:
        before = r.backend.sim.command.copy()
        r.get_observation()
        sent = np.array(list(r.send_action(joints(before + np.array([1, -1, 1, -1, 1, 1, -30.0]))).values()))
        moved = np.abs(sent - before)
        np.testing.assert_allclose(moved, bound, atol=1e-9)  # bound reached, not exceeded
        np.testing.assert_allclose(r.backend.sim.command, sent)
    finally:
        r.disconnect()


def test_missed_deadline_holds_counts_and_never_replays(caplog):
    clock = Clock()
    r = make(clock, planner_deadline_s=0.2)
    r.connect()
    try:
        sim = r.backend.sim
        held = sim.command.copy()
        target = held + np.array([0.1, 0, 0, 0, 0, 0, 0])
        r.get_observation()
        clock.t += 0.5  # the planner took 0.5 s > 0.2 s
        ticks = sim.time_ticks
        with caplog.at_level("WARNING"):
            sent = r.send_action(joints(target))
        np.testing.assert_array_equal(list(sent.values()), held)
        np.testing.assert_array_equal(sim.command, held)  # the arm held
        assert sim.time_ticks == ticks + 5  # one control step of holding
        assert r.n_missed == 1 and "planner deadline missed" in caplog.text
        # The late action is not executed later: a fresh observation and a new action move on
        # from the held command, and the same action without a new observation is stale.
        r.get_observation()
        clock.t += 0.1
        sent = r.send_action(joints(target))
        np.testing.assert_allclose(list(sent.values()), target)
        assert r.n_missed == 1 and r.n_actions == 1
        sent = r.send_action(joints(target + 0.05))
        np.testing.assert_allclose(list(sent.values()), target)
        assert r.n_missed == 2
    finally:
        r.disconnect()


def test_the_first_timed_miss_says_once_what_would_fit(caplog):
    clock = Clock()
    r = make(clock, planner_deadline_s=0.2)
    r.connect()
    try:
        target = r.backend.sim.command.copy()
        with caplog.at_level("ERROR"):
            for _ in range(3):
                r.get_observation()
                clock.t += 0.8  # every plan takes 0.8 s: 4x the 0.2 s deadline
                r.send_action(joints(target))
        hints = [rec.getMessage() for rec in caplog.records if rec.levelname == "ERROR"]
        assert len(hints) == 1, hints  # said once, not at every miss
        assert "0.800 s" in hints[0] and "0.25x" in hints[0] and "--policy.cem_samples" in hints[0]
        assert r.n_missed == 3 and r.n_actions == 0  # the deadline still holds
    finally:
        r.disconnect()


@pytest.fixture
def timing_channel():
    from lerobot_feelworld import plan_timing

    plan_timing.clear()
    yield plan_timing
    plan_timing.clear()


def test_the_hint_names_the_sample_count_that_fits(caplog, timing_channel):
    # The policy recorded its replan: 64 samples in 0.8 s on the CPU at preset small.
    timing_channel.record(timing_channel.PlanTiming(0.78, 64, 4, 8, "small", "cpu"))
    clock = Clock()
    r = make(clock, planner_deadline_s=0.2)
    r.connect()
    try:
        r.get_observation()
        clock.t += 0.8
        with caplog.at_level("ERROR"):
            r.send_action(joints(r.backend.sim.command.copy()))
        hint = [rec.getMessage() for rec in caplog.records if rec.levelname == "ERROR"][0]
        # 64 x 0.8 (margin) x 0.2 / 0.8 = 12.8: 12 samples, above the 8 elites
        assert "--policy.cem_samples=12 " in hint and "--policy.preset=small" in hint
        assert "0.780 s" in hint
        # Slower still: no count above the elites fits; the faster CPU preset is named.
        r.get_observation()
        clock.t += 0.8
        assert r.n_missed == 1
        text = timing_channel.advice(late_s=3.2, deadline_s=0.2)
        assert "No sample count" in text and "--policy.preset=realtime_cpu" in text
    finally:
        r.disconnect()


def test_no_deadline_when_disabled():
    clock = Clock()
    r = make(clock, planner_deadline_s=None)
    r.connect()
    try:
        target = r.backend.sim.command + np.array([0.1, 0, 0, 0, 0, 0, 0])
        r.get_observation()
        clock.t += 100.0
        np.testing.assert_allclose(list(r.send_action(joints(target)).values()), target)
        assert r.n_missed == 0
    finally:
        r.disconnect()


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_action_refused_and_arm_holds(bad):
    r = make()
    r.connect()
    try:
        held = r.backend.sim.command.copy()
        a = held.copy()
        a[3] = bad
        r.get_observation()
        with pytest.raises(UnsafeActionError, match="joint_4.pos"):
            r.send_action(joints(a))
        np.testing.assert_array_equal(r.backend.sim.command, held)
        assert r.n_refused == 1 and r.n_actions == 0
    finally:
        r.disconnect()


def test_only_joint_keys_are_read():
    r = make()
    r.connect()
    try:
        obs = r.get_observation()
        # LeRobot's return-to-initial-position sends every `.pos` observation key back.
        pos_keys = {k: v for k, v in obs.items() if k.endswith(".pos")}
        pos_keys["gripper.pos"] = obs["gripper.pos"] + 3.0
        sent = r.send_action(pos_keys)
        assert list(sent) == list(F.JOINT_NAMES)
        assert sent["gripper.pos"] == pytest.approx(r.backend.sim.command[6])
        r.get_observation()
        missing = joints(r.backend.sim.command)
        del missing["joint_2.pos"]
        with pytest.raises(UnsafeActionError, match="joint_2.pos"):
            r.send_action(missing)
    finally:
        r.disconnect()


def _moved_then(r, event):
    r.connect()
    sim = r.backend.sim
    r.get_observation()
    r.send_action(joints(sim.command + np.array([0.2, 0, 0, 0, 0, 0, -5.0])))
    held = sim.command.copy()
    ticks = sim.time_ticks
    try:
        with r:  # LeRobot's loops end in `finally: robot.disconnect()`
            r.get_observation()
            event()
    except (KeyboardInterrupt, RuntimeError):
        pass
    return sim, held, ticks


def _interrupt():
    raise KeyboardInterrupt


def _policy_error():
    raise RuntimeError("policy failed")


@pytest.mark.parametrize(
    "event", [_interrupt, _policy_error, lambda: None], ids=["ctrl_c", "exception", "exit"]
)
def test_disconnect_ctrl_c_and_policy_exception_leave_the_arm_holding(event, monkeypatch):
    r = make()
    monkeypatch.setattr(ImetaY1, "connect", _connect_once(ImetaY1.connect))
    sim, held, ticks = _moved_then(r, event)
    assert not r.is_connected
    np.testing.assert_array_equal(sim.command, held)  # the last command, held
    assert sim.time_ticks == ticks + 5


def _connect_once(connect):
    def wrapped(self, calibrate=True):
        if not self.is_connected:
            connect(self, calibrate)

    return wrapped


def test_disconnect_moves_slowly_to_the_safe_pose():
    r = make()
    r.connect()
    sim = r.backend.sim
    safe = sim.command + np.array([0.6, 0, 0, 0, 0, 0, 10.0])
    r.config.safe_pose = safe.tolist()
    ticks = sim.time_ticks
    trace = []
    tick = sim.tick
    sim.tick = lambda cmd: (trace.append(np.array(cmd)), tick(cmd))
    r.disconnect()
    np.testing.assert_allclose(sim.command, safe)
    per_tick = np.abs(np.diff(np.vstack(trace), axis=0)).max(axis=0)
    assert np.all(per_tick <= np.asarray(F.IMETA_Y1_MAX_STEP_DELTA) / 5 + 1e-9)
    assert sim.time_ticks - ticks >= 15  # 0.6 rad at 0.25 rad per step: at least three steps


def test_reset_scene_is_seeded_and_restores_the_start():
    r = make(seed=3)
    r.connect()
    try:
        sim = r.backend.sim
        start = sim.data.qpos.copy()
        ref = TwinSim("chip", image_size=RenderSize(24, 32), taxels=tuple(GRID))
        ref.reset(3)
        np.testing.assert_array_equal(start, ref.data.qpos)
        r.get_observation()
        r.send_action(joints(sim.command + 0.1))
        r.reset_scene()  # episode 1: seed 3 + 1
        ref.reset(4)
        np.testing.assert_array_equal(sim.data.qpos, ref.data.qpos)
        assert not np.array_equal(sim.data.qpos, start)
        np.testing.assert_array_equal(r._held, sim.command)
        ref.close()
    finally:
        r.disconnect()


def test_scripted_teleop_drives_the_twin_like_its_own_loop():
    r = make(task="chip", planner_deadline_s=None)
    t = ImetaY1Scripted(ImetaY1ScriptedConfig(episode_steps=4))
    r.connect()
    t.connect()
    ref = TwinSim("chip", image_size=RenderSize(24, 32), taxels=tuple(GRID))
    try:
        for episode in range(2):
            ref.reset(r.config.seed + episode)
            expert = Expert(ref)
            for _ in range(4):
                obs = r.get_observation()
                np.testing.assert_array_equal(state(obs), ref.state().astype(np.float64))
                a = t.get_action()
                np.testing.assert_array_equal(list(a.values()), expert.act().astype(np.float32))
                r.send_action(a)
                ref.step(np.array(list(a.values())))
        assert r.episode == 1
        r.get_observation()  # the fourth action of episode 1 asked for a new scene
        assert r.episode == 2
    finally:
        ref.close()
        r.disconnect()


def test_scripted_teleop_needs_a_sim_robot():
    t = ImetaY1Scripted(ImetaY1ScriptedConfig(robot_id="nobody"))
    with pytest.raises(RuntimeError, match="no connected imeta_y1 sim robot"):
        t.get_action()


@pytest.mark.parametrize(
    "bad",
    [None, "0.1", "abc", True, [0.1], np.array([0.1, 0.2]), object()],
    ids=["None", "numeric-string", "string", "bool", "list", "two-values", "object"],
)
def test_non_numeric_action_refused_and_counted(bad):
    """Not a number -> UnsafeActionError naming the key (not a ValueError / TypeError), the arm
    holds, the refusal is counted; NumPy / torch scalars still pass."""
    import torch

    r = make()
    r.connect()
    try:
        held = r.backend.sim.command.copy()
        a = joints(held)
        a["joint_3.pos"] = bad
        r.get_observation()
        with pytest.raises(UnsafeActionError, match="joint_3.pos is not a number"):
            r.send_action(a)
        np.testing.assert_array_equal(r.backend.sim.command, held)
        assert r.n_refused == 1 and r.n_actions == 0
        ok = joints(held)
        ok["joint_1.pos"] = np.float32(held[0])
        ok["joint_2.pos"] = torch.tensor(float(held[1]))
        ok["joint_3.pos"] = np.array([held[2]])
        r.get_observation()
        np.testing.assert_allclose(list(r.send_action(ok).values()), held, atol=1e-6)
        assert r.n_refused == 1 and r.n_actions == 1
    finally:
        r.disconnect()
