"""The ranking probe (`eval/ranking.py`): its statistics, its candidates drawn as the CEM's first
iteration, and one probed state of a tiny random-initialised checkpoint in the twin."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_feelworld.eval import ranking as R

from helpers import tiny_policy

pytest.importorskip("mujoco")


def test_rank_statistics():
    a = np.array([0.1, 0.5, 0.2, 0.9, 0.3])
    assert R.spearman(a, a * 3 + 1) == pytest.approx(1.0)
    assert R.spearman(a, -a) == pytest.approx(-1.0)
    assert np.isnan(R.spearman(a, np.ones(5)))  # no ranking to compare
    assert R.top_k_overlap(a, a, 2) == 1.0
    assert R.top_k_overlap(a, -a, 2) == 0.0
    assert R.top_k_overlap(a, np.array([0.1, 0.0, 0.9, 0.8, 0.7]), 2) == 0.5  # {0, 2} vs {1, 0}


def _observed_policy(**kw):
    from helpers import observation, training_batch

    pol = tiny_policy(cem_horizon=3, **kw)
    batch = training_batch(pol.config, batch=1)
    pol.set_goal({k: v[0] for k, v in observation(batch, 3).items()})
    pol.observe(observation(batch, 0))
    return pol


def test_candidates_are_drawn_as_the_first_cem_iteration_within_the_bounds():
    delta = [0.05] * 6 + [2.0]
    pol = _observed_policy(
        action_max_delta=delta, cem_init_std=0.5, cem_init_std_unit="step", planner_action_space="joint"
    )
    cand, context, past = R.draw_candidates(pol, 64, torch.Generator().manual_seed(0))
    assert cand.shape == (1, 64, 3, 7)
    start = pol.state_as_action(context.state[:, -1])
    steps = torch.diff(
        torch.cat([start.unsqueeze(1).expand(1, 64, 7).unsqueeze(2), cand], dim=2), dim=2
    ).abs()
    assert (steps <= pol.max_delta + 1e-5).all()
    # sigma_0 in step units: the first step's spread is about half the bound before clipping
    spread = (cand[0, :, 0] - start).std(0)
    assert (spread < pol.max_delta).all() and (spread > 0.2 * pol.max_delta).all()


def test_tool_space_candidates_are_the_policys_bounded_displacements():
    """In tool space (the Imeta-Y1 default) the probe draws what the planner draws: each step's
    tool displacement within the ball of tool_step_bound units of the data's step."""
    from lerobot_feelworld import features as F
    from lerobot_feelworld import kinematics as K
    from lerobot_feelworld.sim.core import READY_Q

    from helpers import observation, training_batch

    pol = tiny_policy(cem_horizon=3, tool_init_std=2.0, tool_step_bound=1.0)
    batch = training_batch(pol.config, batch=1)
    pol.set_goal({k: v[0] for k, v in observation(batch, 3).items()})
    obs = observation(batch, 0)
    ready = torch.tensor([[*READY_Q, 40.0]], dtype=torch.float32)  # the twin's ready pose, in reach
    assert torch.equal(pol.action_std, torch.ones(7)) and torch.equal(pol.action_mean, torch.zeros(7))
    obs[F.STATE_KEY] = ready  # no dataset stats: normalised = dataset units
    pol.observe(obs)
    cand, context, _ = R.draw_candidates(pol, 64, torch.Generator().manual_seed(0))
    assert cand.shape == (1, 64, 3, 7)
    commands = (cand[0] * pol.action_std + pol.action_mean).double()  # (64, 3, 7) dataset units
    start = ready.double()[0]
    p = K.forward(torch.cat([start[None, None, :6].expand(64, 1, 6), commands[..., :6]], dim=1))[0]
    step = (p[:, 1:] - p[:, :-1]).norm(dim=-1)
    bound = 1.0 * pol.tool_scale.position_m
    assert (step <= bound + 2e-4).all() and (step > 0.5 * bound).any()  # the ball binds (sigma 2 units)


def test_probe_ranks_the_true_total_and_its_visual_term_against_progress(monkeypatch):
    """Per state: the true cost's total and its visual term (D_v alone) are each ranked against the
    task progress; a twin whose tactile term reverses the visual one shows it in the two numbers."""
    from types import SimpleNamespace

    from lerobot_feelworld.eval import oracle as O

    pol = _observed_policy()
    n = 6
    cand, context, past = R.draw_candidates(pol, n, torch.Generator().manual_seed(0))
    visual = torch.arange(n, dtype=torch.float32)[None]  # ranks as the progress does
    total = (
        visual + 3.0 * torch.arange(n - 1, -1, -1, dtype=torch.float32)[None]
    )  # the tactile term reverses it

    class FakeTwin:
        def __init__(self, *a, **k):
            pass

        def prepare_context(self, context, past):
            return None

        def imagine(self, snap, plan):
            # Privileged state per step: progress toward the zero goal grows with the index.
            priv = torch.arange(n, dtype=torch.float32).view(n, 1, 1).expand(n, plan.shape[1], O.STATE_DIM)
            return SimpleNamespace(
                privileged=priv.contiguous(),
                contact=torch.zeros(n, plan.shape[1]),
                visual=torch.randn(n, plan.shape[1], 2, 4),  # the true latents, for the spread
            )

        def cost(self, pred, r, goal, settings):
            return total, {
                "visual": visual,
                "tactile": total - visual,
                "slip": 0 * visual,
                "gate": 0 * visual,
            }

    monkeypatch.setattr(O, "LatentTwinOracle", FakeTwin)
    row = R.probe_state(
        pol, None, None, cand, context, past, pol.planner_settings(), 2, goal_state=torch.zeros(O.STATE_DIM)
    )
    assert row["true_visual_vs_progress"] == pytest.approx(1.0)
    assert row["true_vs_progress"] == pytest.approx(-1.0)


@pytest.mark.e2e  # seconds: renders and encodes every candidate's true frames
def test_one_probed_state_in_the_twin():
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_feelworld import features as F
    from lerobot_feelworld.reference import configuration_reference  # noqa: F401 (registers the env's types)

    from helpers import tiny_config

    inputs, outputs = F.policy_features({"cam_high": (24, 24)}, {s: 16 for s in F.DEFAULT_TACTILE_SENSORS})
    kw = dict(cem_horizon=2, input_features=inputs, output_features=outputs)
    cfg = tiny_config(**kw)
    pol = tiny_policy(**kw)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=None)
    report = R.run(
        pol, pre, "chip", [500000], [2], n=6, k=2, image_hw=(24, 24), cameras=["cam_high"], taxels=(4, 4)
    )
    assert report["states"] == 1 and report["candidates"] == 6
    row = report["per_state"][0]
    assert -1.0 <= row["spearman"] <= 1.0 and 0.0 <= row["top_k_overlap"] <= 1.0
    assert 0.0 <= row["gate_agreement"] <= 1.0
    # The "perfect model" row: the true latent cost against the task progress toward the goal.
    for key in ("true_vs_progress", "model_vs_progress"):
        assert np.isnan(row[key]) or -1.0 <= row[key] <= 1.0
    assert "true_vs_progress" in report["overall"] and "true_visual_vs_progress" in report["overall"]
    # the contact-aware cost under Eq. 15's zero (no free pad measured: no free_pad row)
    assert pol.config.planner_cost == "contact_aware"
    assert set(report["before_contact"]) == {"zero"} and "before_contact_zero" in row
    assert report["before_contact"]["zero"]["spearman"]["mean"] == pytest.approx(row["spearman"], nan_ok=True)


@pytest.mark.e2e  # seconds: renders and encodes every candidate's true frames
def test_goal_ahead_is_the_experts_observation_k_steps_after_the_probed_state(monkeypatch):
    """`goal_ahead` K: at a probed state t, the goal the latent cost aims at and the goal state of the
    task progress are the scripted expert's observation and privileged state at t + K."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_feelworld import features as F
    from lerobot_feelworld.eval import oracle as O
    from lerobot_feelworld.reference import configuration_reference  # noqa: F401 (registers the env's types)
    from lerobot_feelworld.sim.env import ImetaY1SimEnv
    from lerobot_feelworld.sim.expert import Expert

    from helpers import tiny_config

    inputs, outputs = F.policy_features({"cam_high": (24, 24)}, {s: 16 for s in F.DEFAULT_TACTILE_SENSORS})
    kw = dict(cem_horizon=2, input_features=inputs, output_features=outputs)
    pol = tiny_policy(**kw)
    pre, _ = make_pre_post_processors(tiny_config(**kw), dataset_stats=None)
    seen = []
    real = R.probe_state

    def spy(policy, pre_, env, cand, context, past, settings, k, goal_state=None, *rest):
        seen.append((policy.goal.get().visual.clone(), goal_state.clone()))
        return real(policy, pre_, env, cand, context, past, settings, k, goal_state, *rest)

    monkeypatch.setattr(R, "probe_state", spy)
    rep = R.run(
        pol,
        pre,
        "chip",
        [500000],
        [2, 4],
        n=4,
        k=2,
        image_hw=(24, 24),
        cameras=["cam_high"],
        taxels=(4, 4),
        goal_ahead=3,
    )
    assert len(seen) == 2 and rep["states"] == 2
    env = ImetaY1SimEnv("chip", image_height=24, image_width=24, cameras=("cam_high",), taxels=(4, 4))
    try:
        obs, _ = env.reset(seed=500000)
        expert = Expert(env.sim, None, np.random.default_rng(500000))
        want = {}
        for t in range(8):
            if t in (5, 7):
                pol.set_goal(R.env_batch(obs, pre))
                want[t] = (pol.goal.get().visual.clone(), torch.from_numpy(O.privileged(env.sim)))
            obs, *_ = env.step(expert.act())
    finally:
        env.close()
    for (visual, state), t in zip(seen, (5, 7), strict=True):
        assert torch.equal(visual, want[t][0]), t
        assert torch.equal(state, want[t][1]), t
    assert not torch.equal(seen[0][1], seen[1][1])


def test_the_probe_reports_both_before_contact_modes(monkeypatch):
    """With a checkpoint that measured an untouched pad, the contact-aware cost is ranked under
    `tactile_before_contact` zero (Eq. 15) and free_pad, whichever the planner uses; without one,
    only zero."""
    from types import SimpleNamespace

    from lerobot_feelworld.eval import oracle as O

    pol = _observed_policy()
    assert pol.config.planner_cost == "contact_aware"
    n = 6
    cand, context, past = R.draw_candidates(pol, n, torch.Generator().manual_seed(0))
    forward = torch.arange(n, dtype=torch.float32)[None]  # ranks as the progress does
    backward = forward.flip(-1)
    seen_free = []

    class FakeTwin:
        def __init__(self, world, *a, **k):
            self.world = world

        def prepare_context(self, context, past):
            return None

        def imagine(self, snap, plan):
            priv = torch.arange(n, dtype=torch.float32).view(n, 1, 1).expand(n, plan.shape[1], O.STATE_DIM)
            return SimpleNamespace(
                privileged=priv.contiguous(), contact=torch.zeros(n, plan.shape[1]),
                visual=torch.randn(n, plan.shape[1], 2, 4),
            )  # fmt: skip

        def cost(self, pred, r, goal, settings):
            seen_free.append((settings.tactile_before_contact, self.world.free_tactile))
            total = forward if settings.tactile_before_contact == "free_pad" else backward
            return total, {"visual": forward}

    monkeypatch.setattr(O, "LatentTwinOracle", FakeTwin)
    goal = torch.zeros(O.STATE_DIM)
    row = R.probe_state(pol, None, None, cand, context, past, pol.planner_settings(), 2, goal_state=goal)
    assert set(k for k in row if k.startswith("before_contact_")) == {"before_contact_zero"}
    pol.free_pad_frames.fill_(10)
    pol.free_pad_tactile.fill_(0.25)
    row = R.probe_state(pol, None, None, cand, context, past, pol.planner_settings(), 2, goal_state=goal)
    assert row["before_contact_zero"]["true_vs_progress"] == pytest.approx(-1.0)
    assert row["before_contact_free_pad"]["true_vs_progress"] == pytest.approx(1.0)
    assert row["before_contact_zero"]["true_vs_progress"] == pytest.approx(row["true_vs_progress"])
    free = [f for mode, f in seen_free if mode == "free_pad"]
    assert free and torch.equal(free[-1], pol.free_pad_tactile)  # the measured pad reached the cost
    assert pol.world.free_tactile is None  # and was put back
