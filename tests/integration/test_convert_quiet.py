"""A real `feelworld-convert` run (its own process, LeRobot's default codec `libsvtav1`) prints
no video-encoder banner (SVT-AV1 writes about 20 `Svt[...]` lines per video file to stderr from
C) unless `--verbose`, and no warning about `sim_demos.json`, the file `feelworld-sim-demos`
leaves in the raw folder; other stray files are still named."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import this_checkout_first
from raw_files import write_recorder


@pytest.fixture(scope="module")
def raw(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("quiet_raw")
    write_recorder(d / "episode_0.hdf5", T=30, cams=("cam_high",))
    (d / "sim_demos.json").write_text(json.dumps({"config": {}, "episodes": []}))
    (d / "notes.txt").write_text("not an episode")
    return d


def convert_cli(raw: Path, root: Path, *extra: str) -> str:
    """stdout and stderr of `python -m dataset_tools.convert` together, as a terminal shows them."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", **this_checkout_first()}
    env.pop("SVT_LOG", None)  # a value of the user's own is left alone by the converter
    proc = subprocess.run(
        [sys.executable, "-m", "dataset_tools.convert", "--raw-dir", str(raw), "--repo-id", "t/quiet"]
        + ["--root", str(root), "--no-progress", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:]
    return proc.stdout


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_conversion_prints_no_encoder_banner_and_no_warning_about_sim_demos_json(raw, tmp_path):
    out = convert_cli(raw, tmp_path / "ds")
    assert "1 episodes" in out and "libsvtav1" in out  # converted, with LeRobot's default codec
    assert [x for x in out.splitlines() if "Svt[" in x] == []
    assert "sim_demos.json" not in out
    assert "notes.txt: ignored" in out and "ignored notes.txt" in out  # a stray file still is


@pytest.mark.e2e  # a second conversion (seconds): CI runs it, the fast lane does not
def test_verbose_shows_the_encoder_log(raw, tmp_path):
    out = convert_cli(raw, tmp_path / "ds", "--verbose")
    assert sum("Svt[info]" in x for x in out.splitlines()) >= 10
