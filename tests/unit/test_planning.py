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


# tactile_before_contact: the cost without the no-touch bonus
def test_free_pad_charges_ungated_steps_the_untouched_pads_distance_by_hand():
    from lerobot_feelworld.planning.costs import planning_cost

    g = torch.Generator().manual_seed(0)
    visual, goal_v = torch.randn(2, 3, 4, 5, generator=g), torch.randn(4, 5, generator=g)
    tactile, goal_t = torch.randn(2, 3, 2, 6, generator=g), torch.randn(2, 6, generator=g)
    free = torch.randn(2, 6, generator=g)
    contact = torch.tensor([[0.9, 0.1, 0.8], [0.2, 0.3, 0.1]])
    kw = dict(mode="contact_aware", tactile=tactile, goal_tactile=goal_t, contact_prob=contact,
              slip_prob=torch.zeros(2, 3), w_tactile=0.5, w_slip=0.0)  # fmt: skip
    zero, _ = planning_cost(visual, goal_v, **kw)
    free_cost, parts = planning_cost(visual, goal_v, **kw, before_contact="free_pad", free_tactile=free)
    d_free = (free - goal_t).abs().mean()
    ungated = torch.tensor([1.0, 3.0])  # steps below the 0.5 threshold per candidate
    torch.testing.assert_close(free_cost - zero, 0.5 * d_free * ungated)
    # visual-only and naive are unchanged by it
    for mode in ("visual_only", "naive"):
        a, _ = planning_cost(visual, goal_v, **{**kw, "mode": mode})
        b, _ = planning_cost(
            visual, goal_v, **{**kw, "mode": mode}, before_contact="free_pad", free_tactile=free
        )
        torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="untouched"):
        planning_cost(visual, goal_v, **kw, before_contact="free_pad")
    with pytest.raises(ValueError, match="tactile_before_contact"):
        planning_cost(visual, goal_v, **kw, before_contact="nope")


def test_training_measures_the_free_pad_and_the_policy_plans_with_it(monkeypatch):
    from lerobot_feelworld.planning import costs

    pol = tiny_policy(tactile_before_contact="free_pad")
    batch = training_batch(pol.config, batch=2)
    pol.train()
    pol.forward(batch)  # fits the latent statistics on this first batch, then measures
    with torch.no_grad():
        frames = pol.world.encode(batch)  # what forward encoded (the encoders are frozen)
    free = frames.contact.reshape(-1) < 0.5
    assert free.any()
    expected = frames.tactile.reshape(-1, *frames.tactile.shape[2:])[free].mean(0)
    torch.testing.assert_close(pol.free_pad_tactile, expected, atol=1e-5, rtol=1e-4)
    assert float(pol.free_pad_frames) == float(free.sum())
    seen = []
    real = costs.planning_cost

    def spy(*a, **kw):
        seen.append((kw["before_contact"], kw["free_tactile"]))
        return real(*a, **kw)

    monkeypatch.setattr("lerobot_feelworld.world.planning_cost", spy)
    pol.eval()
    one = {k: v[:1] for k, v in batch.items()}
    pol.set_goal(observation(one, 4))
    pol.select_action(observation(one, 0))
    assert seen and seen[-1][0] == "free_pad" and torch.equal(seen[-1][1], pol.free_pad_tactile)
    unmeasured = tiny_policy(tactile_before_contact="free_pad")
    unmeasured.set_goal(observation(one, 4))
    with pytest.raises(ValueError, match="no frame without contact"):
        unmeasured.select_action(observation(one, 0))


def test_the_best_variables_are_the_best_commands_variables_even_when_an_earlier_iteration_won():
    """best_variables (what a warm start shifts) belong to the returned best sequence, not to the
    last iteration's elite, when an earlier iteration found the lowest cost."""
    from lerobot_feelworld.planning.cem import cem

    g = torch.Generator().manual_seed(3)
    calls = []

    def objective(cand):  # the first iteration is the best by construction
        calls.append(1)
        return torch.rand(cand.shape[:2], generator=g) + (0.0 if len(calls) == 1 else 10.0)

    res = cem(objective, batch=2, horizon=3, action_dim=2, samples=16, elites=4, iterations=4,
              init_std=1.0, generator=torch.Generator().manual_seed(0))  # fmt: skip
    assert torch.equal(res.best_variables, res.best)  # joint space: the variables are the commands
    assert float(res.best_cost.max()) < 1.0  # from the first iteration


def test_the_refitted_std_is_floored_at_min_std():
    from lerobot_feelworld.planning.cem import cem

    res = cem(lambda cand: cand.pow(2).sum((-1, -2)), batch=1, horizon=2, action_dim=3, samples=32, elites=4,
              iterations=2, init_std=1e-6, min_std=0.5, generator=torch.Generator().manual_seed(0))  # fmt: skip
    assert torch.allclose(res.std, torch.full_like(res.std, 0.5))  # the elites' own spread is ~1e-6
