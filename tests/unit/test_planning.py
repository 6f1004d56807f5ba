"""The CEM optimiser and the planning costs, alone and inside the policy."""

import pytest
import torch

from lerobot_feelworld.planning.cem import cem
from lerobot_feelworld.planning.costs import planning_cost

from helpers import observation, tiny_policy, training_batch

TARGET = torch.tensor([[0.3, -0.7], [0.1, 0.5], [-0.4, 0.2]])  # (H=3, A=2)


def quadratic(cand):
    return ((cand - TARGET) ** 2).sum(dim=(-1, -2))


def _run(iterations, seed=0, **kw):
    g = torch.Generator().manual_seed(seed)
    args = dict(batch=1, horizon=3, action_dim=2, samples=200, elites=10, init_std=1.0, generator=g)
    args.update(kw)
    return cem(quadratic, iterations=iterations, **args)


def test_cem_finds_the_minimum_of_a_quadratic():
    res = _run(12)
    assert torch.allclose(res.best[0], TARGET, atol=0.05)
    assert res.best_cost.item() < 5e-3


def test_more_iterations_never_raise_the_best_cost():
    costs = [_run(i).best_cost.item() for i in range(1, 9)]
    assert all(b <= a for a, b in zip(costs, costs[1:], strict=False))
    per_iteration = [h["best_cost"].item() for h in _run(8).history]
    assert all(b <= a for a, b in zip(per_iteration, per_iteration[1:], strict=False))


def test_same_seed_same_plan_different_seed_different_samples():
    a, b, c = _run(3, seed=1), _run(3, seed=1), _run(3, seed=2)
    assert torch.equal(a.best, b.best)
    assert not torch.equal(a.best, c.best)


def test_cem_respects_bounds_and_batches_problems():
    low, high = torch.tensor([-0.2, -0.2]), torch.tensor([0.2, 0.2])
    seen = []

    def obj(cand):
        seen.append(cand)
        return quadratic(cand)

    res = cem(obj, batch=2, horizon=3, action_dim=2, samples=100, elites=5, iterations=8, low=low, high=high)
    assert res.best.shape == (2, 3, 2)
    for cand in seen:
        assert cand.shape == (2, 100, 3, 2)  # one batched call for all candidates
        assert (cand >= low).all() and (cand <= high).all()
    assert torch.allclose(res.best[0], TARGET.clamp(-0.2, 0.2), atol=0.05)


def _cost_inputs(contact):
    h = 4
    return dict(
        visual=torch.zeros(1, h, 2, 3),
        goal_visual=torch.ones(2, 3),
        tactile=torch.zeros(1, h, 1, 2),
        goal_tactile=torch.full((1, 2), 2.0),
        contact_prob=torch.tensor([contact]),
        slip_prob=torch.full((1, h), 0.5),
        w_tactile=0.5,
        w_slip=3.0,
    )


def test_contact_aware_cost_gates_touch_terms():
    never = planning_cost(mode="contact_aware", **_cost_inputs([0.1, 0.2, 0.49, 0.3]))
    assert never[0].item() == pytest.approx(4.0)  # visual L1 = 1 per step, no tactile or slip
    assert never[1]["tactile"].item() == 0 and never[1]["slip"].item() == 0
    half = planning_cost(mode="contact_aware", **_cost_inputs([0.1, 0.5, 0.9, 0.2]))
    # two gated steps: 2 * (0.5 * 2 + 3 * 0.5) = 5
    assert half[0].item() == pytest.approx(4.0 + 5.0)
    assert half[1]["gate"].item() == 2


def test_naive_cost_charges_everywhere_and_visual_only_never():
    naive = planning_cost(mode="naive", **_cost_inputs([0.1, 0.2, 0.3, 0.4]))
    assert naive[0].item() == pytest.approx(4.0 + 4 * (0.5 * 2 + 3 * 0.5))
    vis = planning_cost(mode="visual_only", **_cost_inputs([0.9, 0.9, 0.9, 0.9]))
    assert vis[0].item() == pytest.approx(4.0)


def _policy(**kw):
    pol = tiny_policy(**kw)
    batch = training_batch(pol.config, batch=1)
    pol.set_goal(observation(batch, 4))
    return pol, batch


def test_policy_planning_is_seeded():
    pol, batch = _policy(cem_seed=3)
    a = pol.select_action(observation(batch, 0))
    pol.reset()
    b = pol.select_action(observation(batch, 0))
    assert torch.equal(a, b)
    pol2, _ = _policy(cem_seed=4)
    assert not torch.equal(a, pol2.select_action(observation(batch, 0)))


def test_policy_candidates_are_one_batched_call():
    pol, batch = _policy(cem_samples=16, cem_iterations=2)
    calls = []
    inner = pol.model.step

    def spy(frames, actions, cache=None, slip_past=None, **kw):
        calls.append(frames.visual.shape[0])
        return inner(frames, actions, cache, slip_past, **kw)

    pol.model.step = spy
    pol.select_action(observation(batch, 0))
    # One prefix pass over the shared context, then per iteration H steps over all 16.
    assert calls == [1] + [16] * (pol.config.cem_horizon * pol.config.cem_iterations)


@pytest.mark.parametrize("space", ["joint", "tool"])
def test_warm_start_shifts_the_previous_mean(space):
    pol, batch = _policy(cem_warm_start=True, planner_action_space=space)
    pol.select_action(observation(batch, 0))
    mean = pol.last_plan.mean_variables  # in the space's variables (tool space: displacements)
    assert torch.equal(pol._warm_mean[:, :-2], mean[:, 2:])
    if space == "tool":  # the tail holds: no displacement after the plan's end
        assert torch.equal(pol._warm_mean[:, -2:], torch.zeros_like(pol._warm_mean[:, -2:]))
    else:
        assert torch.equal(pol.last_plan.mean, mean)
    pol.reset()
    assert pol._warm_mean is None


def test_gate_g0_comes_from_the_sensor():
    """The observed contact is the gate of the last context frame: flipping it changes the plan."""
    pol, batch = _policy()
    obs = observation(batch, 0)
    obs_contact = {**obs, "observation.contact": 1.0 - obs["observation.contact"]}
    a = pol.select_action(obs)
    pol.reset()
    b = pol.select_action(obs_contact)
    assert not torch.equal(a, b)
