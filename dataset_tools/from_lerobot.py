"""`feelworld-convert --from-lerobot`: a dataset recorded by stock `lerobot-record` /
`lerobot-rollout` with `--robot.type=imeta_y1` -> the data contract's layout.

Stock LeRobot keeps only a robot's camera tuples and scalar floats and folds every float into
`observation.state`: for the `imeta_y1` robot 7 joints / gripper, then each tactile sensor's
cloud point-major (`tactile.<sensor>.p000.x.pos`, ...), then `contact.pos` and `slip.pos`
(`features.folded_state_names`; 1545 values for two 16 x 16 pads). `lerobot-train
--policy.type=feelworld` needs the contract's keys instead. This rewrites such a dataset, episode by
episode, with LeRobot's own writer through the shared `WriterSession` (safe to rerun: finished
episodes are skipped, an interrupted run resumes, each commit checks every video frame):

- `observation.state` (7,) and `action` (7,) (kept as recorded);
- `observation.tactile.<sensor>` flat (3N,) with its names (or (N, 3) with `--tactile-storage points`);
- `observation.contact`, `observation.slip` float32 (1,), 0.0 / 1.0;
- `observation.images.<camera>` decoded once and encoded again (or stored as images with `--images`);
- any other non-default feature (e.g. `next.success`) copied as it is;
- `meta/feelworld_episodes.jsonl`, one record per episode, as `feelworld-convert` writes it.

    feelworld-convert --from-lerobot SRC_ROOT --repo-id USER/NAME --root OUT [--src-repo-id ID]
        [--tactile-storage flat|points] [--vcodec libsvtav1] [--images] [--origin real|twin]
        [--overwrite] [--commit-every 10]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_feelworld import features as F
from lerobot_feelworld import folded
from lerobot_feelworld.folded import FoldedLayout
from lerobot_feelworld.video import decode_episode, video_backend

from .conversion import CONVERSION_ERRORS, ConversionReport, episode_meta, quiet_video_encoder, verify
from .episode import LabelStats, label_totals
from .errors import RawDataError
from .imeta_layout import ORIGINS
from .journal import WriterSession
from .video_check import check_episode_videos

logger = logging.getLogger(__name__)

TOOL = "feelworld-convert --from-lerobot"
INFO = "meta/info.json"
# LeRobot's own per-frame columns (lerobot.utils.constants.DEFAULT_FEATURES): written by the writer.
DEFAULT_KEYS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def parse_folded_state(names: list[str], source: str | Path) -> FoldedLayout:
    """The layout of a folded state from its per-value names (`folded.parse_folded_state`), in
    any order; `RawDataError` naming `source` and the field where a name is missing or unknown."""
    try:
        return folded.parse_folded_state(names)
    except folded.FoldedStateError as e:
        raise RawDataError(source, e.field, e.expected, e.found) from None


@dataclass
class FromLeRobotConfig:
    src_root: Path
    repo_id: str
    root: Path
    src_repo_id: str | None = None  # LeRobot wants an id; any works for a local folder
    tactile_storage: str = F.DEFAULT_TACTILE_STORAGE
    use_videos: bool = True
    vcodec: str = "libsvtav1"
    origin: str = "real"  # what recorded it: "real" (the sdk backend) or "twin" (the sim backend)
    overwrite: bool = False
    commit_every: int = 10
    commit_seconds: float = 60.0
    verify: bool = True
    verbose: bool = False

    def __post_init__(self):
        self.src_root, self.root = Path(self.src_root), Path(self.root)
        if self.tactile_storage not in F.TACTILE_STORAGES:
            raise ValueError(
                f"tactile_storage must be one of {F.TACTILE_STORAGES}, got '{self.tactile_storage}'"
            )
        if self.origin not in ORIGINS:
            raise ValueError(f"origin must be one of {ORIGINS}, got '{self.origin}'")

    def settings(self) -> dict:
        """What must not change between a run and its resumption."""
        return {
            "repo_id": self.repo_id,
            "from_lerobot": str(self.src_root.absolute()),
            "tactile_storage": self.tactile_storage,
            "use_videos": self.use_videos,
        }


@dataclass
class Source:
    """The source dataset, opened: its features, layout and per-episode rows."""

    root: Path
    ds: object  # LeRobotDataset
    layout: FoldedLayout
    cameras: dict[str, tuple[int, int]]  # camera -> (H, W)
    extra: dict[str, dict]  # other features, copied as they are
    tasks: dict[int, str]
    episodes: list[dict] = field(default_factory=list)  # LeRobot's episode metadata rows


def open_source(cfg: FromLeRobotConfig) -> Source:
    info_path = cfg.src_root / INFO
    if not info_path.is_file():
        raise FileNotFoundError(f"--from-lerobot {cfg.src_root}: expected a LeRobot dataset, found no {INFO}")
    feats = json.loads(info_path.read_text()).get("features", {})
    tactile_keys = [k for k in feats if F.is_tactile_key(k)]
    if tactile_keys:
        raise RawDataError(
            info_path,
            f"features['{tactile_keys[0]}']",
            "a folded dataset (tactile data inside observation.state, as stock lerobot-record writes it)",
            "the data contract's tactile keys already: train on it as it is",
        )
    if F.STATE_KEY not in feats or F.ACTION_KEY not in feats:
        raise RawDataError(info_path, "features", f"'{F.STATE_KEY}' and '{F.ACTION_KEY}'", f"{sorted(feats)}")
    layout = parse_folded_state(feats[F.STATE_KEY].get("names"), info_path)
    action = feats[F.ACTION_KEY]
    if list(action["shape"]) != [F.ACTION_DIM]:
        raise RawDataError(
            info_path, f"features['{F.ACTION_KEY}'].shape", f"[{F.ACTION_DIM}]", f"{action['shape']}"
        )
    cameras, extra = {}, {}
    for k, ft in feats.items():
        if k in DEFAULT_KEYS or k in (F.STATE_KEY, F.ACTION_KEY):
            continue
        if ft["dtype"] in ("video", "image"):
            if not k.startswith(F.IMAGE_PREFIX) or list(ft["shape"][2:]) != [3]:
                raise RawDataError(
                    info_path,
                    f"features['{k}']",
                    f"an RGB camera '{F.IMAGE_PREFIX}<camera>' (H, W, 3)",
                    f"{ft['dtype']} {ft['shape']}",
                )
            cameras[F.camera_of(k)] = (int(ft["shape"][0]), int(ft["shape"][1]))
        elif ft["dtype"] == "string":
            raise RawDataError(info_path, f"features['{k}']", "numeric or bool features", "a string feature")
        else:
            extra[k] = {"dtype": ft["dtype"], "shape": tuple(ft["shape"]), "names": ft.get("names")}
    if not cameras:
        raise RawDataError(info_path, "features", f"at least one '{F.IMAGE_PREFIX}<camera>'", "none")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo = cfg.src_repo_id or f"local/{cfg.src_root.name}"
    ds = LeRobotDataset(repo, root=cfg.src_root, video_backend=video_backend())
    tasks = {int(row["task_index"]): str(task) for task, row in ds.meta.tasks.iterrows()}
    episodes = [dict(ds.meta.episodes[i]) for i in range(ds.meta.total_episodes)]
    return Source(cfg.src_root, ds, layout, cameras, extra, tasks, episodes)


def _rows(src: Source, ep: dict) -> dict[str, np.ndarray]:
    """The episode's table columns (numpy, frame-major)."""
    sub = src.ds.hf_dataset.select(range(ep["dataset_from_index"], ep["dataset_to_index"]))
    keys = [F.STATE_KEY, F.ACTION_KEY, "timestamp", "task_index", *src.extra]
    return {k: np.stack([np.asarray(v) for v in sub[k]]) for k in keys}


def episode_identity(src: Source, ep: dict, rows: dict[str, np.ndarray]) -> str:
    """Identity of a source episode: its length and a SHA-256 of its state and action."""
    h = hashlib.sha256(rows[F.STATE_KEY].tobytes())
    h.update(rows[F.ACTION_KEY].tobytes())
    return f"{ep['length']}:{h.hexdigest()[:32]}"


def _flags(values: np.ndarray, source: str, name: str, ep: int) -> np.ndarray:
    bad = np.flatnonzero(~np.isin(values, (0.0, 1.0)))
    if bad.size:
        raise RawDataError(
            source,
            f"{F.STATE_KEY}['{name}']",
            "0.0 / 1.0 flags",
            f"{values[bad[0]]!r} at episode {ep}, frame {int(bad[0])}",
        )
    return values.astype(np.float32)


def _images(src: Source, ep: dict, key: str, rows: dict) -> Iterator[np.ndarray]:
    """(H, W, 3) uint8 frames of one camera for one episode, in order."""
    ft = src.ds.meta.features[key]
    if ft["dtype"] == "video":
        path = src.root / src.ds.meta.get_video_file_path(ep["episode_index"], key)
        yield from decode_episode(
            path, ep[f"videos/{key}/from_timestamp"], rows["timestamp"].reshape(-1), src.ds.meta.fps
        )
        return
    for i in range(ep["dataset_from_index"], ep["dataset_to_index"]):
        chw = np.asarray(src.ds.hf_dataset[i][key])  # float (3, H, W) in [0, 1]
        yield np.round(np.moveaxis(chw, 0, -1) * 255).astype(np.uint8)


def episode_frames(src: Source, ep: dict, rows: dict, flat: bool) -> Iterator[dict]:
    """Frames of one source episode in the data contract's keys, for `add_frame`."""
    lay, state = src.layout, rows[F.STATE_KEY]
    name = str(src.root / INFO)
    contact = _flags(state[:, lay.contact], name, F.FOLDED_CONTACT_NAME, ep["episode_index"])
    slip = _flags(state[:, lay.slip], name, F.FOLDED_SLIP_NAME, ep["episode_index"])
    cams = {c: _images(src, ep, F.image_key(c), rows) for c in src.cameras}
    for k in range(len(state)):
        frame = {F.image_key(c): next(it) for c, it in cams.items()}
        frame[F.STATE_KEY] = state[k, lay.joints].astype(np.float32)
        frame[F.ACTION_KEY] = rows[F.ACTION_KEY][k].astype(np.float32)
        for s, idx in lay.tactile.items():
            cloud = state[k, idx].astype(np.float32)
            frame[F.tactile_key(s)] = cloud if flat else cloud.reshape(-1, 3)
        frame[F.CONTACT_KEY] = contact[k : k + 1]
        frame[F.SLIP_KEY] = slip[k : k + 1]
        for key, ft in src.extra.items():
            frame[key] = np.asarray(rows[key][k], dtype=ft["dtype"]).reshape(ft["shape"])
        frame["task"] = src.tasks[int(np.asarray(rows["task_index"][k]).reshape(-1)[0])]
        yield frame


def output_features(src: Source, cfg: FromLeRobotConfig) -> dict:
    feats = F.build_features(
        src.cameras, src.layout.points, use_videos=cfg.use_videos, tactile_storage=cfg.tactile_storage
    )
    return {**feats, **{k: dict(ft) for k, ft in src.extra.items()}}


def _record(src: Source, ep: dict, rows: dict, index: int, origin: str) -> dict:
    lay, state = src.layout, rows[F.STATE_KEY]
    n = len(state)
    labels = LabelStats(n, int((state[:, lay.contact] > 0.5).sum()), int((state[:, lay.slip] > 0.5).sum()))
    tasks = [src.tasks[int(t)] for t in np.unique(rows["task_index"])]
    return {
        "name": f"episode_{ep['episode_index']:06d}",
        "source": f"{src.root}#episode_{ep['episode_index']}",
        "episode_index": index,
        "source_episode": int(ep["episode_index"]),
        "task": tasks[0] if len(tasks) == 1 else tasks,
        "frames": n,
        "raw_frames": n,
        "labels_raw": labels.as_dict(),
        "labels_out": labels.as_dict(),
        "time_gaps": {},
        "origin": origin,
    }


def convert_from_lerobot(cfg: FromLeRobotConfig) -> ConversionReport:
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    t0 = time.perf_counter()
    src = open_source(cfg)
    feats = output_features(src, cfg)
    report = ConversionReport(root=str(cfg.root))
    rows = {ep["episode_index"]: _rows(src, ep) for ep in src.episodes}
    sources = {f"episode_{i:06d}": episode_identity(src, ep, rows[i]) for i, ep in enumerate(src.episodes)}
    kw = dict(video_backend=video_backend(), rgb_encoder=RGBEncoderConfig(vcodec=cfg.vcodec))
    session = WriterSession(
        cfg.root,
        tool=TOOL,
        settings=cfg.settings(),
        create=lambda features: LeRobotDataset.create(
            cfg.repo_id,
            src.ds.meta.fps,
            features,
            root=cfg.root,
            robot_type=src.ds.meta.robot_type,
            use_videos=cfg.use_videos,
            **kw,
        ),
        resume=lambda: LeRobotDataset.resume(cfg.repo_id, root=cfg.root, **kw),
        sources=sources,
        overwrite=cfg.overwrite,
        commit_every=cfg.commit_every,
        commit_seconds=cfg.commit_seconds,
        episode_records=episode_meta,
        check_episodes=check_episode_videos if cfg.verify else None,
    )
    flat = cfg.tactile_storage == "flat"
    with quiet_video_encoder(cfg.verbose):
        with session:
            done = session.done
            for ep in src.episodes:
                name = f"episode_{ep['episode_index']:06d}"
                if name in done:
                    report.already_done += 1
                    continue
                r = rows[ep["episode_index"]]
                rec = _record(src, ep, r, session.next_index, cfg.origin)
                session.add_episode(episode_frames(src, ep, r, flat), rec, features=feats)
                report.converted.append(rec)
                report.raw_frames_converted += rec["frames"]
        report.seconds = time.perf_counter() - t0
    journal = session.journal
    report.episodes = len(journal.episodes)
    report.frames = sum(e["frames"] for e in journal.episodes)
    report.labels_raw = label_totals(journal.episodes, "labels_raw")
    report.labels_out = label_totals(journal.episodes, "labels_out")
    if cfg.verify:
        report.verification = verify(cfg.repo_id, cfg.root, journal)
    return report


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="feelworld-convert --from-lerobot", description=__doc__.split("\n\n")[0].replace("`", "")
    )
    ap.add_argument(
        "--from-lerobot", dest="src_root", type=Path, required=True, help="the stock dataset's folder"
    )
    ap.add_argument("--repo-id", required=True, help="id of the new dataset, e.g. user/imeta_y1_grasp")
    ap.add_argument("--root", type=Path, required=True, help="output folder (created; rerun to resume)")
    ap.add_argument(
        "--src-repo-id", default=None, help="id of the source dataset (default: local/<folder name>)"
    )
    ap.add_argument("--tactile-storage", choices=F.TACTILE_STORAGES, default=F.DEFAULT_TACTILE_STORAGE)
    ap.add_argument("--images", action="store_true", help="store cameras as PNG images instead of video")
    ap.add_argument("--vcodec", default="libsvtav1", help="video codec of the new dataset")
    ap.add_argument(
        "--origin", choices=ORIGINS, default="real", help="real (sdk backend) or twin (sim backend)"
    )
    ap.add_argument("--overwrite", action="store_true", help="discard an existing conversion at --root")
    ap.add_argument("--commit-every", type=int, default=10)
    ap.add_argument("--verbose", action="store_true", help="show the video encoder's own log")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    try:
        cfg = FromLeRobotConfig(
            src_root=args.src_root,
            repo_id=args.repo_id,
            root=args.root,
            src_repo_id=args.src_repo_id,
            tactile_storage=args.tactile_storage,
            use_videos=not args.images,
            vcodec=args.vcodec,
            origin=args.origin,
            overwrite=args.overwrite,
            commit_every=args.commit_every,
            verbose=args.verbose,
        )
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        report = convert_from_lerobot(cfg)
    except CONVERSION_ERRORS as e:
        raise SystemExit(f"error: {e}") from None
    print(report.summary())


if __name__ == "__main__":
    main()
