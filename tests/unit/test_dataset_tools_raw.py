"""Reader and resampling tests: pure functions, hand-written official-layout files, bad input.

No LeRobot writes here: these run in well under a second each.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from dataset_tools import resample
from dataset_tools.episode import EpisodeSpec, prepare_episode
from dataset_tools.errors import RawDataError
from dataset_tools.imeta_hdf5 import ImetaHdf5Reader
from dataset_tools.synth import SynthConfig, write_episode

from raw_files import bad_jpeg, bad_point, nan_points, write_official

TINY = SynthConfig(frames=60, height=48, width=64, points=64, slip_prob=1.0)
READER = ImetaHdf5Reader()


# ---------------------------------------------------------------- pure resampling


def test_grid_keeps_every_fifth_raw_frame_and_windows_cover_five():
    times = np.arange(32) / 30.0
    grid = resample.make_grid([(times[0], times[-1])], 6.0)
    idx, gap = resample.nearest(times, grid)
    assert idx.tolist() == [0, 5, 10, 15, 20, 25, 30]
    assert gap.max() < 1e-9
    lo, hi = resample.windows(times, grid)
    assert lo.tolist() == [0, 5, 10, 15, 20, 25, 30]
    assert hi.tolist() == [5, 10, 15, 20, 25, 30, 32]


def test_slip_is_any_within_window_and_contact_at_kept_frame():
    times = np.arange(30) / 30.0
    grid = resample.make_grid([(0.0, times[-1])], 6.0)
    slip = np.zeros(30, bool)
    slip[7] = True  # inside frame 1's window [5, 10), not a kept frame
    assert resample.window_any(slip, times, grid).tolist() == [False, True, False, False, False, False]
    contact = np.zeros(30, bool)
    contact[7] = True  # contact only counts at the kept frame
    idx, _ = resample.nearest(times, grid)
    assert contact[idx].tolist() == [False] * 6


def test_action_modes():
    times = np.arange(30) / 30.0
    action = np.arange(30, dtype=np.float32)[:, None].repeat(7, 1)
    grid = resample.make_grid([(0.0, times[-1])], 6.0)
    assert resample.downsample_actions(action, times, grid, "last")[:, 0].tolist() == [4, 9, 14, 19, 24, 29]
    assert resample.downsample_actions(action, times, grid, "first")[:, 0].tolist() == [0, 5, 10, 15, 20, 25]
    assert resample.downsample_actions(action, times, grid, "mean")[:, 0].tolist() == [2, 7, 12, 17, 22, 27]
    with pytest.raises(ValueError, match="action mode"):
        resample.downsample_actions(action, times, grid, "median")


def test_timestamps_with_a_gap_hold_nearest_and_are_reported():
    # 30 Hz with frames 10..19 dropped (frame skipping) and recorded timestamps.
    times = np.delete(np.arange(40) / 30.0, np.arange(10, 20))
    grid = resample.make_grid([(times[0], times[-1])], 6.0)
    idx, gap = resample.nearest(times, grid)
    assert np.allclose(grid.times, np.arange(8) / 6.0)
    # t = 2/6 s = raw frame 10 (dropped): nearest recorded sample is frame 9 or 20, 1/30 s or more away.
    assert gap[2] > 0.025 and gap[0] < 1e-9
    assert times[idx[5]] == pytest.approx(25 / 30)  # after the gap time is not shifted


# ---------------------------------------------------------------- hand-written official files


def test_reader_reads_a_hand_written_official_file(tmp_path):
    p = tmp_path / "episode_0.hdf5"
    state, action = write_official(p, T=40)
    raw = READER.read(p)
    assert raw.task == "grasp the cup"
    assert list(raw.cameras) == ["cam_high", "cam_left_wrist"]
    assert raw.tactile == {} and raw.state_times is None
    np.testing.assert_array_equal(raw.state, state)
    img = raw.cameras["cam_high"].decode(12)
    assert img.shape == (48, 64, 3)
    assert np.abs(img.reshape(-1, 3).mean(0) - (120, 100, 50)).max() < 3  # RGB order, frame 12

    pe = prepare_episode(READER, p, EpisodeSpec(vision_only=True))
    assert pe.num_frames == 8  # 40 raw frames at 30 Hz -> 0, 5, ..., 35
    np.testing.assert_array_equal(pe.state, state[::5])
    np.testing.assert_array_equal(pe.action, action[4::5])  # "last" command of each window
    red = pe.images["cam_left_wrist"][:, :, :, 0].mean(axis=(1, 2))
    assert np.abs(red - np.minimum(10 * np.arange(0, 40, 5), 255)).max() < 3
    assert pe.contact is None and pe.tactile == {}


def test_official_file_without_tactile_is_refused_unless_vision_only(tmp_path):
    p = tmp_path / "episode_0.hdf5"
    write_official(p)
    with pytest.raises(RawDataError) as e:
        prepare_episode(READER, p, EpisodeSpec())
    msg = str(e.value)
    assert "episode_0.hdf5" in msg and "/observation/tactile" in msg and "--vision-only" in msg


def test_hand_written_tactile_extension_and_rare_slip_survives(tmp_path):
    p = tmp_path / "episode_3.hdf5"
    write_official(p, T=40, tactile=True)
    pe = prepare_episode(READER, p, EpisodeSpec())
    assert pe.tactile_points == {"left_finger": 16, "right_finger": 16}
    np.testing.assert_allclose(pe.tactile["left_finger"][:, 0, 2], -np.arange(0, 40, 5) / 100, rtol=1e-6)
    assert pe.contact.tolist() == [False, False, True, True, True, True, True, True]
    # slip at raw frame 17 only, on one sensor: frame 3's window [15, 20) has it.
    assert pe.slip.tolist() == [False, False, False, True, False, False, False, False]
    assert (pe.labels_raw.frames, pe.labels_raw.contact, pe.labels_raw.slip) == (40, 30, 1)
    assert (pe.labels_out.frames, pe.labels_out.contact, pe.labels_out.slip) == (8, 6, 1)


def test_timestamps_align_a_faster_tactile_stream(tmp_path):
    """Tactile at 60 Hz with its own timestamps: aligned by time, not by index."""
    p = tmp_path / "episode_0.hdf5"
    write_official(p, T=30)
    with h5py.File(p, "a") as f:
        f.create_dataset("timestamps/state", data=100.0 + np.arange(30) / 30)
        t_tac = 100.0 + np.arange(60) / 60
        for s in ("left_finger",):
            pts = np.zeros((60, 8, 3), np.float32)
            pts[:, :, 0] = np.arange(60)[:, None]  # x = tactile sample index
            f.create_dataset(f"observation/tactile/{s}/points", data=pts)
            f.create_dataset(f"observation/tactile/{s}/contact", data=np.ones(60, np.uint8))
            slip = np.zeros(60, np.uint8)
            slip[23] = 1  # t = 0.383 s: inside frame 2's window [1/3, 1/2)
            f.create_dataset(f"observation/tactile/{s}/slip", data=slip)
            f.create_dataset(f"timestamps/tactile/{s}", data=t_tac)
    pe = prepare_episode(READER, p, EpisodeSpec())
    # frame k at 100 + k/6 s -> tactile sample 10 k (60 Hz), not 5 k
    assert pe.tactile["left_finger"][:, 0, 0].tolist() == [0, 10, 20, 30, 40, 50]
    assert pe.slip.tolist() == [False, False, True, False, False, False]
    assert pe.time_gaps == {}


def test_frame_skipping_without_timestamps_is_refused(tmp_path):
    p = tmp_path / "episode_0.hdf5"
    write_official(p, tactile=True)
    with h5py.File(p, "a") as f:
        f.attrs["skip_static_data"] = True
    with pytest.raises(RawDataError, match="skip_static_data.*timestamps"):
        prepare_episode(READER, p, EpisodeSpec())


def test_synth_writes_what_the_reader_reads(tmp_path):
    info = write_episode(tmp_path / "episode_0.hdf5", 0, TINY)
    raw = READER.read(tmp_path / "episode_0.hdf5")
    assert set(raw.cameras) == {"cam_high", "cam_left_wrist", "cam_right_wrist"}
    assert raw.state.shape == (60, 7) and raw.tactile["left_finger"].points.shape == (60, 64, 3)
    assert raw.tactile["left_finger"].contact.sum() == info["contact_frames"] > 0
    assert raw.tactile["left_finger"].slip.sum() == info["slip_frames"] > 0
    # indentation follows the force: deepest where the grip force is highest
    t = raw.tactile["left_finger"]
    depth = -t.points[:, :, 2].min(axis=1)
    assert depth[~t.contact].max() < 0.1 < depth[t.contact].max()
    pe = prepare_episode(READER, tmp_path / "episode_0.hdf5", EpisodeSpec())
    assert pe.labels_out.slip >= 1  # a 1-frame slip event survives 30 -> 6 fps


# ---------------------------------------------------------------- bad input


def _good(tmp_path: Path, name="episode_0.hdf5", **kw) -> Path:
    p = tmp_path / name
    write_episode(p, 0, SynthConfig(**{**TINY.__dict__, **kw}))
    return p


def _edit(p: Path, fn):
    with h5py.File(p, "a") as f:
        fn(f)


def _truncate(p: Path):
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 3])


def _garbage(p: Path):
    p.write_bytes(b"not an hdf5 file" * 100)


def _drop_action(f):
    del f["action"]


def _short_camera(f):
    data = f["observation/images/cam_high"][:-3]
    del f["observation/images/cam_high"]
    ds = f.create_dataset("observation/images/cam_high", (len(data),), dtype=h5py.vlen_dtype(np.uint8))
    for i, d in enumerate(data):
        ds[i] = d


_inf_points = bad_point("right_finger", (2, 0, 2), np.inf)


def _empty(f):
    for name in ("observation/state", "action", "observation/velocity", "observation/effort"):
        del f[name]
        f.create_dataset(name, data=np.zeros((0, 7), np.float32))


def _one_frame(f):
    for name in ("observation/state", "action", "observation/velocity", "observation/effort"):
        d = f[name][:1]
        del f[name]
        f.create_dataset(name, data=d)
    for cam in list(f["observation/images"]):
        d = f[f"observation/images/{cam}"][:1]
        del f[f"observation/images/{cam}"]
        ds = f.create_dataset(f"observation/images/{cam}", (1,), dtype=h5py.vlen_dtype(np.uint8))
        ds[0] = d[0]
    for s in list(f["observation/tactile"]):
        for k in ("points", "contact", "slip"):
            d = f[f"observation/tactile/{s}/{k}"][:1]
            del f[f"observation/tactile/{s}/{k}"]
            f.create_dataset(f"observation/tactile/{s}/{k}", data=d)


def _changing_cloud(f):
    pts = f["observation/tactile/left_finger/points"][()]
    del f["observation/tactile/left_finger/points"]
    ds = f.create_dataset(
        "observation/tactile/left_finger/points", (len(pts),), dtype=h5py.vlen_dtype(np.float32)
    )
    for t, p in enumerate(pts):
        ds[t] = (p[:60] if t == 17 else p).reshape(-1)


BAD_CASES = {
    "truncated": (_truncate, "<file>", "readable"),
    "corrupt": (_garbage, "<file>", "readable HDF5"),
    "missing_action": (_drop_action, "/action", "missing"),
    "different_lengths": (_short_camera, "/observation/images/cam_high", "60 samples"),
    "nan_points": (nan_points, "/observation/tactile/left_finger/points", "nan at frame 7, point 3"),
    "inf_points": (_inf_points, "/observation/tactile/right_finger/points", "inf at frame 2, point 0"),
    "bad_jpeg": (bad_jpeg, "/observation/images/cam_left_wrist[5]", "do not decode"),
    "empty": (_empty, "/observation/state", "0 frames"),
    "one_frame": (_one_frame, "/observation/state", "1 frame(s)"),
    "cloud_size_changes": (_changing_cloud, "/observation/tactile/left_finger/points[17]", "60 points"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_input_names_file_field_expected_found(tmp_path, case):
    fn, field, found = BAD_CASES[case]
    p = _good(tmp_path)
    fn(p) if fn in (_truncate, _garbage) else _edit(p, fn)
    with pytest.raises(RawDataError) as e:
        prepare_episode(READER, p, EpisodeSpec())
    err = e.value
    assert err.file == str(p) and err.field == field, str(err)
    msg = str(err)
    assert "episode_0.hdf5" in msg and f"'{field}'" in msg and "expected" in msg and "found" in msg
    assert found.lower() in msg.lower(), msg


def test_frame_skipping_with_timestamps_keeps_time_and_reports_gaps(tmp_path, caplog):
    """skip_static_data dropped raw frames 10-19; timestamps say so, and time is not shifted."""
    p = tmp_path / "episode_0.hdf5"
    full_state, _ = write_official(p, T=40)
    keep = np.delete(np.arange(40), np.arange(10, 20))
    with h5py.File(p, "a") as f:
        f.attrs["skip_static_data"] = True
        for name in ("observation/state", "action", "observation/velocity", "observation/effort"):
            d = f[name][()][keep]
            del f[name]
            f.create_dataset(name, data=d)
        for cam in list(f["observation/images"]):
            d = f[f"observation/images/{cam}"][()][keep]
            del f[f"observation/images/{cam}"]
            ds = f.create_dataset(f"observation/images/{cam}", (len(d),), dtype=h5py.vlen_dtype(np.uint8))
            for i, x in enumerate(d):
                ds[i] = x
        f.create_dataset("timestamps/state", data=keep / 30.0)
    with caplog.at_level("WARNING"):
        pe = prepare_episode(READER, p, EpisodeSpec(vision_only=True))
    assert pe.num_frames == 8  # 0 .. 35/30 s, as without skipping
    # output frames 2 and 3 (raw 10 and 15) were dropped: the nearest recorded samples (raw 9
    # and 20) stand in, and everything after the gap is at its true time
    np.testing.assert_array_equal(pe.state[:, 0], full_state[[0, 5, 9, 20, 20, 25, 30, 35], 0])
    assert pe.time_gaps["/observation/state"][0] == 2
    assert "/observation/images/cam_high" in pe.time_gaps
    assert "no sample within 25 ms" in caplog.text and "episode_0.hdf5" in caplog.text


def test_synth_cli_flags(tmp_path):
    from dataset_tools import synth

    synth.main(
        [
            "--out",
            str(tmp_path),
            "--episodes",
            "2",
            "--frames",
            "12",
            "--height",
            "24",
            "--width",
            "32",
            "--cameras",
            "cam_high",
            "--no-tactile",
            "--timestamps",
            "--start-index",
            "5",
        ]
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode_5.hdf5", "episode_6.hdf5"]
    raw = READER.read(tmp_path / "episode_6.hdf5")
    assert list(raw.cameras) == ["cam_high"] and raw.tactile == {}
    np.testing.assert_allclose(raw.state_times, np.arange(12) / 30)
