"""Every video frame is checked against the table before an episode is committed
(`video_check.check_episode_videos` through `WriterSession(check_episodes=...)`): a frame dropped
by LeRobot's streaming encoder (its queue full under CPU load) stops the run with the episode
rolled back; the converter writes it again without streaming encoding, and where that fails too a
rerun writes it again instead of skipping it as converted."""

from __future__ import annotations

import numpy as np
import pytest
from lerobot.datasets import video_utils
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from dataset_tools.conversion import VerificationError, verify
from dataset_tools.convert import ConvertConfig, convert
from dataset_tools.journal import EpisodeCheckError, Journal
from dataset_tools.video_check import check_episode_videos, compare_frames, episode_window
from lerobot_feelworld import features as F

from raw_files import frame_of, write_official

T = 40  # raw frames at 30 Hz -> 8 frames at 6 fps
FRAMES = 8


def _raw(tmp_path, n=3):
    raw = tmp_path / "raw"
    raw.mkdir()
    for i in range(n):
        write_official(raw / f"episode_{i}.hdf5", T=T, cams=("cam_high",), tactile=True)
    return raw


def _cfg(raw, root, **kw):
    kw = {"commit_every": 1, "commit_seconds": 1e9, "progress": False, **kw}
    return ConvertConfig(raw_dir=raw, repo_id="t/vc", root=root, **kw)


@pytest.fixture
def drop_frame(monkeypatch):
    """Drop the `which`-th frame fed to the streaming encoder (0-based, counted over the run)."""
    fed = {"n": 0, "drop": None}
    real = video_utils.StreamingVideoEncoder.feed_frame

    def feed(self, key, image):
        n = fed["n"]
        fed["n"] += 1
        if n == fed["drop"]:
            return  # what feed_frame does when its queue is full: the frame is lost, only logged
        return real(self, key, image)

    monkeypatch.setattr(video_utils.StreamingVideoEncoder, "feed_frame", feed)
    return fed


def test_window_and_compare_by_hand():
    fps = 6.0
    times = np.array([0, 1, 2, 3, 4, 5, 6]) / fps  # two episodes in one file: 4 frames, then 3
    first = episode_window(times, 0.0, 4 / fps, fps)
    np.testing.assert_allclose(first, times[:4])
    second = episode_window(times, 4 / fps, 7 / fps, fps)
    np.testing.assert_allclose(second, times[4:])
    table = np.arange(3) / fps
    assert compare_frames(second, 4 / fps, table, fps) is None
    assert "expected 4 frames (one per table row), found 3" in compare_frames(
        second, 4 / fps, np.arange(4) / fps, fps
    )
    late = second.copy()
    late[1] += 0.6 / fps  # frame 1 more than half a period late
    assert "expected frame 1 at" in compare_frames(late, 4 / fps, table, fps)
    late[1] -= 0.2 / fps  # 0.4 period late: LeRobot's decoder still finds it
    assert compare_frames(late, 4 / fps, table, fps) is None


def _frames_are_their_own(ds, episode):
    """Every frame of `episode` shows its own raw frame (colour 10 * t in red): none shifted."""
    for k in range(FRAMES):
        item = ds[episode * FRAMES + k]
        t = int(frame_of(item[F.STATE_KEY].numpy()))
        assert t == 5 * k
        red = float(item[F.image_key("cam_high")][0].mean()) * 255
        assert abs(red - min(10 * t, 255)) < 12, f"frame {k}: red {red:.0f}, expected {10 * t}"


@pytest.mark.e2e
@pytest.mark.parametrize("commit_every, streamed", [(1, 2), (3, 3)])
def test_a_dropped_frame_is_rolled_back_and_written_again_without_streaming(
    tmp_path, drop_frame, caplog, commit_every, streamed
):
    """The converter does not stop on a dropped frame: the episodes since the last commit are
    rolled back and written again with encoding at save_episode, which drops nothing. With
    commit_every 3 the check runs after all three episodes and all three are written again."""
    raw, root = _raw(tmp_path), tmp_path / "ds"
    drop_frame["drop"] = FRAMES + 3  # episode 1, frame 3
    with caplog.at_level("WARNING"):
        report = convert(_cfg(raw, root, commit_every=commit_every))
    warned = [r.getMessage() for r in caplog.records if "without streaming encoding" in r.getMessage()]
    assert len(warned) == 1 and "episode 1 'observation.images.cam_high'" in warned[0]
    assert f"expected {FRAMES} frames (one per table row), found {FRAMES - 1}" in warned[0]
    # The episodes up to the failed check went through the streaming encoder; the second run fed it nothing.
    assert drop_frame["n"] == streamed * FRAMES
    assert report.already_done == 0 and [c["name"] for c in report.converted] == [
        "episode_0.hdf5",
        "episode_1.hdf5",
        "episode_2.hdf5",
    ]
    assert report.raw_frames_converted == 3 * T and report.episodes == 3
    assert [ep["name"] for ep in Journal.load(root).episodes] == [f"episode_{i}.hdf5" for i in range(3)]
    assert check_episode_videos(root) == []
    ds = LeRobotDataset("t/vc", root=root)
    assert ds.num_episodes == 3 and ds.num_frames == 3 * FRAMES
    _frames_are_their_own(ds, 1)


@pytest.mark.e2e
def test_episodes_failing_the_check_twice_are_not_committed_and_a_rerun_repairs_them(tmp_path, monkeypatch):
    raw, root = _raw(tmp_path), tmp_path / "ds"
    import dataset_tools.convert as conv

    calls = []

    def always_episode_1(root_, episodes):
        calls.append(list(episodes))
        return (
            ["episode 1 'observation.images.cam_high': expected 8 frames, found 7"] if 1 in episodes else []
        )

    monkeypatch.setattr(conv, "check_episode_videos", always_episode_1)
    with pytest.raises(EpisodeCheckError) as e:
        convert(_cfg(raw, root))
    assert calls == [[0], [1], [1]]  # the second run starts at the rolled-back episode
    msg = str(e.value)
    assert "episode_1.hdf5" in msg and "Rerun" in msg and "\n" not in msg
    # Only episode 0 was committed; the dataset on disk is episode 0 alone.
    assert [ep["name"] for ep in Journal.load(root).episodes] == ["episode_0.hdf5"]
    assert check_episode_videos(root) == []
    assert LeRobotDataset("t/vc", root=root).num_episodes == 1

    monkeypatch.setattr(conv, "check_episode_videos", check_episode_videos)
    report = convert(_cfg(raw, root))
    assert report.already_done == 1 and [c["name"] for c in report.converted] == [
        "episode_1.hdf5",
        "episode_2.hdf5",
    ]
    assert check_episode_videos(root) == []
    ds = LeRobotDataset("t/vc", root=root)
    assert ds.num_episodes == 3 and ds.num_frames == 3 * FRAMES
    _frames_are_their_own(ds, 1)


@pytest.mark.e2e
def test_verify_checks_every_frame_of_committed_episodes(tmp_path, drop_frame):
    """A dataset committed without the check (as before it existed) fails verification, with the
    episode named, although its first and last frames decode."""
    raw, root = _raw(tmp_path, n=2), tmp_path / "ds"
    drop_frame["drop"] = 2  # episode 0, frame 2
    convert(_cfg(raw, root, verify=False))  # no check at commit, no verification
    with pytest.raises(VerificationError, match=r"episode 0 'observation.images.cam_high'.*found 7"):
        verify("t/vc", root, Journal.load(root))
