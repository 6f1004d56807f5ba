"""Export a converted v3.0 dataset to the LeRobot v2.1 layout, for older toolchains.

v2.1 stores one parquet file and one mp4 per episode and its metadata as JSON lines:

    meta/info.json              codebase_version "v2.1", per-episode path templates
    meta/episodes.jsonl         {"episode_index", "tasks", "length"}
    meta/tasks.jsonl            {"task_index", "task"}
    meta/episodes_stats.jsonl   {"episode_index", "stats": {key: {min, max, mean, std, count}}}
    meta/feelworld_episodes.jsonl   this project's per-episode records, copied as they are
    data/chunk-XXX/episode_XXXXXX.parquet
    videos/chunk-XXX/<video_key>/episode_XXXXXX.mp4

Data rows are copied unchanged (tactile clouds stay lossless). Videos are cut out of the v3.0
files by decoding them and re-encoding each episode with the same codec (a second lossy pass;
the v3.0 dataset next to the export keeps the first). LeRobot's own
`convert_dataset_v21_to_v30` reads the result back; a test checks it.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from lerobot_feelworld.goals import EPISODES_FILE

logger = logging.getLogger(__name__)

V21 = "v2.1"
V21_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
V21_VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
MARKER = ".feelworld_v21_export"
_ENCODERS = {"av1": "libsvtav1", "h264": "libx264", "hevc": "libx265"}


def _jsonl(path: Path, rows: list[dict]) -> None:
    with open(path, "w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")


def _tolist(v):
    """Parquet list columns come back as (nested) object arrays: make plain lists."""
    if isinstance(v, np.ndarray):
        return [_tolist(x) for x in v] if v.dtype == object else v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _unflatten_stats(row: dict) -> dict:
    stats: dict[str, dict] = {}
    for col, val in row.items():
        if not col.startswith("stats/"):
            continue
        key, stat = col[len("stats/") :].rsplit("/", 1)
        stats.setdefault(key, {})[stat] = _tolist(val)
    return stats


def _plain_arrow(table: pa.Table) -> pa.Table:
    """Store (N, 3) features as plain nested lists, without `datasets`' Array2D extension type.

    LeRobot's `convert_dataset_v21_to_v30` concatenates episode files with pandas, and pandas
    cannot concatenate the extension dtype that `datasets` maps Array2D to (AttributeError in
    `PandasArrayExtensionDtype.__eq__`). The plain list layout holds the same float32 values and
    LeRobot casts it back to Array2D from `info.json` when it loads the data.
    """
    cols = []
    for col in table.columns:
        chunks = [c.storage if isinstance(c, pa.ExtensionArray) else c for c in col.chunks]
        cols.append(pa.chunked_array(chunks) if chunks else col)
    return pa.Table.from_arrays(cols, names=table.column_names)


def _decode_frames(path: Path) -> tuple[list[np.ndarray], list[float]]:
    frames, times = [], []
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        for fr in c.decode(s):
            frames.append(fr.to_ndarray(format="rgb24"))
            times.append(float(fr.pts * s.time_base))
    return frames, times


def _encode(frames: list[np.ndarray], path: Path, fps: int, codec: str, pix_fmt: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as c:
        s = c.add_stream(_ENCODERS.get(codec, codec), rate=Fraction(fps), options={"g": "2"})
        s.width, s.height, s.pix_fmt = w, h, pix_fmt
        for img in frames:
            for pkt in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)


def _remove_own_export(dst: Path) -> None:
    if not (dst / MARKER).is_file():
        raise FileExistsError(
            f"{dst} exists and is not a v2.1 export made by feelworld-convert; choose another --root"
        )
    for p in sorted(dst.rglob("*"), key=lambda p: -len(p.parts)):
        p.unlink() if p.is_file() else p.rmdir()
    dst.rmdir()


def _episodes_table(src: Path) -> pd.DataFrame:
    ep_files = sorted((src / "meta/episodes").glob("*/*.parquet"))
    return pd.concat([pd.read_parquet(f) for f in ep_files], ignore_index=True).sort_values("episode_index")


def _start_export(src: Path, dst: Path) -> Path:
    """A fresh `<dst>.partial` folder (a left-over one of our own is removed first)."""
    tmp = dst.with_name(dst.name + ".partial")
    if tmp.exists():
        _remove_own_export(tmp)
    (tmp / "meta").mkdir(parents=True)
    (tmp / MARKER).write_text("v2.1 export of " + str(src) + "\n")
    return tmp


def _export_data(src: Path, tmp: Path, episodes: pd.DataFrame, chunks_size: int) -> tuple[list, list]:
    """One parquet per episode, rows unchanged. Returns the episodes.jsonl and stats rows."""
    tables = [pq.read_table(f) for f in sorted((src / "data").glob("*/*.parquet"))]
    data = _plain_arrow(pa.concat_tables(tables).combine_chunks())
    ep_col = data.column("episode_index").to_numpy()
    ep_rows, stats_rows = [], []
    for _, ep in episodes.iterrows():
        i = int(ep["episode_index"])
        out = tmp / V21_DATA_PATH.format(episode_chunk=i // chunks_size, episode_index=i)
        out.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(data.filter(pa.array(ep_col == i)), out)
        ep_rows.append(
            {"episode_index": i, "tasks": [str(t) for t in ep["tasks"]], "length": int(ep["length"])}
        )
        stats_rows.append({"episode_index": i, "stats": _unflatten_stats(ep.to_dict())})
    return ep_rows, stats_rows


def _export_videos(src: Path, tmp: Path, info: dict, key: str, episodes: pd.DataFrame) -> None:
    """Decode each v3.0 file of `key` once, cut by the episodes' timestamps, re-encode per episode."""
    chunks_size, fps = int(info["chunks_size"]), int(info["fps"])
    vinfo = info["features"][key].get("info", {})
    codec = vinfo.get("video.codec", "av1")
    pix_fmt = vinfo.get("video.pix_fmt", "yuv420p")
    decoded: dict[Path, tuple[list, list]] = {}
    for _, ep in episodes.iterrows():
        i = int(ep["episode_index"])
        vf = src / info["video_path"].format(
            video_key=key,
            chunk_index=int(ep[f"videos/{key}/chunk_index"]),
            file_index=int(ep[f"videos/{key}/file_index"]),
        )
        if vf not in decoded:
            decoded = {vf: _decode_frames(vf)}  # files are visited in order: keep one in memory
        frames, times = decoded[vf]
        t0, n = float(ep[f"videos/{key}/from_timestamp"]), int(ep["length"])
        first = int(np.argmin(np.abs(np.asarray(times) - t0)))
        clip = frames[first : first + n]
        if len(clip) != n:
            raise RuntimeError(
                f"{vf}: episode {i} of '{key}': expected {n} frames from {t0:.3f} s, found {len(clip)}"
            )
        out = tmp / V21_VIDEO_PATH.format(episode_chunk=i // chunks_size, video_key=key, episode_index=i)
        _encode(clip, out, fps, codec, pix_fmt)


def _write_v21_meta(tmp: Path, info: dict, tasks: pd.DataFrame, ep_rows: list, stats_rows: list) -> None:
    chunks_size = int(info["chunks_size"])
    video_keys = [k for k, ft in info["features"].items() if ft["dtype"] == "video"]
    n_eps = len(ep_rows)
    v21_info = {k: v for k, v in info.items() if k not in ("data_files_size_in_mb", "video_files_size_in_mb")}
    v21_info.update(
        codebase_version=V21,
        data_path=V21_DATA_PATH,
        video_path=V21_VIDEO_PATH if video_keys else None,
        total_chunks=max(1, (n_eps + chunks_size - 1) // chunks_size),
        total_videos=n_eps * len(video_keys),
    )
    for ft in v21_info["features"].values():
        if ft["dtype"] != "video":
            ft.pop("fps", None)
    (tmp / "meta/info.json").write_text(json.dumps(v21_info, indent=4))
    _jsonl(tmp / "meta/episodes.jsonl", ep_rows)
    _jsonl(tmp / "meta/episodes_stats.jsonl", stats_rows)
    _jsonl(
        tmp / "meta/tasks.jsonl", [{"task_index": int(r.task_index), "task": t} for t, r in tasks.iterrows()]
    )


def export_v21(src: Path, dst: Path) -> Path:
    """Write the v2.1 layout of the v3.0 dataset at `src` into `dst` (atomically replaced)."""
    src, dst = Path(src), Path(dst)
    info = json.loads((src / "meta/info.json").read_text())
    episodes = _episodes_table(src)
    tmp = _start_export(src, dst)
    ep_rows, stats_rows = _export_data(src, tmp, episodes, int(info["chunks_size"]))
    for key in (k for k, ft in info["features"].items() if ft["dtype"] == "video"):
        _export_videos(src, tmp, info, key, episodes)
    _write_v21_meta(tmp, info, pd.read_parquet(src / "meta/tasks.parquet"), ep_rows, stats_rows)
    if (src / EPISODES_FILE).is_file():  # same episode indices in both layouts
        shutil.copy2(src / EPISODES_FILE, tmp / EPISODES_FILE)
    if dst.exists():
        _remove_own_export(dst)
    os.replace(tmp, dst)
    logger.info("wrote the v2.1 layout of %s to %s (%d episodes)", src, dst, len(ep_rows))
    return dst
