"""Action sensitivity (issue 32): the model's latent error under the true, held, mean and shuffled
actions, on a stand-in world whose future is the actions (it follows them) and one that copies
the last context frame (it ignores them), and the gate over it and the probe's spread ratio."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lerobot_feelworld.eval import evaluate as E
from lerobot_feelworld.world_model.model import Frames

S, A = 2, 3  # tokens, action size (= the latent channels of the stand-in)


class Follows:
    """Predicts frame t+1's latent as the action a_t: exact under the true actions."""

    def __init__(self):
        self.plans: list[torch.Tensor] = []

    def rollout(self, ctx, past, plan):
        self.plans.append(plan.clone())
        return SimpleNamespace(visual=plan[:, :, None, :].expand(-1, -1, S, -1))


class Ignores:
    """Copies the last context frame: the same future whatever the actions."""

    def rollout(self, ctx, past, plan):
        return SimpleNamespace(visual=ctx.visual[:, -1:].expand(-1, plan.shape[1], -1, -1))


def _cache(lengths, seed=0):
    """Episodes whose latent at frame t is the action a_{t-1} (frame 0: zeros)."""
    g = torch.Generator().manual_seed(seed)
    cache, episodes = {}, []
    for i, t in enumerate(lengths):
        actions = torch.randn(1, t, A, generator=g)
        visual = torch.cat([torch.zeros(1, 1, A), actions[:, :-1]], dim=1)[:, :, None, :].expand(1, t, S, A)
        cache[i] = (Frames(visual.contiguous(), None, torch.zeros(1, t, 7), torch.zeros(1, t)), actions)
        episodes.append(SimpleNamespace(index=i, length=t))
    return cache, episodes


def test_a_model_that_follows_the_actions_is_exact_only_under_them():
    cache, episodes = _cache([12, 10])
    world = Follows()
    out = E.action_sensitivity(world, cache, episodes, 3, E.Settings(sensitivity_horizon=4, batch_size=4))
    # windows of 3 + 4 frames: 12 - 7 + 1 = 6 and 10 - 7 + 1 = 4
    assert out["horizon"] == 4 and out["windows"] == 10
    err = out["latent_l1"]
    assert err["true"] == pytest.approx(0.0, abs=1e-7)
    assert min(err["hold"], err["mean_action"], err["shuffled"]) > 0.3
    assert out["ratio"] == float("inf") and out["ratio_to_true"]["shuffled"] == float("inf")
    # Fed, per batch: the true plan, the last executed action held, zeros, another window's plan.
    true, hold, mean, shuffled = world.plans[:4]
    actions = cache[0][1][0]
    assert torch.equal(true[0], actions[2:6]) and torch.equal(hold[0], actions[1:2].expand(4, A))
    assert torch.equal(mean, torch.zeros_like(true))
    # Window 0's shuffled plan is window n // 2 = 5's: episode 0's last window (start 5), and
    # window 1's is window 6's, episode 1's first (start 0).
    assert torch.equal(shuffled[0], actions[5 + 2 : 5 + 6])
    assert torch.equal(shuffled[1], cache[1][1][0, 2:6])


def test_a_model_that_ignores_the_actions_has_ratio_one_and_fails_the_gate():
    cache, episodes = _cache([12, 10])
    out = E.action_sensitivity(Ignores(), cache, episodes, 3, E.Settings(sensitivity_horizon=4))
    err = out["latent_l1"]
    assert err["true"] > 0 and err["hold"] == err["true"] == err["shuffled"] == err["mean_action"]
    assert out["ratio"] == pytest.approx(1.0)
    ranking = {"overall": {"spread_ratio": {"mean": 0.8}}}
    gate = E.sensitivity_gate({"action_sensitivity": out}, ranking)
    assert gate["pass"] is False and gate["parts"] == {"error": False, "spread": True}
    assert gate["error_ratio"] == pytest.approx(1.0) and gate["latent_l1"] == err


def test_horizon_is_cut_to_the_episodes_and_unmeasurable_cases_say_why():
    cache, episodes = _cache([8, 9])  # the longest holds 3 + 6 frames, the other 3 + 5
    out = E.action_sensitivity(Follows(), cache, episodes, 3, E.Settings(sensitivity_horizon=7))
    assert "one window of 9 frames" in out  # cut to 6: only the 9-frame episode holds 3 + 6, once
    out = E.action_sensitivity(Follows(), cache, episodes, 3, E.Settings(sensitivity_horizon=5))
    assert out["horizon"] == 5 and out["windows"] == 1 + 2
    cache, episodes = _cache([12])
    assert "n_context 1" in E.action_sensitivity(Follows(), cache, episodes, 1, E.Settings())
    cache, episodes = _cache([9])
    assert "nothing to shuffle" in E.action_sensitivity(Follows(), cache, episodes, 3, E.Settings())


def test_sensitivity_gate_needs_both_parts():
    sens = {"ratio": 2.0, "latent_l1": {"true": 0.1}, "horizon": 6}
    good = {"overall": {"spread_ratio": {"mean": 0.6}}}
    assert E.sensitivity_gate({"action_sensitivity": sens}, good)["pass"] is True
    # A model whose candidates' futures are squeezed together fails on the spread alone.
    narrow = {"overall": {"spread_ratio": {"mean": 0.4}}}
    g = E.sensitivity_gate({"action_sensitivity": sens}, narrow)
    assert g["pass"] is False and g["parts"] == {"error": True, "spread": False}
    # 1.49x the true error is below the bar.
    assert E.sensitivity_gate({"action_sensitivity": {**sens, "ratio": 1.49}}, good)["pass"] is False
    # Missing parts: not measured, and why; a failing part still fails.
    g = E.sensitivity_gate({"action_sensitivity": sens}, None)
    assert g["pass"] is None and "--ranking-report" in g["why"]
    g = E.sensitivity_gate({"skipped": {"action_sensitivity": "too short"}}, narrow)
    assert g["pass"] is False and "too short" in g["why"]
    assert E.sensitivity_gate({"action_sensitivity": sens}, {"overall": {}})["pass"] is None
    assert np.isclose(E.GATE_ERROR_RATIO, 1.5) and np.isclose(E.GATE_SPREAD_RATIO, 0.5)
