"""`planner_compile=True` (torch.compile of the imagined frames' per-frame steps) plans what the
eager fast path plans. Compiles with inductor on CPU (tens of seconds): end to end, marked e2e.
Tiny random-initialised model: this checks the arithmetic, not features."""

from __future__ import annotations

import shutil
from dataclasses import replace

import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.planning import latent_planner

from helpers import tiny_policy, training_batch


@pytest.mark.skipif(
    shutil.which("g++") is None and shutil.which("cc") is None, reason="inductor needs a C++ compiler"
)
def test_compiled_plan_equals_the_eager_plan():
    pol = tiny_policy(cem_samples=32, cem_iterations=2, cem_horizon=4)
    batch = training_batch(pol.config, batch=1, seed=0)
    with torch.no_grad():
        frames = pol.frames_from_batch(batch)
    c = pol.config.n_context
    ctx, past = frames.slice(slice(0, c)), batch[F.ACTION_KEY][:, : c - 1]
    goal = frames.visual[0, -1], frames.tactile[0, -1]
    settings = pol.planner_settings()
    out = {}
    for on in (False, True):
        s = replace(settings, compile=on)
        out[on] = latent_planner.plan(
            pol.model, ctx, past, *goal, s, generator=torch.Generator().manual_seed(1)
        )
    assert torch.allclose(out[True].best, out[False].best, atol=1e-5)
    assert torch.allclose(out[True].best_cost, out[False].best_cost, rtol=1e-5)
