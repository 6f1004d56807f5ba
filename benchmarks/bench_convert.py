"""Benchmark (not a test): conversion throughput, and the latent cache's effect on training.

    python benchmarks/bench_convert.py [--episodes 2] [--frames 150] [--codecs libsvtav1,h264]
        [--train-steps 10] [--preset tiny] [--work /tmp/feelworld_bench] [--commit-cost]

1. Conversion: synthetic Imeta-Y1 recordings with 3 cameras at 640x480 (JPEG in HDF5, 30 Hz) and
   two 256-point tactile clouds, converted to 6 fps with each video codec. Reports raw frames/s
   and the multiple of real time (seconds of recording converted per second of wall time).
2. Training: forward + backward + optimiser step of FeelWorldPolicy on batches from the video
   dataset (decode video, run the frozen encoders every step) and from its latent cache
   (`feelworld-cache-latents`), same batch size and window. Reports steps/s and where time goes.
3. With --commit-cost: the same conversion committed after every episode (`--commit-seconds 0`)
   against the default (every 10 episodes or 60 s), and the files each leaves: the price of the
   finest resume granularity.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import time
from pathlib import Path

import torch

from dataset_tools.cache_latents import build_policy, cache_latents
from dataset_tools.convert import ConvertConfig, convert
from dataset_tools.synth import SynthConfig, generate
from lerobot_feelworld.video import video_backend


def machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, torch threads {torch.get_num_threads()}, no GPU used"


def bench_convert(raw: Path, work: Path, codec: str, workers: int, episodes: int, frames: int, **cfg) -> dict:
    root = work / f"ds_{codec}_w{workers}{'_' + '_'.join(f'{k}{v}' for k, v in cfg.items()) if cfg else ''}"
    if root.exists():
        shutil.rmtree(root)  # our own benchmark output
    t0 = time.perf_counter()
    rep = convert(
        ConvertConfig(
            raw_dir=raw,
            repo_id="bench/feelworld",
            root=root,
            vcodec=codec,
            workers=workers,
            progress=False,
            **cfg,
        )
    )
    wall = time.perf_counter() - t0
    raw_frames = episodes * frames
    return {
        "codec": codec,
        "workers": workers,
        "wall_s": wall,
        "raw_fps": raw_frames / wall,
        "out_fps": rep.frames / wall,
        "x_realtime": raw_frames / 30.0 / wall,
        "root": root,
    }


def _loader(repo_id, root, policy, batch_size):
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id, root=root)
    ds = LeRobotDataset(
        repo_id,
        root=root,
        delta_timestamps=resolve_delta_timestamps(policy.config, meta),
        video_backend=video_backend(),
    )
    g = torch.Generator().manual_seed(0)
    return meta, torch.utils.data.DataLoader(
        ds, batch_size=batch_size, shuffle=True, num_workers=0, drop_last=True, generator=g
    )


def bench_train(repo_id: str, root: Path, policy, steps: int, batch_size: int) -> dict:
    from lerobot_feelworld.processor_feelworld import make_feelworld_pre_post_processors

    meta, loader = _loader(repo_id, root, policy, batch_size)
    pre, _ = make_feelworld_pre_post_processors(policy.config, dataset_stats=meta.stats)
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    policy.train()
    data_s = step_s = 0.0
    done = 0
    it = iter(loader)
    warm = 2
    while done < steps + warm:
        t0 = time.perf_counter()
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            batch = next(it)
        batch = pre(batch)
        t1 = time.perf_counter()
        loss, _ = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        t2 = time.perf_counter()
        if done >= warm:
            data_s += t1 - t0
            step_s += t2 - t1
        done += 1
    total = data_s + step_s
    return {
        "steps_per_s": steps / total,
        "data_s_per_step": data_s / steps,
        "compute_s_per_step": step_s / steps,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--codecs", default="libsvtav1,h264")
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--train-steps", type=int, default=10)
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--work", type=Path, default=Path("/tmp/feelworld_bench"))
    ap.add_argument("--commit-cost", action="store_true", help="also time a commit after every episode")
    args = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    args.work.mkdir(parents=True, exist_ok=True)
    raw = args.work / "raw"
    if not raw.exists():
        t0 = time.perf_counter()
        generate(
            raw,
            args.episodes,
            SynthConfig(frames=args.frames, height=args.height, width=args.width, points=256),
        )
        print(f"synthesised {args.episodes} x {args.frames} raw frames in {time.perf_counter() - t0:.1f} s")
    print(f"machine: {machine()}")
    print(
        f"recording: {args.episodes} episodes x {args.frames} frames at 30 Hz = {args.episodes * args.frames / 30:.1f} s, "
        f"3 cameras {args.width}x{args.height} JPEG, 2 x 256-point tactile clouds -> 6 fps"
    )
    results = []
    for codec in args.codecs.split(","):
        for w in (int(x) for x in args.workers.split(",")):
            r = bench_convert(raw, args.work, codec, w, args.episodes, args.frames)
            results.append(r)
            print(
                f"convert  codec={codec:10s} workers={w}: {r['wall_s']:6.1f} s  {r['raw_fps']:6.1f} raw frames/s  "
                f"{r['out_fps']:5.1f} output frames/s  {r['x_realtime']:.2f}x real time"
            )

    if args.commit_cost:
        codec = args.codecs.split(",")[0]
        for label, kw in (("default commits", {}), ("commit every episode", {"commit_seconds": 0.0})):
            r = bench_convert(raw, args.work, codec, 1, args.episodes, args.frames, **kw)
            files = sum(
                1 for p in r["root"].rglob("*") if p.is_file() and ".feelworld_convert" not in p.parts
            )
            print(
                f"convert  codec={codec:10s} {label:22s}: {r['wall_s']:6.1f} s  {r['raw_fps']:6.1f} raw frames/s  {files} dataset files"
            )

    if args.train_steps <= 0:
        return
    src = results[-1]["root"]
    cams = ["cam_high", "cam_left_wrist"]
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("bench/feelworld", root=src)
    policy = build_policy(meta.features, preset=args.preset, cameras=cams)
    cache = args.work / f"cache_{args.preset}"
    if cache.exists():
        shutil.rmtree(cache)
    t0 = time.perf_counter()
    c = cache_latents("bench/feelworld", src, cache, policy, progress=False)
    print(
        f"cache latents ({args.preset} encoders): {c['frames_now']} frames in {time.perf_counter() - t0:.1f} s, shapes {c['latent_shapes']}"
    )

    torch.manual_seed(0)
    video_policy = build_policy(meta.features, preset=args.preset, cameras=cams)
    r_img = bench_train("bench/feelworld", src, video_policy, args.train_steps, args.batch_size)
    cmeta = LeRobotDatasetMetadata("bench/feelworld_latents", root=cache)
    torch.manual_seed(0)
    latent_policy = build_policy(cmeta.features, preset=args.preset, cameras=cams)
    latent_policy.check_latent_cache(cache)
    r_lat = bench_train("bench/feelworld_latents", cache, latent_policy, args.train_steps, args.batch_size)
    for name, r in (("video + encoders", r_img), ("latent cache", r_lat)):
        print(
            f"train {args.preset} batch={args.batch_size} window={video_policy.config.window} from {name:16s}: "
            f"{r['steps_per_s']:.2f} steps/s (data {r['data_s_per_step'] * 1e3:.0f} ms, compute {r['compute_s_per_step'] * 1e3:.0f} ms per step)"
        )
    print(f"latent cache speed-up: {r_lat['steps_per_s'] / r_img['steps_per_s']:.2f}x")


if __name__ == "__main__":
    main()
