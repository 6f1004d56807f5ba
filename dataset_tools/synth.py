"""feelworld-synth: synthetic Imeta-Y1 recordings in the raw layout the converter reads.

Each episode: the arm approaches an object, touches it (contact onset), closes the gripper
(grasp), lifts it or inserts it, sometimes slips, releases it and retreats. The cameras draw
the scene; the tactile point clouds of both fingers are indented in proportion to the grip
force, and shear during a slip. Files follow the official layout plus the tactile extension
(see `imeta_layout.py` and TACTILE_EXTENSION.md), taking every path from `imeta_layout`.

    feelworld-synth --out DIR --episodes N --frames T [--height 480 --width 640] [--points 256]
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import h5py
import numpy as np

from lerobot_feelworld.features import DEFAULT_TACTILE_SENSORS, IMETA_CAMERAS

from . import imeta_layout as L

logger = logging.getLogger(__name__)

GRIPPER_OPEN_MM = 80.0
CONTACT_FORCE_N = 0.2  # the synthetic sensor API reports contact above this normal force
PAD_MM = (16.0, 12.0)  # sensor pad size (x, y)
MAX_DEPTH_MM = 1.5  # indentation at full grip force
TASKS = {"lift": "pick up the object and lift it", "insert": "pick up the object and insert it into the slot"}


@dataclass(frozen=True)
class SynthConfig:
    frames: int = 150
    height: int = 480
    width: int = 640
    cameras: tuple[str, ...] = IMETA_CAMERAS
    sensors: tuple[str, ...] = DEFAULT_TACTILE_SENSORS
    points: int = 256
    slip_prob: float = 0.5
    tactile: bool = True
    timestamps: bool = False
    jpeg_quality: int = 90
    seed: int = 0


def _smooth(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def simulate(T: int, rng: np.random.Generator, slip_prob: float) -> dict[str, np.ndarray]:
    """Scene trajectory per raw frame: gripper pose, opening, grip force, slip."""
    u = np.arange(T) / max(T - 1, 1)
    t_touch, t_grasp, t_lift, t_release, t_retreat = np.array([0.28, 0.40, 0.48, 0.80, 0.90]) + rng.uniform(
        -0.03, 0.03
    )
    obj_x = rng.uniform(0.4, 0.6)
    obj_w_mm = rng.uniform(30.0, 50.0)
    kind = "insert" if rng.random() < 0.5 else "lift"
    # Gripper height (0 = table, 1 = top) and horizontal position (0..1 of the scene).
    descend = _smooth(u / t_touch)
    lift = _smooth((u - t_lift) / (t_release - t_lift - 0.05))
    up_again = _smooth((u - t_retreat) / (1 - t_retreat))
    gz = 0.9 - 0.75 * descend + 0.45 * lift - 0.2 * _smooth((u - t_release + 0.08) / 0.08) + 0.5 * up_again
    gx = 0.2 + (obj_x - 0.2) * descend
    if kind == "insert":
        gx = gx + 0.25 * lift
    # Opening: open, closing from touch to grasp onto the object, opening again at release.
    closing = _smooth((u - t_touch) / (t_grasp - t_touch))
    opening = _smooth((u - t_release) / 0.05)
    grip_mm = GRIPPER_OPEN_MM - (GRIPPER_OPEN_MM - obj_w_mm + 2.0) * closing * (1 - opening)
    # Normal force: zero until the fingers reach the object, then up to f_max while squeezing.
    squeeze = np.clip((obj_w_mm - grip_mm) / 2.0, 0.0, 1.0)
    f_max = rng.uniform(3.0, 8.0)
    force = f_max * squeeze
    slip = np.zeros(T, bool)
    if rng.random() < slip_prob:
        start = int(T * rng.uniform(t_lift + 0.05, t_release - 0.1))
        length = max(1, int(round(T * 0.02)))  # rare: about 2% of the frames, often under one output frame
        slip[start : start + length] = True
        force[start : start + length + 2] *= 0.6
    contact = force > CONTACT_FORCE_N
    # Object rides with the gripper while held (drops a little after a slip).
    held = contact.copy()
    slip_drop = np.cumsum(slip) * 0.01
    obj_z = np.where(held, gz - 0.12 - slip_drop, 0.0)
    held_idx = np.flatnonzero(held)
    obj_xs = np.where(held, gx, obj_x)
    if held_idx.size:
        last = held_idx[-1]
        obj_z[last + 1 :] = 0.0 if kind == "lift" else max(obj_z[last] - 0.05, 0.0)
        obj_xs[last + 1 :] = gx[last]
    return {
        "u": u,
        "gx": gx,
        "gz": gz,
        "grip_mm": grip_mm,
        "force": force,
        "contact": contact,
        "slip": slip,
        "obj_x": obj_xs,
        "obj_z": obj_z,
        "obj_w_mm": np.full(T, obj_w_mm),
        "kind": kind,
        "f_max": f_max,
    }


def joints_from_scene(sc: dict) -> np.ndarray:
    """(T, 7) joint state: a smooth, invertible-looking map of the gripper pose (rad) + gripper (mm)."""
    gx, gz = sc["gx"], sc["gz"]
    q = np.stack(
        [
            1.2 * (gx - 0.5),
            # Joints 2 and 3 are offset into the arm's limits (JOINT2 -3.5 .. 0.2, JOINT3 -0.2 ..
            # 4.1 rad), which the converter checks (imeta_hdf5.check_limits).
            0.1 - 0.9 * gz,
            0.1 + 0.7 * gz + 0.2 * gx,
            0.3 * np.sin(2 * np.pi * gx),
            0.5 * (gz - 0.5),
            0.1 * gx,
            sc["grip_mm"],
        ],
        axis=1,
    )
    return q.astype(np.float32)


def render(sc: dict, t: int, camera: str, h: int, w: int) -> np.ndarray:
    """RGB image of the scene at frame t from one camera."""
    img = np.full((h, w, 3), (200, 205, 210), np.uint8)
    zoom, cx, cz = 1.0, 0.5, 0.5
    if camera != "cam_high":  # wrist cameras look at the fingers from close by
        zoom, cx, cz = 2.2, sc["gx"][t], sc["gz"][t] - 0.1
        if camera == "cam_right_wrist":
            cx += 0.03

    def px(x: float, z: float) -> tuple[int, int]:
        return int(round((0.5 + (x - cx) * zoom) * w)), int(round((0.5 - (z - cz) * zoom * 0.8) * h))

    table_y = px(0, 0.05)[1]
    cv2.rectangle(img, (0, table_y), (w, h), (120, 95, 70), -1)
    scale = 1 / 400.0  # mm -> scene units
    ow = sc["obj_w_mm"][t] * scale
    ox, oz = sc["obj_x"][t], sc["obj_z"][t] + 0.05
    cv2.rectangle(img, px(ox - ow / 2, oz + 0.12), px(ox + ow / 2, oz), (30, 140, 220), -1)
    if sc["kind"] == "insert":
        sx = sc["obj_x"][0] + 0.25
        cv2.rectangle(img, px(sx - ow, 0.07), px(sx + ow, 0.05), (60, 60, 60), -1)
    gx, gz = sc["gx"][t], sc["gz"][t]
    half = sc["grip_mm"][t] * scale / 2
    finger = 0.012
    color = (40, 40, 40) if not sc["contact"][t] else (20, 160, 40)
    for side in (-1, 1):
        x0 = gx + side * half
        cv2.rectangle(img, px(x0 - finger / 2, gz + 0.02), px(x0 + finger / 2, gz - 0.12), color, -1)
    cv2.rectangle(img, px(gx - half - finger, gz + 0.05), px(gx + half + finger, gz + 0.02), (90, 90, 90), -1)
    cv2.line(img, px(gx, gz + 0.05), px(gx - 0.15, 1.2), (110, 110, 110), max(1, w // 80))
    return img


def tactile_clouds(sc: dict, n_points: int, rng: np.random.Generator, side: int) -> np.ndarray:
    """(T, N, 3) point clouds in mm, sensor frame: pad in x-y, indentation along -z."""
    nx = int(np.ceil(np.sqrt(n_points * PAD_MM[0] / PAD_MM[1])))
    ny = int(np.ceil(n_points / nx))
    gx, gy = np.meshgrid(
        np.linspace(-PAD_MM[0] / 2, PAD_MM[0] / 2, nx), np.linspace(-PAD_MM[1] / 2, PAD_MM[1] / 2, ny)
    )
    base = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)[:n_points]
    T = len(sc["force"])
    depth = MAX_DEPTH_MM * sc["force"] / sc["f_max"]  # deformation follows the contact force
    sigma = 2.5 + 1.5 * sc["force"] / sc["f_max"]  # contact patch grows with force
    center_y = rng.uniform(-1.5, 1.5)
    shear = np.cumsum(sc["slip"]) * 0.4 * side  # slip drags the surface
    r2 = base[None, :, 0] ** 2 + (base[None, :, 1] - center_y) ** 2
    pts = np.repeat(base[None], T, axis=0)
    pts[:, :, 2] = -depth[:, None] * np.exp(-r2 / (2 * sigma[:, None] ** 2))
    pts[:, :, 0] += shear[:, None] * np.exp(-r2 / (2 * 16.0))
    pts += rng.normal(0.0, 0.01, pts.shape)  # sensor noise
    return pts.astype(np.float32)


def recorder_jpeg(rgb: np.ndarray, quality: int = 90) -> np.ndarray:
    """JPEG bytes of an RGB frame as the official recorder writes them.

    The recorder passes the RGB array straight to `cv2.imencode`, which assumes BGR: the file's
    bytes hold red where a standard decoder expects blue. `cv2.imdecode` gives the RGB back.
    """
    ok, jpg = cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError(f"cv2.imencode failed on a frame of shape {rgb.shape}")
    return jpg.reshape(-1)


def write_episode(path: Path, index: int, cfg: SynthConfig) -> dict:
    """Write one synthetic `episode_<index>.hdf5`; returns its ground-truth summary."""
    rng = np.random.default_rng([cfg.seed, index])
    T = cfg.frames
    sc = simulate(T, rng, cfg.slip_prob)
    state = joints_from_scene(sc)
    # The leader arm leads the follower by ~3 frames: the command is where the state goes next.
    action = np.concatenate([state[3:], np.repeat(state[-1:], min(3, T), axis=0)])[:T]
    velocity = np.gradient(state, axis=0).astype(np.float32) * L.RAW_FPS if T > 1 else np.zeros_like(state)
    effort = np.zeros_like(state)
    effort[:, 6] = sc["force"]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".hdf5.partial")
    with h5py.File(tmp, "w") as f:
        f.attrs[L.ATTR_TASK] = TASKS[sc["kind"]]
        f.attrs[L.ATTR_ORIGIN] = "synthetic"
        f.create_dataset(L.STATE, data=state)
        f.create_dataset(L.VELOCITY, data=velocity)
        f.create_dataset(L.EFFORT, data=effort)
        f.create_dataset(L.ACTION, data=action)
        vlen = h5py.vlen_dtype(np.uint8)
        for cam in cfg.cameras:
            ds = f.create_dataset(L.image_path(cam), (T,), dtype=vlen)
            for t in range(T):
                rgb = render(sc, t, cam, cfg.height, cfg.width)
                ds[t] = recorder_jpeg(rgb, cfg.jpeg_quality)
        if cfg.tactile:
            f.attrs[L.ATTR_TACTILE_VERSION] = L.TACTILE_VERSION
            for side, sensor in zip((-1, 1), cfg.sensors, strict=False):
                f.create_dataset(
                    L.tactile_path(sensor, L.POINTS), data=tactile_clouds(sc, cfg.points, rng, side)
                )
                f.create_dataset(L.tactile_path(sensor, L.CONTACT), data=sc["contact"].astype(np.uint8))
                f.create_dataset(L.tactile_path(sensor, L.SLIP), data=sc["slip"].astype(np.uint8))
                if cfg.timestamps:
                    f.create_dataset(L.timestamps_tactile(sensor), data=np.arange(T) / L.RAW_FPS)
        if cfg.timestamps:
            times = np.arange(T) / L.RAW_FPS
            f.create_dataset(L.timestamps_state(), data=times)
            for cam in cfg.cameras:
                f.create_dataset(L.timestamps_image(cam), data=times)
    tmp.replace(path)
    return {
        "kind": sc["kind"],
        "contact_frames": int(sc["contact"].sum()),
        "slip_frames": int(sc["slip"].sum()),
    }


def generate(out: Path, episodes: int, cfg: SynthConfig, start: int = 0) -> list[Path]:
    paths = []
    for i in range(start, start + episodes):
        p = Path(out) / f"episode_{i}.hdf5"
        write_episode(p, i, cfg)
        paths.append(p)
    return paths


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="feelworld-synth", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for episode_<i>.hdf5 files")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--frames", type=int, default=150, help="raw frames per episode at 30 Hz")
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--cameras", default=",".join(IMETA_CAMERAS), help="comma-separated camera names")
    ap.add_argument(
        "--sensors", default=",".join(DEFAULT_TACTILE_SENSORS), help="comma-separated tactile sensors"
    )
    ap.add_argument("--points", type=int, default=256, help="points per tactile cloud")
    ap.add_argument("--slip-prob", type=float, default=0.5, help="share of episodes with a slip event")
    ap.add_argument("--no-tactile", action="store_true", help="official layout only (no tactile extension)")
    ap.add_argument("--timestamps", action="store_true", help="also write per-stream timestamps")
    ap.add_argument("--start-index", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = SynthConfig(
        frames=args.frames,
        height=args.height,
        width=args.width,
        cameras=tuple(c for c in args.cameras.split(",") if c),
        sensors=tuple(s for s in args.sensors.split(",") if s),
        points=args.points,
        slip_prob=args.slip_prob,
        tactile=not args.no_tactile,
        timestamps=args.timestamps,
        seed=args.seed,
    )
    paths = generate(args.out, args.episodes, cfg, start=args.start_index)
    print(f"wrote {len(paths)} episodes of {cfg.frames} frames to {args.out}")


if __name__ == "__main__":
    main()
