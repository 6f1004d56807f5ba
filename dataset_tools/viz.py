"""feelworld-viz: look at a FeelWorld dataset, tactile data included (built on rerun).

`lerobot-dataset-viz` shows cameras, state and action, and drops tactile point clouds,
contact and slip. This viewer logs one episode to rerun:

    cameras/<camera>          the RGB frames
    tactile/<sensor>          the point cloud as 3-D points (mm, sensor frame), coloured by each
                              point's displacement from its position in the episode's first frame
    labels/contact, slip      0/1 timelines
    state/<joint>, action/<joint>   one timeline per value

    feelworld-viz --repo-id user/name --root DATASET [--episode 0]       opens the rerun viewer
        [--save episode.rrd]                                              writes a recording instead
        [--png sheet.png [--png-frames 6]]                                a contact sheet, no viewer needed

The contact sheet has one row per chosen frame (cameras, then each sensor's cloud seen from
above, coloured by displacement) and, below, the contact, slip and state timelines with the
chosen frames marked. Its title gives the task and, where the dataset records them
(`meta/feelworld_episodes.jsonl`, e.g. for the twin's demos), the episode's outcome and
perturbation.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from lerobot_feelworld.features import (
    ACTION_KEY,
    STATE_KEY,
    as_points,
    camera_of,
    sensor_of,
    split_keys,
    tactile_points_of,
)
from lerobot_feelworld.goals import episode_records
from lerobot_feelworld.video import video_backend

logger = logging.getLogger(__name__)

DISPLACEMENT_SCALE_MM = 1.5  # displacement shown at full colour


def load_episode(repo_id: str, root: Path, episode: int) -> dict:
    """One episode as arrays: images (K, H, W, 3) uint8, clouds (K, N, 3), labels, state, action;
    its `outcome` and `perturbation` (None where the dataset does not record them)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root, episodes=[episode], video_backend=video_backend())
    if ds.num_frames == 0:
        raise ValueError(
            f"{root}: episode {episode} has no frames (the dataset has {ds.meta.total_episodes})"
        )
    feats = ds.meta.features
    groups = split_keys(list(feats))
    items = [ds[i] for i in range(len(ds))]
    record = next((r for r in episode_records(root) if r.get("episode_index") == episode), {})
    out: dict = {
        "episode": episode,
        "outcome": record.get("outcome"),
        "perturbation": record.get("perturbation"),
        "fps": ds.fps,
        "times": np.array([float(it["timestamp"]) for it in items]),
        "task": items[0].get("task", ""),
        "cameras": {},
        "tactile": {},
        "labels": {},
        "state_names": feats[STATE_KEY].get("names") or [],
    }
    for k in groups["images"]:
        imgs = np.stack([it[k].permute(1, 2, 0).numpy() for it in items])
        out["cameras"][camera_of(k)] = (imgs * 255).round().clip(0, 255).astype(np.uint8)
    for k in groups["tactile"]:
        n = tactile_points_of(feats[k])
        out["tactile"][sensor_of(k)] = np.stack([as_points(it[k].numpy(), n) for it in items])
    for k in groups["labels"]:
        out["labels"][k.rsplit(".", 1)[-1]] = np.array(
            [float(np.asarray(it[k]).reshape(-1)[0]) for it in items]
        )
    out["state"] = np.stack([it[STATE_KEY].numpy() for it in items])
    out["action"] = np.stack([it[ACTION_KEY].numpy() for it in items]) if ACTION_KEY in feats else None
    return out


def displacement(clouds: np.ndarray) -> np.ndarray:
    """(K, N) distance of each point from its position in the first frame, mm."""
    return np.linalg.norm(clouds - clouds[:1], axis=-1)


def displacement_colours(d: np.ndarray) -> np.ndarray:
    """(…, 3) uint8: blue at rest to red at DISPLACEMENT_SCALE_MM and beyond."""
    u = np.clip(d / DISPLACEMENT_SCALE_MM, 0.0, 1.0)[..., None]
    rest, full = np.array([40, 90, 230.0]), np.array([230, 40, 30.0])
    return (rest + u * (full - rest)).astype(np.uint8)


def _names(ep: dict, width: int, prefix: str) -> list[str]:
    names = ep["state_names"] if len(ep["state_names"]) == width else [f"{prefix}_{i}" for i in range(width)]
    return [n.replace(".pos", "") for n in names]


def log_rerun(ep: dict, recording) -> None:
    """Log the episode to a rerun `RecordingStream`."""
    import rerun as rr

    disp = {s: displacement(c) for s, c in ep["tactile"].items()}
    names = _names(ep, ep["state"].shape[1], "q")
    for k, t in enumerate(ep["times"]):
        recording.set_time("frame_index", sequence=k)
        recording.set_time("timestamp", duration=float(t))
        for cam, imgs in ep["cameras"].items():
            recording.log(f"cameras/{cam}", rr.Image(imgs[k]))
        for s, clouds in ep["tactile"].items():
            recording.log(
                f"tactile/{s}", rr.Points3D(clouds[k], colors=displacement_colours(disp[s][k]), radii=0.15)
            )
        for name, v in ep["labels"].items():
            recording.log(f"labels/{name}", rr.Scalars(v[k]))
        for i, name in enumerate(names):
            recording.log(f"state/{name}", rr.Scalars(float(ep["state"][k, i])))
            if ep["action"] is not None:
                recording.log(f"action/{name}", rr.Scalars(float(ep["action"][k, i])))


def sheet_title(ep: dict) -> str:
    """The task, then the episode and, when known, its outcome and perturbation."""
    known = [f"{k} {ep[k]}" for k in ("outcome", "perturbation") if ep.get(k) is not None]
    return f"{ep['task']}\nepisode {ep.get('episode', '?')}" + (": " + ", ".join(known) if known else "")


def contact_sheet(ep: dict, path: Path, frames: int = 6) -> list[int]:
    """Write a PNG of `frames` evenly spaced frames and the label / state timelines; returns them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    K = len(ep["times"])
    chosen = sorted({int(round(x)) for x in np.linspace(0, K - 1, min(frames, K))})
    cams, sensors = list(ep["cameras"]), list(ep["tactile"])
    cols = max(len(cams) + len(sensors), 1)
    fig = plt.figure(figsize=(2.4 * cols, 2.0 * len(chosen) + 3.0))
    grid = fig.add_gridspec(len(chosen) + 2, cols, height_ratios=[1.0] * len(chosen) + [0.8, 0.8])
    disp = {s: displacement(c) for s, c in ep["tactile"].items()}
    for r, k in enumerate(chosen):
        for c, cam in enumerate(cams):
            ax = fig.add_subplot(grid[r, c])
            ax.imshow(ep["cameras"][cam][k])
            ax.set_axis_off()
            ax.set_title(f"{cam} t={ep['times'][k]:.2f}s", fontsize=7)
        for j, s in enumerate(sensors):
            ax = fig.add_subplot(grid[r, len(cams) + j])
            pts = ep["tactile"][s][k]
            ax.scatter(pts[:, 0], pts[:, 1], c=displacement_colours(disp[s][k]) / 255.0, s=4)
            ax.set_aspect("equal")
            ax.set_title(f"{s} max {disp[s][k].max():.2f} mm", fontsize=7)
            ax.tick_params(labelsize=5)
    t = ep["times"]
    ax = fig.add_subplot(grid[len(chosen), :])
    for name, v in ep["labels"].items():
        ax.step(t, v, where="post", label=name)
    ax.set_ylim(-0.1, 1.1)
    ax.set_ylabel("label", fontsize=7)
    ax.legend(fontsize=6, loc="upper right")
    ax2 = fig.add_subplot(grid[len(chosen) + 1, :], sharex=ax)
    for i, name in enumerate(_names(ep, ep["state"].shape[1], "q")):
        ax2.plot(t, ep["state"][:, i], label=name, lw=0.8)
    ax2.set_xlabel("time (s)", fontsize=7)
    ax2.set_ylabel("state", fontsize=7)
    ax2.legend(fontsize=5, ncol=4, loc="upper right")
    for a in (ax, ax2):
        for k in chosen:
            a.axvline(t[k], color="0.6", lw=0.6, ls="--")
        a.tick_params(labelsize=6)
    title = sheet_title(ep)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Title": title})  # the PNG's Title text too
    plt.close(fig)
    return chosen


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="feelworld-viz", description=__doc__.split("\n\n")[0])
    ap.add_argument("--repo-id", required=True)
    ap.add_argument("--root", type=Path, required=True, help="the dataset folder")
    ap.add_argument("--episode", type=int, default=0)
    ap.add_argument(
        "--save", type=Path, default=None, help="write a rerun recording (.rrd) instead of viewing"
    )
    ap.add_argument("--png", type=Path, default=None, help="write a contact sheet PNG (no viewer needed)")
    ap.add_argument("--png-frames", type=int, default=6, help="frames on the contact sheet")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if not (args.root / "meta" / "info.json").is_file():
        raise SystemExit(f"error: {args.root} is not a LeRobot dataset (no meta/info.json)")
    try:
        ep = load_episode(args.repo_id, args.root, args.episode)
    except (ValueError, IndexError, KeyError) as e:
        raise SystemExit(f"error: {e}") from None
    if args.png is not None:
        chosen = contact_sheet(ep, args.png, args.png_frames)
        print(f"wrote {args.png} (frames {chosen})")
    if args.save is not None or args.png is None:
        import rerun as rr

        rec = rr.RecordingStream(f"feelworld_viz/{args.repo_id}/episode_{args.episode}")
        if args.save is not None:
            rec.save(args.save)
        else:
            rec.spawn()
        log_rerun(ep, rec)
        rec.flush()
        if args.save is not None:
            print(f"wrote {args.save} ({len(ep['times'])} frames; open with `rerun {args.save}`)")


if __name__ == "__main__":
    main()
