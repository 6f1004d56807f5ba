"""What the dataset writers of `feelworld-convert` share (the raw converter and `--from-lerobot`):
the run's report, the public episode records, the video encoder's quiet mode and the verification
of a finished dataset by reopening it."""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_feelworld.features import CONTACT_KEY, SLIP_KEY
from lerobot_feelworld.goals import SUCCESS
from lerobot_feelworld.video import forget_decoders, video_backend

from .episode import label_totals
from .journal import EpisodeCheckError, Journal, RootLockedError, SourcesChangedError
from .video_check import check_episode_videos

# Keys of each line of meta/feelworld_episodes.jsonl (after `episode_index`), from the journal record.
EPISODE_RECORD_KEYS = (
    "name",
    "source",
    "task",
    "frames",
    "origin",
    "frame0_aligned",
    "outcome",
    "success",
    "perturbation",
    "seed",
    "hidden",
)
# SVT-AV1 (LeRobot's default `libsvtav1`) prints its banner and settings, about 20 lines per
# video file, to stderr from C: libav's log level and Python's logging do not reach it. Its own
# `SVT_LOG` variable does (0 fatal, 1 error, 2 warning, 3 info); it is read each time an encoder
# is created, so setting it before the writer starts covers every encoder of the run.
SVT_LOG_ENV, SVT_LOG_QUIET = "SVT_LOG", "1"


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
    ignored: list[str] = field(default_factory=list)  # entries of the raw folder that are no episode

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
        for name in self.ignored:
            lines.append(f"ignored {name}: not named episode_<i>.hdf5")
        return "\n".join(lines)


def episode_meta(record: dict) -> dict:
    """A journal record as its line of meta/feelworld_episodes.jsonl (`EPISODE_RECORD_KEYS`; null
    where the recording said nothing: records of real robots, or written before outcomes were kept)."""
    out = {k: record.get(k) for k in EPISODE_RECORD_KEYS}
    out["success"] = None if out["outcome"] is None else out["outcome"] == SUCCESS
    return out


@contextlib.contextmanager
def quiet_video_encoder(verbose: bool):
    """While inside, SVT-AV1 prints errors only (see `SVT_LOG_ENV`), unless `verbose` or the
    user set `SVT_LOG` already (their value is left as it is)."""
    if verbose or SVT_LOG_ENV in os.environ:
        yield
        return
    os.environ[SVT_LOG_ENV] = SVT_LOG_QUIET
    try:
        yield
    finally:
        os.environ.pop(SVT_LOG_ENV, None)


class VerificationError(RuntimeError):
    pass


# What a converter's command line turns into one `error: ...` line (the message names the file or
# field); anything else is a bug and keeps its traceback.
CONVERSION_ERRORS = (OSError, ValueError, RootLockedError, SourcesChangedError, VerificationError, EpisodeCheckError)


def verify(repo_id: str, root: Path, journal: Journal) -> dict:
    """Reopen the dataset with LeRobotDataset and check it against what the converter wrote."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    forget_decoders()  # the videos were just (re)written: no decoder of an earlier file may serve them
    ds = LeRobotDataset(repo_id, root=root, video_backend=video_backend())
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
        want = label_totals(eps, "labels_out")
        if (contact, slip) != (want["contact_frames"], want["slip_frames"]):
            problems.append(
                f"labels: expected {want['contact_frames']} contact / {want['slip_frames']} slip frames, "
                f"found {contact} / {slip}"
            )
        stats = {"contact_frames": contact, "slip_frames": slip}
    # Every frame of every video against the table (packet times, no decoding); the first and the
    # last frame are decoded below.
    problems += check_episode_videos(root)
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
