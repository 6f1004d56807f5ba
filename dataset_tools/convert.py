"""feelworld-convert: raw Imeta-Y1 recordings -> a LeRobot dataset (v3.0, or the v2.1 layout).

A thin driver over the pieces: the reader (`raw.py`, `imeta_hdf5.py`) gives raw episodes,
`episode.prepare_episode` turns each into frames at the output rate (all validation happens
there, before any write), LeRobot's own writer stores them, `journal.Journal` commits the work
so a rerun skips finished episodes and an interrupted run leaves nothing half-written, and
`verify` reopens the result with `LeRobotDataset` at the end.

    feelworld-convert --raw-dir RAW --repo-id user/name --root OUT [--fps 6] [--cameras a,b]
        [--vision-only] [--skip-bad] [--workers N] [--vcodec h264] [--resize 240x320]
        [--format v3.0|v2.1] [--push-to-hub]
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import functools
import importlib
import logging
import multiprocessing as mp
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_feelworld.features import (
    CONTACT_KEY,
    SLIP_KEY,
    build_features,
    camera_of,
    sensor_of,
    split_keys,
)

from .episode import EpisodeSpec, LabelStats, PreparedEpisode, check_schema, prepare_episode
from .errors import RawDataError
from .journal import Journal
from .raw import READER_NAMES, get_reader
from .resample import ACTION_MODES

logger = logging.getLogger(__name__)

ROBOT_TYPE = "imeta_y1"
FORMATS = ("v3.0", "v2.1")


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
    format: str = "v3.0"
    push_to_hub: bool = False
    private: bool = False
    reader: str = "imeta-hdf5"
    robot_type: str = ROBOT_TYPE
    progress: bool = True
    verify: bool = True

    def __post_init__(self):
        self.raw_dir, self.root = Path(self.raw_dir), Path(self.root)
        if self.format not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, got '{self.format}'")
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
        }


@dataclass
class ConversionReport:
    root: str
    converted: list[dict] = field(default_factory=list)  # this run
    already_done: int = 0
    skipped: list[dict] = field(default_factory=list)
    episodes: int = 0  # in the dataset
    frames: int = 0
    labels_raw: dict = field(default_factory=dict)
    labels_out: dict = field(default_factory=dict)
    verification: dict = field(default_factory=dict)
    seconds: float = 0.0
    raw_frames_converted: int = 0

    def summary(self) -> str:
        lines = [
            f"dataset {self.root}: {self.episodes} episodes, {self.frames} frames "
            f"({len(self.converted)} converted now, {self.already_done} already done, {len(self.skipped)} skipped)",
        ]
        if self.converted and self.seconds > 0:
            out_frames = sum(e["frames"] for e in self.converted)
            lines.append(
                f"throughput: {self.raw_frames_converted / self.seconds:.1f} raw frames/s, "
                f"{out_frames / self.seconds:.1f} output frames/s, {len(self.converted) / self.seconds:.2f} episodes/s"
            )
        if self.labels_raw:
            r, o = self.labels_raw, self.labels_out
            lines.append("labels          frames  contact share  slip share  (slip frames)")
            lines.append(
                f"  before (raw) {r['frames']:8d}  {r['contact_share']:13.4f}  {r['slip_share']:10.4f}  ({r['slip_frames']})"
            )
            lines.append(
                f"  after        {o['frames']:8d}  {o['contact_share']:13.4f}  {o['slip_share']:10.4f}  ({o['slip_frames']})"
            )
        for s in self.skipped:
            lines.append(f"skipped {s['source']}: {s['error']}")
        return "\n".join(lines)


@functools.cache
def decoding_backend() -> str:
    """torchcodec when it loads (it needs FFmpeg's shared libraries on the system), else PyAV.

    Same choice as LeRobot's `get_safe_default_video_backend`, without its multi-page traceback
    in the log when torchcodec is installed but FFmpeg is not.
    """
    try:
        importlib.import_module("torchcodec")
        return "torchcodec"
    except (ImportError, OSError, RuntimeError) as e:
        logger.info(
            "torchcodec cannot be loaded (%s); decoding videos with PyAV", str(e).strip().splitlines()[-2:]
        )
        return "pyav"


def _prepare_safe(reader_name: str, path: Path, spec: EpisodeSpec) -> PreparedEpisode | RawDataError:
    """Worker: prepare one episode; bad input comes back as a value so the driver can skip it."""
    try:
        return prepare_episode(get_reader(reader_name), path, spec)
    except RawDataError as e:
        return e
    except (OSError, KeyError) as e:  # h5py raises these on corrupt internals
        return RawDataError(path, "<file>", "a readable recording", f"{type(e).__name__}: {e}")


def _prepared(
    cfg: ConvertConfig, spec: EpisodeSpec, paths: list[Path]
) -> Iterator[tuple[Path, PreparedEpisode | RawDataError]]:
    """Prepared episodes in order; with workers > 1 up to `workers` episodes are read ahead."""
    if cfg.workers == 1:
        for p in paths:
            yield p, _prepare_safe(cfg.reader, p, spec)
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
            window.append((p, pool.submit(_prepare_safe, cfg.reader, p, spec)))
            if len(window) >= cfg.workers:
                break
        while window:
            p, fut = window.pop(0)
            nxt = next(it, None)
            if nxt is not None:
                window.append((nxt, pool.submit(_prepare_safe, cfg.reader, nxt, spec)))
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
    tac = {sensor_of(k): int(features[k]["shape"][0]) for k in groups["tactile"]}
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
    }


def _totals(episodes: list[dict], key: str) -> dict:
    tot = LabelStats()
    for e in episodes:
        d = e[key]
        tot.add(LabelStats(d["frames"], d["contact_frames"], d["slip_frames"]))
    return tot.as_dict()


class _Progress:
    def __init__(self, total: int, enabled: bool):
        self.bar = None
        self.t0 = time.perf_counter()
        self.frames = 0
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, unit="ep", desc="converting", dynamic_ncols=True)

    def update(self, raw_frames: int, out_frames: int) -> None:
        self.frames += out_frames
        if self.bar is not None:
            dt = max(time.perf_counter() - self.t0, 1e-9)
            self.bar.set_postfix_str(f"{self.frames / dt:.1f} frames/s")
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def convert(cfg: ConvertConfig) -> ConversionReport:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    t0 = time.perf_counter()
    reader = get_reader(cfg.reader)
    sources = reader.list_episodes(cfg.raw_dir)
    if not sources:
        raise FileNotFoundError(f"{cfg.raw_dir}: no episodes found (expected files named episode_<i>.hdf5)")
    root = cfg.dataset_root
    report = ConversionReport(root=str(root))

    journal = Journal.load(root)
    cams = tac = None
    if journal is not None:
        journal.rollback()
        old = journal.state["settings"]
        diff = {k: (old.get(k), v) for k, v in cfg.settings().items() if old.get(k) != v}
        if diff:
            raise ValueError(
                f"{root} was converted with other settings: "
                + ", ".join(f"{k}: dataset has {a!r}, this run asks for {b!r}" for k, (a, b) in diff.items())
                + ". Use the same settings to resume, or a new --root."
            )
        cams, tac = _schema_of_features(journal.state["features"])
    elif root.exists():
        raise FileExistsError(
            f"{root} exists but was not written by feelworld-convert (no {Journal.path_for(root)}); "
            "choose a new --root (LeRobot creates the dataset folder itself; if a conversion was killed "
            "before its first episode was written, this folder holds nothing converted)"
        )
    done = journal.done if journal else {}
    for p in sources:
        if p.name in done and done[p.name]["size"] != p.stat().st_size:
            logger.warning("%s changed size since it was converted; it is not converted again", p)
    todo = [p for p in sources if p.name not in done]
    report.already_done = len(sources) - len(todo)
    if report.already_done:
        logger.info(
            "%d of %d episodes already converted, %d to go", report.already_done, len(sources), len(todo)
        )
    # Resuming without --cameras reads the cameras the dataset already has.
    spec = cfg.spec()
    if journal is not None and spec.cameras is None:
        spec = dataclasses.replace(spec, cameras=tuple(cams))

    ds = None
    pending: list[dict] = []
    skipped: list[dict] = []
    phase = "idle"
    progress = _Progress(len(todo), cfg.progress)
    writer_kw = dict(
        video_backend=decoding_backend(),
        rgb_encoder=_encoder(cfg),
        image_writer_threads=cfg.image_writer_threads,
        encoder_threads=cfg.encoder_threads,
        streaming_encoding=cfg.streaming_encoding,
    )
    try:
        if journal is not None and todo:
            ds = LeRobotDataset.resume(cfg.repo_id, root=root, **writer_kw)
        next_index = len(journal.episodes) if journal else 0
        for path, pe in _prepared(cfg, spec, todo):
            if isinstance(pe, PreparedEpisode) and cams is not None:
                try:
                    check_schema(pe, cams, tac)
                except RawDataError as e:
                    pe = e
            if isinstance(pe, RawDataError):
                if not cfg.skip_bad:
                    raise pe
                logger.warning("skipping %s", pe)
                skipped.append({"source": str(path), "field": pe.field, "error": str(pe)})
                progress.update(0, 0)
                continue
            if ds is None:  # the first good episode sets the schema
                cams, tac = pe.camera_shapes, pe.tactile_points
                features = build_features(cams, tac, use_videos=cfg.use_videos)
                ds = LeRobotDataset.create(
                    cfg.repo_id,
                    cfg.fps,
                    features,
                    root=root,
                    robot_type=cfg.robot_type,
                    use_videos=cfg.use_videos,
                    **writer_kw,
                )
                journal = Journal.start(root, cfg.settings(), features)
            phase = "adding"
            for frame in pe.iter_frames():
                ds.add_frame(frame)
            phase = "saving"
            ds.save_episode()
            phase = "idle"
            rec = _episode_record(path, next_index, pe)
            next_index += 1
            pending.append(rec)
            report.converted.append(rec)
            report.raw_frames_converted += pe.raw_frames
            progress.update(pe.raw_frames, pe.num_frames)
            if len(pending) >= cfg.commit_every:
                ds.finalize()
                journal.commit(pending, skipped)
                pending = []
                ds = LeRobotDataset.resume(cfg.repo_id, root=root, **writer_kw)
    finally:
        progress.close()
        if ds is not None:
            if phase == "adding":  # the episode buffer and its temp images are dropped; saved ones stay
                ds.clear_episode_buffer()
            ds.finalize()
            if phase == "saving":  # interrupted inside LeRobot's save_episode: undo to the last commit
                journal.rollback()
            else:
                journal.commit(pending, skipped)
        elif journal is not None:
            journal.commit([], skipped)
    report.seconds = time.perf_counter() - t0
    report.skipped = skipped
    if journal is None:
        raise RawDataError(
            cfg.raw_dir,
            "<all episodes>",
            "at least one convertible episode",
            f"{len(skipped)} bad episodes, none converted",
        )
    report.episodes = len(journal.episodes)
    report.frames = sum(e["frames"] for e in journal.episodes)
    report.labels_raw = _totals(journal.episodes, "labels_raw") if tac else {}
    report.labels_out = _totals(journal.episodes, "labels_out") if tac else {}
    if cfg.verify:
        report.verification = verify(cfg.repo_id, root, journal)
    if cfg.format == "v2.1":
        from .v21 import export_v21

        export_v21(root, cfg.root)
    return report


class VerificationError(RuntimeError):
    pass


def verify(repo_id: str, root: Path, journal: Journal) -> dict:
    """Reopen the dataset with LeRobotDataset and check it against what the converter wrote."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root, video_backend=decoding_backend())
    eps = journal.episodes
    problems = []
    if ds.num_episodes != len(eps):
        problems.append(f"episodes: expected {len(eps)}, found {ds.num_episodes}")
    want_frames = sum(e["frames"] for e in eps)
    if ds.num_frames != want_frames:
        problems.append(f"frames: expected {want_frames}, found {ds.num_frames}")
    for k, ft in journal.state["features"].items():
        got = ds.meta.features.get(k)
        if got is None or list(got["shape"]) != list(ft["shape"]):
            problems.append(f"feature '{k}': expected shape {ft['shape']}, found {got and got['shape']}")
    lengths = [int(x) for x in ds.meta.episodes["length"]]
    for e in eps:
        if e["episode_index"] >= len(lengths) or lengths[e["episode_index"]] != e["frames"]:
            problems.append(f"episode {e['episode_index']} ({e['name']}): expected {e['frames']} frames")
    stats = {}
    if CONTACT_KEY in ds.meta.features:
        hf = ds.hf_dataset
        contact = int(np.asarray(hf[CONTACT_KEY]).sum())
        slip = int(np.asarray(hf[SLIP_KEY]).sum())
        want = _totals(eps, "labels_out")
        if (contact, slip) != (want["contact_frames"], want["slip_frames"]):
            problems.append(
                f"labels: expected {want['contact_frames']} contact / {want['slip_frames']} slip frames, "
                f"found {contact} / {slip}"
            )
        stats = {"contact_frames": contact, "slip_frames": slip}
    if len(ds) > 0:  # decode the first and the last frame: videos and tactile arrays come back
        for idx in (0, len(ds) - 1):
            item = ds[idx]
            for k, ft in journal.state["features"].items():
                shape = tuple(ft["shape"])
                if ft["dtype"] in ("video", "image"):
                    shape = (shape[2], shape[0], shape[1])
                if k in item and tuple(item[k].shape) != shape and not (shape == (1,) and item[k].ndim == 0):
                    problems.append(
                        f"frame {idx} '{k}': expected shape {shape}, found {tuple(item[k].shape)}"
                    )
    if problems:
        raise VerificationError(
            f"{root}: reopened dataset does not match the conversion: " + "; ".join(problems)
        )
    return {"episodes": ds.num_episodes, "frames": ds.num_frames, **stats}


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(x) for x in text.lower().split("x"))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected HEIGHTxWIDTH such as 240x320, found '{text}'") from e
    return h, w


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="feelworld-convert", description=__doc__.split("\n\n")[0])
    ap.add_argument("--raw-dir", type=Path, required=True, help="folder of episode_<i>.hdf5 files")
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
        "--commit-every", type=int, default=10, help="episodes between commits (work lost at most on a crash)"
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
    ap.add_argument("--no-progress", action="store_true")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    preset = args.preset
    if preset is not None and preset.isdigit():
        preset = int(preset)
    cfg = ConvertConfig(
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
        format=args.format,
        push_to_hub=args.push_to_hub,
        private=args.private,
        reader=args.reader,
        progress=not args.no_progress,
    )
    try:
        report = convert(cfg)
    except RawDataError as e:
        raise SystemExit(f"error: {e}\n(pass --skip-bad to skip bad episodes and go on)") from None
    print(report.summary())
    if cfg.push_to_hub:
        from .hub import push_dataset

        push_dataset(cfg.dataset_root, cfg.repo_id, private=cfg.private)
        print(f"pushed {cfg.dataset_root} to https://huggingface.co/datasets/{cfg.repo_id}")


if __name__ == "__main__":
    main()
