"""`planner_compile=True` (torch.compile of the imagined frames' per-frame steps) plans what the
eager fast path plans. Compiles with inductor on CPU (tens of seconds): end to end, marked e2e.
Tiny random-initialised model: this checks the arithmetic, not features."""

from __future__ import annotations

import shutil

import pytest
import torch

from helpers import adaln_policy, plan_latents, tiny_policy


@pytest.mark.skipif(
    shutil.which("g++") is None and shutil.which("cc") is None, reason="inductor needs a C++ compiler"
)
@pytest.mark.parametrize("conditioning", ["add", "adaln"])
def test_compiled_plan_equals_the_eager_plan(conditioning):
    build = adaln_policy if conditioning == "adaln" else tiny_policy  # AdaLN's modulation drawn at random
    pol = build(cem_samples=32, cem_iterations=2, cem_horizon=4)
    eager, compiled = plan_latents(pol, batch=1), plan_latents(pol, batch=1, compile=True)
    assert torch.allclose(compiled.best, eager.best, atol=1e-5)
    assert torch.allclose(compiled.best_cost, eager.best_cost, rtol=1e-5)
