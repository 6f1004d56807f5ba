"""The planner's timing record that the robot's deadline hint reads (`plan_timing`), and that
the policy writes it with its own settings at every replan."""

from __future__ import annotations

import logging

import pytest

from lerobot_feelworld import plan_timing as pt

from helpers import observation, tiny_policy, training_batch


@pytest.fixture(autouse=True)
def clean():
    pt.clear()
    yield
    pt.clear()


def test_fitting_samples_scales_with_the_deadline_and_keeps_a_margin():
    t = pt.PlanTiming(seconds=0.5, samples=100, iterations=4, elites=8, preset="small", device="cpu")
    assert pt.fitting_samples(t, late_s=0.5, deadline_s=0.5) == 80  # the 0.8 margin
    assert pt.fitting_samples(t, late_s=1.0, deadline_s=0.25) == 20
    assert pt.fitting_samples(t, late_s=10.0, deadline_s=0.25) == 0  # 2 samples: not above 8 elites


def test_advice_without_a_record_says_nothing():
    assert pt.advice(1.0, 0.1) == ""


def test_advice_on_a_gpu_does_not_offer_a_cpu_preset():
    pt.record(pt.PlanTiming(2.0, 16, 4, 8, "base", "cuda"))
    text = pt.advice(2.0, 0.1)
    assert text.endswith(
        "fits with this preset on cuda: fewer --policy.cem_iterations or a smaller --policy.preset."
    )
    pt.record(pt.PlanTiming(2.0, 16, 4, 8, "realtime_cpu", "cpu"))  # already the fastest CPU preset
    assert pt.advice(2.0, 0.1).endswith("fewer --policy.cem_iterations, or a GPU.")


def test_the_policy_records_each_replan_with_its_settings(caplog):
    pol = tiny_policy(cem_samples=12, cem_elites=3, cem_iterations=1, n_action_steps=1)
    batch = training_batch(pol.config, batch=1)
    pol.set_goal(observation(batch, 4))
    with caplog.at_level(logging.INFO, logger="lerobot_feelworld.modeling_feelworld"):
        pol.select_action(observation(batch, 0))
    t = pt.last()
    assert (t.samples, t.iterations, t.elites, t.preset, t.device) == (12, 1, 3, "tiny", "cpu")
    assert t.seconds > 0
    assert "first plan:" in caplog.text and "cem_samples 12" in caplog.text
    pt.clear()
    pol.select_action(observation(batch, 1))  # n_action_steps 1: every call replans
    assert pt.last() is not None
    assert caplog.text.count("first plan:") == 1
