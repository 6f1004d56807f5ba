"""Dataset card and Hub upload through LeRobot's own `LeRobotDataset.push_to_hub`.

The card describes what the dataset holds: visuo-tactile or vision-only, one arm or two, and
where the data comes from (a real robot, the MuJoCo twin, or synthetic scenes), as recorded
per episode by the converter. Tags follow the same facts.
"""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path

from lerobot_feelworld.features import (
    ACTION_KEY,
    CONTACT_KEY,
    SLIP_KEY,
    STATE_KEY,
    TWO_ARM_STATE_DIM,
    is_flat_tactile,
    split_keys,
    tactile_points_of,
)
from lerobot_feelworld.goals import EPISODES_FILE, episode_records
from lerobot_feelworld.video import video_backend

from .episode import label_totals
from .journal import Journal

logger = logging.getLogger(__name__)

# Only the dataset itself goes up: not the converter's journal (`.feelworld_convert/`).
UPLOAD_PATTERNS = ["meta/", "data/", "videos/"]
BASE_TAGS = ["feelworld", "imeta-y1"]
TACTILE_TAGS = ["tactile", "visuo-tactile", "point-cloud"]
ORIGIN_TEXT = {
    "real": "recorded on a real Imeta-Y1 robot",
    "twin": "simulated with the MuJoCo twin of the Imeta-Y1 (not recorded on a robot)",
    "synthetic": "synthetic: procedural scenes from `feelworld-synth` (not robot data; for testing the tools)",
}
ORIGIN_TAGS = {"real": [], "twin": ["simulation"], "synthetic": ["synthetic"]}

_ONE_ARM = "joints 1-6 (rad) + gripper opening (mm), Imeta-Y1 follower arm"
_TWO_ARMS = "right arm's joints 1-6 (rad) + gripper (mm), then the left arm's, two Imeta-Y1 follower arms"
_MEANING = {
    CONTACT_KEY: "1.0 when the tactile sensor API reports contact (any sensor), at the frame time",
    SLIP_KEY: "1.0 when the sensor API reported slip (any sensor) within the frame's window [t, t + 1/fps)",
}


def origins(root: Path) -> Counter:
    """Episodes per origin ("real", "twin", "synthetic"), from the converter's journal."""
    journal = Journal.load(root)
    if journal is None:
        return Counter()
    return Counter(e.get("origin", "real") for e in journal.episodes)


def card_tags(features: dict, origin_counts: Counter) -> list[str]:
    tags = list(BASE_TAGS)
    if split_keys(list(features))["tactile"]:
        tags += TACTILE_TAGS
    if features.get(STATE_KEY, {}).get("shape", [0])[0] == TWO_ARM_STATE_DIM:
        tags.append("bimanual")
    for origin in sorted(origin_counts):
        tags += [t for t in ORIGIN_TAGS.get(origin, []) if t not in tags]
    return tags


def _feature_rows(features: dict) -> list[str]:
    groups = split_keys(list(features))
    two_arms = tuple(features[STATE_KEY]["shape"])[0] == TWO_ARM_STATE_DIM
    rows = ["| key | dtype | shape | meaning |", "| --- | --- | --- | --- |"]
    for k in groups["images"]:
        rows.append(f"| `{k}` | {features[k]['dtype']} | {tuple(features[k]['shape'])} | RGB camera, uint8 |")
    state = _TWO_ARMS if two_arms else _ONE_ARM
    rows.append(f"| `{STATE_KEY}` | float32 | {tuple(features[STATE_KEY]['shape'])} | {state} |")
    rows.append(
        f"| `{ACTION_KEY}` | float32 | {tuple(features[ACTION_KEY]['shape'])} | "
        "command of the leader arm(s), same layout as the state |"
    )
    for k in groups["tactile"]:
        n = tactile_points_of(features[k])
        form = (
            f" (stored flat as x0, y0, z0, x1, ...: reshape to ({n}, 3))"
            if is_flat_tactile(features[k])
            else ""
        )
        rows.append(
            f"| `{k}` | float32 | {tuple(features[k]['shape'])} | tactile point cloud of {n} points, mm, sensor "
            f"frame (x, y on the pad, z along its outward normal; indentation is negative z){form} |"
        )
    for k in groups["labels"]:
        rows.append(f"| `{k}` | float32 | (1,) | {_MEANING[k]} |")
    return rows


def _origin_lines(counts: Counter) -> list[str]:
    if not counts:
        return ["- Origin: not recorded (the dataset was not written by `feelworld-convert`)"]
    if len(counts) == 1:
        (origin,) = counts
        return [f"- Origin: {ORIGIN_TEXT.get(origin, origin)}"]
    parts = ", ".join(f"{n} {ORIGIN_TEXT.get(o, o)}" for o, n in sorted(counts.items()))
    return [f"- Origin (episodes): {parts}"]


def _outcome_lines(root: Path) -> list[str]:
    """Outcome counts, where the recordings said what happened (the twin's demos)."""
    outcomes = Counter(r["outcome"] for r in episode_records(root) if r.get("outcome") is not None)
    if not outcomes:
        return []
    parts = ", ".join(f"{o} {n}" for o, n in sorted(outcomes.items()))
    return [
        f"- Outcomes (episodes): {parts}; per episode (source file, outcome, perturbation, seed) in "
        f"`{EPISODES_FILE}`"
    ]


def card_description(root: Path) -> str:
    """Markdown for the card: what the dataset holds, its origin, features, tactile extension, labels."""
    from lerobot.datasets.io_utils import load_info

    info = load_info(Path(root))
    journal = Journal.load(root)
    feats = info.features
    tactile = bool(split_keys(list(feats))["tactile"])
    two_arms = tuple(feats[STATE_KEY]["shape"])[0] == TWO_ARM_STATE_DIM
    counts = origins(root)
    arm = "two Imeta-Y1 arms (bimanual)" if two_arms else "an Imeta-Y1 arm"
    if tactile:
        what = (
            f"Visuo-tactile demonstrations of {arm} (IMETA Robotics; 6 joints + gripper per arm) with DM "
            "(Daimon) tactile sensors"
        )
    else:
        what = f"Camera and joint demonstrations of {arm} (IMETA Robotics; 6 joints + gripper per arm), without tactile data"
    lines = [
        f"{what}, converted by `feelworld-convert` (lerobot-feelworld) from 30 Hz HDF5 recordings to {info.fps} fps.",
        "",
        *_origin_lines(counts),
        *_outcome_lines(Path(root)),
        f"- Robot: Imeta-Y1 (`robot_type={info.robot_type}`)",
        f"- Episodes: {info.total_episodes}, frames: {info.total_frames}, fps: {info.fps}",
        "",
        "### Features",
        "",
        *_feature_rows(feats),
    ]
    if tactile:
        lines += [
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
        if any(is_flat_tactile(feats[k]) for k in split_keys(list(feats))["tactile"]):
            lines += [
                "",
                "Point clouds are stored flat, (3N,), so that LeRobot's `lerobot-edit-dataset` can edit the "
                "dataset. Read one back as (N, 3) with "
                "`lerobot_feelworld.features.as_points(item[key], N)` (or `item[key].reshape(-1, 3)`).",
            ]
    if journal is not None and tactile:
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
    return "\n".join(lines)


def push_dataset(
    root: Path,
    repo_id: str,
    *,
    private: bool = False,
    branch: str | None = None,
    license: str | None = "apache-2.0",
    paper_url: str | None = None,
    citation: str | None = None,
) -> None:
    """Upload with LeRobot's `push_to_hub`; `license`, `paper_url` and `citation` go on the card."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root, video_backend=video_backend())
    card = {}
    if paper_url:
        card["paper"] = paper_url
    if citation:
        card["citation_bibtex"] = citation
    ds.push_to_hub(
        branch=branch,
        tags=card_tags(ds.meta.features, origins(root)),
        license=license,
        private=private,
        allow_patterns=UPLOAD_PATTERNS,
        dataset_description=card_description(root),
        **card,
    )
