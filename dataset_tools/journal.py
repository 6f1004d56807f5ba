"""Commit / rollback state that makes a conversion safe to interrupt and rerun.

LeRobot's writer appends episodes to shared parquet and mp4 files and rewrites `info.json` and
`stats.json` after every episode, but only flushes the episode index on `finalize()`. A process
killed between the two leaves a dataset whose files disagree. The converter therefore commits:
after every `commit_every` episodes it finalizes the writer, snapshots the small metadata files
and records every dataset file with its size in `<root>/.feelworld_convert/state.json`, written
atomically (the rename is the commit point). The next run rolls back whatever was written after
the last commit (files LeRobot created since: resumed writers always start new files) and goes
on from there. Committed files are never touched.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

logger = logging.getLogger(__name__)

STATE_DIR = ".feelworld_convert"
STATE_FILE = "state.json"
STATE_VERSION = 1
# Small metadata files LeRobot rewrites in place: restored from the snapshot on rollback.
SNAPSHOT_FILES = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet")
# Folders whose files LeRobot only ever creates: files not in the commit are removed.
MANAGED_DIRS = ("data", "videos", "images", "meta/episodes")


def _files(root: Path) -> dict[str, int]:
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_file() and not rel.startswith(STATE_DIR + "/") and rel not in SNAPSHOT_FILES:
            out[rel] = p.stat().st_size
    return out


def _atomic_write_json(path: Path, obj: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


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
            p = self.root / rel
            if not p.is_file() or p.stat().st_size != size:
                found = p.stat().st_size if p.is_file() else "no file"
                raise RuntimeError(
                    f"{self.root}: committed file '{rel}' was changed outside feelworld-convert: "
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
