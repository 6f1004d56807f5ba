"""feelworld-sim-demos: raw recordings in the official recorder's layout (its JPEG colour
convention), the tactile extension and each episode's outcome; two demos per task through
`feelworld-convert`, whose contact signal rises at the grasp."""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

pytest.importorskip("mujoco")

from dataset_tools import imeta_layout as L  # noqa: E402
from dataset_tools import sim_demos  # noqa: E402
from lerobot_feelworld.features import IMETA_Y1_MAX_STEP_DELTA  # noqa: E402

from helpers import twin_dataset  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _demos(out, task, episodes=2, steps=40, share=0.0, seed=0, size=48):
    cfg = sim_demos.DemoConfig(
        task=task, steps=steps, failure_share=share, height=size, width=size, seed=seed, taxels=(8, 8)
    )
    return sim_demos.generate(out, episodes, cfg, progress=False)


@pytest.mark.e2e
def test_layout_colour_and_outcome(tmp_path):
    summaries = _demos(tmp_path, "chip", episodes=1, steps=30)
    path = tmp_path / "episode_0.hdf5"
    with h5py.File(path) as f:
        T = 150
        assert f[L.STATE].shape == (T, 7) and f[L.STATE].dtype == np.float32
        assert f[L.ACTION].shape == (T, 7)
        assert f.attrs[L.ATTR_TASK] == "Grasp the fragile chip gently and lift it without breaking it"
        assert f.attrs[L.ATTR_TACTILE_VERSION] == L.TACTILE_VERSION
        assert f.attrs[L.ATTR_ORIGIN] == "twin"  # twin demos are never taken for real-robot data
        assert f.attrs["outcome"] == summaries[0]["outcome"] and f.attrs["perturbation"] == "none"
        assert "break_force_n" in json.loads(f.attrs["sim_hidden"])
        for s in ("left_finger", "right_finger"):
            assert f[L.tactile_path(s, L.POINTS)].shape == (T, 64, 3)
            assert f[L.tactile_path(s, L.CONTACT)].dtype == np.uint8
        assert set(f[L.IMAGES]) == {"cam_high", "cam_right_wrist"}
        jpg0 = np.asarray(f[L.image_path("cam_high")][0])
        seed = int(f.attrs["sim_seed"])
        state0 = f[L.STATE][0]
    # The recorder's convention: cv2.imdecode gives back the RGB array that was rendered.
    from lerobot_feelworld.sim.core import TwinSim
    from lerobot_feelworld.sim.model import RenderSize

    sim = TwinSim("chip", image_size=RenderSize(48, 48), taxels=(8, 8))
    try:
        sim.reset(seed)
        np.testing.assert_allclose(sim.state(), state0, atol=1e-6)
        rgb = sim.render("cam_high").astype(np.float32)
    finally:
        sim.close()
    decoded = cv2.imdecode(jpg0, cv2.IMREAD_COLOR).astype(np.float32)
    err = np.abs(decoded - rgb).mean()
    swapped = np.abs(decoded[..., ::-1] - rgb).mean()
    assert err < 4.0 and swapped > 2 * err, (err, swapped)


@pytest.mark.e2e
def test_commands_are_the_bounded_per_tick_targets(tmp_path):
    _demos(tmp_path, "fruit", episodes=1, steps=30)
    with h5py.File(tmp_path / "episode_0.hdf5") as f:
        a = f[L.ACTION][:]
    d = np.abs(np.diff(a, axis=0))
    bound = np.asarray(IMETA_Y1_MAX_STEP_DELTA) / sim_demos.TICKS_PER_STEP
    assert np.all(d <= bound + 1e-5)
    assert d[:, 6].max() > 0.1  # the gripper did move


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_failure_share_and_outcomes(tmp_path):
    summaries = _demos(tmp_path, "fruit", episodes=4, steps=60, share=0.5, seed=3)
    kinds = [s["perturbation"] for s in summaries]
    # Half failed attempts; of the other two, round(0.5 x 2) = 1 caught slip (the default share).
    assert sum(k not in ("none", "slip_recover") for k in kinds) == 2 and kinds.count("slip_recover") == 1
    for s in summaries:
        with h5py.File(tmp_path / f"episode_{s['episode']}.hdf5") as f:
            assert f.attrs["outcome"] == s["outcome"] and f.attrs["perturbation"] == s["perturbation"]
        if s["perturbation"] in ("none", "slip_recover"):
            assert s["outcome"] == "success"
        if s["perturbation"] == "slip_recover":
            assert s["slip_frames"] >= 1  # the caught slip is in a successful demo
        elif s["perturbation"] in ("weak", "strong"):
            assert s["outcome"] == {"weak": "dropped", "strong": "bruised"}[s["perturbation"]]
    assert sim_demos.perturbations("fruit", 4, 0.5, 3, 0.5) == [None if k == "none" else k for k in kinds]
    assert "slip_recover" not in sim_demos.perturbations("usb", 10, 0.3, 3, 1.0)  # lift tasks only


def test_cli_errors_are_one_line(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "dataset_tools.sim_demos",
            "--task",
            "peg",
            "--episodes",
            "1",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert r.returncode == 2
    assert r.stderr.strip() == "feelworld-sim-demos: error: unknown task 'peg'; known tasks: chip, fruit, usb"


def test_entry_point_declared():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["feelworld-sim-demos"] == "dataset_tools.sim_demos:main"


@pytest.mark.e2e
@pytest.mark.parametrize("task", ["chip", "fruit", "usb"])
def test_two_demos_convert_and_contact_rises_at_the_grasp(tmp_path, task):
    root = twin_dataset(tmp_path, task, f"local/sim_{task}", steps=40)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(f"local/sim_{task}", root=root)
    assert ds.num_episodes == 2 and ds.num_frames == 2 * 40
    assert ds.features["observation.tactile.left_finger"]["shape"] == (3 * 64,)  # the flat default
    assert ds.features["observation.tactile.left_finger"]["names"] == {"points_xyz_mm": [64, 3]}
    for ep in range(2):
        lo, hi = ds.meta.episodes["dataset_from_index"][ep], ds.meta.episodes["dataset_to_index"][ep]
        contact = np.array([float(ds[i]["observation.contact"]) for i in range(lo, hi)])
        if task == "usb":
            assert contact.all()  # the plug is held from the start
            continue
        assert contact[0] == 0 and contact[-1] == 1
        onset = int(np.argmax(contact > 0))
        assert contact[onset:].mean() > 0.9  # it rises at the grasp and stays while held
        gripper = np.array([float(ds[i]["observation.state"][6]) for i in range(lo, hi)])
        assert gripper[onset] < gripper[0] - 5  # the grasp: the gripper has closed
