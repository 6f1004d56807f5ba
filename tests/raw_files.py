"""Raw recordings written by hand the way the official IMETA recorder writes them (h5py and cv2,
independent of `dataset_tools`): every path is spelled out, and JPEGs are made as the recorder
makes them (the RGB array handed straight to `cv2.imencode`, which assumes BGR). Shared by the
reader, converter and recorder-convention tests.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import h5py
import numpy as np

RED, BLUE, GREEN = (255, 0, 0), (0, 0, 255), (0, 255, 0)
TWO_ARM_CAMS = ("cam_right_wrist", "cam_high", "came_left_wrist")  # sic, as the recorder names it


def known_colours(h: int = 48, w: int = 64) -> np.ndarray:
    """RGB frame: left third red, middle green, right third blue."""
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 3] = RED
    img[:, w // 3 : 2 * w // 3] = GREEN
    img[:, 2 * w // 3 :] = BLUE
    return img


def recorder_jpeg(rgb: np.ndarray) -> np.ndarray:
    """What the recorder stores: imgmsg_to_cv2(msg, 'rgb8') passed straight to cv2.imencode."""
    ok, buf = cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.reshape(-1)


def write_recorder(
    path: Path,
    T: int = 40,
    cams=("cam_high", "cam_right_wrist"),
    dim: int = 7,
    tactile: bool = True,
    rest: int = 5,
    frame=known_colours,
):
    """A recorder file; the arm rests (identical states) for the first `rest` frames.

    Column j holds (j mod 7) / 10 (- 0.05 for the left arm) + t / 2000 at moving frame t: within
    the arm's limits (the converter refuses values outside them) for T up to about 200."""
    t = np.maximum(np.arange(T) - rest, 0).astype(np.float32)
    j = np.arange(dim)
    col = (j % 7) / 10 - (j // 7) * 0.05
    state = (t[:, None] / 2000 + col[None]).astype(np.float32)
    with h5py.File(path, "w") as f:
        f.attrs["task"] = "hand over the cup"
        f.create_dataset("observation/state", data=state)
        f.create_dataset("action", data=state + 0.01)
        vlen = h5py.vlen_dtype(np.dtype("uint8"))
        for cam in cams:
            ds = f.create_dataset(f"observation/images/{cam}", (T,), dtype=vlen)
            for i in range(T):
                ds[i] = recorder_jpeg(frame())
        if tactile:
            f.attrs["feelworld_tactile_version"] = "1"
            for s in ("left_finger", "right_finger"):
                f.create_dataset(f"observation/tactile/{s}/points", data=np.zeros((T, 16, 3), np.float32))
                f.create_dataset(
                    f"observation/tactile/{s}/contact", data=(np.arange(T) > 10).astype(np.uint8)
                )
                f.create_dataset(f"observation/tactile/{s}/slip", data=np.zeros(T, np.uint8))
    return state


def assert_known_colours(img: np.ndarray, tol: int = 40):
    h, w, _ = img.shape
    for x, want in ((w // 6, RED), (w // 2, GREEN), (5 * w // 6, BLUE)):
        got = img[h // 2, x].astype(int)
        assert np.abs(got - np.array(want)).max() < tol, (
            f"pixel at x={x}: expected {want}, found {got.tolist()}"
        )


# ---------------------------------------------------------------- colour order


def write_official(path: Path, T: int = 40, cams=("cam_high", "cam_left_wrist"), h=48, w=64, tactile=False):
    """An Imeta-Y1 recorder file written by hand with h5py, independent of dataset_tools.

    Every path is spelled out here, not taken from dataset_tools.imeta_layout: if the reader's
    idea of the layout drifted from the recorder's, this file would stop being read.
    Frame t of camera c is a flat colour (10*t, 100+c, 50) so that decoded pixels identify it.
    State column j at frame t is t / 1000 + j / 100 and the action is the state + 0.05, so that
    values name their frame and column and stay within the arm's limits (which the converter
    checks) for T up to about 350: `frame_of(state)` reads t back.
    """
    state = np.stack(
        [np.full(7, t / 1000, np.float32) + np.arange(7, dtype=np.float32) / 100 for t in range(T)]
    )
    action = state + np.float32(0.05)
    with h5py.File(path, "w") as f:
        f.attrs["task"] = "grasp the cup"
        f.create_dataset("observation/state", data=state)
        f.create_dataset("observation/velocity", data=np.zeros((T, 7), np.float32))
        f.create_dataset("observation/effort", data=np.zeros((T, 7), np.float32))
        f.create_dataset("action", data=action)
        dt = h5py.vlen_dtype(np.dtype("uint8"))
        for ci, cam in enumerate(cams):
            ds = f.create_dataset(f"observation/images/{cam}", (T,), dtype=dt)
            for t in range(T):
                ds[t] = recorder_jpeg(np.full((h, w, 3), (min(10 * t, 255), 100 + ci, 50), np.uint8))
        if tactile:
            f.attrs["feelworld_tactile_version"] = "1"
            for s in ("left_finger", "right_finger"):
                pts = np.zeros((T, 16, 3), np.float32)
                pts[:, :, 2] = -np.arange(T, dtype=np.float32)[:, None] / 100
                f.create_dataset(f"observation/tactile/{s}/points", data=pts)
                f.create_dataset(
                    f"observation/tactile/{s}/contact", data=(np.arange(T) >= 10).astype(np.uint8)
                )
                slip = np.zeros(T, np.uint8)
                slip[17] = s == "right_finger"  # one raw frame, not a kept one (kept: 0, 5, 10, 15, 20 ...)
                f.create_dataset(f"observation/tactile/{s}/slip", data=slip)
    return state, action


def frame_of(state: np.ndarray) -> np.ndarray:
    """The raw frame numbers `write_official` encoded in states (..., 7) (from column 0)."""
    return np.rint(np.asarray(state)[..., 0] * 1000).astype(int)


# Corruptions of an official file (applied to an open h5py.File)
def bad_point(sensor: str, index: tuple[int, int, int], value: float):
    """A corruption that sets one coordinate of `sensor`'s clouds (frame, point, axis) to `value`."""

    def corrupt(f):
        pts = f[f"observation/tactile/{sensor}/points"]
        arr = pts[()]
        arr[index] = value
        pts[...] = arr

    return corrupt


nan_points = bad_point("left_finger", (7, 3, 1), np.nan)


def bad_jpeg(f):
    f["observation/images/cam_left_wrist"][5] = np.frombuffer(b"\xff\xd8garbage-not-a-jpeg", np.uint8)


# ---------------------------------------------------------------- the recorder's frame-0 copy


def vendor_tick_frame(t: int, h: int = 48, w: int = 64) -> np.ndarray:
    """Camera image of tick t: brightness 40 + 3t with per-tick sensor noise (+-8), so that two
    ticks never give the same JPEG bytes, as with a real camera. `tick_of_image` reads t back."""
    rng = np.random.default_rng(1000 + t)
    base = np.full((h, w, 3), 40 + 3 * t, np.int16)
    return np.clip(base + rng.integers(-8, 9, size=(h, w, 3)), 0, 255).astype(np.uint8)


def tick_of_image(img: np.ndarray) -> int:
    return int(np.rint((float(np.asarray(img, np.float64).mean()) - 40) / 3))


def vendor_tick_state(t: int) -> np.ndarray:
    """Follower joints at tick t: column j is j / 10 + t / 1000 (within the arm's limits)."""
    return (np.arange(7, dtype=np.float32) / 10 + np.float32(t / 1000)).astype(np.float32)


def write_vendor(path: Path, T: int = 40, cams=("cam_high", "cam_right_wrist")) -> None:
    """A recording as the official recorder's own `save_to_hdf5` leaves it (DESIGN.md): its
    control loop grabs the first observation when recording starts and again at the first
    tick, so observation row 0 is stored twice while the actions are not. Row i >= 1 holds the
    observation (state, every camera) of tick i - 1 beside the leader's command of tick i.
    The leader's command at tick t is where the follower is at tick t + 1. No timestamps, no
    tactile (the official format has none), no attributes but `task`."""
    obs_ticks = [0] + list(range(T - 1))  # the copy of frame 0, then ticks 0 .. T - 2
    state = np.stack([vendor_tick_state(t) for t in obs_ticks])
    action = np.stack([vendor_tick_state(t + 1) for t in range(T)])
    with h5py.File(path, "w") as f:
        f.attrs["task"] = "pick up the chip"
        f.create_dataset("observation/state", data=state)
        f.create_dataset("action", data=action)
        vlen = h5py.vlen_dtype(np.dtype("uint8"))
        for cam in cams:
            ds = f.create_dataset(f"observation/images/{cam}", (T,), dtype=vlen)
            jpegs = {t: recorder_jpeg(vendor_tick_frame(t)) for t in range(T)}
            for i, t in enumerate(obs_ticks):
                ds[i] = jpegs[t]  # the copy is the same buffer, stored again
