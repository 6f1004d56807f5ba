"""feelworld-cache-latents: run the frozen encoders once over a dataset and store the latents.

The cache is a derived LeRobot dataset (v3.0, same fps, same episodes and frames, in order) at
`--out-root` with:

    observation.latent.visual            float32 (S, D_v)  V-JEPA 2 tokens of every camera, pooled,
                                                           concatenated in the policy's camera order
    observation.latent.tactile.<sensor>  float32 (d_tau,)  tactile encoder output h_t
    observation.state, action, observation.contact, observation.slip   copied unchanged
    meta/feelworld_latents.json          which encoders made it (`FeelWorldPolicy.encoder_fingerprint()`),
                                         from which dataset, with which policy config
    meta/stats.json                      LeRobot's statistics, with the latents' mean and std
                                         recomputed exactly (`exact_latent_stats`)

LeRobot's writer computes each feature's std as sqrt(E[x^2] - E[x]^2) in float32 over all but
the last axis: on latents whose mean is thousands of times their spread (a tactile encoder's,
seen 1 900-4 000x with the tiny preset) that loses most digits (seen: stds off by 22-40%). The
cache therefore replaces the latents' mean and std in `meta/stats.json` with float64 statistics
of the stored values, per last-axis dimension over frames and tokens, before its last commit;
`world.LatentNorm` reads them.

Images and point clouds are left out: training reads the latents instead of decoding video and
running the encoders every step. The policy refuses a cache whose recorded encoders differ from
its own (`FeelWorldPolicy.check_latent_cache`). The run is resumable exactly like
`feelworld-convert` (same commit journal): finished episodes are skipped, and a rerun with other
encoders into the same folder is refused.

    feelworld-cache-latents --repo-id user/name --root DATASET --out-root CACHE
        [--policy-path CKPT | --preset tiny --vision-encoder ID --tactile-encoder PATH --cameras a,b
                              --visual-pool-grid G]
        [--batch-size 32] [--device cpu]
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_feelworld import latent_cache
from lerobot_feelworld.features import (
    ACTION_KEY,
    LABEL_KEYS,
    STATE_KEY,
    TACTILE_LATENT_PREFIX,
    VISUAL_LATENT_KEY,
    as_points,
    is_tactile_key,
    latent_feature,
    tactile_points_of,
)
from lerobot_feelworld.latent_cache import LATENT_CACHE_INFO
from lerobot_feelworld.video import decode_episode, video_backend

from .journal import Journal, WriterSession

logger = logging.getLogger(__name__)

COPIED_KEYS = (STATE_KEY, ACTION_KEY, *LABEL_KEYS)


def build_policy(dataset_features: dict, *, policy_path: str | None = None, device: str = "cpu", **config):
    """The policy whose frozen encoders make the latents: a checkpoint, or a fresh config."""
    from lerobot.configs.types import FeatureType
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    if policy_path is not None:
        policy = FeelWorldPolicy.from_pretrained(policy_path)
    else:
        feats = dataset_to_policy_features(dataset_features)
        cfg = FeelWorldConfig(
            device=device,
            input_features={k: f for k, f in feats.items() if f.type is not FeatureType.ACTION},
            output_features={k: f for k, f in feats.items() if f.type is FeatureType.ACTION},
            **{k: v for k, v in config.items() if v is not None},
        )
        policy = FeelWorldPolicy(cfg)
    return policy.to(device).eval()


def _frames_batch(items: list[dict], keys: list[str]) -> dict[str, torch.Tensor]:
    return {k: torch.stack([it[k] for it in items]) for k in keys}


def episode_identities(src) -> dict[str, str]:
    """Identity of each source episode: a hash of its length, task, state and action.

    A resumed cache must cache the dataset it started on: a source root converted anew (other
    recordings, same episode count) gives other identities and is refused.
    """
    cols = [k for k in (STATE_KEY, ACTION_KEY) if k in src.meta.features]
    data = src.hf_dataset.with_format("numpy", columns=cols)[:]
    eps = src.meta.episodes
    out = {}
    for ep in range(src.num_episodes):
        lo, hi = int(eps[ep]["dataset_from_index"]), int(eps[ep]["dataset_to_index"])
        h = hashlib.sha256(f"{hi - lo}:{list(eps[ep]['tasks'])}".encode())
        for k in cols:
            h.update(np.ascontiguousarray(np.asarray(data[k][lo:hi], np.float32)).tobytes())
        out[f"episode_{ep}"] = h.hexdigest()[:32]
    return out


def _episode_items(src, ep: int, lo: int, hi: int, keys: list[str]):
    """Items of source frames [lo, hi) of episode `ep`: `keys` (and "task") as LeRobot's
    `__getitem__` gives them, in order.

    Each camera's video is decoded once, forward from the episode's start (`video_check.
    decode_episode`: frame k is the one within half a frame period of `from_timestamp +
    timestamp[k]`, as the converter checks it). Not `src[i]`: LeRobot's PyAV fallback seeks and
    decodes anew for every frame and requires every frame within 1e-4 s of where the table puts
    it, which fails (`FrameTimestampError`) on frames whose presentation time sits off that grid
    in the episode's concatenated video file, though they are the right frames.
    """
    table_keys = [k for k in keys if k not in src.meta.video_keys]
    rows = src.hf_dataset[lo:hi]  # one formatted read of the episode's rows
    times = np.asarray([float(t) for t in rows["timestamp"]], np.float64)
    meta = src.meta.episodes[ep]
    videos = {
        k: decode_episode(
            src.root / src.meta.get_video_file_path(ep, k), meta[f"videos/{k}/from_timestamp"], times, src.fps
        )
        for k in keys
        if k in src.meta.video_keys
    }
    for j in range(hi - lo):
        item = {k: rows[k][j] for k in table_keys}
        for k, frames in videos.items():  # (H, W, 3) uint8 -> (3, H, W) float in [0, 1], as LeRobot
            item[k] = torch.from_numpy(next(frames)).permute(2, 0, 1).float() / 255
        item["task"] = src.meta.tasks.iloc[int(rows["task_index"][j])].name
        yield item


def _encode_episode(src, policy, ep: int, lo: int, hi: int, in_keys: list[str], batch_size: int):
    """Items of source frames [lo, hi) and their latents, encoded `batch_size` frames at a time."""
    device = next(policy.parameters()).device
    items_all, latents_all = [], []
    frames = _episode_items(src, ep, lo, hi, [*in_keys, *(k for k in COPIED_KEYS if k in src.meta.features)])
    for start in range(lo, hi, batch_size):
        items = [next(frames) for _ in range(start, min(start + batch_size, hi))]
        batch = {k: v.to(device) for k, v in _frames_batch(items, in_keys).items()}
        for k in batch:  # a flat (3N,) tactile storage back to (N, 3) for the encoder
            if is_tactile_key(k):
                batch[k] = as_points(batch[k], tactile_points_of(src.meta.features[k]))
        with torch.no_grad():
            lat = policy.world.raw_latents(batch)  # the encoders' own scale; the policy normalises
        items_all += [{k: v for k, v in it.items() if k not in src.meta.video_keys} for it in items]
        latents_all.append({k: v.float().cpu().numpy() for k, v in lat.items()})
    return items_all, {k: np.concatenate([d[k] for d in latents_all]) for k in latents_all[0]}


def _cache_features(src, copied: list[str], lat: dict[str, np.ndarray]) -> dict:
    features = {k: dict(src.meta.features[k]) for k in copied}
    for k, v in lat.items():
        features[k] = latent_feature(v.shape[1:])
    return features


def _cache_frames(src, items: list[dict], lat: dict[str, np.ndarray], copied: list[str]):
    for j, it in enumerate(items):
        frame = {k: np.asarray(it[k], np.float32).reshape(src.meta.features[k]["shape"]) for k in copied}
        frame.update({k: v[j] for k, v in lat.items()})
        frame["task"] = it["task"]
        yield frame


def exact_latent_stats(root: Path) -> dict[str, dict[str, np.ndarray]]:
    """Mean and population std (D,) of every latent feature of the dataset at `root`, per
    last-axis dimension over frames and every other axis (a visual latent's tokens), from its
    parquet files in float64 (sums shifted by the first file's mean, so nothing cancels)."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    features = json.loads((Path(root) / "meta" / "info.json").read_text())["features"]
    keys = [k for k in features if k.startswith((VISUAL_LATENT_KEY, TACTILE_LATENT_PREFIX))]
    files = sorted((Path(root) / "data").rglob("*.parquet"))
    acc: dict[str, list] = {}  # key -> [shift, n, sum(x - shift), sum((x - shift)^2)]
    for path in files:
        table = pq.read_table(path, columns=keys)
        for key in keys:
            col = table.column(key).combine_chunks()
            while True:  # (S, D) are `datasets` Array2D (an extension of nested lists), (D,) lists
                if isinstance(col, pa.ExtensionArray):
                    col = col.storage
                elif pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type):
                    col = col.flatten()
                else:
                    break
            x = col.to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, features[key]["shape"][-1])
            if key not in acc:
                acc[key] = [x.mean(0), 0, 0.0, 0.0]
            d = x - acc[key][0]
            acc[key][1] += x.shape[0]
            acc[key][2] = acc[key][2] + d.sum(0)
            acc[key][3] = acc[key][3] + (d**2).sum(0)
    out = {}
    for key, (shift, n, s1, s2) in acc.items():
        mean = s1 / n
        out[key] = {"mean": shift + mean, "std": np.sqrt(np.maximum(s2 / n - mean**2, 0.0))}
    return out


def _write_exact_latent_stats(root: Path) -> None:
    """`exact_latent_stats` into `meta/stats.json` (mean and std; LeRobot's other entries kept)."""
    import json
    import os

    path = Path(root) / "meta" / "stats.json"
    stats = json.loads(path.read_text())
    exact = exact_latent_stats(root)
    for key, values in exact.items():
        stats[key]["mean"] = values["mean"].tolist()
        stats[key]["std"] = values["std"].tolist()
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(stats, indent=4))
    os.replace(tmp, path)
    logger.info("latent statistics of %s recomputed in float64 (%s)", path, ", ".join(exact))


def cache_latents(
    repo_id: str,
    root: Path,
    out_root: Path,
    policy,
    *,
    out_repo_id: str | None = None,
    batch_size: int = 32,
    commit_every: int = 10,
    commit_seconds: float = 60.0,
    overwrite: bool = False,
    progress: bool = True,
) -> dict:
    """Write (or resume) the latent cache of the dataset at `root` into `out_root`."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, out_root = Path(root), Path(out_root)
    out_repo_id = out_repo_id or f"{repo_id}_latents"
    src = LeRobotDataset(repo_id, root=root, video_backend=video_backend())
    fingerprint = policy.world.fingerprint()
    in_keys = list(policy.camera_keys) + [k for k in src.meta.features if is_tactile_key(k)]
    copied = [k for k in COPIED_KEYS if k in src.meta.features]
    info = {
        "encoders": fingerprint,
        "source": {
            "repo_id": repo_id,
            "root": str(root),
            "episodes": src.num_episodes,
            "frames": src.num_frames,
            "fps": src.fps,
            "codebase_version": src.meta.info.codebase_version,
        },
        "inputs": in_keys,
        "policy_config": {"type": policy.config.type, "preset": getattr(policy.config, "preset", None)},
    }

    def check_existing(journal: Journal) -> None:
        made = latent_cache.read_info(out_root)
        if made["encoders"] != fingerprint:
            raise ValueError(
                f"{out_root} holds latents made by other encoders ({made['encoders']}); this run uses "
                f"{fingerprint}. Write the new cache into another --out-root."
            )
        if made["source"]["root"] != str(root) or made["source"]["repo_id"] != repo_id:
            raise ValueError(f"{out_root} caches {made['source']['root']}, not {root}")

    def create(features: dict):
        dst = LeRobotDataset.create(
            out_repo_id, src.fps, features, root=out_root, robot_type=src.meta.robot_type, use_videos=False
        )
        latent_cache.write_info(out_root, info)
        return dst

    session = WriterSession(
        out_root,
        tool="feelworld-cache-latents",
        settings={"source": str(root)},
        create=create,
        resume=lambda: LeRobotDataset.resume(out_repo_id, root=out_root),
        sources=episode_identities(src),
        overwrite=overwrite,
        commit_every=commit_every,
        commit_seconds=commit_seconds,
        check_existing=check_existing,
    )
    t0 = time.perf_counter()
    frames_done = cached_now = 0
    eps = src.meta.episodes
    with session:
        todo = [i for i in range(src.num_episodes) if f"episode_{i}" not in session.done]
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(todo), unit="ep", desc="caching latents")
        try:
            for ep in todo:
                lo, hi = int(eps[ep]["dataset_from_index"]), int(eps[ep]["dataset_to_index"])
                items, lat = _encode_episode(src, policy, ep, lo, hi, in_keys, batch_size)
                session.add_episode(
                    _cache_frames(src, items, lat, copied),
                    {"name": f"episode_{ep}", "source_episode": ep, "frames": hi - lo},
                    features=_cache_features(src, copied, lat),
                )
                cached_now += 1
                frames_done += hi - lo
                if bar is not None:
                    bar.set_postfix_str(f"{frames_done / max(time.perf_counter() - t0, 1e-9):.1f} frames/s")
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
        # Every episode is in: exact latent statistics, committed with the cache (the session's
        # last commit snapshots stats.json, so a rerun's rollback keeps them).
        session.commit()
        _write_exact_latent_stats(out_root)
    journal = session.journal
    return {
        "root": str(out_root),
        "episodes": len(journal.episodes) if journal else 0,
        "cached_now": cached_now,
        "frames_now": frames_done,
        "seconds": time.perf_counter() - t0,
        "latent_shapes": {
            k: v["shape"]
            for k, v in journal.state["features"].items()
            if k.startswith((VISUAL_LATENT_KEY, TACTILE_LATENT_PREFIX))
        }
        if journal
        else {},
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="feelworld-cache-latents", description=__doc__.split("\n\n")[0])
    ap.add_argument("--repo-id", required=True)
    ap.add_argument("--root", type=Path, required=True, help="the converted dataset")
    ap.add_argument("--out-root", type=Path, required=True, help="the cache (a derived LeRobot dataset)")
    ap.add_argument("--out-repo-id", default=None, help="default: <repo-id>_latents")
    ap.add_argument("--policy-path", default=None, help="FeelWorld checkpoint whose encoders to use")
    ap.add_argument("--preset", default="tiny", help="without --policy-path: the config preset")
    ap.add_argument("--vision-encoder", default=None, help="V-JEPA 2 Hub id or local path")
    ap.add_argument("--tactile-encoder", default=None, help="tactile encoder safetensors")
    ap.add_argument("--cameras", default=None, help="comma-separated cameras, in the policy's order")
    ap.add_argument(
        "--visual-pool-grid",
        type=int,
        default=None,
        help="without --policy-path: tokens per side of each view's pooled grid (default: the preset's)",
    )
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--commit-every", type=int, default=10, help="episodes between commits")
    ap.add_argument("--commit-seconds", type=float, default=60.0, help="also commit after this many seconds")
    ap.add_argument(
        "--overwrite", action="store_true", help="discard an existing cache whose source changed, write anew"
    )
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if args.policy_path is not None and args.visual_pool_grid is not None:
        ap.error("--visual-pool-grid sets up a fresh config; a --policy-path checkpoint has its own grid")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(args.repo_id, root=args.root)
    policy = build_policy(
        meta.features,
        policy_path=args.policy_path,
        device=args.device,
        preset=args.preset,
        vision_encoder=args.vision_encoder,
        tactile_encoder=args.tactile_encoder,
        cameras=args.cameras.split(",") if args.cameras else None,
        visual_pool_grid=args.visual_pool_grid,
    )
    out = cache_latents(
        args.repo_id,
        args.root,
        args.out_root,
        policy,
        out_repo_id=args.out_repo_id,
        batch_size=args.batch_size,
        commit_every=args.commit_every,
        commit_seconds=args.commit_seconds,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    print(
        f"latent cache {out['root']}: {out['episodes']} episodes ({out['cached_now']} now, "
        f"{out['frames_now']} frames in {out['seconds']:.1f} s); latents {out['latent_shapes']}; "
        f"encoders recorded in meta/{LATENT_CACHE_INFO}"
    )


if __name__ == "__main__":
    main()
