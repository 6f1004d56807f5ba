"""Video decoding backend: torchcodec when it can load FFmpeg, else PyAV (said once)."""

from __future__ import annotations

import functools
import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)


@functools.cache
def video_backend() -> str:
    """ "torchcodec" if its decoder loads (it needs FFmpeg's shared libraries), else "pyav".

    torchcodec can be importable and still fail to load its native library, so the decoder
    module itself is imported here.
    """
    try:
        import torchcodec.decoders  # noqa: F401
    except (ImportError, OSError, RuntimeError) as e:
        first_line = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        logger.warning("torchcodec cannot load FFmpeg (%s); decoding video with PyAV instead", first_line)
        return "pyav"
    return "torchcodec"


def forget_decoders() -> None:
    """Drop LeRobot's process-wide torchcodec decoders (keyed by file path): a video file that was
    rewritten in this process (a conversion redone with --overwrite) would otherwise be read
    through the decoder of the file it replaced (its old frame count)."""
    try:
        from lerobot.datasets import video_utils
    except ImportError:
        return
    cache = getattr(video_utils, "_default_decoder_cache", None)
    if cache is not None:
        cache.clear()


class _OnceFilter(logging.Filter):
    """Lets LeRobot's "torchcodec cannot be loaded" warning through once, as one line.

    LeRobot re-probes torchcodec for every dataset and logs FFmpeg's full loading traceback
    each time; one line is enough to say that PyAV decodes instead.
    """

    def __init__(self) -> None:
        super().__init__()
        self.seen = False

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if "torchcodec" not in message:
            return True
        if self.seen:
            return False
        self.seen = True
        record.msg = "torchcodec cannot load FFmpeg's shared libraries; falling back to PyAV to decode video"
        record.args = ()
        return True


def quiet_torchcodec_fallback() -> None:
    """Install `_OnceFilter` on LeRobot's import-utils logger (idempotent)."""
    target = logging.getLogger("lerobot.utils.import_utils")
    if not any(isinstance(f, _OnceFilter) for f in target.filters):
        target.addFilter(_OnceFilter())


if __name__ == "__main__":  # `python -m lerobot_feelworld.video` prints the backend to use
    logging.basicConfig(level=logging.WARNING)
    print(video_backend())


def decode_episode(path: Path, from_s: float, times: np.ndarray, fps: float) -> Iterator[np.ndarray]:
    """(H, W, 3) uint8 RGB frames of one episode, in order, decoded once from `from_s`: frame k is
    the one at `from_s + times[k]` within half a frame period. A missing frame raises `ValueError`
    naming the file and the time."""
    half = 0.5 / fps
    targets = list(np.asarray(times, np.float64) + from_s)
    if not targets:
        return
    k = 0
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        base = float(stream.time_base)
        container.seek(max(int((targets[0] - half) / base), 0), stream=stream, backward=True, any_frame=False)
        for frame in container.decode(stream):
            if frame.pts is None:
                continue
            t = frame.pts * base
            if t < targets[k] - half:
                continue
            if t > targets[k] + half:
                break
            yield frame.to_ndarray(format="rgb24")
            k += 1
            if k == len(targets):
                return
    raise ValueError(
        f"{path}: expected a video frame at {targets[k]:.4f} s (frame {k} of the episode from {from_s:.4f} s), "
        "found none within half a frame period"
    )
