"""One raw episode -> LeRobot frames at the output rate (pure: reads, never writes).

`prepare_episode` validates the raw streams, aligns them on one time grid (`resample.py`),
decodes only the images it keeps, and returns a `PreparedEpisode`: columnar arrays plus label
statistics before and after downsampling. Every problem raises `RawDataError` before the writer
sees a single frame, so a bad episode never leaves anything half-written.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from lerobot_feelworld.features import (
    ACTION_KEY,
    CONTACT_KEY,
    SLIP_KEY,
    STATE_KEY,
    image_key,
    tactile_key,
)

from . import imeta_layout as L
from . import resample
from .errors import RawDataError
from .raw import RawEpisode, RawReader

logger = logging.getLogger(__name__)

MIN_FRAMES = 2  # LeRobot's save_episode breaks on one-frame episodes with (N, 3) features


@dataclass(frozen=True)
class EpisodeSpec:
    fps: float = 6.0
    cameras: tuple[str, ...] | None = None  # None: every camera in the file
    vision_only: bool = False
    resize: tuple[int, int] | None = None  # (height, width)
    action_mode: str = "last"
    time_tolerance_s: float = 0.025


@dataclass
class LabelStats:
    frames: int = 0
    contact: int = 0
    slip: int = 0

    def add(self, other: LabelStats) -> None:
        self.frames += other.frames
        self.contact += other.contact
        self.slip += other.slip

    @property
    def contact_share(self) -> float:
        return self.contact / self.frames if self.frames else 0.0

    @property
    def slip_share(self) -> float:
        return self.slip / self.frames if self.frames else 0.0

    def as_dict(self) -> dict:
        return {
            "frames": self.frames,
            "contact_frames": self.contact,
            "slip_frames": self.slip,
            "contact_share": round(self.contact_share, 6),
            "slip_share": round(self.slip_share, 6),
        }


@dataclass
class PreparedEpisode:
    source: str
    task: str
    raw_frames: int
    images: dict[str, np.ndarray]  # camera -> (K, H, W, 3) uint8
    state: np.ndarray  # (K, 7)
    action: np.ndarray  # (K, 7)
    tactile: dict[str, np.ndarray]  # sensor -> (K, N, 3)
    contact: np.ndarray | None  # (K,) bool, None when vision-only
    slip: np.ndarray | None
    labels_raw: LabelStats = field(default_factory=LabelStats)
    labels_out: LabelStats = field(default_factory=LabelStats)
    time_gaps: dict[str, tuple[int, float]] = field(default_factory=dict)  # stream -> (count, max s)

    @property
    def num_frames(self) -> int:
        return int(self.state.shape[0])

    @property
    def camera_shapes(self) -> dict[str, tuple[int, int]]:
        return {c: tuple(v.shape[1:3]) for c, v in self.images.items()}

    @property
    def tactile_points(self) -> dict[str, int]:
        return {s: int(v.shape[1]) for s, v in self.tactile.items()}

    def iter_frames(self) -> Iterator[dict]:
        """LeRobot frames for `add_frame` (the writer adds timestamp and frame index)."""
        for k in range(self.num_frames):
            frame = {image_key(c): v[k] for c, v in self.images.items()}
            frame[STATE_KEY] = self.state[k]
            frame[ACTION_KEY] = self.action[k]
            for s, v in self.tactile.items():
                frame[tactile_key(s)] = v[k]
            if self.contact is not None:
                frame[CONTACT_KEY] = np.array([self.contact[k]], np.float32)
                frame[SLIP_KEY] = np.array([self.slip[k]], np.float32)
            frame["task"] = self.task
            yield frame


def _stream_times(
    raw: RawEpisode, n: int, own: np.ndarray | None, field_name: str, ts_field: str
) -> np.ndarray:
    """Sample times of a stream; checks its length against the state when there are no timestamps."""
    if own is not None:
        return own
    if n != raw.num_frames:
        if raw.has_timestamps:
            raise RawDataError(
                raw.source,
                ts_field,
                f"timestamps for {field_name}, or {raw.num_frames} samples (as {L.STATE}) to share its timestamps",
                f"{n} samples and no timestamps",
            )
        raise RawDataError(
            raw.source,
            field_name,
            f"{raw.num_frames} samples (as {L.STATE}; without timestamps all streams share frame indices)",
            f"{n} samples",
        )
    if raw.has_timestamps:
        return raw.state_times
    return np.arange(n) / raw.raw_fps


def _resize(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    if img.shape[:2] == (h, w):
        return img
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)


def prepare_episode(reader: RawReader, path: Path, spec: EpisodeSpec) -> PreparedEpisode:
    raw = reader.read(path, cameras=spec.cameras)
    return prepare_raw_episode(raw, spec)


def prepare_raw_episode(raw: RawEpisode, spec: EpisodeSpec) -> PreparedEpisode:
    src = raw.source
    T = raw.num_frames
    if T == 0:
        raise RawDataError(src, L.STATE, f"at least {MIN_FRAMES} frames", "0 frames (empty episode)")
    if raw.frame_skipping and not raw.has_timestamps:
        raise RawDataError(
            src,
            f"attrs['{L.ATTR_SKIP_STATIC}']",
            f"timestamps ({L.timestamps_state()}) in a recording made with frame skipping",
            "skip_static_data=True and no timestamps: frame index / 30 would shift time",
            hint="Re-record with timestamps, or with skip_static_data off",
        )
    use_tactile = not spec.vision_only
    if use_tactile and not raw.tactile:
        raise RawDataError(
            src,
            L.TACTILE,
            "tactile point clouds (the FeelWorld tactile extension, see TACTILE_EXTENSION.md)",
            "no tactile data",
            hint="Pass --vision-only to convert recordings without tactile data",
        )
    if not raw.cameras:
        raise RawDataError(src, L.IMAGES, "at least one camera", "none")

    # Sample times of every stream.
    state_t = raw.state_times if raw.has_timestamps else np.arange(T) / raw.raw_fps
    cam_t = {
        c: _stream_times(raw, s.num_frames, s.times, s.field, L.timestamps_image(c))
        for c, s in raw.cameras.items()
    }
    tac = raw.tactile if use_tactile else {}
    tac_t = {
        s: _stream_times(raw, len(t.points), t.times, t.field, L.timestamps_tactile(s))
        for s, t in tac.items()
    }
    for t in tac.values():
        if len(t.points) == 0:
            raise RawDataError(src, t.field, f"at least {MIN_FRAMES} point clouds", "0 (empty stream)")
    for s in raw.cameras.values():
        if s.num_frames == 0:
            raise RawDataError(src, s.field, f"at least {MIN_FRAMES} frames", "0 frames")

    all_t = {L.STATE: state_t, **{raw.cameras[c].field: t for c, t in cam_t.items()}}
    all_t.update({tac[s].field: t for s, t in tac_t.items()})
    grid = resample.make_grid([(t[0], t[-1]) for t in all_t.values()], spec.fps)
    K = len(grid.times)
    if K < MIN_FRAMES:
        raise RawDataError(
            src,
            L.STATE,
            f"at least {MIN_FRAMES} frames at {spec.fps:g} fps (LeRobot cannot store one-frame episodes)",
            f"{K} frame(s) from {T} raw frame(s)",
        )

    gaps: dict[str, tuple[int, float]] = {}

    def pick(name: str, times: np.ndarray) -> np.ndarray:
        idx, gap = resample.nearest(times, grid)
        over = gap > spec.time_tolerance_s
        if over.any():
            gaps[name] = (int(over.sum()), float(gap.max()))
        return idx

    si = pick(L.STATE, state_t)
    state = raw.state[si]
    action = resample.select_action(raw.action, state_t, grid, spec.action_mode)

    images: dict[str, np.ndarray] = {}
    for c, stream in raw.cameras.items():
        idx = pick(stream.field, cam_t[c])
        frames = []
        for k, i in enumerate(idx):
            img = stream.decode(int(i))
            if img.ndim != 3 or img.shape[2] != 3:
                raise RawDataError(
                    src, f"{stream.field}[{i}]", "an RGB image (H, W, 3)", f"shape {img.shape}"
                )
            if spec.resize is not None:
                img = _resize(img, spec.resize)
            elif k > 0 and img.shape != frames[0].shape:
                raise RawDataError(
                    src,
                    f"{stream.field}[{i}]",
                    f"{frames[0].shape[:2]} pixels (as frame {idx[0]})",
                    f"{img.shape[:2]}",
                    hint="Pass --resize HxW to convert cameras whose resolution changes",
                )
            frames.append(img)
        images[c] = np.stack(frames)

    tactile: dict[str, np.ndarray] = {}
    contact = slip = None
    labels_raw = LabelStats(frames=T)
    labels_out = LabelStats(frames=K)
    if tac:
        contact = np.zeros(K, bool)
        slip = np.zeros(K, bool)
        # Raw statistics on the control loop's timeline (one value per raw frame).
        raw_grid = resample.Grid(state_t, raw.raw_fps)
        raw_contact = np.zeros(T, bool)
        raw_slip = np.zeros(T, bool)
        for s, t in tac.items():
            idx = pick(t.field, tac_t[s])
            tactile[s] = t.points[idx]
            # Contact and slip of the gripper: any of its sensors (logical OR).
            contact |= t.contact[idx]
            slip |= resample.window_any(t.slip, tac_t[s], grid)
            raw_contact |= t.contact[resample.nearest(tac_t[s], raw_grid)[0]]
            raw_slip |= resample.window_any(t.slip, tac_t[s], raw_grid)
        labels_raw = LabelStats(T, int(raw_contact.sum()), int(raw_slip.sum()))
        labels_out = LabelStats(K, int(contact.sum()), int(slip.sum()))

    for name, (count, worst) in gaps.items():
        logger.warning(
            "%s: %s: %d of %d frames have no sample within %.0f ms of the frame time (largest gap %.0f ms); "
            "the nearest sample was used",
            src,
            name,
            count,
            K,
            spec.time_tolerance_s * 1e3,
            worst * 1e3,
        )
    return PreparedEpisode(
        source=src,
        task=raw.task,
        raw_frames=T,
        images=images,
        state=state.astype(np.float32),
        action=action.astype(np.float32),
        tactile=tactile,
        contact=contact,
        slip=slip,
        labels_raw=labels_raw,
        labels_out=labels_out,
        time_gaps=gaps,
    )


def check_schema(
    pe: PreparedEpisode, camera_shapes: dict[str, tuple[int, int]], tactile_points: dict[str, int]
) -> None:
    """An episode must match the dataset's schema (set by its first episode)."""
    if set(pe.images) != set(camera_shapes):
        raise RawDataError(
            pe.source, L.IMAGES, f"cameras {sorted(camera_shapes)} (as the dataset)", f"{sorted(pe.images)}"
        )
    for c, shape in pe.camera_shapes.items():
        if tuple(shape) != tuple(camera_shapes[c]):
            raise RawDataError(
                pe.source,
                L.image_path(c),
                f"{tuple(camera_shapes[c])} pixels (as the dataset)",
                f"{tuple(shape)}",
                hint="Pass --resize HxW to convert cameras of different resolutions",
            )
    if set(pe.tactile) != set(tactile_points):
        raise RawDataError(
            pe.source,
            L.TACTILE,
            f"sensors {sorted(tactile_points)} (as the dataset)",
            f"{sorted(pe.tactile)}",
        )
    for s, n in pe.tactile_points.items():
        if n != tactile_points[s]:
            raise RawDataError(
                pe.source,
                L.tactile_path(s, L.POINTS),
                f"{tactile_points[s]} points per cloud (as the dataset)",
                f"{n}",
            )
