"""Reader for the Imeta-Y1 recorder's `episode_<i>.hdf5` files and the tactile extension.

The layout is in `imeta_layout.py` and, for users, in `TACTILE_EXTENSION.md`. The reader checks
what it reads (presence, dtype, shape, finiteness) and raises `RawDataError` naming the file and
the field. It decodes no JPEG up front: the converter decodes only the frames it keeps, and a
frame that does not decode is reported with its index.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Sequence
from pathlib import Path

import cv2
import h5py
import numpy as np

from . import imeta_layout as L
from .errors import RawDataError
from .raw import CameraStream, RawEpisode, TactileStream

logger = logging.getLogger(__name__)


def decode_jpeg(frames: Sequence[np.ndarray], source: str, field: str, index: int) -> np.ndarray:
    """Decode frame `index` of a camera to (H, W, 3) uint8 RGB."""
    buf = np.asarray(frames[index], dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if img is None:
        head = bytes(buf[:4]).hex() if buf.size else "nothing"
        raise RawDataError(
            source,
            f"{field}[{index}]",
            "a JPEG image (bytes starting ffd8)",
            f"{buf.size} bytes that do not decode (starting {head})",
        )
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _open(path: Path) -> h5py.File:
    try:
        return h5py.File(path, "r")
    except (OSError, ValueError) as e:
        raise RawDataError(path, "<file>", "a readable HDF5 file", f"unreadable file ({e})") from e


def _read(f: h5py.File, path: Path, name: str, *, required: bool = True) -> np.ndarray | None:
    if name not in f:
        if not required:
            return None
        raise RawDataError(path, name, "a dataset at this path", "nothing (missing)")
    obj = f[name]
    if not isinstance(obj, h5py.Dataset):
        raise RawDataError(path, name, "a dataset", f"a {type(obj).__name__}")
    try:
        return obj[()]
    except (OSError, ValueError, RuntimeError) as e:  # truncated files fail here, not at open
        raise RawDataError(path, name, "readable data", f"a read error ({e})") from e


def _joint_array(f: h5py.File, path: Path, name: str, *, required: bool = True) -> np.ndarray | None:
    arr = _read(f, path, name, required=required)
    if arr is None:
        return None
    if arr.ndim != 2 or arr.shape[1] != L.JOINT_DIM or not np.issubdtype(arr.dtype, np.number):
        raise RawDataError(
            path, name, f"numeric array of shape (T, {L.JOINT_DIM})", f"{arr.dtype} {arr.shape}"
        )
    arr = arr.astype(np.float32)
    bad = ~np.isfinite(arr)
    if bad.any():
        t, j = np.argwhere(bad)[0]
        raise RawDataError(path, name, "finite values", f"{arr[t, j]} at frame {t}, column {j}")
    return arr


def _times(f: h5py.File, path: Path, name: str, length: int, of: str) -> np.ndarray | None:
    arr = _read(f, path, name, required=False)
    if arr is None:
        return None
    arr = np.asarray(arr, dtype=np.float64).reshape(-1)
    if arr.shape[0] != length:
        raise RawDataError(path, name, f"{length} timestamps (one per sample of {of})", f"{arr.shape[0]}")
    if not np.all(np.isfinite(arr)) or np.any(np.diff(arr) <= 0):
        raise RawDataError(
            path, name, "finite, strictly increasing seconds", "non-increasing or non-finite values"
        )
    return arr


def _flags(f: h5py.File, path: Path, name: str, length: int) -> np.ndarray:
    arr = _read(f, path, name)
    arr = np.asarray(arr).reshape(-1) if arr.ndim <= 1 or (arr.ndim == 2 and arr.shape[1] == 1) else arr
    if arr.ndim != 1 or arr.shape[0] != length:
        raise RawDataError(path, name, f"shape ({length},), one flag per point cloud", f"shape {arr.shape}")
    if not np.all(np.isin(arr, (0, 1))):
        raise RawDataError(path, name, "0/1 flags", f"values {np.unique(arr)[:5].tolist()}")
    return arr.astype(bool)


def _points(f: h5py.File, path: Path, name: str) -> np.ndarray:
    arr = _read(f, path, name)
    if arr.dtype == object:  # vlen float32: one flattened (N_t * 3,) cloud per frame
        sizes = [np.asarray(a).size for a in arr]
        if not sizes:
            return np.zeros((0, 0, 3), np.float32)
        for t, s in enumerate(sizes):
            if s % 3:
                raise RawDataError(path, f"{name}[{t}]", "3*N values (x, y, z per point)", f"{s} values")
            if s != sizes[0]:
                raise RawDataError(
                    path,
                    f"{name}[{t}]",
                    f"{sizes[0] // 3} points (the size at frame 0; the size must not change within an episode)",
                    f"{s // 3} points",
                )
        arr = np.stack([np.asarray(a, np.float32).reshape(-1, 3) for a in arr])
    if arr.ndim != 3 or arr.shape[2] != 3 or not np.issubdtype(arr.dtype, np.number):
        raise RawDataError(path, name, "float array of shape (T, N, 3) in mm", f"{arr.dtype} {arr.shape}")
    arr = arr.astype(np.float32)
    bad = ~np.isfinite(arr)
    if bad.any():
        t, n, c = np.argwhere(bad)[0]
        raise RawDataError(
            path,
            name,
            "finite coordinates",
            f"{arr[t, n, c]} at frame {t}, point {n} ({bad.sum()} bad values)",
        )
    return arr


class ImetaHdf5Reader:
    """`episode_<i>.hdf5` files of the Imeta-Y1 recorder, with or without the tactile extension."""

    name = "imeta-hdf5"

    def list_episodes(self, raw_dir: Path) -> list[Path]:
        raw_dir = Path(raw_dir)
        if not raw_dir.is_dir():
            raise FileNotFoundError(f"--raw-dir {raw_dir} is not a directory")
        found = [(L.episode_index_of(p.name), p) for p in raw_dir.glob(L.EPISODE_GLOB)]
        found = [(i, p) for i, p in found if i is not None]
        return [p for _, p in sorted(found)]

    def probe(self, path: Path) -> dict:
        path = Path(path)
        with _open(path) as f:
            cams = list(f[L.IMAGES].keys()) if L.IMAGES in f else []
            sensors = list(f[L.TACTILE].keys()) if L.TACTILE in f else []
        return {"cameras": cams, "tactile_sensors": sensors}

    def read(self, path: Path, cameras: Sequence[str] | None = None) -> RawEpisode:
        path = Path(path)
        src = str(path)
        with _open(path) as f:
            task = f.attrs.get(L.ATTR_TASK)
            if task is None:
                raise RawDataError(path, f"attrs['{L.ATTR_TASK}']", "a task description", "nothing (missing)")
            task = task.decode() if isinstance(task, bytes) else str(task)
            raw_fps = float(f.attrs.get(L.ATTR_RAW_FPS, L.RAW_FPS))
            skipping = bool(f.attrs.get(L.ATTR_SKIP_STATIC, False))

            state = _joint_array(f, path, L.STATE)
            action = _joint_array(f, path, L.ACTION)
            T = state.shape[0]
            if action.shape[0] != T:
                raise RawDataError(path, L.ACTION, f"{T} frames (as {L.STATE})", f"{action.shape[0]}")
            extra = {}
            for name in (L.VELOCITY, L.EFFORT):
                arr = _joint_array(f, path, name, required=False)
                if arr is not None:
                    if arr.shape[0] != T:
                        raise RawDataError(path, name, f"{T} frames (as {L.STATE})", f"{arr.shape[0]}")
                    extra[name] = arr
            state_times = _times(f, path, L.timestamps_state(), T, L.STATE)
            has_times = state_times is not None
            if L.TIMESTAMPS in f and not has_times:
                raise RawDataError(
                    path,
                    L.timestamps_state(),
                    "the state's timestamps (other streams refer to them)",
                    "nothing",
                )

            if L.IMAGES not in f:
                raise RawDataError(path, L.IMAGES, "a group with one dataset per camera", "nothing (missing)")
            available = list(f[L.IMAGES].keys())
            wanted = list(cameras) if cameras else available
            cams: dict[str, CameraStream] = {}
            for cam in wanted:
                field = L.image_path(cam)
                if cam not in available:
                    raise RawDataError(path, field, f"camera '{cam}'", f"only cameras {available}")
                frames = _read(f, path, field)
                if frames.dtype != object and not (frames.ndim == 2 and frames.dtype == np.uint8):
                    raise RawDataError(
                        path, field, "variable-length uint8 JPEG bytes (T,)", f"{frames.dtype} {frames.shape}"
                    )
                frames = list(frames)
                times = _times(f, path, L.timestamps_image(cam), len(frames), field)
                cams[cam] = CameraStream(
                    num_frames=len(frames),
                    decode=functools.partial(decode_jpeg, frames, src, field),
                    field=field,
                    times=times,
                )

            tactile: dict[str, TactileStream] = {}
            if L.TACTILE in f:
                for sensor in f[L.TACTILE].keys():
                    pfield = L.tactile_path(sensor, L.POINTS)
                    points = _points(f, path, pfield)
                    n = points.shape[0]
                    tactile[sensor] = TactileStream(
                        points=points,
                        contact=_flags(f, path, L.tactile_path(sensor, L.CONTACT), n),
                        slip=_flags(f, path, L.tactile_path(sensor, L.SLIP), n),
                        field=pfield,
                        times=_times(f, path, L.timestamps_tactile(sensor), n, pfield),
                    )
        return RawEpisode(
            source=src,
            task=task,
            raw_fps=raw_fps,
            state=state,
            action=action,
            cameras=cams,
            tactile=tactile,
            state_times=state_times,
            frame_skipping=skipping,
            extra=extra,
        )
