"""The shared writer session (`journal.WriterSession`): lock, source identity, commits, rollback.

A fake writer stands in for LeRobot's (it writes one file per saved episode, as LeRobot's
writer creates files), so these are pure and fast; the converter and the latent cache run the
same session against LeRobot's writer in test_dataset_tools_convert.py.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from dataset_tools.journal import (
    Journal,
    RootLock,
    RootLockedError,
    SourcesChangedError,
    WriterSession,
    file_identity,
)

FEATURES = {"observation.state": {"dtype": "float32", "shape": (7,)}}


class FakeWriter:
    """Writes `data/episode_<n>.json` per saved episode and `meta/info.json` on finalize."""

    def __init__(self, root: Path, existing: int = 0):
        self.root = root
        self.frames: list = []
        self.saved = existing
        (root / "data").mkdir(parents=True, exist_ok=True)
        (root / "meta").mkdir(exist_ok=True)

    def add_frame(self, frame):
        self.frames.append(frame)

    def save_episode(self):
        (self.root / "data" / f"episode_{self.saved}.json").write_text(json.dumps(self.frames))
        self.saved += 1
        self.frames = []

    def clear_episode_buffer(self):
        self.frames = []

    def finalize(self):
        (self.root / "meta" / "info.json").write_text(json.dumps({"total_episodes": self.saved}))


def session(root: Path, sources=None, **kw) -> WriterSession:
    def create(features):
        assert not root.exists()
        return FakeWriter(root)

    def resume():
        return FakeWriter(root, existing=len(list((root / "data").glob("*.json"))))

    return WriterSession(
        root, tool="test-writer", settings={"fps": 6}, create=create, resume=resume, sources=sources, **kw
    )


def write(root: Path, names, sources=None, **kw) -> WriterSession:
    with session(root, sources, **kw) as s:
        for n in names:
            if n not in s.done:
                s.add_episode([{"x": n}], {"name": n}, features=FEATURES)
    return s


def test_episodes_are_committed_with_their_source_identity(tmp_path):
    root = tmp_path / "ds"
    s = write(root, ["a", "b"], sources={"a": "id-a", "b": "id-b"})
    assert [(e["name"], e["source_id"]) for e in s.episodes] == [("a", "id-a"), ("b", "id-b")]
    assert Journal.load(root).episodes == s.episodes
    assert sorted(p.name for p in (root / "data").iterdir()) == ["episode_0.json", "episode_1.json"]
    assert not RootLock(root, "x").path.exists()  # released and removed at the end


def test_second_writer_on_a_locked_root_is_refused_with_the_holder(tmp_path):
    root = tmp_path / "ds"
    with session(root) as first:
        first.add_episode([{}], {"name": "a"}, features=FEATURES)
        with pytest.raises(
            RootLockedError, match=rf"{root} is being written by test-writer \(pid {os.getpid()}\)"
        ):
            with session(root):
                pass
    write(root, ["a", "b"])  # free again once the first session ended
    assert [e["name"] for e in Journal.load(root).episodes] == ["a", "b"]


@pytest.mark.e2e
def test_lock_of_a_killed_writer_is_released(tmp_path):
    root = tmp_path / "ds"
    script = textwrap.dedent(
        f"""
        import time
        from dataset_tools.journal import RootLock
        RootLock({str(root)!r}, "holder").acquire()
        print("locked", flush=True)
        time.sleep(60)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == b"locked"
        with pytest.raises(RootLockedError, match="holder"):
            RootLock(root, "me").acquire()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        lock = RootLock(root, "me").acquire()  # the kernel dropped the dead holder's lock
        lock.release()
    finally:
        proc.kill()


def test_changed_source_is_refused_unless_overwrite(tmp_path):
    root = tmp_path / "ds"
    write(root, ["a", "b"], sources={"a": "id-a", "b": "id-b"})
    with pytest.raises(SourcesChangedError, match=r"1 source\(s\) changed since they were written: b"):
        write(root, ["a", "b", "c"], sources={"a": "id-a", "b": "NEW", "c": "id-c"})
    assert [e["name"] for e in Journal.load(root).episodes] == ["a", "b"]  # nothing written
    (root / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not part of the dataset: notes.txt"):
        write(root, ["a", "b"], sources={"a": "id-a", "b": "NEW"}, overwrite=True)
    assert (root / "notes.txt").read_text() == "mine" and len(Journal.load(root).episodes) == 2
    (root / "notes.txt").unlink()
    s = write(root, ["a", "b"], sources={"a": "id-a", "b": "NEW"}, overwrite=True)
    assert [(e["name"], e["source_id"]) for e in s.episodes] == [("a", "id-a"), ("b", "NEW")]
    assert len(list((root / "data").iterdir())) == 2


def test_other_settings_and_foreign_roots_are_refused(tmp_path):
    root = tmp_path / "ds"
    write(root, ["a"])
    s = session(root)
    s.settings = {"fps": 10}
    with pytest.raises(ValueError, match="fps: dataset has 6, this run asks for 10"):
        with s:
            pass
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    with pytest.raises(FileExistsError, match="not written by test-writer"):
        write(foreign, ["a"])


def test_commit_every_and_commit_seconds(tmp_path):
    commits = []
    orig = Journal.commit

    def spy(self, new=None, skipped=None):
        commits.append(len(new or []))
        return orig(self, new, skipped)

    Journal.commit = spy
    try:
        write(tmp_path / "a", list("abcde"), commit_every=2, commit_seconds=1e9)
        assert commits == [0, 2, 2, 1]  # start, two full batches, the rest at exit
        commits.clear()
        write(tmp_path / "b", list("abc"), commit_every=100, commit_seconds=0)
        assert commits == [0, 1, 1, 1, 0]  # every episode (then an empty final commit)
    finally:
        Journal.commit = orig


def test_interrupt_inside_save_rolls_back_and_while_adding_keeps_saved(tmp_path):
    root = tmp_path / "ds"
    with pytest.raises(KeyboardInterrupt):
        with session(root, commit_every=1) as s:
            s.add_episode([{}], {"name": "a"}, features=FEATURES)

            def frames():
                yield {}
                raise KeyboardInterrupt

            s.add_episode(frames(), {"name": "b"})
    assert [e["name"] for e in Journal.load(root).episodes] == ["a"]

    orig = FakeWriter.save_episode

    def broken_save(self):
        orig(self)  # the episode's file is written, then the process is interrupted
        raise KeyboardInterrupt

    FakeWriter.save_episode = broken_save
    try:
        with pytest.raises(KeyboardInterrupt):
            with session(root, commit_every=1) as s:
                s.add_episode([{}], {"name": "b"})
    finally:
        FakeWriter.save_episode = orig
    assert [e["name"] for e in Journal.load(root).episodes] == ["a"]
    assert sorted(p.name for p in (root / "data").iterdir()) == ["episode_0.json"]  # rolled back
    write(root, ["a", "b"])
    assert [e["name"] for e in Journal.load(root).episodes] == ["a", "b"]


def test_file_identity_sees_same_size_other_content(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    big = os.urandom(3 << 20)
    a.write_bytes(big)
    b.write_bytes(big[:-1] + bytes([big[-1] ^ 1]))  # same size, last byte differs
    c.write_bytes(big)
    assert file_identity(a) == file_identity(c)
    assert file_identity(a) != file_identity(b)
    assert file_identity(a).startswith(f"{3 << 20}:")
    small = tmp_path / "s"
    small.write_bytes(b"x" * 10)
    os.utime(small, (time.time() - 100, time.time() - 100))
    assert file_identity(small) == file_identity(small)
