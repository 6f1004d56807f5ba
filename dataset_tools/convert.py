"""feelworld-convert: raw Imeta-Y1 recordings -> a LeRobot dataset (v3.0, or the v2.1 layout).

A thin driver over the pieces: the reader (`raw.py`, `imeta_hdf5.py`) gives raw episodes,
`episode.prepare_episode` turns each into frames at the output rate (all validation happens
there, before any write), LeRobot's own writer stores them, `journal.Journal` commits the work
so a rerun skips finished episodes and an interrupted run leaves nothing half-written, and
`verify` reopens the result with `LeRobotDataset` at the end.

    feelworld-convert --raw-dir RAW --repo-id user/name --root OUT [--fps 6] [--cameras a,b]
        [--vision-only] [--skip-bad] [--workers N] [--vcodec h264] [--resize 240x320]
        [--format v3.0|v2.1] [--push-to-hub] [--verbose]

`feelworld-convert --from-lerobot SRC_ROOT --repo-id user/name --root OUT` rewrites a dataset
recorded by stock `lerobot-record` / `lerobot-rollout` with `--robot.type=imeta_y1` (tactile data
folded into `observation.state`) into the same layout (`from_lerobot.py`).

Before each commit every video frame of the new episodes is checked against the table
(`video_check.py`, packet times, no decoding): episodes that fail are rolled back, so a rerun
writes them again.

Recordings that say what happened (the twin's demos: `attrs["outcome"]`, `perturbation`,
`sim_seed`, `sim_hidden`) keep it: `<root>/meta/feelworld_episodes.jsonl` holds one record per
episode index (source file, task, frames, origin, outcome, success, perturbation, seed,
hidden; null where a recording says nothing, as real ones do).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import logging
import multiprocessing as mp
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from lerobot_feelworld.features import (
    DEFAULT_TACTILE_STORAGE,
    TACTILE_STORAGES,
    build_features,
    camera_of,
    sensor_of,
    split_keys,
    tactile_points_of,
)
from lerobot_feelworld.video import video_backend

from .conversion import (
    CONVERSION_ERRORS,
    ConversionReport,
    episode_meta,
    quiet_video_encoder,
    verify,
)
from .episode import EpisodeSpec, PreparedEpisode, check_schema, label_totals, prepare_episode
from .errors import RawDataError
from .imeta_hdf5 import COLOUR_ORDERS, FRAME0_MODES
from .journal import (
    EpisodeCheckError,
    WriterSession,
    file_identity,
)
from .readers import READER_NAMES, get_reader
from .resample import ACTION_MODES
from .video_check import check_episode_videos

logger = logging.getLogger(__name__)

ROBOT_TYPE = "imeta_y1"
FORMATS = ("v3.0", "v2.1")
# Files this project's own tools write into a raw folder: no episode, and not worth a warning.
OWN_RAW_FILES = ("sim_demos.json",)  # feelworld-sim-demos' run summary


@dataclass
class ConvertConfig:
    raw_dir: Path
    repo_id: str
    root: Path
    fps: int = 6
    cameras: tuple[str, ...] | None = None
    vision_only: bool = False
    resize: tuple[int, int] | None = None
    action_mode: str = "last"
    time_tolerance_ms: float = 25.0
    use_videos: bool = True
    vcodec: str = "libsvtav1"
    crf: int | None = None
    preset: str | int | None = None
    encoder_threads: int | None = None
    image_writer_threads: int = 4
    # Encode video while frames are added (LeRobot's streaming encoder) instead of writing PNGs
    # and encoding them at save_episode: 1.5-1.8x faster here (see benchmarks/bench_convert.py).
    streaming_encoding: bool = True
    workers: int = 1
    skip_bad: bool = False
    commit_every: int = 10
    commit_seconds: float = 60.0  # also commit when this long has passed since the last commit
    overwrite: bool = False  # discard an existing conversion at root (changed sources) and start anew
    raw_fps: float = 30.0  # rate of recordings that do not state theirs (the official recorder's)
    colour_order: str = "recorder"  # see imeta_hdf5.COLOUR_ORDERS
    frame0: str = "auto"  # the recorder's copy of frame 0, see imeta_hdf5.FRAME0_MODES
    refuse_frame_skipping: bool = False  # refuse files that look recorded with skip_static_data
    limit_check: bool = (
        True  # refuse joint / gripper values outside the arm's limits (imeta_hdf5.check_limits)
    )
    # "flat" (3N,), which lerobot-edit-dataset can edit, or "points" (N, 3); see features.TACTILE_STORAGES
    tactile_storage: str = DEFAULT_TACTILE_STORAGE
    format: str = "v3.0"
    push_to_hub: bool = False
    private: bool = False
    license: str | None = "apache-2.0"  # Hub license identifier for the card
    paper_url: str | None = None
    citation: str | None = None  # BibTeX for the card
    reader: str = "imeta-hdf5"
    robot_type: str = ROBOT_TYPE
    progress: bool = True
    verify: bool = True
    verbose: bool = False  # show the video encoder's own log (SVT-AV1's banner, per video file)

    def __post_init__(self):
        self.raw_dir, self.root = Path(self.raw_dir), Path(self.root)
        if self.format not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, got '{self.format}'")
        if self.tactile_storage not in TACTILE_STORAGES:
            raise ValueError(
                f"tactile_storage must be one of {TACTILE_STORAGES}, got '{self.tactile_storage}'"
            )
        if self.colour_order not in COLOUR_ORDERS:
            raise ValueError(f"colour_order must be one of {tuple(COLOUR_ORDERS)}, got '{self.colour_order}'")
        if self.frame0 not in FRAME0_MODES:
            raise ValueError(f"frame0 must be one of {FRAME0_MODES}, got '{self.frame0}'")
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got '{self.action_mode}'")
        if self.fps <= 0 or self.workers < 1 or self.commit_every < 1:
            raise ValueError(
                f"fps, workers and commit_every must be positive, got {self.fps}, {self.workers}, {self.commit_every}"
            )

    @property
    def dataset_root(self) -> Path:
        """Where the v3.0 dataset is written (for --format v2.1, a working copy next to --root)."""
        return self.root if self.format == "v3.0" else self.root.with_name(self.root.name + ".v3.0-work")

    def spec(self) -> EpisodeSpec:
        return EpisodeSpec(
            fps=float(self.fps),
            cameras=self.cameras,
            vision_only=self.vision_only,
            resize=self.resize,
            action_mode=self.action_mode,
            time_tolerance_s=self.time_tolerance_ms / 1e3,
            refuse_frame_skipping=self.refuse_frame_skipping,
        )

    def settings(self) -> dict:
        """Settings that must not change between a run and its resumption."""
        return {
            "repo_id": self.repo_id,
            "fps": self.fps,
            "vision_only": self.vision_only,
            "resize": list(self.resize) if self.resize else None,
            "action_mode": self.action_mode,
            "use_videos": self.use_videos,
            "reader": self.reader,
            "raw_fps": self.raw_fps,
            # Datasets converted before the reader followed the recorder's colour order have no
            # such setting: resuming them is refused rather than mixing two colour orders.
            "colour_order": self.colour_order,
            "frame0": self.frame0,
            "tactile_storage": self.tactile_storage,
        }


def reader_options(cfg: ConvertConfig) -> dict:
    return {
        "raw_fps": cfg.raw_fps,
        "colour_order": cfg.colour_order,
        "limit_check": cfg.limit_check,
        "frame0": cfg.frame0,
    }


def _prepare_safe(
    reader_name: str, reader_kw: dict, path: Path, spec: EpisodeSpec
) -> PreparedEpisode | RawDataError:
    """Worker: prepare one episode; bad input comes back as a value so the driver can skip it."""
    try:
        return prepare_episode(get_reader(reader_name, **reader_kw), path, spec)
    except RawDataError as e:
        return e
    except (OSError, KeyError) as e:  # h5py raises these on corrupt internals
        return RawDataError(path, "<file>", "a readable recording", f"{type(e).__name__}: {e}")


def _prepared(
    cfg: ConvertConfig, spec: EpisodeSpec, paths: list[Path]
) -> Iterator[tuple[Path, PreparedEpisode | RawDataError]]:
    """Prepared episodes in order; with workers > 1 up to `workers` episodes are read ahead."""
    rkw = reader_options(cfg)
    if cfg.workers == 1:
        for p in paths:
            yield p, _prepare_safe(cfg.reader, rkw, p, spec)
        return
    # Not fork: the parent runs encoder and image-writer threads. A forkserver that has imported
    # this package once forks the workers, instead of each spawned worker paying the import of
    # lerobot (about 5 s of CPU here).
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["dataset_tools.convert"])
    with cf.ProcessPoolExecutor(max_workers=cfg.workers, mp_context=ctx) as pool:
        window: list[tuple[Path, cf.Future]] = []
        it = iter(paths)
        for p in it:
            window.append((p, pool.submit(_prepare_safe, cfg.reader, rkw, p, spec)))
            if len(window) >= cfg.workers:
                break
        while window:
            p, fut = window.pop(0)
            nxt = next(it, None)
            if nxt is not None:
                window.append((nxt, pool.submit(_prepare_safe, cfg.reader, rkw, nxt, spec)))
            yield p, fut.result()


def _encoder(cfg: ConvertConfig):
    from lerobot.configs.video import RGBEncoderConfig

    kw = {"vcodec": cfg.vcodec}
    if cfg.crf is not None:
        kw["crf"] = cfg.crf
    if cfg.preset is not None:
        kw["preset"] = cfg.preset
    return RGBEncoderConfig(**kw)


def _schema_of_features(features: dict) -> tuple[dict, dict]:
    groups = split_keys(list(features))
    cams = {camera_of(k): tuple(features[k]["shape"][:2]) for k in groups["images"]}
    tac = {sensor_of(k): tactile_points_of(features[k]) for k in groups["tactile"]}
    return cams, tac


def _episode_record(path: Path, index: int, pe: PreparedEpisode) -> dict:
    return {
        "name": path.name,
        "source": str(path),
        "size": path.stat().st_size,
        "episode_index": index,
        "task": pe.task,
        "frames": pe.num_frames,
        "raw_frames": pe.raw_frames,
        "labels_raw": pe.labels_raw.as_dict(),
        "labels_out": pe.labels_out.as_dict(),
        "time_gaps": {k: {"frames": c, "max_s": g} for k, (c, g) in pe.time_gaps.items()},
        "origin": pe.origin,
        "frame0_aligned": pe.frame0_aligned,
        **(pe.outcome or {}),  # outcome, perturbation, seed, hidden (raw.RawEpisode.outcome)
    }


class _Progress:
    def __init__(self, total: int, enabled: bool):
        self.bar = None
        self.t0 = time.perf_counter()
        self.frames = 0
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, unit="ep", desc="converting", dynamic_ncols=True)

    def update(self, out_frames: int) -> None:
        self.frames += out_frames
        if self.bar is not None:
            dt = max(time.perf_counter() - self.t0, 1e-9)
            self.bar.set_postfix_str(f"{self.frames / dt:.1f} frames/s")
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _writer_kw(cfg: ConvertConfig) -> dict:
    return dict(
        video_backend=video_backend(),
        rgb_encoder=_encoder(cfg),
        image_writer_threads=cfg.image_writer_threads,
        encoder_threads=cfg.encoder_threads,
        streaming_encoding=cfg.streaming_encoding,
    )


def _session(cfg: ConvertConfig, sources: dict[str, str]) -> WriterSession:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, kw = cfg.dataset_root, _writer_kw(cfg)
    return WriterSession(
        root,
        tool="feelworld-convert",
        settings=cfg.settings(),
        create=lambda features: LeRobotDataset.create(
            cfg.repo_id,
            cfg.fps,
            features,
            root=root,
            robot_type=cfg.robot_type,
            use_videos=cfg.use_videos,
            **kw,
        ),
        resume=lambda: LeRobotDataset.resume(cfg.repo_id, root=root, **kw),
        sources=sources,
        overwrite=cfg.overwrite,
        commit_every=cfg.commit_every,
        commit_seconds=cfg.commit_seconds,
        episode_records=episode_meta,
        check_episodes=check_episode_videos if cfg.verify else None,
    )


def _list_sources(cfg: ConvertConfig, reader) -> tuple[list[Path], list[str]]:
    """The raw episodes, and every other entry of the raw folder (listed as ignored) but the
    files the project's own tools write there (`OWN_RAW_FILES`)."""
    if cfg.raw_dir.exists() and not cfg.raw_dir.is_dir():
        raise NotADirectoryError(f"--raw-dir {cfg.raw_dir} is a file, not a folder of recordings")
    sources = reader.list_episodes(cfg.raw_dir)
    names = {p.name for p in sources}
    others = sorted(p.name for p in cfg.raw_dir.iterdir() if p.name not in names)
    if not sources:
        raise FileNotFoundError(
            f"--raw-dir {cfg.raw_dir}: no episodes found (expected files named episode_<i>.hdf5"
            + (f"; found {len(others)} other entries: {', '.join(others[:5])}" if others else "; it is empty")
            + ")"
        )
    ignored = [n for n in others if n not in OWN_RAW_FILES]
    for name in ignored:
        logger.warning("%s: ignored (not named episode_<i>.hdf5)", cfg.raw_dir / name)
    return sources, ignored


def _check_root(cfg: ConvertConfig) -> None:
    root = cfg.dataset_root
    if root.exists() and not root.is_dir():
        raise FileExistsError(f"--root {root} is a file; the dataset root must be a new or converted folder")


def _pending(session: WriterSession, sources: list[Path], report: ConversionReport) -> list[Path]:
    done = session.done
    todo = [p for p in sources if p.name not in done]
    report.already_done = len(sources) - len(todo)
    if report.already_done:
        logger.info(
            "%d of %d episodes already converted, %d to go", report.already_done, len(sources), len(todo)
        )
    return todo


def _resume_spec(cfg: ConvertConfig, session: WriterSession) -> tuple[EpisodeSpec, dict | None, dict | None]:
    """The episode spec, and the dataset's schema when resuming (cameras and sensors it has)."""
    spec = cfg.spec()
    if session.features is None:
        return spec, None, None
    cams, tac = _schema_of_features(session.features)
    if spec.cameras is None:  # resuming without --cameras reads the cameras the dataset already has
        spec = dataclasses.replace(spec, cameras=tuple(cams))
    return spec, cams, tac


def _out_of_order(path: Path, order: dict[str, int], done: dict[str, dict]) -> RawDataError | None:
    """An episode that sorts before one already in the dataset cannot be appended in order."""
    later = [n for n in done if n in order and order[n] > order[path.name]]
    if not later:
        return None
    last = max(later, key=order.get)
    return RawDataError(
        path,
        "<file name>",
        f"an episode index after {last}'s (the dataset already holds it; episodes are kept in index order)",
        f"{path.name}, which sorts before it",
        hint="Convert into a new --root, or rerun with --overwrite to write every episode anew in index order",
    )


def _write_episodes(
    cfg: ConvertConfig,
    session: WriterSession,
    sources: list[Path],
    todo: list[Path],
    report: ConversionReport,
) -> None:
    spec, cams, tac = _resume_spec(cfg, session)
    order = {p.name: i for i, p in enumerate(sources)}
    progress = _Progress(len(todo), cfg.progress)
    try:
        for path, pe in _prepared(cfg, spec, todo):
            if isinstance(pe, PreparedEpisode):
                pe = _out_of_order(path, order, session.done) or pe
            if isinstance(pe, PreparedEpisode) and cams is not None:
                try:
                    check_schema(pe, cams, tac)
                except RawDataError as e:
                    pe = e
            if isinstance(pe, RawDataError):
                if not cfg.skip_bad:
                    raise pe
                logger.warning("skipping %s", pe)
                session.skip({"source": str(path), "field": pe.field, "error": str(pe)})
                progress.update(0)
                continue
            if cams is None:  # the first good episode sets the schema
                cams, tac = pe.camera_shapes, pe.tactile_points
            rec = _episode_record(path, session.next_index, pe)
            features = build_features(
                cams,
                tac,
                use_videos=cfg.use_videos,
                state_dim=pe.state.shape[1],
                tactile_storage=cfg.tactile_storage,
            )
            session.add_episode(
                pe.iter_frames(flat_tactile=cfg.tactile_storage == "flat"), rec, features=features
            )
            report.converted.append(rec)
            report.raw_frames_converted += pe.raw_frames
            progress.update(pe.num_frames)
    finally:
        progress.close()


def _finish(cfg: ConvertConfig, session: WriterSession, report: ConversionReport) -> None:
    """After the session: totals, verification by reopening, the v2.1 export."""
    report.skipped = session.skipped
    if session.journal is None:
        raise RawDataError(
            cfg.raw_dir,
            "<all episodes>",
            "at least one convertible episode",
            f"{len(session.skipped)} bad episodes, none converted",
        )
    journal = session.journal
    report.episodes = len(journal.episodes)
    report.frames = sum(e["frames"] for e in journal.episodes)
    tactile = bool(split_keys(list(journal.state["features"]))["tactile"])
    report.labels_raw = label_totals(journal.episodes, "labels_raw") if tactile else {}
    report.labels_out = label_totals(journal.episodes, "labels_out") if tactile else {}
    if cfg.verify:
        report.verification = verify(cfg.repo_id, cfg.dataset_root, journal)
    if cfg.format == "v2.1":
        from .v21 import export_v21

        export_v21(cfg.dataset_root, cfg.root)


def convert(cfg: ConvertConfig) -> ConversionReport:
    t0 = time.perf_counter()
    reader = get_reader(cfg.reader, **reader_options(cfg))
    _check_root(cfg)
    sources, ignored = _list_sources(cfg, reader)
    report = ConversionReport(root=str(cfg.dataset_root), ignored=ignored)
    identities = {p.name: file_identity(p) for p in sources}
    with quiet_video_encoder(cfg.verbose):  # the writer's encoders and the v2.1 export's
        try:
            session = _write_session(cfg, identities, sources, report)
        except EpisodeCheckError as e:
            if not cfg.streaming_encoding:
                raise
            # The streaming encoder dropped a frame (it does under CPU load); the episodes since
            # the last commit were rolled back. Encoding at save_episode drops nothing.
            logger.warning("%s; writing them again without streaming encoding", e)
            cfg = dataclasses.replace(cfg, streaming_encoding=False)
            session = _write_session(cfg, identities, sources, report)
        report.seconds = time.perf_counter() - t0
        _finish(cfg, session, report)
    return report


def _write_session(
    cfg: ConvertConfig, identities: dict[str, str], sources: list[Path], report: ConversionReport
) -> WriterSession:
    """One writing run: every source not yet committed. On `EpisodeCheckError` the report keeps
    only the episodes that stayed committed, so a second run adds the rolled-back ones again."""
    before = len(report.converted)  # committed by an earlier run of this call
    try:
        with _session(cfg, identities) as session:
            todo = _pending(session, sources, report)
            report.already_done = len(sources) - len(todo) - before
            _write_episodes(cfg, session, sources, todo, report)
    except EpisodeCheckError:
        kept = session.done
        report.converted = [r for r in report.converted if r["name"] in kept]
        report.raw_frames_converted = sum(r["raw_frames"] for r in report.converted)
        raise
    return session


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(x) for x in text.lower().split("x"))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected HEIGHTxWIDTH such as 240x320, found '{text}'") from e
    return h, w


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="feelworld-convert", description=__doc__.split("\n\n")[0])
    ap.add_argument("--raw-dir", type=Path, required=True, help="folder of episode_<i>.hdf5 files")
    ap.add_argument(
        "--from-lerobot",
        metavar="SRC_ROOT",
        help="instead of --raw-dir: a dataset recorded by stock lerobot-record / lerobot-rollout with "
        "--robot.type=imeta_y1 (tactile folded into observation.state), rewritten into the data contract's "
        "layout (see `feelworld-convert --from-lerobot SRC_ROOT --help`)",
    )
    ap.add_argument("--repo-id", required=True, help="dataset id, e.g. user/imeta_y1_grasp")
    ap.add_argument("--root", type=Path, required=True, help="output folder (created; rerun to resume)")
    ap.add_argument("--fps", type=int, default=6, help="output rate (raw recordings are 30 Hz)")
    ap.add_argument(
        "--cameras", default=None, help="comma-separated cameras to keep (default: all in the files)"
    )
    ap.add_argument("--vision-only", action="store_true", help="convert recordings without tactile data")
    ap.add_argument("--resize", type=_size, default=None, help="HEIGHTxWIDTH (default: native resolution)")
    ap.add_argument("--action-mode", choices=ACTION_MODES, default="last", help="how actions are downsampled")
    ap.add_argument(
        "--time-tolerance-ms",
        type=float,
        default=25.0,
        help="report samples further than this from the frame time",
    )
    ap.add_argument("--images", action="store_true", help="store cameras as PNG images instead of video")
    ap.add_argument(
        "--vcodec",
        default="libsvtav1",
        help="video codec: libsvtav1 (LeRobot's default), h264, hevc, libaom-av1",
    )
    ap.add_argument("--crf", type=int, default=None, help="video quality (codec default if unset)")
    ap.add_argument("--preset", default=None, help="codec speed preset")
    ap.add_argument("--encoder-threads", type=int, default=None)
    ap.add_argument(
        "--no-streaming-encoding",
        action="store_true",
        help="write PNG frames, encode at episode end (LeRobot's default path)",
    )
    ap.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes reading and decoding raw episodes ahead of the writer",
    )
    ap.add_argument(
        "--skip-bad", action="store_true", help="skip bad episodes (listed at the end) instead of stopping"
    )
    ap.add_argument(
        "--commit-every",
        type=int,
        default=10,
        help="commit after this many episodes (a kill redoes at most the episodes since the last commit)",
    )
    ap.add_argument(
        "--commit-seconds",
        type=float,
        default=60.0,
        help="also commit when this many seconds have passed since the last commit (0: every episode)",
    )
    ap.add_argument(
        "--overwrite",
        action="store_true",
        help="discard an existing conversion at --root (e.g. whose raw files changed) and convert anew",
    )
    ap.add_argument(
        "--raw-fps", type=float, default=30.0, help="rate of recordings that do not state theirs (Hz)"
    )
    ap.add_argument(
        "--colour-order",
        choices=COLOUR_ORDERS,
        default="recorder",
        help="recorder: JPEGs hold RGB as the official recorder writes them (cv2.imencode of an RGB "
        "array); standard: ordinary JPEGs (any other writer)",
    )
    ap.add_argument(
        "--tactile-storage",
        choices=TACTILE_STORAGES,
        default=DEFAULT_TACTILE_STORAGE,
        help="flat (default): (3N,) per sensor, x0, y0, z0, x1, ..., which LeRobot's lerobot-edit-dataset "
        "can delete, split and merge (reshape with lerobot_feelworld.features.as_points); points: (N, 3), "
        "which lerobot-edit-dataset's delete_episodes / split / merge cannot handle",
    )
    ap.add_argument(
        "--refuse-frame-skipping",
        action="store_true",
        help="refuse files that look recorded with skip_static_data on (default: warn)",
    )
    ap.add_argument(
        "--frame0",
        choices=FRAME0_MODES,
        default="auto",
        help="the official recorder stores frame 0 twice (action[i] one tick ahead of state[i]). auto: "
        "align files that show it (frames 0 and 1 byte-identical in the state and every camera, "
        "every camera's frames 1 and 2 not) by dropping the copy and the last action; align: every file without timestamps; "
        "keep: the rows as stored",
    )
    ap.add_argument(
        "--no-limit-check",
        action="store_true",
        help="accept joint angles / gripper openings outside the Imeta-Y1's limits (default: refuse them, "
        "with the file, frame and value: a state in degrees or x1e6 units is caught there)",
    )
    ap.add_argument(
        "--format",
        choices=FORMATS,
        default="v3.0",
        help="v2.1 writes the older layout (v3.0 kept next to it)",
    )
    ap.add_argument("--reader", choices=READER_NAMES, default="imeta-hdf5", help="raw layout")
    ap.add_argument("--push-to-hub", action="store_true", help="upload with LeRobot's push_to_hub")
    ap.add_argument("--private", action="store_true")
    ap.add_argument("--license", default="apache-2.0", help="Hub license identifier on the dataset card")
    ap.add_argument("--paper-url", default=None, help="paper link on the dataset card")
    ap.add_argument(
        "--citation", default=None, help="BibTeX on the dataset card (text, or @FILE to read it from a file)"
    )
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument(
        "--verbose",
        action="store_true",
        help="show the video encoder's own log (SVT-AV1 prints about 20 lines per video file)",
    )
    return ap.parse_args(argv)


def _citation(text: str | None) -> str | None:
    if text and text.startswith("@") and Path(text[1:]).is_file():
        return Path(text[1:]).read_text()
    return text


def _config(args: argparse.Namespace) -> ConvertConfig:
    preset = args.preset
    if preset is not None and preset.isdigit():
        preset = int(preset)
    return ConvertConfig(
        raw_dir=args.raw_dir,
        repo_id=args.repo_id,
        root=args.root,
        fps=args.fps,
        cameras=tuple(c for c in args.cameras.split(",") if c) if args.cameras else None,
        vision_only=args.vision_only,
        resize=args.resize,
        action_mode=args.action_mode,
        time_tolerance_ms=args.time_tolerance_ms,
        use_videos=not args.images,
        vcodec=args.vcodec,
        crf=args.crf,
        preset=preset,
        encoder_threads=args.encoder_threads,
        streaming_encoding=not args.no_streaming_encoding,
        workers=args.workers,
        skip_bad=args.skip_bad,
        commit_every=args.commit_every,
        commit_seconds=args.commit_seconds,
        overwrite=args.overwrite,
        raw_fps=args.raw_fps,
        colour_order=args.colour_order,
        frame0=args.frame0,
        refuse_frame_skipping=args.refuse_frame_skipping,
        limit_check=not args.no_limit_check,
        tactile_storage=args.tactile_storage,
        format=args.format,
        push_to_hub=args.push_to_hub,
        private=args.private,
        license=args.license,
        paper_url=args.paper_url,
        citation=_citation(args.citation),
        reader=args.reader,
        progress=not args.no_progress,
        verbose=args.verbose,
    )


def main(argv: list[str] | None = None) -> None:
    args_in = sys.argv[1:] if argv is None else list(argv)
    if any(a == "--from-lerobot" or a.startswith("--from-lerobot=") for a in args_in):
        from .from_lerobot import main as from_lerobot_main

        return from_lerobot_main(args_in)
    args = parse_args(argv)
    try:
        cfg = _config(args)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        report = convert(cfg)
    except RawDataError as e:
        # The hint only where --skip-bad would help: one bad episode, and not given already.
        helps = not cfg.skip_bad and e.field not in ("<file names>", "<all episodes>")
        hint = "\n(pass --skip-bad to skip bad episodes and go on)" if helps else ""
        raise SystemExit(f"error: {e}{hint}") from None
    except CONVERSION_ERRORS as e:
        raise SystemExit(f"error: {e}") from None
    print(report.summary())
    if cfg.push_to_hub:
        from .hub import push_dataset

        push_dataset(
            cfg.dataset_root,
            cfg.repo_id,
            private=cfg.private,
            license=cfg.license,
            paper_url=cfg.paper_url,
            citation=cfg.citation,
        )
        print(f"pushed {cfg.dataset_root} to https://huggingface.co/datasets/{cfg.repo_id}")


if __name__ == "__main__":
    main()
