"""The twin behaves the same on this MuJoCo as on the one its fingerprint was taken with:
fixed scripted episodes per task (a caught slip, a breaking chip, soft fruit, a jam) end with
the recorded object pose, peak force, outcome and contact / slip tick counts
(`lerobot_feelworld.sim.fingerprint`; a MuJoCo that changes them turns this red)."""

import json
from pathlib import Path

import pytest

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

pytest.importorskip("mujoco")

from lerobot_feelworld.sim import fingerprint as FP  # noqa: E402

ARTIFACT = Path(__file__).parents[1] / "artifacts" / "twin_fingerprint.json"


@pytest.mark.e2e
def test_the_twins_physics_matches_its_fingerprint():
    expected = json.loads(ARTIFACT.read_text())
    assert set(expected["cases"]) == {FP.case_name(*c) for c in FP.CASES}
    seen = FP.fingerprint()
    assert FP.differences(expected["cases"], seen) == [], f"fingerprint taken on MuJoCo {expected['mujoco']}"


def test_the_fingerprint_sees_a_changed_physics():
    """The comparison is not blind: a run with another hidden property is told apart."""
    expected = json.loads(ARTIFACT.read_text())["cases"]
    from lerobot_feelworld.sim.core import TwinSim

    sim = TwinSim("chip", taxels=(8, 8))
    real_reset = sim.reset
    sim.reset = lambda seed, hidden=None: real_reset(seed, hidden={"break_force_n": 20.0})
    try:
        name = FP.case_name("chip", "strong", 12, 40)
        seen = {name: FP.run_case(sim, "strong", 12, 40)}
    finally:
        sim.close()
    diffs = FP.differences({name: expected[name]}, seen)
    assert any("outcome" in d for d in diffs) and any("mm from" in d for d in diffs), diffs
