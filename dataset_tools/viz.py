"""feelworld-viz: look at a FeelWorld dataset, tactile data included (built on rerun).

`lerobot-dataset-viz` shows cameras, state and action, and drops tactile point clouds,
contact and slip. This viewer logs one episode to rerun:

    cameras/<camera>          the RGB frames
    tactile/<sensor>          the point cloud as 3-D points (mm, sensor frame), coloured by each
                              point's displacement from the undeformed pad, |z| (z = 0 at rest)
    labels/contact, slip      0/1 timelines
    state/<joint>, action/<joint>   one timeline per value

    feelworld-viz --repo-id user/name --root DATASET [--episode 0]       opens the rerun viewer
        [--save episode.rrd]                                              writes a recording instead
        [--png sheet.png [--png-frames 6]]                                a contact sheet, no viewer needed

The contact sheet has one row per chosen frame (cameras, then each sensor's cloud seen from
above, coloured by its displacement from the undeformed pad, with a colour bar in mm) and,
below, the contact and slip timelines, the joints (rad) and the gripper opening (mm) on their own
axes, the chosen frames marked. Its title gives the task and the episode's outcome (and
perturbation) where the dataset records them (`meta/feelworld_episodes.jsonl`, e.g. for the
twin's demos), else says the outcome is not recorded. Reading and logging show a progress bar
(`--no-progress` hides it).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
from tqdm import tqdm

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
DISPLACEMENT_LABEL = "displacement from the undeformed pad |z| (mm)"
REST_RGB, FULL_RGB = np.array([40, 90, 230.0]), np.array([230, 40, 30.0])


def episode_count(root: Path) -> int:
    """The dataset's number of episodes, from `meta/info.json`."""
    import json

    return int(json.loads((Path(root) / "meta" / "info.json").read_text())["total_episodes"])


def check_episode(root: Path, episode: int) -> None:
    """Refuse an episode index the dataset does not have, naming the valid range."""
    n = episode_count(root)
    if not 0 <= episode < n:
        valid = f"0..{n - 1}" if n else "none: the dataset has no episodes"
        raise ValueError(
            f"{root}: --episode {episode}: expected an episode index in {valid} "
            f"(the dataset has {n} episode{'' if n == 1 else 's'})"
        )


def load_episode(repo_id: str, root: Path, episode: int, progress: bool = False) -> dict:
    """One episode as arrays: images (K, H, W, 3) uint8, clouds (K, N, 3), labels, state, action;
    its `outcome` and `perturbation` (None where the dataset does not record them)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    check_episode(root, episode)
    ds = LeRobotDataset(repo_id, root=root, episodes=[episode], video_backend=video_backend())
    if ds.num_frames == 0:
        raise ValueError(
            f"{root}: episode {episode} has no frames (the dataset has {ds.meta.total_episodes})"
        )
    feats = ds.meta.features
    groups = split_keys(list(feats))
    items = [ds[i] for i in tqdm(range(len(ds)), desc=f"read episode {episode}", disable=not progress)]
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
    """(..., N) distance of each point from the undeformed pad, |z| in mm.

    The pad frame puts the undeformed gel at z = 0 (CARD.md), so this is the indentation (or
    bulge) of each point whatever the episode's first frame held: a pad already pressed at the
    first frame shows its contact, not zero."""
    return np.abs(np.asarray(clouds)[..., 2])


def displacement_colours(d: np.ndarray) -> np.ndarray:
    """(…, 3) uint8: blue at rest to red at DISPLACEMENT_SCALE_MM and beyond."""
    u = np.clip(d / DISPLACEMENT_SCALE_MM, 0.0, 1.0)[..., None]
    return (REST_RGB + u * (FULL_RGB - REST_RGB)).astype(np.uint8)


def displacement_colormap():
    """The colours of `displacement_colours` as a matplotlib colormap, for the colour bar."""
    from matplotlib.colors import LinearSegmentedColormap

    return LinearSegmentedColormap.from_list("feelworld_displacement", [REST_RGB / 255, FULL_RGB / 255])


def gripper_columns(names: list[str], width: int) -> list[int]:
    """Columns of the state holding a gripper opening (mm): by name, else the layout's last of
    each arm's seven (features.joint_names)."""
    by_name = [i for i, n in enumerate(names) if "gripper" in n]
    return by_name or [i for i in range(width) if i % 7 == 6]


def _names(ep: dict, width: int, prefix: str) -> list[str]:
    names = ep["state_names"] if len(ep["state_names"]) == width else [f"{prefix}_{i}" for i in range(width)]
    return [n.replace(".pos", "") for n in names]


def log_rerun(ep: dict, recording, progress: bool = False) -> None:
    """Log the episode to a rerun `RecordingStream`."""
    import rerun as rr

    disp = {s: displacement(c) for s, c in ep["tactile"].items()}
    names = _names(ep, ep["state"].shape[1], "q")
    for k, t in enumerate(tqdm(ep["times"], desc="log to rerun", disable=not progress)):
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
    """The task, then the episode, its outcome ("not recorded" where the dataset does not say)
    and, when known, its perturbation."""
    outcome = ep.get("outcome")
    known = [f"outcome {outcome}" if outcome is not None else "outcome not recorded"]
    if ep.get("perturbation") is not None:
        known.append(f"perturbation {ep['perturbation']}")
    return f"{ep['task']}\nepisode {ep.get('episode', '?')}: " + ", ".join(known)


def contact_sheet(ep: dict, path: Path, frames: int = 6) -> list[int]:
    """Write a PNG of `frames` evenly spaced frames and the label / state timelines; returns them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    K = len(ep["times"])
    chosen = sorted({int(round(x)) for x in np.linspace(0, K - 1, min(frames, K))})
    cams, sensors = list(ep["cameras"]), list(ep["tactile"])
    cols = max(len(cams) + len(sensors), 1)
    fig = plt.figure(figsize=(2.4 * cols + 0.8, 2.0 * len(chosen) + 4.0))
    grid = fig.add_gridspec(len(chosen) + 3, cols, height_ratios=[1.0] * len(chosen) + [0.8, 0.8, 0.6])
    tactile_axes = []
    disp = {s: displacement(c) for s, c in ep["tactile"].items()}
    cmap = displacement_colormap()
    for r, k in enumerate(chosen):
        for c, cam in enumerate(cams):
            ax = fig.add_subplot(grid[r, c])
            ax.imshow(ep["cameras"][cam][k])
            ax.set_axis_off()
            ax.set_title(f"{cam} t={ep['times'][k]:.2f}s", fontsize=7)
        for j, s in enumerate(sensors):
            ax = fig.add_subplot(grid[r, len(cams) + j])
            pts = ep["tactile"][s][k]
            ax.scatter(
                pts[:, 0], pts[:, 1], c=disp[s][k], cmap=cmap, vmin=0.0, vmax=DISPLACEMENT_SCALE_MM, s=4
            )
            ax.set_aspect("equal")
            tactile_axes.append(ax)
            ax.set_title(f"{s} max {disp[s][k].max():.2f} mm", fontsize=7)
            ax.tick_params(labelsize=5)
    t = ep["times"]
    ax = fig.add_subplot(grid[len(chosen), :])
    for name, v in ep["labels"].items():
        ax.step(t, v, where="post", label=name)
    ax.set_ylim(-0.1, 1.1)
    ax.set_ylabel("label", fontsize=7)
    ax.legend(fontsize=6, loc="upper right")
    # Joints (rad) and gripper openings (mm) on their own axes: their scales differ by ~100x.
    names = _names(ep, ep["state"].shape[1], "q")
    grip = gripper_columns(names, len(names))
    ax2 = fig.add_subplot(grid[len(chosen) + 1, :], sharex=ax)
    for i, name in enumerate(names):
        if i not in grip:
            ax2.plot(t, ep["state"][:, i], label=name, lw=0.8)
    ax2.set_ylabel("joints (rad)", fontsize=7)
    ax2.legend(fontsize=5, ncol=6, loc="upper right")
    ax3 = fig.add_subplot(grid[len(chosen) + 2, :], sharex=ax)
    for i in grip:
        ax3.plot(t, ep["state"][:, i], label=names[i], lw=0.8)
    ax3.set_ylabel("gripper (mm)", fontsize=7)
    ax3.set_xlabel("time (s)", fontsize=7)
    if grip:
        ax3.legend(fontsize=5, loc="upper right")
    for a in (ax, ax2, ax3):
        for k in chosen:
            a.axvline(t[k], color="0.6", lw=0.6, ls="--")
        a.tick_params(labelsize=6)
    title = sheet_title(ep)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    if tactile_axes:  # its own axis right of the clouds' rows (tight_layout does not place bars)
        from matplotlib.cm import ScalarMappable
        from matplotlib.colors import Normalize

        fig.subplots_adjust(right=0.88)
        boxes = [a.get_position() for a in tactile_axes]
        bottom, top = min(b.y0 for b in boxes), max(b.y1 for b in boxes)
        cax = fig.add_axes((0.91, bottom, 0.015, top - bottom))
        bar = fig.colorbar(ScalarMappable(Normalize(0.0, DISPLACEMENT_SCALE_MM), cmap), cax=cax, extend="max")
        bar.set_label(DISPLACEMENT_LABEL, fontsize=7)
        bar.ax.tick_params(labelsize=6)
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
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if not (args.root / "meta" / "info.json").is_file():
        raise SystemExit(f"error: {args.root} is not a LeRobot dataset (no meta/info.json)")
    try:
        ep = load_episode(args.repo_id, args.root, args.episode, progress=not args.no_progress)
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
        log_rerun(ep, rec, progress=not args.no_progress)
        rec.flush()
        if args.save is not None:
            print(f"wrote {args.save} ({len(ep['times'])} frames; open with `rerun {args.save}`)")


if __name__ == "__main__":
    main()
