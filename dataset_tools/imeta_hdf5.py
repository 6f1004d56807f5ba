"""Reader for the Imeta-Y1 recorder's `episode_<i>.hdf5` files and the tactile extension.

The layout is in `imeta_layout.py` and, for users, in `TACTILE_EXTENSION.md`. The reader checks
what it reads (presence, dtype, shape, finiteness) and raises `RawDataError` naming the file and
the field. It decodes no JPEG up front: the converter decodes only the frames it keeps, and a
frame that does not decode is reported with its index.

Colour order: the official recorder takes each camera frame as RGB (`imgmsg_to_cv2(msg,
desired_encoding='rgb8')`) and passes that array straight to `cv2.imencode('.jpg', ...)`, which
assumes BGR; its viewer and replay scripts decode with `cv2.imdecode` and use the result as it
comes. So `cv2.imdecode` of an official file gives RGB, and a standard JPEG decoder (PIL, a
browser) shows red and blue swapped. `colour_order="recorder"` (the default) follows that
convention; `"standard"` reads ordinary JPEGs (cv2 decodes them to BGR, converted to RGB).
"""

from __future__ import annotations

import functools
import json
import logging
from collections.abc import Sequence
from pathlib import Path

import cv2
import h5py
import numpy as np

from lerobot_feelworld import features as F

from . import imeta_layout as L
from .errors import RawDataError
from .raw import CameraStream, RawEpisode, TactileStream

logger = logging.getLogger(__name__)


COLOUR_ORDERS = ("recorder", "standard")
# How far a recorded joint (rad) or gripper (mm) value may lie outside the arm's limits
# (`features.IMETA_Y1_ACTION_LOW/HIGH`) before the file is refused as written in other units: a
# real arm reads a little past its URDF limits (encoder noise, a joint pushed by hand), a state in
# degrees or in x1e3 / x1e6 fixed point lies far outside them.
LIMIT_MARGIN: tuple[float, ...] = (0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 5.0)
# Timestamps whose median step implies a rate this many times off the raw rate are refused.
RATE_FACTOR = 10.0
# The official recorder's frame-0 quirk (DESIGN.md: seen when its own `save_to_hdf5` ran): the
# first observation (state and every camera's JPEG) is stored twice while the actions are not,
# so row i >= 1 holds the observation of tick i - 1 beside the action of tick i.
#   "auto": align when a file shows it (`duplicated_frame0`): rows 0 and 1 identical, byte for
#           byte, in the state and every camera, and every camera's rows 1 and 2 not (a scene
#           static for its first frames is not taken for it); real recordings without
#           timestamps only;
#   "align": align every file without timestamps; "keep": never (the rows as stored).
# Aligning drops observation row 0 (the copy) and the last action (it has no observation): the
# episode loses one raw frame, and state[i] / action[i] / images[i] are then tick i.
FRAME0_MODES = ("auto", "align", "keep")


def decode_jpeg(
    frames: Sequence[np.ndarray], source: str, field: str, index: int, colour_order: str = "recorder"
) -> np.ndarray:
    """Decode frame `index` of a camera to (H, W, 3) uint8 RGB (see the module's colour order)."""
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
    if colour_order == "recorder":
        return img  # the bytes hold RGB in the slots cv2 calls BGR: decoded as is, they are RGB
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
    if arr.ndim != 2 or arr.shape[1] not in L.JOINT_DIMS or not np.issubdtype(arr.dtype, np.number):
        raise RawDataError(
            path,
            name,
            f"numeric array of shape (T, {L.JOINT_DIM}), or (T, {2 * L.JOINT_DIM}) for two arms",
            f"{arr.dtype} {arr.shape}",
        )
    if not np.issubdtype(arr.dtype, np.floating):
        logger.warning(
            "%s: field '%s': expected float32 joint values, found %s; converted to float32 (integer "
            "encoder counts would need scaling to rad and mm first)",
            path,
            name,
            arr.dtype,
        )
    arr = arr.astype(np.float32)
    bad = ~np.isfinite(arr)
    if bad.any():
        t, j = np.argwhere(bad)[0]
        raise RawDataError(path, name, "finite values", f"{arr[t, j]} at frame {t}, column {j}")
    return arr


def _limit_unit_hint(value: float, low: float, high: float, margin: float, gripper: bool) -> str:
    """For a joint / gripper value far outside its limits: the unit it was probably written in
    (the first of degrees, x1e3, x1e6, x1e9 that brings it within them)."""
    if abs(value) <= 5 * max(abs(low), abs(high)):
        return ""  # a little outside: other limits, not other units

    def inside(v: float) -> bool:
        return low - margin <= v <= high + margin

    if not gripper and abs(value) <= 360.0 and inside(np.deg2rad(value)):
        return "; this looks like degrees: write radians"
    for power in (3, 6, 9):
        if inside(value / 10**power):
            return f"; this looks scaled by 1e{power} (x / 1e{power} is within the limits): write {'mm' if gripper else 'rad'}"
    return ""


def check_limits(
    arr: np.ndarray,
    path: Path,
    name: str,
    low: Sequence[float] = F.IMETA_Y1_ACTION_LOW,
    high: Sequence[float] = F.IMETA_Y1_ACTION_HIGH,
    margin: Sequence[float] = LIMIT_MARGIN,
) -> None:
    """Joint angles (rad) and gripper opening (mm), (T, 7) or two arms' (T, 14), must lie within
    the arm's limits +- `margin`; the first value outside is refused with its frame and a unit hint."""
    reps = arr.shape[1] // len(low)
    lo = np.tile(np.asarray(low, np.float64) - margin, reps)
    hi = np.tile(np.asarray(high, np.float64) + margin, reps)
    out = (arr < lo) | (arr > hi)
    if not out.any():
        return
    t, j = (int(x) for x in np.argwhere(out)[0])
    joint = F.joint_names(arr.shape[1])[j]
    k = j % len(low)
    gripper = k == len(low) - 1
    unit = "mm" if gripper else "rad"
    raise RawDataError(
        path,
        name,
        f"{joint} within [{low[k]:g}, {high[k]:g}] {unit} (the Imeta-Y1's limits) +- {margin[k]:g}",
        f"{float(arr[t, j])!r} at frame {t}, column {j} ({int(out.sum())} values outside)"
        + _limit_unit_hint(float(arr[t, j]), low[k], high[k], margin[k], gripper),
        hint="Pass --no-limit-check to convert an arm with other limits",
    )


def _unit_hint(ratio: float) -> str:
    """For timestamps `ratio` times too coarse: the unit they were probably written in."""
    for power, unit in ((9, "nanoseconds"), (6, "microseconds"), (3, "milliseconds")):
        if abs(np.log10(ratio) - power) < 0.5:
            return f"; these look like {unit}: write seconds"
    return ""


def check_times(arr: np.ndarray, path: Path, name: str, raw_fps: float) -> None:
    """Timestamps must be finite, strictly increasing seconds at a rate near `raw_fps`."""
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise RawDataError(path, name, "finite seconds", f"{arr[bad[0]]} at index {bad[0]} (NaN or infinite)")
    d = np.diff(arr)
    if d.size and (d <= 0).any():
        i = int(np.flatnonzero(d <= 0)[0]) + 1
        kind = "a duplicate" if d[i - 1] == 0 else "out of order"
        raise RawDataError(
            path,
            name,
            "strictly increasing seconds",
            f"{kind} at index {i} ({arr[i]!r} after {arr[i - 1]!r})",
        )
    if d.size >= 2:
        step = float(np.median(d))
        rate = 1.0 / step
        if not raw_fps / RATE_FACTOR <= rate <= raw_fps * RATE_FACTOR:
            raise RawDataError(
                path,
                name,
                f"seconds, at a rate within {RATE_FACTOR:g}x of the raw rate {raw_fps:g} Hz (--raw-fps)",
                f"a median step of {step:g}, i.e. {rate:.3g} samples per unit{_unit_hint(raw_fps / rate)}",
            )


def _times(f: h5py.File, path: Path, name: str, length: int, of: str, raw_fps: float) -> np.ndarray | None:
    arr = _read(f, path, name, required=False)
    if arr is None:
        return None
    arr = np.asarray(arr, dtype=np.float64).reshape(-1)
    if arr.shape[0] != length:
        raise RawDataError(path, name, f"{length} timestamps (one per sample of {of})", f"{arr.shape[0]}")
    check_times(arr, path, name, raw_fps)
    return arr


def _flags(f: h5py.File, path: Path, name: str, length: int | None = None) -> np.ndarray:
    arr = _read(f, path, name)
    arr = np.asarray(arr).reshape(-1) if arr.ndim <= 1 or (arr.ndim == 2 and arr.shape[1] == 1) else arr
    if arr.ndim != 1 or (length is not None and arr.shape[0] != length):
        want = f"({length},)" if length is not None else "(T_s,)"
        raise RawDataError(path, name, f"shape {want}, one flag per point cloud", f"shape {arr.shape}")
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


def _text_attr(f: h5py.File, path: Path, name: str) -> str | None:
    value = f.attrs.get(name)
    if value is None:
        return None
    if isinstance(value, bytes):
        value = value.decode(errors="replace")
    if not isinstance(value, str) or not value:
        raise RawDataError(path, f"attrs['{name}']", "a non-empty string", f"{value!r}")
    return value


def read_outcome(f: h5py.File, path: Path) -> dict | None:
    """What happened in the episode (`imeta_layout.ATTR_OUTCOME` ...), None when the file says
    nothing of it (a real recording): {"outcome", "perturbation", "seed", "hidden"}, each None
    where its attribute is missing."""
    names = (L.ATTR_OUTCOME, L.ATTR_PERTURBATION, L.ATTR_SIM_SEED, L.ATTR_SIM_HIDDEN)
    if not any(n in f.attrs for n in names):
        return None
    seed = f.attrs.get(L.ATTR_SIM_SEED)
    if seed is not None:
        if not np.issubdtype(np.asarray(seed).dtype, np.integer) or np.asarray(seed).ndim:
            raise RawDataError(path, f"attrs['{L.ATTR_SIM_SEED}']", "an integer seed", f"{seed!r}")
        seed = int(seed)
    hidden = _text_attr(f, path, L.ATTR_SIM_HIDDEN)
    if hidden is not None:
        try:
            hidden = json.loads(hidden)
        except json.JSONDecodeError as e:
            raise RawDataError(
                path, f"attrs['{L.ATTR_SIM_HIDDEN}']", "JSON text of an object", f"{hidden[:60]!r} ({e})"
            ) from None
        if not isinstance(hidden, dict):
            raise RawDataError(
                path, f"attrs['{L.ATTR_SIM_HIDDEN}']", "JSON text of an object", f"a {type(hidden).__name__}"
            )
    return {
        "outcome": _text_attr(f, path, L.ATTR_OUTCOME),
        "perturbation": _text_attr(f, path, L.ATTR_PERTURBATION),
        "seed": seed,
        "hidden": hidden,
    }


def duplicated_frame0(state: np.ndarray, frames: Sequence[Sequence[np.ndarray]]) -> bool:
    """The recorder's quirk (`FRAME0_MODES`): rows 0 and 1 identical in the state and in every
    camera's JPEG bytes, while every camera's rows 1 and 2 differ. Sensor noise makes two real
    frames differ in their bytes, so only a copy matches; a source without noise (a static
    render) repeats rows 1 and 2 as well and is left alone."""

    def same_bytes(f, i: int) -> bool:
        return np.array_equal(np.asarray(f[i]), np.asarray(f[i + 1]))

    if state.shape[0] < 3 or not frames or any(len(f) < 3 for f in frames):
        return False
    copy = np.array_equal(state[0], state[1]) and all(same_bytes(f, 0) for f in frames)
    return copy and not any(same_bytes(f, 1) for f in frames)


def _drop_frame0(raw: RawEpisode) -> RawEpisode:
    """Align a file with the frame-0 copy: observation rows from 1, actions up to the last but one."""
    cams = {
        name: CameraStream(
            num_frames=c.num_frames - 1,
            decode=functools.partial(_shifted, c.decode),
            field=c.field,
            times=None,
        )
        for name, c in raw.cameras.items()
    }
    tactile = {
        name: TactileStream(points=t.points[1:], contact=t.contact[1:], slip=t.slip[1:], field=t.field)
        for name, t in raw.tactile.items()
    }
    raw.state, raw.action = raw.state[1:], raw.action[:-1]
    raw.extra = {k: v[1:] for k, v in raw.extra.items()}
    raw.cameras, raw.tactile = cams, tactile
    raw.frame0_aligned = True
    return raw


def _shifted(decode, index: int) -> np.ndarray:
    return decode(index + 1)


class ImetaHdf5Reader:
    """`episode_<i>.hdf5` files of the Imeta-Y1 recorder, with or without the tactile extension."""

    name = "imeta-hdf5"

    def __init__(
        self,
        raw_fps: float = L.RAW_FPS,
        colour_order: str = "recorder",
        limit_check: bool = True,
        frame0: str = "auto",
    ):
        # limit_check: refuse joint / gripper values outside the arm's limits (`check_limits`).
        self.limit_check = bool(limit_check)
        if frame0 not in FRAME0_MODES:
            raise ValueError(f"frame0 must be one of {FRAME0_MODES}, got '{frame0}'")
        self.frame0 = frame0
        if colour_order not in COLOUR_ORDERS:
            raise ValueError(f"colour_order must be one of {COLOUR_ORDERS}, got '{colour_order}'")
        if not raw_fps > 0:
            raise ValueError(f"raw_fps must be positive, got {raw_fps}")
        self.raw_fps = float(raw_fps)
        self.colour_order = colour_order

    def list_episodes(self, raw_dir: Path) -> list[Path]:
        """`episode_<i>.hdf5` files in index order; two files with one index are refused."""
        raw_dir = Path(raw_dir)
        if not raw_dir.is_dir():
            raise FileNotFoundError(f"--raw-dir {raw_dir} is not a directory")
        by_index: dict[int, list[Path]] = {}
        for p in raw_dir.glob(L.EPISODE_GLOB):
            i = L.episode_index_of(p.name)
            if i is not None and p.is_file():
                by_index.setdefault(i, []).append(p)
        for i, ps in sorted(by_index.items()):
            if len(ps) > 1:
                names = sorted(p.name for p in ps)
                raise RawDataError(
                    raw_dir,
                    "<file names>",
                    f"one file per episode index (index {i})",
                    f"{len(ps)} files: {', '.join(names)}",
                    hint="Rename or remove all but one",
                )
        return [ps[0] for _, ps in sorted(by_index.items())]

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
            raw_fps = float(f.attrs.get(L.ATTR_RAW_FPS, self.raw_fps))
            skipping = bool(f.attrs.get(L.ATTR_SKIP_STATIC, False))
            origin = f.attrs.get(L.ATTR_ORIGIN, "real")
            origin = origin.decode() if isinstance(origin, bytes) else str(origin)
            if origin not in L.ORIGINS:
                raise RawDataError(path, f"attrs['{L.ATTR_ORIGIN}']", f"one of {L.ORIGINS}", repr(origin))
            outcome = read_outcome(f, path)

            state = _joint_array(f, path, L.STATE)
            action = _joint_array(f, path, L.ACTION)
            T = state.shape[0]
            if action.shape != state.shape:
                raise RawDataError(
                    path, L.ACTION, f"shape {state.shape} (as {L.STATE})", f"shape {action.shape}"
                )
            if self.limit_check:
                check_limits(state, path, L.STATE)
                check_limits(action, path, L.ACTION)
            extra = {}
            for name in (L.VELOCITY, L.EFFORT):
                arr = _joint_array(f, path, name, required=False)
                if arr is not None:
                    if arr.shape != state.shape:
                        raise RawDataError(
                            path, name, f"shape {state.shape} (as {L.STATE})", f"shape {arr.shape}"
                        )
                    extra[name] = arr
            state_times = _times(f, path, L.timestamps_state(), T, L.STATE, raw_fps)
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
            all_bytes: list[list[np.ndarray]] = []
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
                all_bytes.append(frames)
                times = _times(f, path, L.timestamps_image(cam), len(frames), field, raw_fps)
                cams[cam] = CameraStream(
                    num_frames=len(frames),
                    decode=functools.partial(decode_jpeg, frames, src, field, colour_order=self.colour_order),
                    field=field,
                    times=times,
                )

            tactile: dict[str, TactileStream] = {}
            if L.TACTILE in f:
                for sensor in f[L.TACTILE].keys():
                    pfield = L.tactile_path(sensor, L.POINTS)
                    points = _points(f, path, pfield)
                    n = points.shape[0]
                    cfield, sfield = L.tactile_path(sensor, L.CONTACT), L.tactile_path(sensor, L.SLIP)
                    contact, slip = _flags(f, path, cfield), _flags(f, path, sfield)
                    if len(contact) == len(slip) != n:  # the flags agree: the clouds are short or long
                        raise RawDataError(
                            path,
                            pfield,
                            f"{len(contact)} point clouds (one per contact and slip flag)",
                            f"{n}",
                        )
                    for name, flags in ((cfield, contact), (sfield, slip)):
                        if len(flags) != n:
                            raise RawDataError(
                                path, name, f"shape ({n},), one flag per point cloud", f"shape {flags.shape}"
                            )
                    tactile[sensor] = TactileStream(
                        points=points,
                        contact=contact,
                        slip=slip,
                        field=pfield,
                        times=_times(f, path, L.timestamps_tactile(sensor), n, pfield, raw_fps),
                    )
            if not has_times and self.frame0 == "auto" and origin == "real":
                # every camera, not only the wanted ones, must show the copy: the rule reads
                # rows 0-2 only, so only those are read of the cameras not converted
                all_bytes += [list(f[L.image_path(c)][:3]) for c in available if c not in wanted]
        raw = RawEpisode(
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
            origin=origin,
            outcome=outcome,
        )
        if has_times or self.frame0 == "keep" or origin != "real":
            return raw  # a copy would show as a duplicate timestamp (refused by check_times)
        if self.frame0 == "align" or duplicated_frame0(state, all_bytes):
            logger.warning(
                "%s: frame 0 is stored twice (the official recorder's quirk: action[i] one tick ahead "
                "of state[i]); aligned by dropping the copy and the last action (%d -> %d frames; "
                "--frame0 keep leaves the rows as stored)",
                path,
                T,
                T - 1,
            )
            return _drop_frame0(raw)
        return raw
