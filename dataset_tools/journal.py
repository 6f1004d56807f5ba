"""Crash-safe writing of LeRobot datasets: the commit journal, the root lock and `WriterSession`.

Every writer of datasets in this project (`feelworld-convert`, `feelworld-cache-latents`, the
twin's demo writer, recording) goes through one `WriterSession`, so that each gets the same
guarantees: one writer per root at a time (`RootLock`), no resume over changed sources (each
episode record carries its source's identity), and an interrupted run that leaves nothing
half-written.

LeRobot's writer appends episodes to shared parquet and mp4 files and rewrites `info.json` and
`stats.json` after every episode, but only flushes the episode index on `finalize()`. A process
killed between the two leaves a dataset whose files disagree. The session therefore commits:
after every `commit_every` episodes (or `commit_seconds`, whichever comes first) it finalizes the writer, snapshots the small metadata files
and records every dataset file with its size in `<root>/.feelworld_convert/state.json`, written
atomically (the rename is the commit point). The next run rolls back whatever was written after
the last commit (files LeRobot created since: resumed writers always start new files) and goes
on from there. Committed files are never touched.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import logging
import os
import shutil
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

from lerobot_feelworld.goals import EPISODES_FILE

logger = logging.getLogger(__name__)

STATE_DIR = ".feelworld_convert"
STATE_FILE = "state.json"
STATE_VERSION = 1
# Small metadata files LeRobot rewrites in place: restored from the snapshot on rollback.
SNAPSHOT_FILES = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet")
# Folders whose files LeRobot only ever creates: files not in the commit are removed.
MANAGED_DIRS = ("data", "videos", "images", "meta/episodes")
# Files the session derives from the journal and rewrites after every commit: a view of the
# committed episode records, never checked against a commit's sizes.
DERIVED_FILES = (EPISODES_FILE,)


def _files(root: Path) -> dict[str, int]:
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if (
            p.is_file()
            and not rel.startswith(STATE_DIR + "/")
            and rel not in SNAPSHOT_FILES
            and rel.removesuffix(".tmp") not in DERIVED_FILES  # with a temp file of an interrupted write
        ):
            out[rel] = p.stat().st_size
    return out


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _atomic_write_json(path: Path, obj: dict) -> None:
    _atomic_write(path, json.dumps(obj, indent=1))


def write_episode_records(root: Path, records: Iterable[dict]) -> Path:
    """`<root>/meta/feelworld_episodes.jsonl`, one JSON object per line, replaced atomically."""
    path = Path(root) / EPISODES_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(path, "".join(json.dumps(r) + "\n" for r in records))
    return path


def _remove_tree_files(path: Path) -> None:
    """Remove one of our own snapshot or temp folders file by file (never a user folder)."""
    for p in sorted(path.rglob("*"), reverse=True):
        p.unlink() if p.is_file() or p.is_symlink() else p.rmdir()
    path.rmdir()


class Journal:
    def __init__(self, root: Path, state: dict):
        self.root = Path(root)
        self.state = state

    @property
    def dir(self) -> Path:
        return self.root / STATE_DIR

    @classmethod
    def path_for(cls, root: Path) -> Path:
        return Path(root) / STATE_DIR / STATE_FILE

    @classmethod
    def load(cls, root: Path) -> Journal | None:
        p = cls.path_for(root)
        if not p.is_file():
            return None
        state = json.loads(p.read_text())
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"{p}: field 'version': expected {STATE_VERSION}, found {state.get('version')}")
        return cls(root, state)

    @classmethod
    def start(cls, root: Path, settings: dict, features: dict) -> Journal:
        """First commit of a freshly created dataset (nothing converted yet)."""
        feats = {k: {"dtype": v["dtype"], "shape": list(v["shape"])} for k, v in features.items()}
        state = {
            "version": STATE_VERSION,
            "settings": settings,
            "features": feats,
            "episodes": [],
            "skipped": [],
            "commits": 0,
        }
        j = cls(root, state)
        j.dir.mkdir(parents=True, exist_ok=True)
        j.commit()
        return j

    # ------------------------------------------------------------------ state
    @property
    def episodes(self) -> list[dict]:
        return self.state["episodes"]

    @property
    def done(self) -> dict[str, dict]:
        return {e["name"]: e for e in self.episodes}

    def commit(self, new_episodes: list[dict] | None = None, skipped: list[dict] | None = None) -> None:
        """Record the dataset as it is on disk now (the writer must be finalized)."""
        n = self.state["commits"] + 1
        snap = self.dir / f"commit-{n:06d}"
        snap.mkdir(parents=True, exist_ok=False)
        for rel in SNAPSHOT_FILES:
            src = self.root / rel
            if src.is_file():
                dst = snap / rel
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, dst)
        state = dict(self.state)
        state["episodes"] = self.episodes + list(new_episodes or [])
        if skipped is not None:
            state["skipped"] = skipped
        state["commits"] = n
        state["snapshot"] = snap.name
        state["files"] = _files(self.root)
        _atomic_write_json(self.dir / STATE_FILE, state)  # the commit point
        old = self.state.get("snapshot")
        self.state = state
        if old and (self.dir / old).is_dir():
            _remove_tree_files(self.dir / old)

    def rollback(self) -> list[str]:
        """Undo everything written after the last commit. Returns the removed paths."""
        committed = self.state["files"]
        removed = []
        for rel in _files(self.root):
            # LeRobot encodes each video in a `tempfile.mkdtemp(dir=root)` folder ("tmp...").
            in_tmp = "/" in rel and rel.split("/", 1)[0].startswith("tmp")
            managed = in_tmp or any(rel.startswith(d + "/") for d in MANAGED_DIRS)
            if rel not in committed and managed:
                (self.root / rel).unlink()
                removed.append(rel)
        for d in sorted((p for p in self.root.rglob("*") if p.is_dir()), key=lambda p: -len(p.parts)):
            rel = d.relative_to(self.root).as_posix()
            if not rel.startswith(STATE_DIR) and rel != "meta" and not any(d.iterdir()):
                d.rmdir()
        snap = self.dir / self.state["snapshot"]
        for rel in SNAPSHOT_FILES:
            src, dst = snap / rel, self.root / rel
            if src.is_file():
                if not dst.is_file() or src.read_bytes() != dst.read_bytes():
                    shutil.copy2(src, dst)
                    removed.append(f"{rel} (restored)")
            elif dst.is_file():
                dst.unlink()
                removed.append(rel)
        for rel, size in committed.items():
            if rel in DERIVED_FILES:  # committed by a version that tracked it; rewritten at the next commit
                continue
            p = self.root / rel
            if not p.is_file() or p.stat().st_size != size:
                found = p.stat().st_size if p.is_file() else "no file"
                raise RuntimeError(
                    f"{self.root}: committed file '{rel}' was changed after it was committed: "
                    f"expected {size} bytes, found {found}. Reconvert into a new --root."
                )
        # Stale temp files of our own state folder (an interrupted commit).
        for p in self.dir.iterdir():
            if p.is_dir() and p.name != self.state["snapshot"]:
                _remove_tree_files(p)
            elif p.name.endswith(".tmp"):
                p.unlink()
        if removed:
            logger.warning("%s: rolled back an interrupted run: %s", self.root, ", ".join(removed))
        return removed

    def discard(self) -> list[str]:
        """Remove this dataset (for `--overwrite`): only files the journal committed or manages.

        A root that also holds files the journal does not know of (a user's notes) is refused
        before anything is removed: the writer must create the root anew, and nothing is
        removed with `rmtree`.
        """
        self.rollback()
        known = {*self.state["files"], *SNAPSHOT_FILES}
        foreign = [rel for rel in _files(self.root) if rel not in known]
        if foreign:
            raise FileExistsError(
                f"{self.root}: cannot overwrite, it holds files that are not part of the dataset: "
                f"{', '.join(foreign[:5])}{' ...' if len(foreign) > 5 else ''}; move them away first"
            )
        removed = []
        for rel in [*self.state["files"], *SNAPSHOT_FILES, *DERIVED_FILES]:
            p = self.root / rel
            if p.is_file():
                p.unlink()
                removed.append(rel)
        _remove_tree_files(self.dir)
        for d in sorted((p for p in self.root.rglob("*") if p.is_dir()), key=lambda p: -len(p.parts)):
            if not any(d.iterdir()):
                d.rmdir()
        if not any(self.root.iterdir()):
            self.root.rmdir()
        logger.warning(
            "%s: removed the existing dataset (%d files) to write it anew", self.root, len(removed)
        )
        return removed


# ---------------------------------------------------------------------------- source identity

IDENTITY_BLOCK = 1 << 20  # bytes hashed at each end of a source file


def file_identity(path: Path, block: int = IDENTITY_BLOCK) -> str:
    """Identity of a raw file: its size and a SHA-256 of its first and last `block` bytes.

    Cheap on large recordings (2 MiB read per file) and different for a new recording that
    happens to have the old one's name and size: HDF5 files carry their data, JPEGs included,
    near both ends.
    """
    path = Path(path)
    size = path.stat().st_size
    h = hashlib.sha256()
    with open(path, "rb") as f:
        h.update(f.read(block))
        if size > block:
            f.seek(max(block, size - block))
            h.update(f.read(block))
    return f"{size}:{h.hexdigest()[:32]}"


class SourcesChangedError(ValueError):
    pass


class EpisodeCheckError(RuntimeError):
    """Episodes written since the last commit failed the session's `check_episodes`; they were
    rolled back, so that a rerun writes them again instead of skipping them as done."""


# ---------------------------------------------------------------------------- root lock


class RootLockedError(RuntimeError):
    pass


class RootLock:
    """An exclusive lock on a dataset root, held for a whole writing run.

    The lock is an `flock` on `<parent>/.<root name>.lock` (next to the root: LeRobot creates
    the root itself and refuses one that exists). The kernel releases it when the process dies,
    kill -9 included, so a crashed run never leaves a stale lock; the file itself may stay and
    is harmless. A second writer on the same root is refused with the holder's command and pid.
    """

    def __init__(self, root: Path, tool: str):
        self.root = Path(root).absolute()
        self.tool = tool
        self.path = self.root.parent / f".{self.root.name}.lock"
        self._fd: int | None = None

    def acquire(self) -> RootLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
                os.close(fd)
                if e.errno in (errno.EAGAIN, errno.EACCES):
                    raise RootLockedError(
                        f"{self.root} is being written by {holder} (lock {self.path}); wait for it to "
                        "finish, or write to another root"
                    ) from None
                raise
            # The holder before us may have removed the file after we opened it: lock the file
            # that is at the path now, not a removed one.
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{self.tool} (pid {os.getpid()})\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> RootLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


# ---------------------------------------------------------------------------- writer session


class WriterSession:
    """One crash-safe run of a dataset writer: lock, resume checks, episodes, commits, rollback.

        with WriterSession(root, tool="feelworld-convert", settings=cfg.settings(),
                           create=lambda features: LeRobotDataset.create(...),
                           resume=lambda: LeRobotDataset.resume(...),
                           sources={"episode_0.hdf5": file_identity(p), ...}) as session:
            for name in names:
                if name in session.done:
                    continue
                session.add_episode(frames, {"name": name, ...}, features=features)

    On entry the root is locked (`RootLock`); an existing root written by a session is rolled
    back to its last commit, its settings must equal `settings` and every finished episode's
    recorded source identity must equal the one in `sources` (`SourcesChangedError` otherwise,
    unless `overwrite`, which discards the old dataset); a root not written by a session is
    refused. `check_existing(journal)`, when given, may refuse an existing root for reasons of
    the writer's own (after the rollback, before the checks above). `add_episode` opens the writer on first use (`create(features)` for a new dataset,
    `resume()` for an existing one), adds the frames, saves the episode and commits after
    `commit_every` episodes or `commit_seconds` seconds, whichever comes first. On exit, normal
    or not, the writer is finalized and the work committed; an episode interrupted while its
    frames were being added is dropped, one interrupted inside LeRobot's `save_episode` is
    rolled back to the last commit.

    Each episode record is stored in the journal as given; `name` is required, and `source_id`
    is added from `sources` when the name is there.

    With `check_episodes(root, episode_indices) -> problems` (e.g. `video_check.check_episode_videos`),
    every commit first checks the episodes written since the last one, the writer finalized: on
    any problem they are all rolled back, the rest is committed and `EpisodeCheckError` raised,
    so a rerun writes them again instead of skipping them as done.

    With `episode_records` (journal record -> public record), the session keeps
    `<root>/meta/feelworld_episodes.jsonl` (`lerobot_feelworld.goals.EPISODES_FILE`) as a view of
    the committed episodes: one line `{"episode_index": i, **episode_records(record)}` per
    episode, rewritten atomically after every commit, the one on exit included (so a run killed
    between a commit and the rewrite, or rolled back, leaves it right the next time).
    """

    def __init__(
        self,
        root: Path,
        *,
        tool: str,
        settings: dict,
        create: Callable[[dict], object],
        resume: Callable[[], object],
        sources: Mapping[str, str] | None = None,
        overwrite: bool = False,
        commit_every: int = 10,
        commit_seconds: float = 60.0,
        check_existing: Callable[[Journal], None] | None = None,
        episode_records: Callable[[dict], dict] | None = None,
        check_episodes: Callable[[Path, list[int]], list[str]] | None = None,
    ):
        if commit_every < 1 or commit_seconds < 0:
            raise ValueError(
                f"commit_every must be >= 1 and commit_seconds >= 0, got {commit_every}, {commit_seconds}"
            )
        self.root = Path(root)
        self.tool = tool
        self.settings = settings
        self._create, self._resume = create, resume
        self.sources = dict(sources or {})
        self.overwrite = overwrite
        self.commit_every = commit_every
        self.commit_seconds = commit_seconds
        self._check_existing = check_existing
        self._episode_records = episode_records
        self._check_episodes = check_episodes
        self.journal: Journal | None = None
        self.writer = None
        self.pending: list[dict] = []
        self.skipped: list[dict] = []
        self.phase = "idle"
        self._lock = RootLock(self.root, tool)
        self._last_commit = time.monotonic()

    # ------------------------------------------------------------ entry checks
    def __enter__(self) -> WriterSession:
        self._lock.acquire()
        try:
            self._open_journal()
        except BaseException:
            self._lock.release()
            raise
        return self

    def _open_journal(self) -> None:
        journal = Journal.load(self.root)
        if journal is None:
            if self.root.exists():
                raise FileExistsError(
                    f"{self.root} exists but was not written by {self.tool} (no {Journal.path_for(self.root)}); "
                    "choose a new root (LeRobot creates the dataset folder itself; if a run was killed "
                    "before its first episode was written, this folder holds nothing converted)"
                )
            return
        journal.rollback()
        if self.overwrite:
            journal.discard()
            return
        if self._check_existing is not None:
            self._check_existing(journal)
        old = journal.state["settings"]
        diff = {k: (old.get(k), v) for k, v in self.settings.items() if old.get(k) != v}
        if diff:
            raise ValueError(
                f"{self.root} was written with other settings: "
                + ", ".join(f"{k}: dataset has {a!r}, this run asks for {b!r}" for k, (a, b) in diff.items())
                + ". Use the same settings to resume, or a new root."
            )
        changed, unchecked = [], []
        for e in journal.episodes:
            now = self.sources.get(e["name"])
            if now is not None and e.get("source_id") is not None and e["source_id"] != now:
                changed.append(e["name"])
            elif now is not None and e.get("source_id") is None:
                unchecked.append(e["name"])
        if unchecked:  # written before source identities were recorded
            logger.warning(
                "%s: %d episode(s) have no recorded source identity and were not checked against their "
                "sources (%s ...)",
                self.root,
                len(unchecked),
                unchecked[0],
            )
        if changed:
            raise SourcesChangedError(
                f"{self.root}: {len(changed)} source(s) changed since they were written: "
                f"{', '.join(changed[:10])}{' ...' if len(changed) > 10 else ''} (same name, other content). "
                "Write into a new root, or pass --overwrite to write this one anew"
            )
        self.journal = journal

    # ------------------------------------------------------------ state
    @property
    def done(self) -> dict[str, dict]:
        """Episodes already in the dataset (committed, or written in this run), by name."""
        out = self.journal.done if self.journal is not None else {}
        return {**out, **{e["name"]: e for e in self.pending}}

    @property
    def features(self) -> dict | None:
        """The dataset's features as the journal recorded them (None before the first episode)."""
        return self.journal.state["features"] if self.journal is not None else None

    @property
    def next_index(self) -> int:
        return (len(self.journal.episodes) if self.journal is not None else 0) + len(self.pending)

    @property
    def episodes(self) -> list[dict]:
        """Every committed episode record (call after the session has exited for this run's too)."""
        return self.journal.episodes if self.journal is not None else []

    # ------------------------------------------------------------ writing
    def add_episode(self, frames: Iterable[dict], record: dict, *, features: dict | None = None) -> None:
        """Write one episode: its frames (for `add_frame`) and its journal record."""
        if self.writer is None:
            if self.journal is None:
                if features is None:
                    raise ValueError("the first episode of a new dataset needs its features")
                self.writer = self._create(features)
                self.journal = Journal.start(self.root, self.settings, features)
                self._last_commit = time.monotonic()
            else:
                self.writer = self._resume()
        record = dict(record)
        if record["name"] in self.sources:
            record["source_id"] = self.sources[record["name"]]
        self.phase = "adding"
        for frame in frames:
            self.writer.add_frame(frame)
        self.phase = "saving"
        self.writer.save_episode()
        self.phase = "idle"
        self.pending.append(record)
        if (
            len(self.pending) >= self.commit_every
            or time.monotonic() - self._last_commit >= self.commit_seconds
        ):
            self.commit()

    def _write_records(self) -> None:
        """Rewrite the public episode records from the journal's committed episodes."""
        if self._episode_records is None or self.journal is None:
            return
        write_episode_records(
            self.root,
            ({"episode_index": i, **self._episode_records(e)} for i, e in enumerate(self.journal.episodes)),
        )

    def skip(self, record: dict) -> None:
        """Note a source that was not written (bad input); kept in the journal's `skipped`."""
        self.skipped.append(record)

    def _check_pending(self) -> list[str]:
        """Run `check_episodes` on the episodes written since the last commit (writer finalized).
        On a problem they are rolled back to the last commit and their names returned with it."""
        if self._check_episodes is None or not self.pending or self.journal is None:
            return []
        first = len(self.journal.episodes)
        problems = self._check_episodes(self.root, list(range(first, first + len(self.pending))))
        if not problems:
            return []
        names = [e["name"] for e in self.pending]
        self.journal.rollback()
        self.pending = []
        self._write_records()
        return [
            f"{self.root}: {len(names)} episode(s) written since the last commit ({', '.join(names[:5])}"
            f"{' ...' if len(names) > 5 else ''}) were rolled back, not committed: " + "; ".join(problems)
        ]

    def _refuse(self, failed: list[str]) -> None:
        raise EpisodeCheckError(
            failed[0] + ". Rerun the same command: they are written again (under CPU load LeRobot's "
            "streaming video encoder drops frames; fewer --workers or --no-streaming-encoding avoid it)"
        )

    def commit(self) -> None:
        """Finalize the writer, check the new episodes (`check_episodes`) and commit; the next
        episode resumes a fresh writer. Episodes that fail the check are rolled back and
        `EpisodeCheckError` is raised."""
        if self.writer is not None:
            self.writer.finalize()
            self.writer = None
        failed = self._check_pending()
        if self.journal is not None:
            self.journal.commit(self.pending, self.skipped)
            self._write_records()
        self.pending = []
        self._last_commit = time.monotonic()
        if failed:
            self._refuse(failed)

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if self.writer is not None:
                if self.phase == "adding":  # the buffer and its temp images go; saved episodes stay
                    self.writer.clear_episode_buffer()
                self.writer.finalize()
                self.writer = None
                if self.phase == "saving":  # inside LeRobot's save_episode: undo to the last commit
                    self.journal.rollback()
                    self.pending = []
                    self._write_records()
                    return
            failed = self._check_pending()
            if self.journal is not None:
                self.journal.commit(self.pending, self.skipped)
                self.pending = []
                self._write_records()
            if failed:
                if exc_type is None:
                    self._refuse(failed)
                logger.error("%s", failed[0])  # another error is on its way out: say this one too
        finally:
            self._lock.release()
