"""Coloured CEM noise along the horizon (`cem_noise_beta`, iCEM): unit variance at every step,
white at beta 0 (Algorithm 1, bit for bit), correlated steps at beta 2, and the config's value
reaching the CEM."""

from __future__ import annotations

import torch

from lerobot_feelworld.planning import cem as C


def _samples(beta: float, horizon: int = 8, n: int = 4000) -> torch.Tensor:
    """Candidates of one iteration with a zero objective (their spread is the noise)."""
    seen = []

    def objective(cand):
        seen.append(cand)
        return torch.zeros(cand.shape[:2])

    C.cem(objective, batch=1, horizon=horizon, action_dim=1, samples=n, elites=2, iterations=1,
          init_std=1.0, generator=torch.Generator().manual_seed(0), noise_beta=beta)  # fmt: skip
    return seen[0][0, :, :, 0].double()  # (N, H)


def test_the_matrix_keeps_unit_variance_and_is_white_at_zero():
    assert torch.equal(C.colored_noise_matrix(6, 0.0), torch.eye(6, dtype=torch.float64))
    m = C.colored_noise_matrix(6, 2.0)
    torch.testing.assert_close(m.pow(2).sum(dim=1), torch.ones(6, dtype=torch.float64))
    assert not torch.allclose(m, torch.eye(6, dtype=torch.float64))


def test_beta_zero_is_the_white_cem_and_beta_two_correlates_the_steps():
    white, default = _samples(0.0), None

    def objective(cand):
        nonlocal default
        default = cand
        return torch.zeros(cand.shape[:2])

    C.cem(objective, batch=1, horizon=8, action_dim=1, samples=4000, elites=2, iterations=1,
          init_std=1.0, generator=torch.Generator().manual_seed(0))  # fmt: skip
    assert torch.equal(white, default[0, :, :, 0].double())
    red = _samples(2.0)

    def lag1(x):
        return float(torch.corrcoef(torch.stack([x[:, :-1].flatten(), x[:, 1:].flatten()]))[0, 1])

    assert abs(lag1(white)) < 0.05 and lag1(red) > 0.5
    assert 0.9 < float(red.std(dim=0).mean()) < 1.1  # the same marginal spread


def test_the_configs_beta_reaches_the_cem(monkeypatch):
    from helpers import observation, tiny_policy, training_batch

    seen = []
    real = C.cem

    def spy(*a, **kw):
        seen.append(kw.get("noise_beta"))
        return real(*a, **kw)

    monkeypatch.setattr("lerobot_feelworld.planning.latent_planner.cem", spy)
    pol = tiny_policy(cem_noise_beta=1.5, cem_samples=8, cem_iterations=1)
    batch = training_batch(pol.config, batch=1)
    pol.set_goal(observation(batch, 3))
    pol.select_action(observation(batch, 0))
    assert seen == [1.5]
