"""Every frame of a LeRobot dataset's videos against its table, without decoding.

LeRobot's streaming encoder (`StreamingVideoEncoder.feed_frame`) drops a frame when its queue is
full, which happens under CPU load, and only logs it: the episode's video is then shorter than its
table, `to_timestamp` (taken from the video's duration) moves with it, and every later frame of the
episode decodes one step late until LeRobot's tolerance check fails at training time. Decoding
every frame to find that out is too slow; the packets' presentation times say it too. PyAV reads
them by demuxing alone.

For each episode and video key, the frames of the episode are the packets of the video file with
times in [from_timestamp, to_timestamp) (LeRobot's episode metadata), less half a frame period
at each end; there must be one per table row, and packet k must sit at `from_timestamp +
timestamp[k]` within half a frame period (LeRobot decodes with a tolerance of one period).

    problems = check_episode_videos(root, [3, 4])   # [] when every frame is where the table says
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path

import av
import numpy as np

logger = logging.getLogger(__name__)

INFO = "meta/info.json"


def packet_times(path: Path) -> np.ndarray:
    """Presentation times (s, sorted) of the packets of the first video stream of `path`."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        base = float(stream.time_base)
        pts = [p.pts for p in container.demux(stream) if p.pts is not None and p.size > 0]
    return np.sort(np.asarray(pts, dtype=np.float64)) * base


def _table_times(root: Path, info: dict, ep: dict, cache: dict) -> np.ndarray:
    """The table's `timestamp` column of one episode (rows dataset_from_index .. to_index)."""
    import pyarrow.parquet as pq

    rel = info["data_path"].format(chunk_index=ep["data/chunk_index"], file_index=ep["data/file_index"])
    if rel not in cache:
        cache[rel] = pq.read_table(root / rel, columns=["index", "timestamp"]).to_pandas()
    df = cache[rel]
    rows = df[(df["index"] >= ep["dataset_from_index"]) & (df["index"] < ep["dataset_to_index"])]
    return rows.sort_values("index")["timestamp"].to_numpy(np.float64)


def video_keys(info: dict) -> list[str]:
    return [k for k, ft in info["features"].items() if ft["dtype"] == "video"]


def episode_window(times: np.ndarray, from_s: float, to_s: float, fps: float) -> np.ndarray:
    """The packet times that belong to an episode stored at [from_s, to_s) of its file."""
    half = 0.5 / fps
    return times[(times >= from_s - half) & (times < to_s - half)]


def compare_frames(window: np.ndarray, from_s: float, table: np.ndarray, fps: float) -> str | None:
    """What is wrong with an episode's video frames (`window`) against its table times, or None."""
    if len(window) != len(table):
        return f"expected {len(table)} frames (one per table row), found {len(window)}"
    off = np.abs(window - (from_s + table))
    bad = np.flatnonzero(off > 0.5 / fps)
    if bad.size:
        k = int(bad[0])
        return (
            f"expected frame {k} at {from_s + table[k]:.4f} s (timestamp {table[k]:.4f} s), "
            f"found the video's frame {k} at {window[k]:.4f} s"
        )
    return None


def check_episode_videos(root: Path, episodes: Sequence[int] | None = None) -> list[str]:
    """Problems (one line each: episode, video key, file, expected, found) of the episodes'
    videos against the table; [] when all agree, or when the dataset has no video (or no
    `meta/info.json` yet). `episodes`: episode indices, None for all."""
    root = Path(root)
    if not (root / INFO).is_file():
        return []
    info = json.loads((root / INFO).read_text())
    keys = video_keys(info)
    if not keys:
        return []
    from lerobot.datasets.io_utils import load_episodes

    meta = load_episodes(root)
    wanted = range(len(meta)) if episodes is None else episodes
    fps = float(info["fps"])
    problems, packets, tables = [], {}, {}
    for i in wanted:
        if i >= len(meta):
            problems.append(f"episode {i}: expected its row in meta/episodes, found {len(meta)} episodes")
            continue
        ep = meta[int(i)]
        table = _table_times(root, info, ep, tables)
        if len(table) != ep["length"]:
            problems.append(
                f"episode {i}: expected {ep['length']} table rows (its length), found {len(table)}"
            )
            continue
        for key in keys:
            chunk, file = ep.get(f"videos/{key}/chunk_index"), ep.get(f"videos/{key}/file_index")
            from_s, to_s = ep.get(f"videos/{key}/from_timestamp"), ep.get(f"videos/{key}/to_timestamp")
            if None in (chunk, file, from_s, to_s):
                problems.append(f"episode {i} '{key}': expected its video in meta/episodes, found none")
                continue
            rel = info["video_path"].format(video_key=key, chunk_index=chunk, file_index=file)
            if not (root / rel).is_file():
                problems.append(f"episode {i} '{key}': expected the video file {rel}, found no file")
                continue
            if rel not in packets:
                packets[rel] = packet_times(root / rel)
            window = episode_window(packets[rel], from_s, to_s, fps)
            what = compare_frames(window, from_s, table, fps)
            if what:
                problems.append(f"episode {i} '{key}' ({rel}, {from_s:.4f}-{to_s:.4f} s): {what}")
    return problems


