"""The twin as an oracle world model (`eval/oracle.py`): its imagined rollouts are the twin's own
steps bit for bit, the real episode is untouched, its cost is the planner's Eq. 15, and the
project's planner runs through it unchanged."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_feelworld.eval import oracle as O
from lerobot_feelworld.planning.costs import planning_cost
from lerobot_feelworld.world import Goal
from lerobot_feelworld.world_model.model import Frames

pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def sim():
    from lerobot_feelworld.sim.core import TwinSim

    return TwinSim("chip")


def _advance_with_expert(sim, seed, steps):
    from lerobot_feelworld.sim.expert import Expert

    sim.reset(seed)
    expert = Expert(sim, None, np.random.default_rng(seed))
    for _ in range(steps):
        sim.step(expert.act())
    return expert


def _actions(sim, n, h, seed):
    rng = np.random.default_rng(seed)
    base = sim.command.astype(np.float32)
    return torch.from_numpy(base + rng.normal(0, 0.05, size=(n, h, 7)).astype(np.float32) * [1, 1, 1, 1, 1, 1, 60])


@pytest.mark.e2e
def test_imagined_steps_equal_the_twins_own_steps_bit_for_bit(sim):
    _advance_with_expert(sim, 500001, 28)  # near the grasp: contact and welds are in play
    plan = _actions(sim, 3, 4, 0)
    oracle = O.TwinOracle(sim)
    before = O.TwinSnapshot.take(sim)
    pred = oracle.imagine(oracle.prepare_context(None, None), plan)
    after = O.TwinSnapshot.take(sim)
    assert np.array_equal(before.state, after.state) and after.events == before.events  # untouched
    for i in range(plan.shape[0]):  # a fresh replay of the same seed and steps, then the candidate
        _advance_with_expert(sim, 500001, 28)
        for k in range(plan.shape[1]):
            sim.step(plan[i, k].double().numpy())
            assert np.array_equal(pred.visual[i, k, 0].numpy(), O.privileged(sim)), (i, k)
    assert oracle.n_imagined == 12


def test_a_snapshot_restores_what_the_task_latches(sim):
    _advance_with_expert(sim, 500002, 30)
    snap = O.TwinSnapshot.take(sim)
    sim.task.events["broken"] = True
    sim.model.eq_data[:] += 1.0
    sim.step(sim.command + 0.1)
    snap.restore(sim)
    again = O.TwinSnapshot.take(sim)
    assert np.array_equal(again.state, snap.state) and np.array_equal(again.eq_data, snap.eq_data)
    assert again.events == snap.events and not again.events["broken"]


def test_the_oracle_cost_is_the_planners_visual_eq15(sim):
    sim.reset(500003)
    oracle = O.TwinOracle(sim)
    plan = _actions(sim, 4, 3, 1)
    pred = oracle.imagine(oracle.prepare_context(None, None), plan)
    goal = Goal(torch.from_numpy(O.privileged(sim)).view(1, O.STATE_DIM) + 1.0)
    cost, _ = oracle.cost(pred, 1, goal, None)
    by_hand = (pred.visual[:, :, 0] - goal.visual[0]).abs().mean(-1).sum(-1)  # mean |s - g| over the horizon
    torch.testing.assert_close(cost[0], by_hand)
    torch.testing.assert_close(cost, planning_cost(pred.visual.unsqueeze(0), goal.visual, mode="visual_only")[0])


def test_the_projects_planner_runs_through_the_oracle(sim, monkeypatch):
    """One replan of `run_episode`'s kind: the planner's candidates are what the oracle imagines,
    and the chosen sequence honours the per-step bound from the held command."""
    from lerobot_feelworld import features as F
    from lerobot_feelworld.planning.latent_planner import PlannerSettings, plan

    sim.reset(500004)
    oracle = O.TwinOracle(sim)
    settings = PlannerSettings(
        cem_samples=6, cem_horizon=2, cem_elites=2, cem_iterations=2, cem_init_std=1.0, cem_min_std=0.05,
        planner_cost="visual_only", w_tactile=0.0, w_slip=0.0, gate_threshold=0.5,
    )  # fmt: skip
    hold = torch.from_numpy(sim.command.astype(np.float32)).view(1, 7)
    bound = torch.tensor(F.IMETA_Y1_MAX_STEP_DELTA)
    goal = Goal(torch.from_numpy(O.privileged(sim)).view(1, O.STATE_DIM))
    dummy = Frames(visual=torch.zeros(1, 1, 1, 1), tactile=None, state=torch.zeros(1, 1, 7), contact=None)
    result = plan(oracle, dummy, torch.zeros(1, 0, 7), goal, settings, start=hold, max_delta=bound,
                  init_mean=hold.unsqueeze(1).expand(1, 2, 7), generator=torch.Generator().manual_seed(0))  # fmt: skip
    assert oracle.n_imagined == 6 * 2 * 2
    steps = torch.diff(torch.cat([hold.unsqueeze(1), result.best], dim=1), dim=1).abs()
    assert (steps <= bound + 1e-5).all()
    assert result.best_cost.item() <= result.history[0]["iteration_best_cost"].item() + 1e-6


def test_an_episode_follows_the_expert_schedule(sim):
    p = O.Protocol(cem_samples=4, cem_elites=2, cem_iterations=1, cem_horizon=2, episode_length=6, goal_schedule="every:3",
                   goal_budget=2, goal_reach=0.0)  # fmt: skip
    row = O.run_episode("chip", 500005, p, sim)
    assert row["steps"] == 6 and row["schedule_frames"][:2] == [3, 6]
    assert row["goal_index_per_replan"] == [0, 1, 2]  # a budget of 2 = one replan of 2 steps each
    assert row["imagined_steps"] == 3 * 4 * 1 * 2


def test_plans_arrive_normalised_and_are_stepped_in_the_twins_units(sim):
    """With demonstration statistics the oracle takes plans in normalised units, as the policy's
    planner makes them: candidate x is stepped as x * std + mean."""
    mean = torch.tensor([0.01, -1.8, 1.4, -1.1, 0.0, -1.5, 40.0], dtype=torch.float64)
    std = torch.tensor([0.06, 0.1, 0.09, 0.16, 1e-8, 0.25, 14.0], dtype=torch.float64)
    _advance_with_expert(sim, 500006, 20)
    raw = _actions(sim, 2, 3, 2)
    oracle = O.TwinOracle(sim, mean, std)
    pred = oracle.imagine(oracle.prepare_context(None, None), oracle.to_normalised(raw))
    torch.testing.assert_close(oracle.to_twin(oracle.to_normalised(raw)), raw)
    for i in range(raw.shape[0]):
        _advance_with_expert(sim, 500006, 20)
        for k in range(raw.shape[1]):
            sim.step(oracle.to_twin(oracle.to_normalised(raw))[i, k].double().numpy())
        assert np.allclose(pred.visual[i, -1, 0].numpy(), O.privileged(sim), atol=1e-4)
    identity = O.TwinOracle(sim)
    assert not torch.allclose(identity.to_twin(raw[0]), oracle.to_twin(raw[0]))


def test_action_stats_are_the_experts_actions_moments(sim):
    mean, std = O.action_stats(sim, [500007])
    _, actions, _ = O.expert_run(sim, 500007)
    acts = np.stack(actions)
    np.testing.assert_allclose(mean.numpy(), acts.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(std.numpy(), np.maximum(acts.std(0), 1e-8), rtol=1e-5, atol=1e-6)
    assert std[4] < 1e-6 and (std > 0).all()  # the expert (almost) never turns joint 5; never 0


def test_the_initial_std_unit_reaches_the_planner(sim, monkeypatch):
    """`cem_init_std_unit`: 'normalised' passes sigma_0 as is, 'step' scales it by the per-step
    bound in normalised units (the bound over the demonstrations' std)."""
    from lerobot_feelworld import features as F

    seen = []
    real = O.plan

    def spy(*args, **kwargs):
        seen.append(kwargs["init_std"].clone())
        return real(*args, **kwargs)

    monkeypatch.setattr(O, "plan", spy)
    mean, std = torch.zeros(7), torch.tensor([0.05, 0.1, 0.1, 0.2, 1.0, 0.25, 10.0])
    for unit in ("normalised", "step"):
        p = O.Protocol(cem_samples=3, cem_elites=1, cem_iterations=1, cem_horizon=1, episode_length=1,
                       cem_init_std=0.3, cem_init_std_unit=unit, planner_action_space="joint")  # fmt: skip
        O.run_episode("chip", 500008, p, sim, (mean, std))
    torch.testing.assert_close(seen[0], torch.full((7,), 0.3))
    torch.testing.assert_close(seen[1], 0.3 * torch.tensor(F.IMETA_Y1_MAX_STEP_DELTA) / std)
    # Tool space: sigma_0 is tool_init_std in units of the data's step, the floor in mm of it.
    seen_min = []

    def spy_tool(*args, **kwargs):
        seen.append(kwargs["init_std"])
        seen_min.append(kwargs["min_std"])
        assert type(kwargs["space"]).__name__ == "ToolSpace"
        return real(*args, **kwargs)

    monkeypatch.setattr(O, "plan", spy_tool)
    p = O.Protocol(cem_samples=3, cem_elites=1, cem_iterations=1, cem_horizon=1, episode_length=1,
                   tool_init_std=0.7, tool_min_std_mm=0.3, planner_action_space="tool")  # fmt: skip
    scale = O.action_space.ToolStepScale(position_m=0.01, yaw_rad=0.05, gripper_mm=4.0)
    O.run_episode("chip", 500008, p, sim, (mean, std), scale=scale)
    assert seen[2] == 0.7
    torch.testing.assert_close(seen_min[0], torch.tensor([0.03, 0.03, 0.03, 0.05]))  # 0.3 mm / 1 cm; 0.2 / 4 mm


@pytest.mark.e2e
def test_feelworld_oracle_in_worker_processes_gives_the_same_episodes(tmp_path):
    """`--jobs 2` runs each episode in a spawned worker with its own twin: the report's episodes
    are those of the in-process run, seed for seed."""
    import json

    tiny = ["--policy.cem_samples=4", "--policy.cem_elites=2", "--policy.cem_iterations=1",
            "--policy.cem_horizon=2", "--policy.episode_length=4", "--stats-seeds=0:2", "--seeds=500010,500011"]  # fmt: skip
    O.main(["--task", "chip", "--out", str(tmp_path / "one.json"), *tiny])
    O.main(["--task", "chip", "--out", str(tmp_path / "two.json"), "--jobs", "2", *tiny])
    one, two = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("one", "two"))
    drop = ("seconds",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in one["episodes"]] == [
        {k: v for k, v in r.items() if k not in drop} for r in two["episodes"]
    ]
    assert [r["seed"] for r in two["episodes"]] == [500010, 500011] and one["protocol"]["cem_samples"] == 4


def test_the_state_cost_weighs_tool_opening_object_and_orientation_as_measured(sim):
    """s is (tool point, opening, object, tool x and z axes) weighted 3 / 10 / 1 per cm and 3 per
    rad (the protocol measured to succeed: a lighter opening lets the arm's noise pick the elites
    and the gripper lags); other weights reach it."""
    _advance_with_expert(sim, 500009, 12)
    s = O.privileged(sim)
    other = O.privileged(sim, O.StateWeights.parse("1,10,2"))
    np.testing.assert_allclose(other[:3] * 3, s[:3], rtol=1e-6)
    np.testing.assert_allclose(other[3], s[3], rtol=1e-6)
    np.testing.assert_allclose(other[7:] * 1.5, s[7:], rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="three positive numbers"):
        O.StateWeights.parse("1,2")
    tcp, rot = sim.tcp()
    np.testing.assert_allclose(s[:3], 300.0 * tcp, rtol=1e-6)
    assert s[3] == pytest.approx(1.0 * float(sim.state()[-1]), rel=1e-6)  # mm -> cm, x10
    np.testing.assert_allclose(s[4:7], 100.0 * sim.task.object_pos(sim.data), rtol=1e-6)
    np.testing.assert_allclose(s[7:], 3.0 * np.concatenate([rot[:, 0], rot[:, 2]]), rtol=1e-6, atol=1e-7)


def test_the_weights_reach_the_imagined_states_and_the_goals(sim, monkeypatch):
    seen = []
    real = O.privileged

    def spy(s, w):  # every caller in an episode passes its weights
        seen.append(w)
        return real(s, w)

    monkeypatch.setattr(O, "privileged", spy)
    w = O.StateWeights(1.0, 5.0, 2.0)
    p = O.Protocol(cem_samples=3, cem_elites=1, cem_iterations=1, cem_horizon=1, episode_length=3)
    O.run_episode("chip", 500008, p, sim, None, w)
    assert len(seen) > 40 and all(x == w for x in seen)  # the expert's goal states, the rollouts, the reach test
