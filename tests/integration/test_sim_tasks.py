"""The twin's tasks and scripted experts: determinism, success of the unperturbed expert over
seeds, each failure predicate on a scripted over-squeeze or jam, slip on a weak grasp, and the
hidden properties drawn from the seed reaching the physics."""

import numpy as np
import pytest

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

pytest.importorskip("mujoco")

from lerobot_feelworld.sim.core import TwinSim  # noqa: E402
from lerobot_feelworld.sim.expert import Expert  # noqa: E402

STEPS = 75  # control steps: every expert finishes well within this


@pytest.fixture(scope="module")
def sims():
    out = {t: TwinSim(t) for t in ("chip", "fruit", "usb")}
    yield out
    for s in out.values():
        s.close()


def run(sim, seed, perturbation=None, steps=STEPS):
    sim.reset(seed)
    expert = Expert(sim, perturbation, np.random.default_rng(seed))
    states, slips, contacts = [], [], []

    def on_tick(s, cmd):
        states.append(s.state())
        slips.append(s.slip())
        contacts.append(s.contact())

    for _ in range(steps):
        sim.step(expert.act(), on_tick)
    return sim.outcome(), np.array(states), np.array(slips), np.array(contacts)


@pytest.mark.e2e
@pytest.mark.parametrize("task", ["chip", "fruit", "usb"])
def test_same_seed_same_trajectory(sims, task):
    o1, s1, sl1, c1 = run(sims[task], 5, steps=30)
    o2, s2, sl2, c2 = run(sims[task], 5, steps=30)
    np.testing.assert_array_equal(s1, s2)
    np.testing.assert_array_equal(c1, c2)
    _, s3, _, _ = run(sims[task], 6, steps=30)
    assert not np.array_equal(s1, s3)  # another seed, another episode


@pytest.mark.parametrize("task", ["chip", "fruit", "usb"])
@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_unperturbed_expert_succeeds_on_at_least_90_percent_of_seeds(sims, task):
    outcomes = [run(sims[task], seed)[0] for seed in range(100, 110)]
    assert outcomes.count("success") >= 9, outcomes


@pytest.mark.e2e
@pytest.mark.parametrize(
    "task,perturbation,failure",
    [("chip", "strong", "broken"), ("fruit", "strong", "bruised"), ("usb", "misaligned", "jammed")],
)
def test_failure_predicate_fires(sims, task, perturbation, failure):
    for seed in (0, 1):
        outcome, *_ = run(sims[task], seed, perturbation)
        assert outcome == failure, (seed, outcome)


@pytest.mark.e2e
@pytest.mark.parametrize("task", ["chip", "fruit"])
def test_weak_grasp_slips_and_drops(sims, task):
    outcome, states, slips, contacts = run(sims[task], 0, "weak")
    assert outcome == "dropped"
    assert contacts.any() and slips.sum() >= 1
    # Slip happens while in contact (it is defined only there).
    assert not np.any(slips & ~contacts)


@pytest.mark.e2e
def test_break_force_is_the_seeds_hidden_property(sims):
    sim = sims["chip"]
    sim.reset(3)
    weak_chip = dict(sim.task.hidden)
    sim.reset(4)
    assert sim.task.hidden != weak_chip
    for g in sim.task.geoms:
        assert sim.model.geom_friction[g][0] == pytest.approx(sim.task.hidden["friction"])
    # A grip between two chips' breaking forces breaks one and not the other: the threshold is
    # the drawn one, not a constant.
    lo, hi = sorted([(weak_chip["break_force_n"], 3), (sim.task.hidden["break_force_n"], 4)])
    assert hi[0] - lo[0] > 0.5
    middle = (lo[0] + hi[0]) / 2
    for seed, expected in ((lo[1], "broken"), (hi[1], "success")):
        sim.reset(seed)
        expert = Expert(sim, None, np.random.default_rng(seed), grip_n=middle)
        for _ in range(STEPS):
            sim.step(expert.act())
        assert sim.outcome() == expected, (seed, middle)


def test_fruit_stiffness_reaches_the_contact(sims):
    sim = sims["fruit"]
    sim.reset(0)
    tc = sim.task.hidden["stiffness_timeconst_s"]
    assert sim.model.geom_solref[sim.task.geom][0] == pytest.approx(tc)


def test_usb_socket_and_grasp_offset_come_from_the_seed(sims):
    sim = sims["usb"]
    sim.reset(0)
    a = (sim.task.socket_xy(sim.data), sim.task.tip(sim.data) - sim.tcp()[0])
    sim.reset(1)
    b = (sim.task.socket_xy(sim.data), sim.task.tip(sim.data) - sim.tcp()[0])
    assert np.linalg.norm(a[0] - b[0]) > 1e-3 and np.linalg.norm(a[1] - b[1]) > 2e-4
