"""The tool-space planner's wiring: its unit from the training data reaches the policy, the plan
counts from the last command (not the measured state), and the oracle's state cost sees failures."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld import kinematics as K
from lerobot_feelworld.planning import latent_planner
from lerobot_feelworld.planning.action_space import ToolSpace
from lerobot_feelworld.sim.core import READY_Q
from lerobot_feelworld.step_stats import action_step_bound, dataset_step_statistics, tool_step_scale

from helpers import observation, tiny_config, tiny_policy, training_batch


def _episode(steps_m: list[float], grip_steps: list[float]) -> np.ndarray:
    """(T, 7) actions that move the tool back and forth along x by `steps_m` (alternating in sign,
    to stay in reach) and change the gripper by `grip_steps`."""
    q = torch.tensor(READY_Q)
    p, r = K.forward(q)
    rows, g = [np.array([*READY_Q, 40.0])], 40.0
    for i, (dx, dg) in enumerate(zip(steps_m, grip_steps, strict=True)):
        p = p + torch.tensor([dx * (-1) ** i, 0.0, 0.0], dtype=torch.float64)
        q = K.ik(p, r, q)
        g += dg
        rows.append(np.array([*q.tolist(), g]))
    return np.stack(rows)


def test_tool_step_scale_is_a_quantile_of_the_moving_steps_by_hand():
    # 10 steps of 1 cm, 10 of 2 cm and 20 still steps; the gripper closes 3 mm on 5 steps only.
    ep = _episode([0.01] * 10 + [0.02] * 10 + [0.0] * 20, [0.0] * 35 + [-3.0] * 5)
    scale = tool_step_scale([ep], quantile=0.5)
    assert abs(scale.position_m - 0.015) < 1e-4  # the median of the 20 moving steps, not of all 40
    assert abs(scale.gripper_mm - 3.0) < 1e-9
    assert scale.yaw_rad == 0.05  # never yawed: the default
    with pytest.raises(ValueError, match="7"):
        tool_step_scale([np.zeros((4, 14))])


def test_the_training_datasets_step_reaches_the_policys_tool_space(tmp_path, monkeypatch):
    import pyarrow as pa
    import pyarrow.parquet as pq

    eps = [_episode([0.008] * 12, [-4.0] * 12), _episode([0.006] * 12, [0.0] * 12)]
    rows = [(e, f, a.tolist()) for e, ep in enumerate(eps) for f, a in enumerate(ep)]
    (tmp_path / "data" / "chunk-000").mkdir(parents=True)
    pq.write_table(
        pa.table(
            {
                "episode_index": [r[0] for r in rows],
                "frame_index": [r[1] for r in rows],
                F.ACTION_KEY: [r[2] for r in rows],
            }
        ),  # fmt: skip
        tmp_path / "data" / "chunk-000" / "file-000.parquet",
    )
    scale = dataset_step_statistics(tmp_path).tool_scale
    expected = tool_step_scale(eps)
    assert scale == expected and 0.006 < scale.position_m <= 0.008 + 1e-6
    torch.manual_seed(0)
    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    pol = FeelWorldPolicy(tiny_config(), dataset_meta=SimpleNamespace(root=tmp_path, stats=None))
    # the same read gives the commands' per-step bound (action_max_delta_source='data')
    np.testing.assert_allclose(pol.data_step_bound.numpy(), action_step_bound(eps), rtol=1e-6)
    torch.testing.assert_close(
        pol.tool_step_scale,
        torch.tensor([scale.position_m, scale.yaw_rad, scale.gripper_mm]),
        rtol=1e-6,
        atol=0,
    )
    seen = []
    real = latent_planner.plan

    def spy(*a, **kw):
        seen.append(kw["space"])
        return real(*a, **kw)

    monkeypatch.setattr(latent_planner, "plan", spy)
    batch = training_batch(pol.config, batch=1)
    pol.set_goal(observation(batch, 4))
    pol.select_action(observation(batch, 0))
    assert isinstance(seen[-1], ToolSpace)
    used = seen[-1].scale
    assert abs(used.position_m - scale.position_m) < 1e-7 and abs(used.gripper_mm - scale.gripper_mm) < 1e-6


def test_the_plan_counts_from_the_last_command_not_the_measured_state(monkeypatch):
    """cem_init_mean auto = the last executed command; tool space integrates from it too."""
    seen = []
    real = latent_planner.plan

    def spy(*a, **kw):
        seen.append(kw)
        return real(*a, **kw)

    monkeypatch.setattr(latent_planner, "plan", spy)
    for space in ("joint", "tool"):
        pol = tiny_policy(planner_action_space=space, n_action_steps=1)
        batch = training_batch(pol.config, batch=1)
        pol.set_goal(observation(batch, 4))
        first = pol.select_action(observation(batch, 0))
        obs = observation(batch, 1)
        obs[F.STATE_KEY] = obs[F.STATE_KEY] + 0.7  # the measured state lags the command
        pol.select_action(obs)
        kw = seen[-1]
        if space == "joint":
            torch.testing.assert_close(kw["init_mean"][0, 0], first[0])
            torch.testing.assert_close(kw["space"].start, first)  # the per-step limit counts from it
        else:
            held = kw["space"].to_command(kw["init_mean"].unsqueeze(1))[0, 0, 0]
            torch.testing.assert_close(held, first[0], atol=1e-5, rtol=0)  # holding = the last command
            torch.testing.assert_close(kw["space"].start.float(), first * pol.action_std + pol.action_mean)


def test_the_oracles_state_cost_charges_failed_steps():
    from lerobot_feelworld.eval import oracle as O
    from lerobot_feelworld.world import Goal

    visual = torch.zeros(2, 3, 1, O.STATE_DIM)
    failed = torch.tensor([[0.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    goal = Goal(torch.zeros(1, O.STATE_DIM))
    oracle = O.TwinOracle(sim=None)
    total, parts = oracle.cost(O.OraclePrediction(visual=visual, failed=failed), 1, goal, None)
    torch.testing.assert_close(total, torch.tensor([[0.0, 2 * O.FAILURE_COST]]))
    assert "jammed" in O.FAILURES and "dropped" in O.FAILURES


def test_imagined_failures_are_recorded_from_the_twins_outcome(monkeypatch):
    from lerobot_feelworld.eval import oracle as O
    from lerobot_feelworld.sim.core import TwinSim

    sim = TwinSim("usb")
    try:
        oracle = O.TwinOracle(sim)
        snap = oracle.prepare_context(None, None)
        outcomes = iter(["missed", "jammed", "success", "missed"])  # success is no failure
        monkeypatch.setattr(sim, "outcome", lambda: next(outcomes))
        monkeypatch.setattr(sim, "step", lambda action: None)
        plan = torch.from_numpy(np.tile(sim.command, (2, 2, 1))).float()
        pred = oracle.imagine(snap, plan)
        torch.testing.assert_close(pred.failed, torch.tensor([[0.0, 1.0], [0.0, 0.0]]))
    finally:
        sim.close()


def test_tool_settings_have_one_set_of_defaults():
    """The policy config takes its tool_* defaults from ToolSettings; the oracle's Protocol (plain
    data) and the twin_oracle config repeat them: all must agree."""
    import lerobot_policy_feelworld
    from lerobot_feelworld.eval.protocol import Protocol
    from lerobot_feelworld.planning.action_space import ToolSettings

    expected = ToolSettings()
    assert ToolSettings.from_config(tiny_config()) == expected
    assert ToolSettings.from_config(Protocol()) == expected
    assert ToolSettings.from_config(lerobot_policy_feelworld.TwinOracleConfig()) == expected
