"""`LatentTwinOracle.imagine` steps the twin in the twin's units: a plan in normalised action units
is mapped back through the dataset's (mean, std) before it reaches `sim.step`, and the twin is
restored before each candidate and after the last. The env, the encoders and the pre-processor
are stand-ins (the rendered path is the e2e tests' in test_latent_oracle.py)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.eval import oracle as O


class _Sim:
    def __init__(self):
        self.stepped: list[np.ndarray] = []
        self.restores = 0

    def step(self, action):
        self.stepped.append(np.asarray(action, dtype=np.float64).copy())


class _Snapshot:
    def restore(self, sim):
        sim.restores += 1


def test_latent_twin_steps_the_twin_with_denormalised_actions(monkeypatch):
    sim = _Sim()
    env = SimpleNamespace(sim=sim, _observation=lambda: {})
    frame = {F.STATE_KEY: torch.zeros(1, 7), F.CONTACT_KEY: torch.ones(1), F.SLIP_KEY: torch.zeros(1)}
    monkeypatch.setattr(O, "env_batch", lambda obs, pre: dict(frame))
    monkeypatch.setattr(O, "privileged", lambda s, w=O.DEFAULT_WEIGHTS: np.zeros(O.STATE_DIM, np.float32))

    def encode(batch):
        t = batch[F.STATE_KEY].shape[1]
        return SimpleNamespace(visual=torch.zeros(1, t, 1, 2), tactile=None)

    mean = torch.arange(7, dtype=torch.float32)
    std = torch.full((7,), 0.5)
    twin = O.LatentTwinOracle(SimpleNamespace(encode=encode), env, None, mean, std)
    plan = torch.randn(3, 2, 7, generator=torch.Generator().manual_seed(0))  # 3 candidates, 2 steps
    pred = twin.imagine(_Snapshot(), plan)
    expected = (plan * std + mean).reshape(-1, 7).double().numpy()
    np.testing.assert_allclose(np.stack(sim.stepped), expected, rtol=1e-6, atol=1e-6)
    assert sim.restores == 3 + 1  # before each candidate, and the twin left as it was
    assert pred.visual.shape == (3, 2, 1, 2) and pred.contact.shape == (3, 2)
    assert twin.n_imagined == 6
