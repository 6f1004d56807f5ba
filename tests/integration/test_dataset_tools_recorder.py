"""Files written the way the official IMETA recorder writes them: colour order, skip_static_data,
two-arm (14-D) recordings, and the synthetic generator following the same conventions.

The writers here are hand-written with h5py and cv2, independent of `dataset_tools`: every path
is spelled out, and JPEGs are made as the recorder makes them (the RGB array handed straight to
`cv2.imencode`, which assumes BGR).
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
from PIL import Image

from dataset_tools.convert import ConvertConfig, convert
from dataset_tools.episode import EpisodeSpec, looks_frame_skipped, prepare_episode
from dataset_tools.errors import RawDataError
from dataset_tools.imeta_hdf5 import ImetaHdf5Reader
from dataset_tools.synth import SynthConfig, render, simulate, write_episode
from lerobot_feelworld import features as F
from lerobot_feelworld.video import video_backend

from raw_files import (
    TWO_ARM_CAMS,
    assert_known_colours,
    known_colours,
    write_recorder,
)


def test_reader_gives_the_recorders_rgb(tmp_path):
    p = tmp_path / "episode_0.hdf5"
    write_recorder(p, T=10)
    raw = ImetaHdf5Reader().read(p)
    assert_known_colours(raw.cameras["cam_high"].decode(0))
    # A standard decoder sees the recorder's files with red and blue swapped: that is the convention.
    with h5py.File(p) as f:
        std = np.asarray(Image.open(io.BytesIO(bytes(f["observation/images/cam_high"][0]))).convert("RGB"))
    assert_known_colours(std[..., ::-1])


def test_standard_colour_order_option_reads_ordinary_jpegs(tmp_path):
    p = tmp_path / "episode_0.hdf5"
    write_recorder(p, T=10, frame=lambda: known_colours()[..., ::-1].copy())  # what a BGR-aware writer stores
    assert_known_colours(ImetaHdf5Reader(colour_order="standard").read(p).cameras["cam_high"].decode(0))
    with pytest.raises(ValueError, match="colour_order must be one of"):
        ImetaHdf5Reader(colour_order="bgr")


@pytest.mark.e2e
def test_converted_dataset_has_the_recorded_colours(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    raw = tmp_path / "raw"
    raw.mkdir()
    write_recorder(raw / "episode_0.hdf5", T=20)
    convert(ConvertConfig(raw_dir=raw, repo_id="t/c", root=tmp_path / "ds", vcodec="h264", progress=False))
    ds = LeRobotDataset("t/c", root=tmp_path / "ds", video_backend=video_backend())
    img = (ds[1][F.image_key("cam_high")].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    assert_known_colours(img, tol=60)


def test_synth_writes_the_recorders_way(tmp_path):
    cfg = SynthConfig(frames=12, height=48, width=64, points=16)
    p = tmp_path / "episode_0.hdf5"
    write_episode(p, 0, cfg)
    rng = np.random.default_rng([cfg.seed, 0])
    want = render(simulate(cfg.frames, rng, cfg.slip_prob), 3, "cam_high", cfg.height, cfg.width)
    with h5py.File(p) as f:
        buf = np.asarray(f["observation/images/cam_high"][3])
    as_recorder = cv2.imdecode(buf, cv2.IMREAD_COLOR)  # the recorder's own viewer: decoded, used as is
    right = np.abs(as_recorder.astype(int) - want).mean()
    swapped = np.abs(as_recorder[..., ::-1].astype(int) - want).mean()
    assert right < 6 and swapped > 2 * right, (right, swapped)  # JPEG error only, not a channel swap


# ---------------------------------------------------------------- skip_static_data


def test_frame_skipping_heuristic():
    moving = np.cumsum(np.ones((120, 7), np.float32), axis=0)
    assert looks_frame_skipped(moving)
    resting = moving.copy()
    resting[50] = resting[49]
    assert not looks_frame_skipped(resting)
    assert not looks_frame_skipped(moving[:60])  # too short to tell


def test_recording_without_rest_frames_warns_or_is_refused(tmp_path, caplog):
    p = tmp_path / "episode_0.hdf5"
    write_recorder(p, T=120, rest=0, tactile=False)
    spec = EpisodeSpec(vision_only=True)
    caplog.set_level("WARNING")
    prepare_episode(ImetaHdf5Reader(), p, spec)
    assert any("episode_0.hdf5" in r.message and "skip_static_data" in r.message for r in caplog.records)
    with pytest.raises(RawDataError, match="episode_0.hdf5.*time-compressed"):
        prepare_episode(ImetaHdf5Reader(), p, EpisodeSpec(vision_only=True, refuse_frame_skipping=True))
    caplog.clear()
    write_recorder(p, T=120, rest=5, tactile=False)  # the arm rested: every frame was kept
    prepare_episode(ImetaHdf5Reader(), p, EpisodeSpec(vision_only=True, refuse_frame_skipping=True))
    assert not any("skip_static_data" in r.message for r in caplog.records)


# ---------------------------------------------------------------- two arms


@pytest.mark.e2e
def test_two_arm_recording_converts_with_per_arm_names(tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    states = [write_recorder(raw / f"episode_{i}.hdf5", T=30, cams=TWO_ARM_CAMS, dim=14) for i in range(2)]
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    convert(ConvertConfig(raw_dir=raw, repo_id="t/two", root=tmp_path / "ds", vcodec="h264", progress=False))
    ds = LeRobotDataset("t/two", root=tmp_path / "ds", video_backend=video_backend())
    feats = ds.meta.features
    assert tuple(feats[F.STATE_KEY]["shape"]) == (14,) and tuple(feats[F.ACTION_KEY]["shape"]) == (14,)
    assert feats[F.STATE_KEY]["names"][:2] == ["right_joint_1.pos", "right_joint_2.pos"]
    assert (
        feats[F.STATE_KEY]["names"][7] == "left_joint_1.pos"
        and feats[F.STATE_KEY]["names"][13] == "left_gripper.pos"
    )
    assert {F.image_key(c) for c in TWO_ARM_CAMS} <= set(feats)
    np.testing.assert_allclose(ds[1][F.STATE_KEY].numpy(), states[0][5])  # raw frame 5 is output frame 1


def test_mixed_one_and_two_arm_shapes_are_refused(tmp_path):
    p = tmp_path / "episode_0.hdf5"
    write_recorder(p, T=10, dim=14)
    with h5py.File(p, "a") as f:
        del f["action"]
        f.create_dataset("action", data=np.zeros((10, 7), np.float32))
    with pytest.raises(RawDataError, match=r"/action': expected shape \(10, 14\)"):
        ImetaHdf5Reader().read(p)


@pytest.mark.e2e
@pytest.mark.parametrize("storage", ["points", "flat"])
def test_lerobot_train_on_a_two_arm_dataset(tmp_path, storage):
    """Two arms: the policy's sizes come from the features. With flat tactile storage the
    pre-processor reshapes the clouds (without it the tactile encoder gets 48 coordinates)."""
    raw = tmp_path / "raw"
    raw.mkdir()
    for i in range(2):
        write_recorder(raw / f"episode_{i}.hdf5", T=60, cams=TWO_ARM_CAMS, dim=14)
    root = tmp_path / "ds"
    convert(
        ConvertConfig(
            raw_dir=raw,
            repo_id="t/two",
            root=root,
            vcodec="h264",
            progress=False,
            resize=(24, 32),
            tactile_storage=storage,
        )
    )
    out = tmp_path / "out"
    args = [
        str(Path(sys.executable).parent / "lerobot-train"),
        "--policy.type=feelworld",
        "--policy.preset=tiny",
        "--policy.n_context=3",
        "--policy.rollout_steps=2",
        "--policy.cameras=[cam_high,came_left_wrist]",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--dataset.repo_id=t/two",
        f"--dataset.root={root}",
        f"--output_dir={out}",
        "--batch_size=2",
        "--num_workers=0",
        "--wandb.enable=false",
        "--steps=2",
        "--save_freq=2",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    proc = subprocess.run(args, capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    import json

    cfg = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert cfg["input_features"][F.STATE_KEY]["shape"] == [14]
    assert cfg["output_features"][F.ACTION_KEY]["shape"] == [14]
    want = [48] if storage == "flat" else [16, 3]
    assert cfg["input_features"][F.tactile_key("left_finger")]["shape"] == want
    assert "Checkpoint policy after step 2" in proc.stdout + proc.stderr
