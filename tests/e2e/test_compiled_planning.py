"""`planner_compile=True` (torch.compile of the imagined frames' per-frame steps) plans what the
eager fast path plans. Compiles with inductor on CPU (tens of seconds): end to end, marked e2e.
Tiny random-initialised model: this checks the arithmetic, not features."""

from __future__ import annotations

import shutil

import pytest
import torch

from helpers import plan_latents, tiny_policy


@pytest.mark.skipif(
    shutil.which("g++") is None and shutil.which("cc") is None, reason="inductor needs a C++ compiler"
)
def test_compiled_plan_equals_the_eager_plan():
    pol = tiny_policy(cem_samples=32, cem_iterations=2, cem_horizon=4)
    eager, compiled = plan_latents(pol, batch=1), plan_latents(pol, batch=1, compile=True)
    assert torch.allclose(compiled.best, eager.best, atol=1e-5)
    assert torch.allclose(compiled.best_cost, eager.best_cost, rtol=1e-5)
