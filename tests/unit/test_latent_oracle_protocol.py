"""The latent cost's protocol (`eval.protocol.Protocol.latent_knobs`): which of the oracle's knobs
reach a checkpoint's own planner under `feelworld-oracle --cost latent` and `twin_oracle
--policy.cost=latent`. Plain data: no MuJoCo, no checkpoint."""

from __future__ import annotations

import pytest

from lerobot_feelworld.eval.protocol import STATE_COST_ONLY, Protocol


def test_the_latent_cost_plans_visual_only_by_default():
    # Measured (Protocol.planner_cost): Eq. 15's gated tactile term, paid only by touching
    # candidates, held the gripper open behind the expert's schedule (pixel tokens 3/10 on chip).
    assert Protocol().planner_cost == "visual_only"
    assert Protocol().latent_knobs()["planner_cost"] == "visual_only"


def test_the_state_costs_own_knobs_do_not_reach_the_checkpoint():
    p = Protocol(goal_reach=0.25, cem_samples=12, planner_cost="contact_aware")
    knobs = p.latent_knobs()
    assert not set(STATE_COST_ONLY) & set(knobs)  # goal_reach is in the weighted state's cm
    assert knobs["cem_samples"] == 12 and knobs["planner_cost"] == "contact_aware"
    assert set(knobs) | set(STATE_COST_ONLY) == set(Protocol.__dataclass_fields__)


def test_twin_oracle_carries_the_latent_costs_mode():
    import lerobot_policy_feelworld

    cfg = lerobot_policy_feelworld.TwinOracleConfig()
    assert cfg.planner_cost == Protocol.planner_cost
    with pytest.raises(ValueError, match="planner_cost must be one of"):
        lerobot_policy_feelworld.TwinOracleConfig(planner_cost="tactile_only")
