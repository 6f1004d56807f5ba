"""LeRobot's own `lerobot-edit-dataset` (delete_episodes, split, merge) on a tactile dataset
converted with the default settings (`--tactile-storage flat`), and the reshape rule that reads
it back as (N, 3)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dataset_tools.convert import ConvertConfig, convert
from dataset_tools.synth import SynthConfig, generate
from lerobot_feelworld import features as F
from lerobot_feelworld.processor_feelworld import FeelWorldTactilePointsStep, flat_tactile_points
from lerobot_feelworld.video import video_backend

SYNTH = SynthConfig(frames=30, height=24, width=32, points=16, cameras=("cam_high",))
LEFT = F.tactile_key("left_finger")


def test_flat_feature_keeps_the_point_shape_and_reshapes_back():
    flat, pts = F.tactile_feature(16, "flat"), F.tactile_feature(16, "points")
    assert (
        tuple(flat["shape"]) == (48,) and F.tactile_points_of(flat) == 16 and F.tactile_points_of(pts) == 16
    )
    cloud = np.arange(48, dtype=np.float32).reshape(16, 3)
    np.testing.assert_array_equal(F.as_points(cloud.reshape(-1), 16), cloud)  # x0, y0, z0, x1, ...
    t = torch.arange(2 * 5 * 48, dtype=torch.float32).reshape(2, 5, 48)  # (B, T, 3N) with history
    assert F.as_points(t, 16).shape == (2, 5, 16, 3) and F.as_points(F.as_points(t, 16), 16).shape == (
        2,
        5,
        16,
        3,
    )
    with pytest.raises(
        ValueError, match=r"expected shape \(\.\.\., 16, 3\) or \(\.\.\., 48\), found \(47,\)"
    ):
        F.as_points(np.zeros(47), 16)
    with pytest.raises(ValueError, match="tactile storage must be one of"):
        F.tactile_feature(16, "packed")


def test_writers_store_flat_by_default():
    from dataset_tools.convert import parse_args
    from dataset_tools.record import FeelWorldRecordConfig

    assert F.DEFAULT_TACTILE_STORAGE == "flat"
    assert ConvertConfig(raw_dir="r", repo_id="t/x", root="d").tactile_storage == "flat"
    assert parse_args(["--raw-dir", "r", "--repo-id", "t/x", "--root", "d"]).tactile_storage == "flat"
    assert FeelWorldRecordConfig.__dataclass_fields__["tactile_storage"].default == "flat"
    assert (
        ConvertConfig(raw_dir="r", repo_id="t/x", root="d", tactile_storage="points").tactile_storage
        == "points"
    )


def test_pre_processor_step_reshapes_flat_inputs_only():
    from lerobot.configs.types import FeatureType, PolicyFeature

    feats = {
        LEFT: PolicyFeature(FeatureType.STATE, (48,)),
        F.tactile_key("right_finger"): PolicyFeature(FeatureType.STATE, (16, 3)),
        F.STATE_KEY: PolicyFeature(FeatureType.STATE, (7,)),
    }
    assert flat_tactile_points(feats) == {LEFT: 16}
    step = FeelWorldTactilePointsStep(points=flat_tactile_points(feats))
    obs = {
        LEFT: torch.randn(4, 48),
        F.tactile_key("right_finger"): torch.randn(4, 16, 3),
        F.STATE_KEY: torch.randn(4, 7),
    }
    out = step.observation(obs)
    assert out[LEFT].shape == (4, 16, 3) and torch.equal(out[LEFT].reshape(4, 48), obs[LEFT])
    assert out[F.tactile_key("right_finger")] is obs[F.tactile_key("right_finger")]
    assert FeelWorldTactilePointsStep(**step.get_config()).points == {LEFT: 16}


def _edit(*args: str, cwd: Path) -> str:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    exe = str(Path(sys.executable).parent / "lerobot-edit-dataset")
    proc = subprocess.run([exe, *args], capture_output=True, text=True, env=env, timeout=600, cwd=cwd)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    return proc.stdout + proc.stderr


def _clouds(root: Path, repo_id: str) -> list[np.ndarray]:
    """Per episode, its left-finger clouds as (K, N, 3), read the documented way."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root, video_backend=video_backend())
    n = F.tactile_points_of(ds.meta.features[LEFT])
    out = []
    for e in range(ds.num_episodes):
        lo, hi = int(ds.meta.episodes[e]["dataset_from_index"]), int(ds.meta.episodes[e]["dataset_to_index"])
        out.append(np.stack([F.as_points(ds[i][LEFT].numpy(), n) for i in range(lo, hi)]))
    return out


@pytest.mark.e2e
def test_lerobot_edit_dataset_deletes_splits_and_merges_a_default_conversion(tmp_path):
    generate(tmp_path / "raw", 3, SYNTH)
    root = tmp_path / "ds"
    convert(
        ConvertConfig(
            raw_dir=tmp_path / "raw",
            repo_id="t/e",
            root=root,
            vcodec="h264",
            progress=False,
        )
    )
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"][LEFT]["shape"] == [48]  # the default storage is flat
    src = _clouds(root, "t/e")
    assert src[0].shape == (6, 16, 3)

    _edit(
        "--repo_id",
        "t/e",
        "--root",
        str(root),
        "--new_repo_id",
        "t/del",
        "--new_root",
        str(tmp_path / "del"),
        "--operation.type",
        "delete_episodes",
        "--operation.episode_indices",
        "[1]",
        cwd=tmp_path,
    )
    kept = _clouds(tmp_path / "del", "t/del")
    assert len(kept) == 2
    np.testing.assert_array_equal(kept[0], src[0])
    np.testing.assert_array_equal(kept[1], src[2])

    _edit(
        "--repo_id",
        "t/e",
        "--root",
        str(root),
        "--new_root",
        str(tmp_path / "split"),
        "--operation.type",
        "split",
        "--operation.splits",
        '{"train": [0, 1], "val": [2]}',
        cwd=tmp_path,
    )
    train, val = (
        _clouds(tmp_path / "split" / "train", "t/e_train"),
        _clouds(tmp_path / "split" / "val", "t/e_val"),
    )
    assert (len(train), len(val)) == (2, 1)
    np.testing.assert_array_equal(val[0], src[2])

    _edit(
        "--repo_id",
        "t/e",
        "--new_repo_id",
        "t/m",
        "--new_root",
        str(tmp_path / "merged"),
        "--operation.type",
        "merge",
        "--operation.repo_ids",
        "['t/e_train', 't/e_val']",
        "--operation.roots",
        f"['{tmp_path / 'split' / 'train'}', '{tmp_path / 'split' / 'val'}']",
        cwd=tmp_path,
    )
    merged = _clouds(tmp_path / "merged", "t/m")
    assert len(merged) == 3
    for a, b in zip(merged, src, strict=True):
        np.testing.assert_array_equal(a, b)
