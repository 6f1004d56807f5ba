"""The tiny policy's golden artifacts (tests/artifacts/policies/feelworld_tiny.json): loss terms,
gradient statistics and a fixed-seed CEM plan equal the recorded ones, so a refactor that
changes behaviour shows here. Regenerate with the script beside the artifact, saying why."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ARTIFACTS = Path(__file__).parents[1] / "artifacts" / "policies"


def _module():
    spec = importlib.util.spec_from_file_location("feelworld_tiny_golden", ARTIFACTS / "feelworld_tiny.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def golden():
    recorded = json.loads((ARTIFACTS / "feelworld_tiny.json").read_text())
    assert recorded["why"].strip(), "the artifact must say why it was (re)generated"
    return recorded, _module().compute()


def test_loss_terms_match(golden):
    recorded, now = golden
    assert now["loss_terms"].keys() == recorded["loss_terms"].keys()
    for k, v in recorded["loss_terms"].items():
        assert now["loss_terms"][k] == pytest.approx(v, rel=1e-4, abs=1e-6), k
    assert now["loss"] == pytest.approx(recorded["loss"], rel=1e-4, abs=1e-6)


def test_gradient_statistics_match(golden):
    recorded, now = golden
    assert now["grad_norm_and_absmax"].keys() == recorded["grad_norm_and_absmax"].keys()
    for name, v in recorded["grad_norm_and_absmax"].items():
        np.testing.assert_allclose(now["grad_norm_and_absmax"][name], v, rtol=1e-3, atol=1e-6, err_msg=name)


def test_fixed_seed_plan_matches(golden):
    recorded, now = golden
    for key in ("plan_best", "plan_best_cost", "plan_mean"):
        np.testing.assert_allclose(now[key], recorded[key], rtol=1e-4, atol=1e-4, err_msg=key)
