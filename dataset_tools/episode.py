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
from .raw import RawEpisode, RawReader, TactileStream

logger = logging.getLogger(__name__)

MIN_FRAMES = 2  # LeRobot's save_episode breaks on one-frame episodes with (N, 3) features
# Episodes at least this long (3 s at 30 Hz) are checked for the recorder's skip_static_data.
STATIC_CHECK_MIN_FRAMES = 90


@dataclass(frozen=True)
class EpisodeSpec:
    fps: float = 6.0
    cameras: tuple[str, ...] | None = None  # None: every camera in the file
    vision_only: bool = False
    resize: tuple[int, int] | None = None  # (height, width)
    action_mode: str = "last"
    time_tolerance_s: float = 0.025
    refuse_frame_skipping: bool = False  # refuse (not just warn about) likely skip_static_data files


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


def label_totals(episodes: list[dict], key: str) -> dict:
    """Label statistics summed over journal episode records (`key`: labels_raw or labels_out)."""
    tot = LabelStats()
    for e in episodes:
        d = e[key]
        tot.add(LabelStats(d["frames"], d["contact_frames"], d["slip_frames"]))
    return tot.as_dict()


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
    origin: str = "real"  # see RawEpisode.origin
    outcome: dict | None = None  # see RawEpisode.outcome
    frame0_aligned: bool = False  # see RawEpisode.frame0_aligned

    @property
    def num_frames(self) -> int:
        return int(self.state.shape[0])

    @property
    def camera_shapes(self) -> dict[str, tuple[int, int]]:
        return {c: tuple(v.shape[1:3]) for c, v in self.images.items()}

    @property
    def tactile_points(self) -> dict[str, int]:
        return {s: int(v.shape[1]) for s, v in self.tactile.items()}

    def iter_frames(self, flat_tactile: bool = False) -> Iterator[dict]:
        """LeRobot frames for `add_frame` (the writer adds timestamp and frame index).

        `flat_tactile` stores each cloud as (3N,) (x0, y0, z0, x1, ...), the "flat" form of
        `features.TACTILE_STORAGES`.
        """
        for k in range(self.num_frames):
            frame = {image_key(c): v[k] for c, v in self.images.items()}
            frame[STATE_KEY] = self.state[k]
            frame[ACTION_KEY] = self.action[k]
            for s, v in self.tactile.items():
                frame[tactile_key(s)] = v[k].reshape(-1) if flat_tactile else v[k]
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
    """Validate, align on the output grid, decode the kept images, derive the labels."""
    check_streams(raw, spec)
    check_frame_skipping(raw, spec)
    times = sample_times(raw, spec)
    grid = output_grid(raw, spec, times)
    pick = _Picker(grid, spec.time_tolerance_s)
    state = raw.state[pick(L.STATE, times.state)]
    action = resample.downsample_actions(raw.action, times.state, grid, spec.action_mode)
    images = {
        c: _kept_images(raw.source, s, pick(s.field, times.cameras[c]), spec) for c, s in raw.cameras.items()
    }
    tac = raw.tactile if not spec.vision_only else {}
    tactile = {s: t.points[pick(t.field, times.tactile[s])] for s, t in tac.items()}
    contact = slip = None
    labels_raw, labels_out = LabelStats(frames=raw.num_frames), LabelStats(frames=len(grid.times))
    if tac:
        contact, slip = gripper_labels(tac, times.tactile, grid)
        raw_contact, raw_slip = gripper_labels(tac, times.tactile, resample.Grid(times.state, raw.raw_fps))
        labels_raw = LabelStats(raw.num_frames, int(raw_contact.sum()), int(raw_slip.sum()))
        labels_out = LabelStats(len(grid.times), int(contact.sum()), int(slip.sum()))
    pick.log_gaps(raw.source)
    return PreparedEpisode(
        source=raw.source,
        task=raw.task,
        raw_frames=raw.num_frames,
        images=images,
        state=state.astype(np.float32),
        action=action.astype(np.float32),
        tactile=tactile,
        contact=contact,
        slip=slip,
        labels_raw=labels_raw,
        labels_out=labels_out,
        time_gaps=pick.gaps,
        origin=raw.origin,
        outcome=raw.outcome,
        frame0_aligned=raw.frame0_aligned,
    )


def check_streams(raw: RawEpisode, spec: EpisodeSpec) -> None:
    """The streams the spec needs are there and not empty."""
    src = raw.source
    if raw.num_frames == 0:
        raise RawDataError(src, L.STATE, f"at least {MIN_FRAMES} frames", "0 frames (empty episode)")
    if raw.frame_skipping and not raw.has_timestamps:
        raise RawDataError(
            src,
            f"attrs['{L.ATTR_SKIP_STATIC}']",
            f"timestamps ({L.timestamps_state()}) in a recording made with frame skipping",
            "skip_static_data=True and no timestamps: frame index / 30 would shift time",
            hint="Re-record with timestamps, or with skip_static_data off",
        )
    if not spec.vision_only and not raw.tactile:
        raise RawDataError(
            src,
            L.TACTILE,
            "tactile point clouds (the FeelWorld tactile extension, see TACTILE_EXTENSION.md)",
            "no tactile data",
            hint="Pass --vision-only to convert recordings without tactile data",
        )
    if not raw.cameras:
        raise RawDataError(src, L.IMAGES, "at least one camera", "none")
    for s in raw.cameras.values():
        if s.num_frames == 0:
            raise RawDataError(src, s.field, f"at least {MIN_FRAMES} frames", "0 frames")
    for t in raw.tactile.values() if not spec.vision_only else ():
        if len(t.points) == 0:
            raise RawDataError(src, t.field, f"at least {MIN_FRAMES} point clouds", "0 (empty stream)")


def looks_frame_skipped(state: np.ndarray, min_frames: int = STATIC_CHECK_MIN_FRAMES) -> bool:
    """Whether a recording without timestamps looks made with the recorder's `skip_static_data`.

    That option (on by default) drops every frame where the arm did not move and says so
    nowhere. A long recording of a real arm at 30 Hz has frames where it rests (start, end, a
    grasp), which repeat the state exactly; one with no two consecutive identical states over
    `min_frames` frames or more most likely had them dropped.
    """
    if len(state) < min_frames:
        return False
    return not bool(np.all(state[1:] == state[:-1], axis=1).any())


def check_frame_skipping(raw: RawEpisode, spec: EpisodeSpec) -> None:
    """Warn about (or, with `refuse_frame_skipping`, refuse) likely time-compressed recordings."""
    if raw.has_timestamps or not looks_frame_skipped(raw.state):
        return
    what = (
        f"no two consecutive identical states in {raw.num_frames} frames and no timestamps: the recorder's "
        "skip_static_data probably dropped the frames where the arm rested, so this episode is time-compressed"
    )
    if spec.refuse_frame_skipping:
        raise RawDataError(
            raw.source,
            L.STATE,
            "a recording with every frame (skip_static_data off) or with timestamps",
            what,
            hint="Re-record with skip_static_data=False",
        )
    logger.warning(
        "%s: %s (re-record with skip_static_data=False; --refuse-frame-skipping refuses such files)",
        raw.source,
        what,
    )


@dataclass
class StreamTimes:
    state: np.ndarray
    cameras: dict[str, np.ndarray]
    tactile: dict[str, np.ndarray]

    def spans(self) -> list[tuple[float, float]]:
        all_t = [self.state, *self.cameras.values(), *self.tactile.values()]
        return [(t[0], t[-1]) for t in all_t]


def sample_times(raw: RawEpisode, spec: EpisodeSpec) -> StreamTimes:
    """Sample times of every stream (own timestamps, the state's, or index / raw_fps)."""
    state_t = raw.state_times if raw.has_timestamps else np.arange(raw.num_frames) / raw.raw_fps
    cams = {
        c: _stream_times(raw, s.num_frames, s.times, s.field, L.timestamps_image(c))
        for c, s in raw.cameras.items()
    }
    tac = raw.tactile if not spec.vision_only else {}
    tactile = {
        s: _stream_times(raw, len(t.points), t.times, t.field, L.timestamps_tactile(s))
        for s, t in tac.items()
    }
    return StreamTimes(state_t, cams, tactile)


def output_grid(raw: RawEpisode, spec: EpisodeSpec, times: StreamTimes) -> resample.Grid:
    grid = resample.make_grid(times.spans(), spec.fps)
    if len(grid.times) < MIN_FRAMES:
        raise RawDataError(
            raw.source,
            L.STATE,
            f"at least {MIN_FRAMES} frames at {spec.fps:g} fps (LeRobot cannot store one-frame episodes)",
            f"{len(grid.times)} frame(s) from {raw.num_frames} raw frame(s)",
        )
    return grid


class _Picker:
    """Nearest sample per output frame; counts frames whose nearest sample is too far."""

    def __init__(self, grid: resample.Grid, tolerance_s: float):
        self.grid, self.tolerance_s = grid, tolerance_s
        self.gaps: dict[str, tuple[int, float]] = {}

    def __call__(self, name: str, times: np.ndarray) -> np.ndarray:
        idx, gap = resample.nearest(times, self.grid)
        over = gap > self.tolerance_s
        if over.any():
            self.gaps[name] = (int(over.sum()), float(gap.max()))
        return idx

    def log_gaps(self, src: str) -> None:
        for name, (count, worst) in self.gaps.items():
            logger.warning(
                "%s: %s: %d of %d frames have no sample within %.0f ms of the frame time (largest gap %.0f ms); "
                "the nearest sample was used",
                src,
                name,
                count,
                len(self.grid.times),
                self.tolerance_s * 1e3,
                worst * 1e3,
            )


def _kept_images(src: str, stream, idx: np.ndarray, spec: EpisodeSpec) -> np.ndarray:
    """Decode only the kept frames; all must be RGB and of one size (unless resized)."""
    frames = []
    for k, i in enumerate(idx):
        img = stream.decode(int(i))
        if img.ndim != 3 or img.shape[2] != 3:
            raise RawDataError(src, f"{stream.field}[{i}]", "an RGB image (H, W, 3)", f"shape {img.shape}")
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
    return np.stack(frames)


def gripper_labels(
    tactile: dict[str, TactileStream], times: dict[str, np.ndarray], grid: resample.Grid
) -> tuple[np.ndarray, np.ndarray]:
    """(K,) contact and slip of the gripper on `grid`: the paper-relevant label rules.

    Contact is the sensor API's flag at the sample nearest to the frame time; slip is *any* slip
    within the frame's window [t_k, t_k + 1/fps), so that a slip shorter than the output period
    survives downsampling. The gripper has contact (slip) when any of its sensors has (logical OR).
    """
    contact = np.zeros(len(grid.times), bool)
    slip = np.zeros(len(grid.times), bool)
    for s, t in tactile.items():
        contact |= t.contact[resample.nearest(times[s], grid)[0]]
        slip |= resample.window_any(t.slip, times[s], grid)
    return contact, slip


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
