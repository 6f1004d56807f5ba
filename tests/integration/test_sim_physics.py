"""The twin's hidden properties act on the physics, not only on the labels.

Each property is tested by "same actions, two values": the scripted expert's actions recorded
under one value are replayed under another (`TwinSim.reset(seed, hidden=...)`), and both the
outcome and the trajectory or the tactile reading must differ. Also: contact onset at the first
touch, no outcome flicker, slip that is seen and caught, and one per-step bound everywhere."""

import numpy as np
import pytest

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

mujoco = pytest.importorskip("mujoco")

from lerobot_feelworld import features as F  # noqa: E402
from lerobot_feelworld.sim import tactile as T  # noqa: E402
from lerobot_feelworld.sim.core import TwinSim  # noqa: E402
from lerobot_feelworld.sim.expert import SLIP_RECOVER, Expert  # noqa: E402
from lerobot_feelworld.sim.tasks import pad_normal_forces  # noqa: E402

STEPS = 60


@pytest.fixture(scope="module")
def sims():
    out = {t: TwinSim(t, taxels=(8, 8)) for t in ("chip", "fruit", "usb")}
    yield out
    for s in out.values():
        s.close()


class Trace:
    """What one run did, tick by tick."""

    def __init__(self, sim):
        self.sim = sim
        self.obj, self.contact, self.slip, self.outcomes, self.depth, self.shear = [], [], [], [], [], []

    def __call__(self, s, cmd):
        r = s.tactile()
        self.obj.append(s.task.object_pos(s.data).copy())
        self.contact.append([x.contact for x in r.values()])
        self.slip.append(s.slip())
        self.outcomes.append(s.outcome())
        self.depth.append(max(-float(x.points[:, 2].min()) for x in r.values()))
        self.shear.append(max(x.tangential_force for x in r.values()))

    def arrays(self):
        return np.array(self.obj), np.array(self.contact), np.array(self.slip)


def expert_run(sim, seed, hidden=None, perturbation=None, grip_n=None, steps=STEPS):
    """The expert's closed-loop run; returns (actions, trace, outcome)."""
    sim.reset(seed, hidden=hidden)
    expert = Expert(sim, perturbation, np.random.default_rng(seed), grip_n=grip_n)
    trace, actions = Trace(sim), []
    for _ in range(steps):
        a = expert.act()
        actions.append(a.copy())
        sim.step(a, trace)
    return actions, trace, sim.outcome()


def replay(sim, seed, actions, hidden=None):
    sim.reset(seed, hidden=hidden)
    trace = Trace(sim)
    for a in actions:
        sim.step(a, trace)
    return trace, sim.outcome()


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_replay_of_the_experts_actions_is_the_same_episode(sims):
    sim = sims["chip"]
    actions, run, outcome = expert_run(sim, 2, steps=40)
    again, outcome2 = replay(sim, 2, actions)
    assert outcome2 == outcome
    np.testing.assert_array_equal(np.array(run.obj), np.array(again.obj))


@pytest.mark.parametrize("task", ["chip", "fruit", "usb"])
def test_the_objects_friction_is_the_contacts(sims, task):
    """The pads' contacts (and the socket's) take the object's drawn friction, not the larger."""
    sim = sims[task]
    sim.reset(7, hidden={"friction": 0.35})
    expert = Expert(sim, None, np.random.default_rng(7))
    for _ in range(30):
        sim.step(expert.act())
    m, d = sim.model, sim.data
    pads = {m.geom("left_pad").id, m.geom("right_pad").id}
    geoms = sim.task.socket_geoms if task == "usb" else sim.task.obj_geoms
    seen = [
        float(d.contact[i].friction[0])
        for i in range(d.ncon)
        if (d.contact[i].geom1 in geoms or d.contact[i].geom2 in geoms)
        and (task == "usb" or d.contact[i].geom1 in pads or d.contact[i].geom2 in pads)
    ]
    if task == "usb":  # press the plug on the socket's rim to make a plug-socket contact
        sim.reset(7, hidden={"friction": 0.35})
        expert = Expert(sim, "misaligned", np.random.default_rng(7))
        for _ in range(40):
            sim.step(expert.act())
            seen += [
                float(d.contact[i].friction[0])
                for i in range(d.ncon)
                if d.contact[i].geom1 in geoms or d.contact[i].geom2 in geoms
                if d.contact[i].geom1 in sim.task.plug_geoms or d.contact[i].geom2 in sim.task.plug_geoms
            ]
    assert seen and np.allclose(seen, 0.35), seen


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
@pytest.mark.parametrize("task,light_n,weight", [("chip", 0.3, "holds"), ("fruit", 1.0, "holds")])
def test_a_light_grip_holds_a_rough_object_and_drops_a_slippery_one(sims, task, light_n, weight):
    sim = sims[task]
    actions, rough, outcome = expert_run(sim, 3, hidden={"friction": 1.0}, grip_n=light_n)
    assert outcome == "success"
    slippery, outcome2 = replay(sim, 3, actions, hidden={"friction": 0.25})
    assert outcome2 in ("dropped", "missed"), outcome2
    z_rough, z_slip = np.array(rough.obj)[-1, 2], np.array(slippery.obj)[-1, 2]
    assert z_rough - z_slip > 0.02  # one is carried up, the other stays or falls
    assert np.array(slippery.slip).any()  # the pads feel it slide


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_a_chip_above_its_breaking_force_falls_apart(sims):
    sim = sims["chip"]
    actions, strong_chip, outcome = expert_run(sim, 4, hidden={"break_force_n": 10.0}, grip_n=7.0)
    assert outcome == "success"
    weak_chip, outcome2 = replay(sim, 4, actions, hidden={"break_force_n": 6.0})
    assert outcome2 == "broken"
    # The pieces fall out of the squeeze: they end near the table, and the pads lose them.
    pieces = sim.data.xpos[sim.task.bodies]
    assert pieces[:, 2].max() < sim.task.start_z + 0.01
    assert np.ptp(pieces[:, :2], axis=0).max() > 0.025 or pieces[:, 2].max() < 0.01
    assert np.array(strong_chip.contact)[-1].all() and not np.array(weak_chip.contact)[-1].any()


@pytest.mark.e2e
def test_a_jam_stops_the_plug_and_the_pads_feel_it(sims):
    sim = sims["usb"]
    actions, jam, outcome = expert_run(sim, 5, hidden={"jam_force_n": 3.0}, perturbation="misaligned")
    assert outcome == "jammed"
    free, outcome2 = replay(sim, 5, actions, hidden={"jam_force_n": 50.0})
    assert outcome2 != "jammed"
    tip_jam, tip_free = np.array(jam.obj), np.array(free.obj)
    # Stuck: from the jam on the tip does not move; without the jam it moves on.
    k = jam.outcomes.index("jammed")
    assert np.abs(tip_jam[k:] - tip_jam[k]).max() < 0.5e-3
    assert np.abs(tip_free[k:] - tip_free[k]).max() > 1e-3
    # The gripper pushing on against the stuck plug slides along it, and the pads read another
    # shear than when the plug gives way.
    assert np.array(jam.slip)[k:].any()
    assert np.abs(np.array(jam.shear) - np.array(free.shear))[k:].max() > 0.5


def _patch_centre_mm(reading, grid):
    depth = grid[:, 2] - reading.points[:, 2]
    assert depth.sum() > 0
    return (grid[:, :2] * depth[:, None]).sum(axis=0) / depth.sum()


def test_the_grasp_offset_moves_the_contact_patch(sims):
    sim = sims["usb"]
    centres = {}
    for off in (-0.0015, 0.0015):
        sim.reset(6, hidden={"grasp_offset_x_m": off, "grasp_offset_z_m": off})
        sim.step(sim.command.copy())
        r = sim.tactile()["left_finger"]
        centres[off] = _patch_centre_mm(r, sim.pads["left_finger"].grid)
    shift = centres[0.0015] - centres[-0.0015]
    # Pad x runs along the tool axis (down the plug: -z), pad y across the grip (world x) on
    # the left pad; a 3 mm shift of the plug moves the patch by most of that.
    assert np.abs(shift).min() > 1.0, shift


@pytest.mark.e2e
def test_same_actions_with_another_grasp_offset_miss_the_socket(sims):
    sim = sims["usb"]
    actions, _, outcome = expert_run(sim, 8, hidden={"grasp_offset_x_m": 0.0, "grasp_offset_z_m": 0.0})
    assert outcome == "success"
    _, outcome2 = replay(sim, 8, actions, hidden={"grasp_offset_x_m": 0.002, "grasp_offset_z_m": 0.0})
    assert outcome2 != "success"


@pytest.mark.e2e
def test_the_fruits_stiffness_changes_the_indentation_and_the_motion(sims):
    sim = sims["fruit"]
    actions, stiff, outcome = expert_run(sim, 1, hidden={"stiffness_timeconst_s": 0.01})
    soft, _ = replay(sim, 1, actions, hidden={"stiffness_timeconst_s": 0.03})
    assert max(soft.depth) > 1.3 * max(stiff.depth)
    assert np.abs(np.array(soft.obj) - np.array(stiff.obj)).max() > 1e-3


@pytest.mark.e2e
@pytest.mark.parametrize("task", ["chip", "fruit"])
def test_a_caught_slip_is_seen_and_the_lift_succeeds(sims, task):
    _, trace, outcome = expert_run(sims[task], 3, perturbation=SLIP_RECOVER, steps=70)
    obj, contact, slip = trace.arrays()
    assert outcome == "success"
    assert slip.sum() >= 1 and not np.any(slip & ~contact.any(axis=1))


@pytest.mark.e2e
def test_slip_is_seen_below_the_grasp_force(sims):
    """A weak grip (0.12 N, under 0.2 N) still shows its slip: slip is gated by the noise floor."""
    _, trace, outcome = expert_run(sims["chip"], 0, perturbation="weak")
    assert outcome == "dropped" and np.array(trace.slip).any()


@pytest.mark.e2e
@pytest.mark.parametrize("task", ["chip", "fruit"])
def test_contact_shows_at_the_first_touch_on_both_pads(sims, task):
    sim = sims[task]
    sim.reset(2)
    expert = Expert(sim, None, np.random.default_rng(2))
    forces, flags = [], []  # per physics monitor call (every 4 steps), per tick
    task_obj = sim.task
    monitor = task_obj.monitor

    def spy(model, data):
        forces.append((sim.time_ticks, [sim.pads[s].read(data).normal_force for s in sim.sensors]))
        monitor(model, data)

    task_obj.monitor = spy
    try:
        for _ in range(40):
            sim.step(
                expert.act(),
                lambda s, c: flags.append((s.time_ticks, [r.contact for r in s.tactile().values()])),
            )
    finally:
        del task_obj.monitor
    for p in range(2):
        first_touch = next(t for t, f in forces if f[p] > T.CONTACT_FORCE_N)
        first_flag = next(t for t, c in flags if c[p])
        # The reading after the tick in which the force first passed the noise floor has it.
        assert first_flag - (first_touch + 1) <= 1, (p, first_touch, first_flag)


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
@pytest.mark.parametrize("task", ["chip", "fruit"])
def test_no_outcome_flicker_on_the_way_to_success(sims, task):
    for seed in (0, 1):
        _, trace, outcome = expert_run(sims[task], seed, perturbation=SLIP_RECOVER, steps=70)
        assert outcome == "success"
        changes = [o for i, o in enumerate(trace.outcomes) if i == 0 or trace.outcomes[i - 1] != o]
        assert changes == ["missed", "success"], changes


@pytest.mark.e2e
def test_success_needs_the_full_lift_height(sims):
    LIFT_HEIGHT = 0.03  # the task's definition (CARD.md: "lifted 3 cm"), not read from the code

    sim = sims["chip"]
    _, trace, outcome = expert_run(sim, 1, steps=50)
    assert outcome == "success"
    height = np.array(trace.obj)[:, 2] - sim.task.start_z
    outcomes = np.array(trace.outcomes)
    assert height.max() > LIFT_HEIGHT + 0.01  # the expert lifts well past it
    assert not np.any(outcomes[height < LIFT_HEIGHT - 0.002] == "success")  # 2.8 cm is not enough
    assert np.all(outcomes[height > LIFT_HEIGHT + 0.002] == "success")


def test_one_pad_letting_go_is_not_a_drop(sims):
    """Grasped, then one finger opens: the other pad still touches, so it is not `dropped`."""
    from lerobot_feelworld.sim.core import N_ARM

    sim = sims["chip"]
    sim.reset(2)
    expert = Expert(sim, None, np.random.default_rng(2))
    while expert.phase != "lift":
        sim.step(expert.act())
    assert sim.task.events["grasped"] and sim.task.touched_by_both(sim.model, sim.data)
    sim.data.ctrl[N_ARM] = 0.04  # the left finger opens fully, the right one keeps pressing
    outcomes, touching = [], []
    for _ in range(40):
        mujoco.mj_step(sim.model, sim.data)
        sim.task.monitor(sim.model, sim.data)
        forces = pad_normal_forces(sim.model, sim.data, sim.task.pad_ids, sim.task.obj_geoms)
        touching.append(sum(f > T.CONTACT_FORCE_N for f in forces))
        outcomes.append(sim.outcome())
    assert 1 in touching  # one pad only, at some step
    assert "dropped" not in [o for o, n in zip(outcomes, touching, strict=True) if n >= 1]


def test_one_bound_everywhere():
    import gymnasium as gym

    from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
    from lerobot_feelworld.sim.config import ImetaY1SimEnvConfig, gym_id
    from lerobot_feelworld.sim.env import ImetaY1SimEnv

    # the policy's bound without data statistics is the robot's (with them, the data's: within it)
    assert FeelWorldConfig().step_bound(7) == list(F.IMETA_Y1_MAX_STEP_DELTA)
    assert ImetaY1SimEnvConfig().max_step_delta == list(F.IMETA_Y1_MAX_STEP_DELTA)
    for env in (
        ImetaY1SimEnv(image_height=32, image_width=32, taxels=(4, 4)),
        gym.make(gym_id("chip"), image_height=32, image_width=32, taxels=(4, 4)).unwrapped,
    ):
        try:
            env.reset(seed=0)
            before = env.sim.command.copy()
            jump = before.copy()
            jump[0] += 1.0  # a 1 rad jump of joint 1 in one step
            env.step(jump.astype(np.float32))
            moved = env.sim.command - before
            assert moved[0] == pytest.approx(F.IMETA_Y1_MAX_STEP_DELTA[0])
        finally:
            env.close()


def test_a_two_arm_action_takes_the_bound_per_arm_and_a_wrong_length_is_refused():
    from lerobot_feelworld.configuration_feelworld import FeelWorldConfig

    cfg = FeelWorldConfig()
    assert cfg.step_bound(14) == list(F.IMETA_Y1_MAX_STEP_DELTA) * 2
    assert cfg.step_bound(6) is None  # not an Imeta-Y1 width: no robot bound to fall back on
    with pytest.raises(ValueError, match="action_max_delta needs 6 values"):
        FeelWorldConfig(action_max_delta=list(F.IMETA_Y1_MAX_STEP_DELTA)).step_bound(6)
    assert FeelWorldConfig(action_max_delta=list(F.IMETA_Y1_MAX_STEP_DELTA)).step_bound(14) == cfg.step_bound(14)
    assert FeelWorldConfig(action_max_delta_source="none").step_bound(7) is None
    assert FeelWorldConfig(action_max_delta_source="robot").step_bound(7, [0.1] * 7) == list(F.IMETA_Y1_MAX_STEP_DELTA)
    assert FeelWorldConfig().step_bound(7, [0.1] * 7) == [0.1] * 7
    assert FeelWorldConfig(action_max_delta=[0.2] * 7).step_bound(7, [0.1] * 7) == [0.2] * 7
    with pytest.raises(ValueError, match="action_max_delta_source must be one of"):
        FeelWorldConfig(action_max_delta_source="dataset")


def test_one_default_image_size_and_camera_set():
    """The demos, the env (class, gym id, LeRobot's env config) and the robot's sim backend
    render the same size and cameras by default, so a policy trained on the demos takes them."""
    import gymnasium as gym

    from dataset_tools.sim_demos import DemoConfig
    from lerobot_feelworld.robots.imeta_y1.config_imeta_y1 import ImetaY1Config
    from lerobot_feelworld.sim.config import ImetaY1SimEnvConfig, gym_id
    from lerobot_feelworld.sim.env import ImetaY1SimEnv

    demo = DemoConfig()
    want = (demo.height, demo.width, tuple(demo.cameras))
    env_cfg = ImetaY1SimEnvConfig()
    robot = ImetaY1Config()
    assert (env_cfg.image_height, env_cfg.image_width, tuple(env_cfg.cameras)) == want
    assert (robot.image_height, robot.image_width, tuple(robot.sim_cameras)) == want
    for env in (ImetaY1SimEnv(taxels=(4, 4)), gym.make(gym_id("chip"), taxels=(4, 4)).unwrapped):
        try:
            obs, _ = env.reset(seed=0)
            assert tuple(obs["pixels"]) == want[2]
            assert all(img.shape == (*want[:2], 3) for img in obs["pixels"].values())
        finally:
            env.close()
