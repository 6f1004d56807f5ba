"""Test layout (where a new test goes):

- `unit/`: pure functions against hand-computed values (losses, CEM, costs, metrics, label rules,
  the twin's safety and tactile read-out, the writer session). No LeRobot command line.
- `integration/`: components wired together on tiny data with LeRobot's own classes: the policy
  contract (factory, processors, save / load, select_action), model and planner wiring, the
  converter, the twin's env, the evaluation tools. Slow ones (0.6 s or more on a 2-core CPU) are
  marked `e2e`, so that the fast lane stays about a minute.
- `e2e/`: the real command lines (`lerobot-train`, `feelworld-*`, `lerobot-eval`) end to end; every
  test there is marked `e2e`.

Shared builders live beside this file (`helpers.py`, `tiny_dataset.py`), importable through
pytest's `pythonpath` setting. `pytest -m "not e2e"` is the fast lane; CI runs everything.
"""

import os
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")

E2E_DIR = Path(__file__).parent / "e2e"


def pytest_collection_modifyitems(config, items):
    for item in items:
        if E2E_DIR in Path(str(item.fspath)).parents:
            item.add_marker(pytest.mark.e2e)
