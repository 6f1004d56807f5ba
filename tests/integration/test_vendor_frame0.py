"""The official recorder's frame-0 copy (DESIGN.md: its own `save_to_hdf5` stores the first
observation twice, so `action[i]` is one 30 Hz tick ahead of `state[i]`).

Files come from `raw_files.write_vendor`, which writes a recording as that recorder leaves it
(h5py by hand, the recorder's paths, JPEGs made its way, a camera with sensor noise), with the
tick of every row known: the state and the image brightness name their tick. The reader must
give state[i], images[i] and action[i] of one tick; files that only look alike (a scene static
for its first frames, the twin's renders) must be left as they are.
"""

from __future__ import annotations

import json
import logging

import h5py
import numpy as np
import pytest

from dataset_tools.convert import ConvertConfig, convert
from dataset_tools.imeta_hdf5 import ImetaHdf5Reader, duplicated_frame0

from raw_files import tick_of_image, vendor_tick_state, write_recorder, write_vendor

CAMS = ("cam_high", "cam_right_wrist")


def ticks_of_state(state: np.ndarray) -> np.ndarray:
    return np.rint((state[:, 0] - 0.0) * 1000).astype(int)


def test_vendor_file_is_aligned_tick_for_tick(tmp_path, caplog):
    p = tmp_path / "episode_0.hdf5"
    write_vendor(p, T=40)
    with caplog.at_level(logging.WARNING, logger="dataset_tools.imeta_hdf5"):
        raw = ImetaHdf5Reader().read(p)
    assert raw.frame0_aligned
    assert raw.num_frames == 39 and raw.action.shape == (39, 7)
    np.testing.assert_array_equal(ticks_of_state(raw.state), np.arange(39))
    # the leader's command at tick t is where the follower is at t + 1
    np.testing.assert_array_equal(raw.action, np.stack([vendor_tick_state(t + 1) for t in range(39)]))
    for cam in CAMS:
        c = raw.cameras[cam]
        assert c.num_frames == 39
        for i in (0, 1, 2, 20, 38):
            assert tick_of_image(c.decode(i)) == i, (cam, i)
    assert "frame 0 is stored twice" in caplog.text and str(p) in caplog.text and "40 -> 39" in caplog.text


def test_keep_leaves_the_rows_as_stored(tmp_path):
    p = tmp_path / "episode_0.hdf5"
    write_vendor(p, T=40)
    raw = ImetaHdf5Reader(frame0="keep").read(p)
    assert not raw.frame0_aligned and raw.num_frames == 40
    assert ticks_of_state(raw.state)[:3].tolist() == [0, 0, 1]
    assert tick_of_image(raw.cameras["cam_high"].decode(2)) == 1


def test_static_start_and_other_origins_are_not_taken_for_the_copy(tmp_path):
    # The arm rests for its first 5 frames and the scene is static: rows 0, 1, 2 all alike.
    p = tmp_path / "episode_0.hdf5"
    write_recorder(p, T=30, rest=5, tactile=False)
    assert ImetaHdf5Reader().read(p).num_frames == 30
    # The copy, but in a file the twin wrote: its renders repeat while the arm has not moved.
    q = tmp_path / "episode_1.hdf5"
    write_vendor(q, T=30)
    with h5py.File(q, "a") as f:
        f.attrs["feelworld_origin"] = "twin"
    assert ImetaHdf5Reader().read(q).num_frames == 30
    # "align" trusts the user: one row dropped even from the static file.
    raw = ImetaHdf5Reader(frame0="align").read(p)
    assert raw.frame0_aligned and raw.num_frames == 29


def test_one_camera_without_the_copy_is_not_aligned(tmp_path):
    p = tmp_path / "episode_0.hdf5"
    write_vendor(p, T=30)
    with h5py.File(p, "a") as f:  # the wrist camera's row 0 is a frame of its own
        ds = f["observation/images/cam_right_wrist"]
        ds[0] = np.concatenate([np.asarray(ds[0]), np.zeros(1, np.uint8)])
    # only cam_high is asked for, but every camera of the file is looked at
    assert ImetaHdf5Reader().read(p, cameras=["cam_high"]).num_frames == 30


def test_rule_needs_the_state_and_every_camera():
    s = np.stack([vendor_tick_state(t) for t in (0, 0, 1, 2)])
    a, b, c = np.array([1, 2], np.uint8), np.array([3], np.uint8), np.array([4], np.uint8)
    assert duplicated_frame0(s, [[a, a, b, c]])
    assert not duplicated_frame0(s, [[a, a, b, c], [a, b, b, c]])
    assert not duplicated_frame0(s, [[a, a, a, c]])  # rows 1 and 2 alike as well: a static scene
    assert not duplicated_frame0(s, [[a, a, b, c], [a, a, a, c]])  # one camera static
    assert not duplicated_frame0(s[[0, 2, 2, 3]], [[a, a, b, c]])  # the state moved
    assert duplicated_frame0(s[[0, 0, 0, 3]], [[a, a, b, c]])  # the arm may rest after the copy
    assert not duplicated_frame0(s[:2], [[a, a]])


@pytest.mark.e2e
def test_converted_vendor_dataset_pairs_each_state_with_its_own_tick(tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    write_vendor(raw / "episode_0.hdf5", T=61)
    root = tmp_path / "ds"
    convert(
        ConvertConfig(
            raw_dir=raw, repo_id="t/vendor", root=root, vcodec="h264", progress=False, vision_only=True
        )
    )
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("t/vendor", root=root)
    state = np.stack([np.asarray(x) for x in ds.hf_dataset["observation.state"]])
    ticks = ticks_of_state(state)
    # 6 fps from 30 Hz: every fifth tick, from tick 0 (not from the copy, which would give 0, 4, 9...)
    np.testing.assert_array_equal(ticks, 5 * np.arange(len(ticks)))
    for k in (1, len(ticks) - 1):
        img = ds[k]["observation.images.cam_high"].permute(1, 2, 0).numpy() * 255
        assert tick_of_image(img) == 5 * k
    meta = [json.loads(x) for x in (root / "meta" / "feelworld_episodes.jsonl").read_text().splitlines()]
    assert meta[0]["frame0_aligned"] is True


def test_frame0_setting_is_part_of_the_resume_check(tmp_path):
    with pytest.raises(ValueError, match="frame0"):
        ConvertConfig(raw_dir=tmp_path, repo_id="t/x", root=tmp_path / "d", frame0="drop")
    a = ConvertConfig(raw_dir=tmp_path, repo_id="t/x", root=tmp_path / "d").settings()
    b = ConvertConfig(raw_dir=tmp_path, repo_id="t/x", root=tmp_path / "d", frame0="keep").settings()
    assert a["frame0"] == "auto" and a != b


def test_cli_flag_reaches_the_reader(tmp_path):
    from dataset_tools import convert as conv
    from dataset_tools.readers import get_reader

    p = tmp_path / "episode_0.hdf5"
    write_vendor(p, T=30)
    for flag, frames in (("keep", 30), ("auto", 29)):
        args = conv.parse_args(
            ["--raw-dir", str(tmp_path), "--repo-id", "t/x", "--root", str(tmp_path / "d"), "--frame0", flag]
        )
        cfg = conv._config(args)
        assert cfg.frame0 == flag
        assert get_reader(cfg.reader, **conv.reader_options(cfg)).read(p).num_frames == frames
