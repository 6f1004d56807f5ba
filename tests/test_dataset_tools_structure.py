"""Structure of dataset_tools: no import circles, and the label rules of `episode.gripper_labels`
(the paper-relevant semantics) against hand-computed values."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np

import dataset_tools
from dataset_tools import resample
from dataset_tools.episode import gripper_labels
from dataset_tools.raw import TactileStream

PKG = Path(dataset_tools.__file__).parent


def _imports(path: Path) -> set[str]:
    """dataset_tools modules imported by one module (module-level and inside functions)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                base = node.module.split(".")[0] if node.module else None
                names = [base] if base else [a.name for a in node.names]
                out.update(n for n in names if (PKG / f"{n}.py").is_file())
            elif node.module and node.module.startswith("dataset_tools."):
                out.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[1] for a in node.names if a.name.startswith("dataset_tools."))
    return out


def test_no_import_circles_in_dataset_tools():
    graph = {p.stem: _imports(p) - {p.stem} for p in PKG.glob("*.py") if p.stem != "__init__"}
    assert "convert" not in graph["hub"] and "imeta_hdf5" not in graph["raw"]  # the two former circles
    state: dict[str, int] = {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph.get(m, ())):
            assert state.get(n) != 1, f"import circle: {' -> '.join([*stack, m, n])}"
            if n not in state:
                visit(n, [*stack, m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])


def test_no_module_of_lerobot_feelworld_imports_dataset_tools():
    lib = PKG.parent / "lerobot_feelworld"
    for p in lib.rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text())):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.level == 0:
                mods = [node.module or ""]
            assert not any(m.split(".")[0] == "dataset_tools" for m in mods), p


def _sensor(contact, slip, times):
    n = len(contact)
    return TactileStream(
        np.zeros((n, 4, 3), np.float32), np.array(contact, bool), np.array(slip, bool), "f", times
    )


def test_contact_is_taken_at_the_frame_and_slip_anywhere_in_its_window():
    times = np.arange(15) / 30.0
    grid = resample.make_grid([(0.0, times[-1])], 6.0)  # frames at raw 0, 5, 10
    contact = np.zeros(15, bool)
    contact[3:5] = True  # between kept frames: not a contact at any frame time
    contact[10] = True  # exactly at frame 2
    slip = np.zeros(15, bool)
    slip[7] = True  # one raw frame inside frame 1's window [5, 10)
    c, s = gripper_labels({"a": _sensor(contact, slip, times)}, {"a": times}, grid)
    assert c.tolist() == [False, False, True]
    assert s.tolist() == [False, True, False]


def test_gripper_labels_are_the_or_of_its_sensors():
    times = np.arange(10) / 30.0
    grid = resample.make_grid([(0.0, times[-1])], 6.0)  # frames at raw 0 and 5
    a = _sensor([1, 0, 0, 0, 0, 0, 0, 0, 0, 0], [0] * 10, times)
    b = _sensor([0, 0, 0, 0, 0, 1, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0, 0, 1, 0], times)
    c, s = gripper_labels({"a": a, "b": b}, {"a": times, "b": times}, grid)
    assert c.tolist() == [True, True] and s.tolist() == [False, True]
    c, s = gripper_labels({"a": a}, {"a": times}, grid)
    assert c.tolist() == [True, False] and s.tolist() == [False, False]


def test_faster_tactile_stream_slip_survives_on_its_own_clock():
    grid = resample.make_grid([(0.0, 0.5)], 6.0)  # frames at 0, 1/6, 2/6, 3/6 s
    t = np.arange(61) / 120.0  # a 120 Hz sensor
    slip = np.zeros(61, bool)
    slip[23] = True  # at 0.1917 s: frame 1's window [1/6, 2/6)
    _, s = gripper_labels({"a": _sensor(np.zeros(61), slip, t)}, {"a": t}, grid)
    assert s.tolist() == [False, True, False, False]
