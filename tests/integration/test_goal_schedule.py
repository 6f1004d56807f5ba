"""Goal schedules (`goal_schedule`, `goal_budget`, `goal_reach`) and the CEM's sampling and
return choices (`cem_init_std_unit`, `cem_return`): the pure schedule, the store's advance
rule, and each config value reaching the planner. Tiny random-initialised models."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.goals import GoalStore, parse_schedule, schedule_frames
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy
from lerobot_feelworld.planning import latent_planner
from lerobot_feelworld.world import Goal

from helpers import observation, tiny_config, tiny_policy, training_batch
from tiny_dataset import write_tiny_dataset


# The schedule (pure)
def test_schedule_frames_final_and_every_k():
    assert schedule_frames("final", 10) == [9]
    assert schedule_frames("every:3", 10) == [3, 6, 9]
    assert schedule_frames("every:4", 10) == [4, 8, 9]
    assert schedule_frames("every:20", 10) == [9]
    assert schedule_frames("every:1", 3) == [1, 2]


def test_schedule_frames_phases_from_contact_and_gripper():
    contact = np.array([0, 0, 0, 0, 1, 1, 1, 1, 1, 1])
    gripper = np.array([80, 80, 80, 70, 60, 50, 40, 40, 40, 40], dtype=float)  # closes until frame 6
    assert schedule_frames("phases", 10, contact, gripper) == [2, 4, 6, 9]  # pre, first contact, closed, last
    assert schedule_frames("phases", 10, np.zeros(10), gripper) == [9]  # no contact: the last frame
    assert schedule_frames("phases", 10, None, None) == [9]
    assert schedule_frames("phases", 10, contact, None) == [2, 4, 9]


@pytest.mark.parametrize("bad", ["every", "every:0", "every:x", "each:3", ""])
def test_bad_schedules_are_refused_by_name(bad):
    with pytest.raises(ValueError, match="goal_schedule"):
        parse_schedule(bad)
    with pytest.raises(ValueError, match="goal_schedule"):
        tiny_config(goal_schedule=bad)


# The store's advance rule
def _store(n=3):
    store = GoalStore((2, 4), ["s"], 3, capacity=8)
    store.set_schedule([Goal(torch.full((2, 4), float(i)), torch.full((1, 3), float(i))) for i in range(n)])
    return store


def test_advance_on_budget_then_the_last_entry_holds():
    store = _store()
    far = torch.full((1, 2, 4), 100.0)
    seen = [store.advance(far, steps=2, budget=4, reach=0.0) for _ in range(7)]
    assert seen == [0, 1, 1, 2, 2, 2, 2]  # 2 + 2 steps spend a budget of 4
    assert torch.equal(store.get().visual, torch.full((2, 4), 2.0))


def test_advance_on_reach_before_the_budget():
    store = _store()
    near0 = torch.full((1, 2, 4), 0.05)  # 0.05 from entry 0, 0.95 from entry 1
    assert store.advance(near0, steps=1, budget=100, reach=0.1) == 1
    assert store.advance(near0, steps=1, budget=100, reach=0.1) == 1  # far from entry 1: stays
    store.restart()
    assert store.index == 0 and store.steps == 0


def test_a_schedule_longer_than_the_capacity_is_refused():
    store = GoalStore((2, 4), [], 3, capacity=2)
    with pytest.raises(ValueError, match="goal_capacity"):
        store.set_schedule([Goal(torch.zeros(2, 4))] * 3)


# The policy: each config value reaches the planner
def _schedule_policy(**kw):
    pol = tiny_policy(n_action_steps=2, cem_horizon=3, **kw)
    batch = training_batch(pol.config, batch=1)
    pol.set_goal_schedule([{k: v[0] for k, v in observation(batch, t).items()} for t in (1, 2, 3)])
    return pol, batch


def _goals_per_replan(pol, batch, monkeypatch, steps=10):
    used = []
    inner = latent_planner.plan

    def spy(world, context, past, goal, settings, **kw):
        used.append(goal.visual.clone())
        return inner(world, context, past, goal, settings, **kw)

    monkeypatch.setattr(latent_planner, "plan", spy)
    pol.reset()
    for t in range(steps):
        pol.select_action(observation(batch, t % batch[F.STATE_KEY].shape[1]))
    entries = [pol.goal.get(i).visual for i in range(len(pol.goal))]
    return [next(i for i, e in enumerate(entries) if torch.equal(e, g)) for g in used]


def test_goal_budget_reaches_the_policy(monkeypatch):
    pol, batch = _schedule_policy(goal_budget=4)
    assert len(pol.goal) == 3
    assert _goals_per_replan(pol, batch, monkeypatch) == [0, 0, 1, 1, 2]
    pol, batch = _schedule_policy(goal_budget=2)
    assert _goals_per_replan(pol, batch, monkeypatch) == [0, 1, 2, 2, 2]
    # reset() starts the schedule over
    assert _goals_per_replan(pol, batch, monkeypatch, steps=4) == [0, 1]


def test_goal_reach_reaches_the_policy(monkeypatch):
    pol, batch = _schedule_policy(goal_budget=100, goal_reach=1e9)  # every entry counts as reached
    assert _goals_per_replan(pol, batch, monkeypatch) == [0, 1, 2, 2, 2]
    pol, batch = _schedule_policy(goal_budget=100, goal_reach=0.0)
    assert _goals_per_replan(pol, batch, monkeypatch) == [0, 0, 0, 0, 0]


def test_the_datas_reach_paces_the_schedule_and_an_explicit_one_overrides(monkeypatch):
    pol, batch = _schedule_policy(goal_budget=100)  # goal_reach -1: the data's
    assert _goals_per_replan(pol, batch, monkeypatch) == [0, 0, 0, 0, 0]  # nothing measured: budget only
    pol.visual_step_distance.fill_(1e9)
    pol.visual_step_pairs.fill_(10)
    assert _goals_per_replan(pol, batch, monkeypatch) == [0, 1, 2, 2, 2]  # every entry within reach
    pol.config.goal_reach = 0.0
    assert _goals_per_replan(pol, batch, monkeypatch) == [0, 0, 0, 0, 0]


def test_the_schedule_is_saved_with_the_policy_and_traced(tmp_path, monkeypatch):
    pol, batch = _schedule_policy(goal_budget=2, plan_trace_path=str(tmp_path / "trace.jsonl"))
    pol.save_pretrained(tmp_path / "ckpt")
    loaded = FeelWorldPolicy.from_pretrained(tmp_path / "ckpt")
    assert len(loaded.goal) == 3
    for i in range(3):
        assert torch.equal(loaded.goal.get(i).visual, pol.goal.get(i).visual)
    _goals_per_replan(pol, batch, monkeypatch, steps=6)
    lines = [json.loads(line) for line in (tmp_path / "trace.jsonl").read_text().splitlines()]
    assert [line["goal_index"] for line in lines] == [0, 1, 2]


@pytest.mark.e2e
def test_the_schedule_comes_from_the_goal_episode(tmp_path):
    root = write_tiny_dataset(tmp_path / "ds", episodes=2, frames=7)
    torch.manual_seed(0)
    pol = FeelWorldPolicy(
        tiny_config(goal_dataset_root=str(root), goal_episode=1, goal_schedule="every:2")
    ).eval()
    pol._ensure_goal()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/tiny_feelworld", root=root, episodes=[1])
    frames = schedule_frames("every:2", ds.num_frames)
    assert frames == [2, 4, 6] and len(pol.goal) == len(frames)
    for i, frame in enumerate(frames):
        item = ds[frame]
        with torch.no_grad():
            want = pol.world.goal({k: item[k].unsqueeze(0) for k in pol.goal_keys})
        torch.testing.assert_close(pol.goal.get(i).visual, want.visual)


# CEM sampling and return
def test_cem_return_chooses_the_executed_sequence(monkeypatch):
    results = []
    inner = latent_planner.plan

    def spy(*a, **kw):
        results.append(inner(*a, **kw))
        return results[-1]

    monkeypatch.setattr(latent_planner, "plan", spy)
    for mode in ("best", "mean"):
        pol = tiny_policy(cem_return=mode, n_action_steps=2)
        batch = training_batch(pol.config, batch=1)
        pol.set_goal({k: v[0] for k, v in observation(batch, 3).items()})
        chunk = pol.predict_action_chunk(observation(batch, 0))
        r = results[-1]
        assert not torch.equal(r.best, r.mean)
        torch.testing.assert_close(chunk, (r.best if mode == "best" else r.mean)[:, :2])
    with pytest.raises(ValueError, match="cem_return"):
        tiny_config(cem_return="median")


def test_cem_init_std_in_step_units_reaches_the_cem(monkeypatch):
    from lerobot_feelworld.planning import cem as cem_module

    seen = []
    inner = cem_module.cem

    def spy(objective, **kw):
        seen.append(kw["init_std"])
        return inner(objective, **kw)

    monkeypatch.setattr(latent_planner, "cem", spy)
    delta = [0.1, 0.2, 0.1, 0.1, 0.1, 0.1, 4.0]
    pol = tiny_policy(
        cem_init_std=0.5, cem_init_std_unit="step", action_max_delta=delta, planner_action_space="joint"
    )
    batch = training_batch(pol.config, batch=1)
    pol.set_goal({k: v[0] for k, v in observation(batch, 3).items()})
    pol.predict_action_chunk(observation(batch, 0))
    torch.testing.assert_close(seen[-1], 0.5 * torch.tensor(delta) / pol.action_std)
    pol = tiny_policy(cem_init_std=0.5, planner_action_space="joint")
    pol.set_goal({k: v[0] for k, v in observation(batch, 3).items()})
    pol.predict_action_chunk(observation(batch, 0))
    assert seen[-1] == 0.5  # normalised units: the number itself
    with pytest.raises(ValueError, match="cem_init_std_unit"):
        tiny_config(cem_init_std_unit="step", action_max_delta=None)


# The twin's expert gives the whole schedule
@pytest.mark.e2e  # seconds: runs the expert and renders its goals
def test_the_twins_expert_schedule_reaches_the_policy():
    from lerobot.envs.utils import preprocess_observation

    from lerobot_feelworld.sim.env import GOAL_MAX_STEPS, ImetaY1SimEnv
    from lerobot_feelworld.sim.expert import Expert

    kw = dict(image_height=24, image_width=24, cameras=("cam_high",), taxels=(4, 4))
    env = ImetaY1SimEnv("chip", goal_from_expert=True, goal_schedule="every:5", **kw)
    ref = ImetaY1SimEnv("chip", **kw)
    try:
        obs, _ = env.reset(seed=7)
        e = GOAL_MAX_STEPS // 5 + 1
        assert obs["goal_image.cam_high"].shape == (e, 3, 24, 24) and obs[
            "goal_tactile.left_finger"
        ].shape == (e, 16, 3)
        ref.reset(seed=7)
        expert = Expert(ref.sim, None, np.random.default_rng(7))
        for _ in range(10):
            ref.step(expert.act())
        want = ref.sim.render("cam_high").transpose(2, 0, 1) / 255.0  # after step 10: entry 1
        np.testing.assert_allclose(obs["goal_image.cam_high"][1], want, atol=1e-6)
        np.testing.assert_array_equal(
            obs["goal_image.cam_high"][-1], obs["goal_image.cam_high"][-2]
        )  # padded
        inputs, outputs = F.policy_features(
            {"cam_high": (24, 24)}, {s: 16 for s in F.DEFAULT_TACTILE_SENSORS}
        )
        pol = tiny_policy(input_features=inputs, output_features=outputs)
        batch = preprocess_observation(
            {
                k: np.asarray(v)[None] if not isinstance(v, dict) else {c: x[None] for c, x in v.items()}
                for k, v in obs.items()
            }
        )
        pol._goal_from_observation(batch)
        assert len(pol.goal) == e
        single = tiny_policy(input_features=inputs, output_features=outputs)
        single.set_goal({F.image_key("cam_high"): batch["observation.goal_image.cam_high"][:, 1],
                         **{F.tactile_key(s): batch[f"observation.goal_tactile.{s}"][:, 1] for s in F.DEFAULT_TACTILE_SENSORS}})  # fmt: skip
        torch.testing.assert_close(pol.goal.get(1).visual, single.goal.get().visual)
    finally:
        env.close()
        ref.close()
    with pytest.raises(ValueError, match="goal_schedule"):
        ImetaY1SimEnv("chip", goal_from_expert=True, goal_schedule="every:0", **kw)


# Pace: the env, the oracle and the policy take the same expert step for an entry
def test_budget_zero_is_the_schedule_spacing_and_overshoot_carries():
    from lerobot_feelworld.goals import resolve_budget

    assert (
        resolve_budget(0, "every:3") == 3
        and resolve_budget(0, "final") == 4
        and resolve_budget(5, "every:3") == 5
    )
    store = GoalStore((2, 4), [], 0, capacity=16)
    store.set_schedule([Goal(torch.full((2, 4), float(i))) for i in range(10)])
    far = torch.full((1, 2, 4), 100.0)
    seen = [store.advance(far, steps=2, budget=3, reach=0.0) for _ in range(9)]  # replans every 2 steps
    # after 2, 4, ..., 18 steps: entry floor(t / 3), the expert's pace (not one entry per 4 steps)
    assert seen == [t // 3 for t in range(2, 20, 2)]


def test_the_oracle_and_the_env_take_the_expert_state_after_k_steps():
    """Entry i of every:3 is the expert's state after 3 (i + 1) control steps in the oracle and
    in the env's goal_from_expert schedule, as frame 3 (i + 1) of a recorded demonstration."""
    import numpy as np

    from lerobot_feelworld.eval import oracle as O
    from lerobot_feelworld.sim.core import TwinSim
    from lerobot_feelworld.sim.env import ImetaY1SimEnv
    from lerobot_feelworld.sim.expert import Expert

    sim = TwinSim("chip")
    try:
        planner = O.OraclePlanner(sim, 7, O.Protocol(goal_schedule="every:3"))
        sim.reset(7)
        expert = Expert(sim, None, np.random.default_rng(7))
        by_hand = []
        for _ in range(6):
            sim.step(expert.act())
            by_hand.append(O.privileged(sim))
        np.testing.assert_allclose(planner.store.get(0).visual.view(-1).numpy(), by_hand[2], atol=1e-6)
        np.testing.assert_allclose(planner.store.get(1).visual.view(-1).numpy(), by_hand[5], atol=1e-6)
    finally:
        sim.close()
    env = ImetaY1SimEnv(
        "chip", image_height=32, image_width=32, goal_from_expert=True, goal_schedule="every:3"
    )
    steps = []
    real = env._goal_entry

    def spy():
        steps.append(env.sim.time_ticks // 5)  # control steps done (5 ticks each)
        return real()

    env._goal_entry = spy
    try:
        env.reset(seed=7)
    finally:
        env.close()
    assert steps[:4] == [3, 6, 9, 12]
