"""Data loading from a latent cache against training from latents, on the CPU.

Builds a small latent cache with the stock tools (`feelworld-synth` recordings ->
`feelworld-convert` -> `feelworld-cache-latents`, `tiny` preset, random-initialised encoders),
then times:

1. loading: the stock `LeRobotDataset` (with the delta timestamps the policy asks for, as
   `lerobot.datasets.factory.make_dataset` resolves them for `lerobot-train`) through a
   `torch.utils.data.DataLoader` (shuffled, `--workers` workers), samples/s;
2. loading, split per item: the share of `__getitem__` spent in the delta-index column reads;
3. training from latents in-process, exactly what `bench_plan.py --train` measures
   (`bench_plan.bench_training`: forward, the R = 4 rollout, backward, AdamW), samples/s;
4. loading as `--policy.in_memory_latents=true` does: LeRobot's single frames plus the windows the
   policy gathers from the cache in memory (`latent_windows.LatentWindows`), samples/s;

and reports training / loading: how many times faster the model consumes samples than the stock
loader gives them (above 1: training waits on data).

    python benchmarks/bench_latent_loading.py [--episodes 8 --frames 300 --batch-size 8 --batches 20]
        [--workers 0] [--preset tiny] [--json out.json] [--work DIR]
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_plan, as the other scripts do

REPO = "bench/latents"
CAMS = ("cam_high", "cam_left_wrist")


def build_cache(work: Path, episodes: int, frames: int, preset: str) -> Path:
    """A latent cache of `episodes` synthetic recordings of `frames` raw 30 Hz frames each."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from dataset_tools import convert as conv
    from dataset_tools.cache_latents import build_policy, cache_latents
    from dataset_tools.synth import SynthConfig, generate

    raw, root, cache = work / "raw", work / "ds", work / "cache"
    if (cache / "meta" / "info.json").is_file():
        return cache
    generate(raw, episodes, SynthConfig(frames=frames, height=48, width=64, points=64, cameras=CAMS))
    conv.main(
        ["--raw-dir", str(raw), "--repo-id", REPO, "--root", str(root), "--vcodec", "h264", "--no-progress"]
    )
    meta = LeRobotDatasetMetadata(REPO, root=root)
    policy = build_policy(meta.features, preset=preset, cameras=list(CAMS))
    cache_latents(REPO, root, cache, policy, out_repo_id=f"{REPO}_latents", progress=False)
    return cache


def stock_dataset(cache: Path, preset: str):
    """The dataset `lerobot-train --policy.type=feelworld` builds on the cache."""
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
    from lerobot_feelworld.video import video_backend

    meta = LeRobotDatasetMetadata(f"{REPO}_latents", root=cache)
    feats = dataset_to_policy_features(meta.features)
    cfg = FeelWorldConfig(
        preset=preset,
        device="cpu",
        cameras=list(CAMS),
        input_features={k: f for k, f in feats.items() if f.type is not FeatureType.ACTION},
        output_features={k: f for k, f in feats.items() if f.type is FeatureType.ACTION},
    )
    delta = resolve_delta_timestamps(cfg, meta)
    ds = LeRobotDataset(f"{REPO}_latents", root=cache, delta_timestamps=delta, video_backend=video_backend())
    return ds, cfg


def time_loader(ds, batch_size: int, batches: int, workers: int) -> float:
    """Samples/s of a shuffled DataLoader over `ds` (after one warm-up batch)."""
    loader = torch.utils.data.DataLoader(
        ds,
        batch_size=batch_size,
        shuffle=True,
        num_workers=workers,
        generator=torch.Generator().manual_seed(0),
        drop_last=True,
    )
    it = iter(loader)
    next(it)
    t = time.perf_counter()
    n = 0
    for _ in range(batches):
        try:
            n += len(next(it)["index"])
        except StopIteration:
            it = iter(loader)
    return n / (time.perf_counter() - t)


def memory_loader(cache: Path, cfg):
    """What `--policy.in_memory_latents=true` loads: LeRobot's single frames (no delta indices),
    and the policy's windows from the cache held in memory."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    from lerobot_feelworld.latent_windows import LatentWindows
    from lerobot_feelworld.video import video_backend

    meta = LeRobotDatasetMetadata(f"{REPO}_latents", root=cache)
    ds = LeRobotDataset(f"{REPO}_latents", root=cache, video_backend=video_backend())
    keys = [k for k in cfg.input_features if k in meta.features] + ["action"]
    t = time.perf_counter()
    windows = LatentWindows.load(cache, keys, cfg.window_deltas, cfg.action_window_deltas, meta.stats)
    return ds, windows, time.perf_counter() - t


def time_memory_loader(ds, windows, batch_size: int, batches: int, workers: int) -> float:
    """Samples/s of single-frame batches plus their windows gathered in memory."""
    loader = torch.utils.data.DataLoader(
        ds, batch_size=batch_size, shuffle=True, num_workers=workers,
        generator=torch.Generator().manual_seed(0), drop_last=True,
    )  # fmt: skip
    it = iter(loader)
    windows.gather(next(it)["index"])
    t = time.perf_counter()
    n = 0
    for _ in range(batches):
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            batch = next(it)
        windows.gather(batch["index"])
        n += len(batch["index"])
    return n / (time.perf_counter() - t)


def time_item_parts(ds, items: int) -> dict:
    """Seconds per `__getitem__`, and per item in its parts: the row itself, the delta-index
    column reads (`_query_hf_dataset`), the padding masks."""
    reader = ds.reader if hasattr(ds, "reader") else ds
    g = torch.Generator().manual_seed(1)
    idx = torch.randint(0, len(ds), (items,), generator=g).tolist()
    t = time.perf_counter()
    for i in idx:
        ds[i]
    whole = (time.perf_counter() - t) / items
    t = time.perf_counter()
    for i in idx:
        ds.hf_dataset[i]
    row = (time.perf_counter() - t) / items
    t = time.perf_counter()
    for i in idx:
        item = ds.hf_dataset[i]
        q, _ = reader._get_query_indices(item["index"].item(), item["episode_index"].item())
        reader._query_hf_dataset(q)
    query = (time.perf_counter() - t) / items - row
    return {"getitem_s": whole, "row_s": row, "delta_columns_s": query}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--frames", type=int, default=300, help="raw 30 Hz frames per episode (6 fps: / 5)")
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--batches", type=int, default=20)
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--train-steps", type=int, default=3)
    ap.add_argument("--work", type=Path, default=None, help="keep the cache here (reused when present)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--build-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_latents_"))
    if args.build_only:
        build_cache(work, args.episodes, args.frames, args.preset)
        return

    import bench_plan

    t = time.perf_counter()
    # Built in a child process: the converter's encoder and writer threads, left in this process,
    # were seen to slow the training steps timed below about 70-fold on the 2-core CPU.
    argv = [sys.executable, __file__, "--build-only", "--work", str(work), "--episodes", str(args.episodes)]
    argv += ["--frames", str(args.frames), "--preset", args.preset]
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    cache = work / "cache"
    print(f"latent cache {cache} ({time.perf_counter() - t:.1f} s to build or find)")
    ds, cfg = stock_dataset(cache, args.preset)
    print(f"{ds.num_episodes} episodes, {ds.num_frames} frames; window {cfg.window} frames per sample")

    results = {"cpu_threads": torch.get_num_threads(), "batch_size": args.batch_size, "workers": args.workers}
    results["stock_loader_samples_per_s"] = time_loader(ds, args.batch_size, args.batches, args.workers)
    results["item_parts"] = time_item_parts(ds, 4 * args.batch_size)
    train = bench_plan.bench_training(
        args.preset, torch.device("cpu"), "float32", args.batch_size, args.train_steps
    )
    results["train_samples_per_s"] = train["samples_per_s_from_latents"]
    results["train_over_stock_loader"] = (
        results["train_samples_per_s"] / results["stock_loader_samples_per_s"]
    )
    mem_ds, windows, load_s = memory_loader(cache, cfg)
    results["memory_load_s"] = load_s
    results["memory_loader_samples_per_s"] = time_memory_loader(
        mem_ds, windows, args.batch_size, args.batches, args.workers
    )
    results["train_over_memory_loader"] = (
        results["train_samples_per_s"] / results["memory_loader_samples_per_s"]
    )

    def effective(load: float) -> float:  # loading then training, one after the other (0 workers)
        return 1.0 / (1.0 / load + 1.0 / results["train_samples_per_s"])

    for name in ("stock", "memory"):
        eff = effective(results[f"{name}_loader_samples_per_s"])
        results[f"{name}_train_step_samples_per_s"] = eff
        results[f"{name}_slowdown_vs_training"] = results["train_samples_per_s"] / eff

    parts = results["item_parts"]
    print(
        f"stock LeRobotDataset + DataLoader: {results['stock_loader_samples_per_s']:.1f} samples/s "
        f"({args.workers} workers); per item {parts['getitem_s'] * 1e3:.2f} ms, of which the row "
        f"{parts['row_s'] * 1e3:.2f} ms and the delta-index column reads {parts['delta_columns_s'] * 1e3:.2f} ms"
    )
    print(
        f"training from latents (bench_plan --train): {results['train_samples_per_s']:.1f} samples/s; "
        f"training / stock loading = {results['train_over_stock_loader']:.2f}x"
    )
    print(
        f"in memory (--policy.in_memory_latents=true): {results['memory_loader_samples_per_s']:.1f} samples/s "
        f"(cache loaded in {load_s:.2f} s); training / in-memory loading = {results['train_over_memory_loader']:.2f}x"
    )
    print(
        f"loading + training, samples/s: stock {results['stock_train_step_samples_per_s']:.1f} "
        f"({results['stock_slowdown_vs_training']:.2f}x slower than training alone), in memory "
        f"{results['memory_train_step_samples_per_s']:.1f} ({results['memory_slowdown_vs_training']:.2f}x; aim: 1.5x)"
    )
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
