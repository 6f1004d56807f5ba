"""Dataset card and Hub upload through LeRobot's own `LeRobotDataset.push_to_hub`."""

from __future__ import annotations

import logging
from pathlib import Path

from lerobot_feelworld.features import (
    ACTION_KEY,
    CONTACT_KEY,
    SLIP_KEY,
    STATE_KEY,
    split_keys,
)
from lerobot_feelworld.video import video_backend

from .episode import label_totals
from .journal import Journal

logger = logging.getLogger(__name__)

# Only the dataset itself goes up: not the converter's journal (`.feelworld_convert/`).
UPLOAD_PATTERNS = ["meta/", "data/", "videos/"]
CARD_TAGS = ["feelworld", "tactile", "visuo-tactile", "imeta-y1", "point-cloud"]

_MEANING = {
    STATE_KEY: "joints 1-6 (rad) + gripper opening (mm), Imeta-Y1 follower arm",
    ACTION_KEY: "7-D command (leader arm), same layout as the state",
    CONTACT_KEY: "1.0 when the tactile sensor API reports contact (any sensor), at the frame time",
    SLIP_KEY: "1.0 when the sensor API reported slip (any sensor) within the frame's window [t, t + 1/fps)",
}


def _feature_rows(features: dict) -> list[str]:
    groups = split_keys(list(features))
    rows = ["| key | dtype | shape | meaning |", "| --- | --- | --- | --- |"]
    for k in groups["images"]:
        rows.append(f"| `{k}` | {features[k]['dtype']} | {tuple(features[k]['shape'])} | RGB camera, uint8 |")
    for k in (STATE_KEY, ACTION_KEY):
        rows.append(f"| `{k}` | float32 | {tuple(features[k]['shape'])} | {_MEANING[k]} |")
    for k in groups["tactile"]:
        rows.append(
            f"| `{k}` | float32 | {tuple(features[k]['shape'])} | tactile point cloud, mm, sensor frame "
            "(x, y on the pad, z along its outward normal; indentation is negative z) |"
        )
    for k in groups["labels"]:
        rows.append(f"| `{k}` | float32 | (1,) | {_MEANING[k]} |")
    return rows


def card_description(root: Path) -> str:
    """Markdown for the card: source robot, features, tactile extension, label statistics."""
    from lerobot.datasets.io_utils import load_info

    info = load_info(Path(root))
    journal = Journal.load(root)
    lines = [
        "Visuo-tactile demonstrations recorded on an **Imeta-Y1** arm (IMETA Robotics; 6 joints + "
        "gripper) with DM (Daimon) tactile sensors, converted by `feelworld-convert` (lerobot-feelworld) "
        f"from the robot's 30 Hz HDF5 recordings to {info.fps} fps.",
        "",
        f"- Source robot: Imeta-Y1 (`robot_type={info.robot_type}`)",
        f"- Episodes: {info.total_episodes}, frames: {info.total_frames}, fps: {info.fps}",
        "",
        "### Features",
        "",
        *_feature_rows(info.features),
        "",
        "### Tactile extension",
        "",
        "The official Imeta-Y1 recorder stores no tactile data. These recordings used the FeelWorld "
        "tactile extension of its HDF5 files: per sensor `/observation/tactile/<sensor>/points` "
        "(T, N, 3) in mm, `contact` and `slip` flags from the sensor API, optional per-stream "
        "`/timestamps/...`. Downsampling: images, state, point clouds and contact at the kept frame; "
        "slip is *any slip within the window* so that rare slip events survive; the action is the "
        "last command in the window.",
    ]
    if journal is not None and CONTACT_KEY in info.features:
        r, o = label_totals(journal.episodes, "labels_raw"), label_totals(journal.episodes, "labels_out")
        s = journal.state["settings"]
        lines += [
            "",
            "### Label statistics",
            "",
            "| | frames | contact share | slip share | slip frames |",
            "| --- | --- | --- | --- | --- |",
            f"| raw (30 Hz) | {r['frames']} | {r['contact_share']:.4f} | {r['slip_share']:.4f} | {r['slip_frames']} |",
            f"| dataset ({info.fps} fps) | {o['frames']} | {o['contact_share']:.4f} | {o['slip_share']:.4f} | {o['slip_frames']} |",
            "",
            f"Action downsampling: `{s['action_mode']}`.",
        ]
    elif CONTACT_KEY not in info.features:
        lines += ["", "This is a vision-only conversion: the recordings had no tactile data."]
    return "\n".join(lines)


def push_dataset(root: Path, repo_id: str, *, private: bool = False, branch: str | None = None) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root, video_backend=video_backend())
    ds.push_to_hub(
        branch=branch,
        tags=CARD_TAGS,
        private=private,
        allow_patterns=UPLOAD_PATTERNS,
        dataset_description=card_description(root),
    )
