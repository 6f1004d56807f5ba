"""No silent loss or invention of data: one writer per root, changed sources, timestamps in the
wrong unit, file names, resume granularity, and one-line errors on the command line.

Raw files are written the recorder's way (test_dataset_tools_recorder.write_recorder), or are
synthetic episodes where the content does not matter.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from dataset_tools import convert as conv
from dataset_tools.convert import ConvertConfig, convert
from dataset_tools.errors import RawDataError
from dataset_tools.imeta_hdf5 import ImetaHdf5Reader
from dataset_tools.journal import Journal, SourcesChangedError
from dataset_tools.synth import SynthConfig, generate
from lerobot_feelworld.features import STATE_KEY

from raw_files import write_recorder

SYNTH = SynthConfig(frames=30, height=24, width=32, points=16, cameras=("cam_high",))
FAST = ["--vcodec", "h264", "--no-progress"]


def cfg(raw: Path, root: Path, **kw) -> ConvertConfig:
    return ConvertConfig(raw_dir=raw, repo_id="t/s", root=root, vcodec="h264", progress=False, **kw)


def cli(*args: str, subprocess_run: bool = False) -> subprocess.CompletedProcess:
    """feelworld-convert's main(): in this process (fast), or as `python -m` in a new one.

    In this process, any exception other than SystemExit propagates and fails the test: what
    the command line would have shown as a traceback.
    """
    argv = ["--repo-id", "t/s", *args, *FAST]
    if subprocess_run:
        env = {**os.environ, "HF_HUB_OFFLINE": "1"}
        return subprocess.run(
            [sys.executable, "-m", "dataset_tools.convert", *argv],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )
    out = io.StringIO()
    code, err = 0, ""
    with contextlib.redirect_stdout(out):
        try:
            conv.main(argv)
        except SystemExit as e:
            code, err = (1, str(e.code)) if e.code not in (None, 0) else (0, "")
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err)


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, proc.stderr[-3000:]
    return errors[0]


@pytest.fixture(scope="module")
def raw3(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("raw3")
    generate(d, 3, SYNTH)
    return d


# ---------------------------------------------------------------- one writer per root


@pytest.mark.e2e
def test_second_converter_on_the_same_root_is_refused(raw3, tmp_path):
    root = tmp_path / "ds"
    script = textwrap.dedent(
        f"""
        import time
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
        from dataset_tools.convert import ConvertConfig, convert
        orig = LeRobotDataset.add_frame
        def slow(self, frame):
            print("adding", flush=True)
            time.sleep(60)
        LeRobotDataset.add_frame = slow
        convert(ConvertConfig(raw_dir={str(raw3)!r}, repo_id="t/s", root={str(root)!r}, vcodec="h264",
                              progress=False))
        """
    )
    first = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, env={**os.environ})
    try:
        assert first.stdout.readline().strip() == b"adding"
        err = one_line_error(cli("--raw-dir", str(raw3), "--root", str(root)))
        assert f"{root} is being written by feelworld-convert (pid {first.pid})" in err
    finally:
        first.kill()
        first.wait()
    report = convert(cfg(raw3, root))  # the killed run left nothing that blocks the next
    assert report.episodes == 3


# ---------------------------------------------------------------- changed sources


@pytest.mark.e2e
def test_resume_refuses_changed_sources_unless_overwrite(raw3, tmp_path):
    raw = tmp_path / "raw"
    shutil.copytree(raw3, raw)
    root = tmp_path / "ds"
    convert(cfg(raw, root))
    before = Journal.load(root).episodes
    # New recordings under the old names: same name, same size (another seed), other content.
    new = tmp_path / "new"
    generate(new, 3, SynthConfig(**{**SYNTH.__dict__, "seed": 7}))
    shutil.copy(new / "episode_1.hdf5", raw / "episode_1.hdf5")
    with pytest.raises(SourcesChangedError, match="episode_1.hdf5"):
        convert(cfg(raw, root))
    assert Journal.load(root).episodes == before
    err = one_line_error(cli("--raw-dir", str(raw), "--root", str(root)))
    assert "--overwrite" in err
    report = convert(cfg(raw, root, overwrite=True))
    assert (len(report.converted), report.episodes) == (3, 3)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("t/s", root=root, video_backend="pyav")
    with h5py.File(raw / "episode_1.hdf5") as f:
        want = f["observation/state"][0]
    lo = int(ds.meta.episodes[1]["dataset_from_index"])
    np.testing.assert_allclose(ds[lo][STATE_KEY].numpy(), want)


# ---------------------------------------------------------------- timestamps


def _with_times(p: Path, times: np.ndarray):
    with h5py.File(p, "a") as f:
        f.create_dataset("timestamps/state", data=times)


@pytest.mark.parametrize(
    "times, found",
    [
        (np.arange(40) * 33.333, "these look like milliseconds"),
        (np.arange(40) * 33333.3, "these look like microseconds"),
        (np.where(np.arange(40) == 7, np.nan, np.arange(40) / 30), "nan at index 7 (NaN or infinite)"),
        (np.where(np.arange(40) == 9, 8 / 30, np.arange(40) / 30), "a duplicate at index 9"),
        (np.where(np.arange(40) == 12, 3 / 30, np.arange(40) / 30), "out of order at index 12"),
    ],
)
def test_bad_timestamps_name_index_kind_and_unit(tmp_path, times, found):
    p = tmp_path / "episode_0.hdf5"
    write_recorder(p, T=40)
    _with_times(p, times)
    with pytest.raises(RawDataError) as e:
        ImetaHdf5Reader().read(p)
    assert "episode_0.hdf5: field '/timestamps/state'" in str(e.value)
    assert found in str(e.value)


def test_millisecond_timestamps_do_not_invent_frames_on_the_command_line(tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    write_recorder(raw / "episode_0.hdf5", T=40)
    _with_times(raw / "episode_0.hdf5", np.arange(40) * 33.333)
    err = one_line_error(cli("--raw-dir", str(raw), "--root", str(tmp_path / "ds")))
    assert "milliseconds" in err and "--raw-fps" in err
    assert not (tmp_path / "ds").exists()


def test_timestamps_at_another_plausible_raw_rate_are_accepted(tmp_path):
    p = tmp_path / "episode_0.hdf5"
    write_recorder(p, T=40)
    _with_times(p, np.arange(40) / 15.0)
    assert ImetaHdf5Reader(raw_fps=15).read(p).state_times[-1] == pytest.approx(39 / 15)


# ---------------------------------------------------------------- file names and order


@pytest.mark.e2e
def test_ignored_files_are_listed_and_duplicate_indices_refused(raw3, tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    shutil.copy(raw3 / "episode_0.hdf5", raw / "episode_0.hdf5")
    for name in ("episode_1.h5", "Episode_2.hdf5", "episode 3.hdf5", "épisode_4.hdf5", "episode_5.HDF5"):
        shutil.copy(raw3 / "episode_1.hdf5", raw / name)
    proc = cli("--raw-dir", str(raw), "--root", str(tmp_path / "ds"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("episode_1.h5", "Episode_2.hdf5", "episode 3.hdf5", "épisode_4.hdf5", "episode_5.HDF5"):
        assert f"ignored {name}: not named episode_<i>.hdf5" in proc.stdout, proc.stdout
    shutil.copy(raw3 / "episode_1.hdf5", raw / "episode_01.hdf5")
    shutil.copy(raw3 / "episode_2.hdf5", raw / "episode_1.hdf5")
    proc = cli("--raw-dir", str(raw), "--root", str(tmp_path / "ds2"))
    err = one_line_error(proc)
    assert "one file per episode index (index 1)" in err and "episode_01.hdf5, episode_1.hdf5" in err
    assert "--skip-bad" not in proc.stderr  # skipping would not help here


@pytest.mark.e2e
def test_episode_converted_later_cannot_land_out_of_index_order(raw3, tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    shutil.copy(raw3 / "episode_0.hdf5", raw / "episode_0.hdf5")
    shutil.copy(raw3 / "episode_2.hdf5", raw / "episode_2.hdf5")
    root = tmp_path / "ds"
    convert(cfg(raw, root))
    shutil.copy(raw3 / "episode_1.hdf5", raw / "episode_1.hdf5")
    with pytest.raises(
        RawDataError,
        match=r"episode_1.hdf5: field '<file name>': expected an episode index after episode_2.hdf5",
    ):
        convert(cfg(raw, root))
    report = convert(cfg(raw, root, skip_bad=True))
    assert [Path(s["source"]).name for s in report.skipped] == ["episode_1.hdf5"]
    assert [e["name"] for e in Journal.load(root).episodes] == ["episode_0.hdf5", "episode_2.hdf5"]
    report = convert(cfg(raw, root, overwrite=True))
    assert [e["name"] for e in Journal.load(root).episodes] == [
        "episode_0.hdf5",
        "episode_1.hdf5",
        "episode_2.hdf5",
    ]


# ---------------------------------------------------------------- resume granularity


@pytest.mark.e2e
def test_kill_redoes_only_episodes_since_the_last_commit(raw3, tmp_path):
    """SIGKILL while the third episode is written: with --commit-seconds 0 the first two stay."""
    root = tmp_path / "ds"
    script = textwrap.dedent(
        f"""
        import os, signal
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
        from dataset_tools.convert import main
        orig, calls = LeRobotDataset.add_frame, []
        def killer(self, frame):
            calls.append(1)
            if len(calls) == 2 * 6 + 3:  # 3 frames into the third episode (6 frames each)
                os.kill(os.getpid(), signal.SIGKILL)
            return orig(self, frame)
        LeRobotDataset.add_frame = killer
        main(["--raw-dir", {str(raw3)!r}, "--repo-id", "t/s", "--root", {str(root)!r}, "--vcodec", "h264",
              "--no-progress", "--commit-seconds", "0"])
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=300)
    assert proc.returncode == -9, proc.stderr.decode()[-2000:]
    assert len(Journal.load(root).episodes) == 2
    report = convert(cfg(raw3, root))
    assert [e["name"] for e in report.converted] == ["episode_2.hdf5"]


# ---------------------------------------------------------------- command-line errors


@pytest.mark.e2e
def test_missing_or_empty_raw_dir_and_file_root_give_one_line(raw3, tmp_path):
    assert "is not a directory" in one_line_error(
        cli("--raw-dir", str(tmp_path / "nope"), "--root", str(tmp_path / "a"))
    )
    (tmp_path / "empty").mkdir()
    assert "no episodes found" in one_line_error(
        cli("--raw-dir", str(tmp_path / "empty"), "--root", str(tmp_path / "b"))
    )
    (tmp_path / "afile").write_text("x")
    proc = cli("--raw-dir", str(raw3), "--root", str(tmp_path / "afile"), subprocess_run=True)
    assert "is a file" in one_line_error(proc)
    assert (tmp_path / "afile").read_text() == "x"


def test_skip_bad_hint_only_without_skip_bad(tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    (raw / "episode_0.hdf5").write_bytes(b"not hdf5")
    proc = cli("--raw-dir", str(raw), "--root", str(tmp_path / "a"))
    assert "pass --skip-bad" in proc.stderr
    proc = cli("--raw-dir", str(raw), "--root", str(tmp_path / "b"), "--skip-bad")
    assert proc.returncode != 0 and "none converted" in proc.stderr and "pass --skip-bad" not in proc.stderr


def test_integer_state_is_converted_with_a_warning(tmp_path, caplog):
    p = tmp_path / "episode_0.hdf5"
    write_recorder(p, T=20)
    with h5py.File(p, "a") as f:
        del f["observation/state"]
        state = np.zeros((20, 7), np.int32)
        state[:, 6] = np.arange(20)  # the frame number in the gripper column (mm), within its stroke
        state[:, 2] = np.arange(20) % 3  # joint_3 may reach 4.1 rad
        f.create_dataset("observation/state", data=state)
    caplog.set_level("WARNING")
    raw = ImetaHdf5Reader().read(p)
    assert raw.state.dtype == np.float32 and raw.state[7, 6] == 7.0 and raw.state[5, 2] == 2.0
    assert any(
        "episode_0.hdf5" in r.message and "/observation/state" in r.message and "int32" in r.message
        for r in caplog.records
    )


def test_short_points_stream_blames_the_points(tmp_path):
    p = tmp_path / "episode_0.hdf5"
    write_recorder(p, T=20)
    with h5py.File(p, "a") as f:
        pts = f["observation/tactile/left_finger/points"][:15]
        del f["observation/tactile/left_finger/points"]
        f.create_dataset("observation/tactile/left_finger/points", data=pts)
    with pytest.raises(RawDataError) as e:
        ImetaHdf5Reader().read(p)
    assert e.value.field == "/observation/tactile/left_finger/points"
    assert "expected 20 point clouds (one per contact and slip flag), found 15" in str(e.value)


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_latent_cache_refuses_a_source_converted_anew(raw3, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from dataset_tools.cache_latents import build_policy, cache_latents

    raw = tmp_path / "raw"
    shutil.copytree(raw3, raw)
    (raw / "episode_2.hdf5").unlink()
    root, out = tmp_path / "ds", tmp_path / "cache"
    convert(cfg(raw, root))
    policy = build_policy(
        LeRobotDatasetMetadata("t/s", root=root).features, preset="tiny", cameras=["cam_high"]
    )
    cache_latents("t/s", root, out, policy, commit_every=1, progress=False)
    assert all(e.get("source_id") for e in Journal.load(out).episodes)
    # The source is converted anew from other recordings with the same names and counts.
    generate(raw, 2, SynthConfig(**{**SYNTH.__dict__, "seed": 7}))
    convert(cfg(raw, root, overwrite=True))
    with pytest.raises(SourcesChangedError, match="episode_0"):
        cache_latents("t/s", root, out, policy, progress=False)
    res = cache_latents("t/s", root, out, policy, overwrite=True, progress=False)
    assert (res["episodes"], res["cached_now"]) == (2, 2)
