"""A healthy install decodes video with torchcodec, quietly: `scripts/env.sh` installs FFmpeg's
shared libraries (Debian's `ffmpeg` package) where apt-get is there, so the torchcodec that
LeRobot installs loads, and LeRobot's own backend probe (what every stock command that reads a
dataset runs) neither warns nor falls back (docs/video_decoding.md)."""

from __future__ import annotations

import logging
import shutil

import pytest

from lerobot_feelworld import video

needs_apt = pytest.mark.skipif(
    shutil.which("apt-get") is None,
    reason="scripts/env.sh installs FFmpeg with apt-get (Debian / Ubuntu) only",
)


@needs_apt
def test_torchcodec_loads_ffmpeg_after_env_sh(caplog):
    import torchcodec.decoders  # noqa: F401  (raises OSError naming libtorchcodec_core*.so without FFmpeg)
    from lerobot.utils.import_utils import get_safe_default_video_backend

    video.video_backend.cache_clear()
    with caplog.at_level(logging.WARNING):
        assert get_safe_default_video_backend() == "torchcodec"
        assert video.video_backend() == "torchcodec"
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.text


def test_the_fallback_without_ffmpeg_is_one_line(monkeypatch, caplog):
    """Where torchcodec cannot load (no apt-get, no FFmpeg), PyAV decodes and says so in one line."""
    import builtins

    real_import = builtins.__import__

    def no_ffmpeg(name, *args, **kwargs):
        if name.startswith("torchcodec"):
            raise OSError("Could not load libtorchcodec. Likely causes:\n  1. FFmpeg is not installed\n  ...")
        return real_import(name, *args, **kwargs)

    video.video_backend.cache_clear()
    monkeypatch.setattr(builtins, "__import__", no_ffmpeg)
    try:
        with caplog.at_level(logging.WARNING, logger="lerobot_feelworld.video"):
            assert video.video_backend() == "pyav"
    finally:
        monkeypatch.undo()
        video.video_backend.cache_clear()
    (record,) = caplog.records
    assert "\n" not in record.getMessage() and "PyAV" in record.getMessage()
