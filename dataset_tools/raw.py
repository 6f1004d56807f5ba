"""The reader interface: what any raw layout must deliver to the converter.

A reader turns one raw episode (a file or a folder, whatever its layout) into a `RawEpisode`:
named streams of samples, each with its own sample times. Everything after that (validation of
lengths against times, time alignment, downsampling, label statistics, writing) is shared. A new
raw layout (a folder of mp4 + npz, a rosbag export) is a new `RawReader`, registered in
`readers.READERS`, not a fork of the converter.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np


@dataclass
class CameraStream:
    """Encoded frames of one camera. `decode(i)` returns frame i as (H, W, 3) uint8 RGB."""

    num_frames: int
    decode: Callable[[int], np.ndarray]
    field: str  # where the frames live in the raw file, for error messages
    times: np.ndarray | None = None  # (num_frames,) seconds, None when the layout has none


@dataclass
class TactileStream:
    """One tactile sensor: point clouds and the sensor API's contact and slip flags."""

    points: np.ndarray  # (T_s, N, 3) float32, mm
    contact: np.ndarray  # (T_s,) bool
    slip: np.ndarray  # (T_s,) bool
    field: str
    times: np.ndarray | None = None  # (T_s,) seconds


@dataclass
class RawEpisode:
    """One raw episode as read, before any resampling.

    `state` and `action` are sampled together by the recorder's control loop at `state_times`
    (None when the layout has no timestamps: then every stream is assumed to be sampled at
    frame index / raw_fps, and must have the same length as the state).
    """

    source: str
    task: str
    raw_fps: float
    state: np.ndarray  # (T, 7) float32, or (T, 14) for two arms (right arm's 7, then the left's)
    action: np.ndarray  # (T, 7) or (T, 14) float32, as the state
    cameras: dict[str, CameraStream]
    tactile: dict[str, TactileStream] = field(default_factory=dict)
    state_times: np.ndarray | None = None
    frame_skipping: bool = False  # the recorder dropped frames (e.g. `skip_static_data`)
    extra: dict[str, np.ndarray] = field(default_factory=dict)  # velocity, effort: kept, unused
    origin: str = "real"  # "real" robot, the MuJoCo "twin", or "synthetic" (imeta_layout.ORIGINS)
    # What happened, where the recording says (the twin's demos do, real recordings do not):
    # {"outcome": str, "perturbation": str | None, "seed": int | None, "hidden": dict | None}.
    outcome: dict | None = None
    # The reader dropped the official recorder's copy of frame 0 (`imeta_hdf5.FRAME0_MODES`).
    frame0_aligned: bool = False

    @property
    def num_frames(self) -> int:
        return int(self.state.shape[0])

    @property
    def has_timestamps(self) -> bool:
        return self.state_times is not None


class RawReader(Protocol):
    """A raw layout. Implementations must not write anything and must be picklable."""

    name: str

    def list_episodes(self, raw_dir: Path) -> list[Path]:
        """Episodes under `raw_dir`, in recording order."""
        ...

    def probe(self, path: Path) -> dict:
        """Cheap look at one episode: {"cameras": [...], "tactile_sensors": [...]}."""
        ...

    def read(self, path: Path, cameras: Sequence[str] | None = None) -> RawEpisode:
        """Read one episode. Raises `RawDataError` naming the file and the field."""
        ...
