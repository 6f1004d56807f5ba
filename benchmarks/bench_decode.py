"""Video decoding on the training loader: samples/s of `lerobot-train`'s data path (a
`LeRobotDataset` with the feelworld policy's context and horizon windows, a `DataLoader`) per
video backend, on a synthetic dataset written here (2 cameras, random-walk images so that the
codec has motion to encode).

    python benchmarks/bench_decode.py [--backends pyav torchcodec] [--vcodec libsvtav1] [--size 240 320] [--repeats 3]

torchcodec needs FFmpeg's shared libraries (`scripts/env.sh` installs them on Debian / Ubuntu);
a backend that cannot load is reported as such. Its figures decided the decoding backend
(docs/video_decoding.md).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig

CAMERAS = ("cam_high", "cam_right_wrist")
REPO = "local/bench_decode"


def write_dataset(root: Path, episodes: int, frames: int, hw: tuple[int, int], vcodec: str) -> Path:
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rng = np.random.default_rng(0)
    feats = F.build_features({c: hw for c in CAMERAS}, {}, use_videos=True)
    ds = LeRobotDataset.create(
        repo_id=REPO,
        fps=6,
        features=feats,
        root=root,
        robot_type="imeta_y1",
        rgb_encoder=RGBEncoderConfig(vcodec=vcodec),
    )
    try:
        for _ in range(episodes):
            base = rng.integers(0, 255, size=(*hw, 3)).astype(np.int16)
            for t in range(frames):
                img = np.clip(np.roll(base, 3 * t, axis=1) + rng.integers(-8, 8, size=base.shape), 0, 255)
                frame = {"task": "bench", F.STATE_KEY: rng.normal(size=7).astype(np.float32)}
                frame[F.ACTION_KEY] = rng.normal(size=7).astype(np.float32)
                for c in CAMERAS:
                    frame[F.image_key(c)] = img.astype(np.uint8)
                ds.add_frame(frame)
            ds.save_episode()
    finally:
        ds.finalize()
    return root


def time_backend(root: Path, backend: str, batch_size: int, batches: int, workers: int) -> dict:
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(REPO, root=root)
    inputs, outputs = F.policy_features(
        {c: tuple(meta.features[F.image_key(c)]["shape"][:2]) for c in CAMERAS}, {}
    )
    cfg = FeelWorldConfig(preset="tiny", device="cpu", input_features=inputs, output_features=outputs)
    delta = resolve_delta_timestamps(cfg, meta)
    try:
        ds = LeRobotDataset(REPO, root=root, delta_timestamps=delta, video_backend=backend)
        loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=True, num_workers=workers)
        it = iter(loader)
        next(it)  # warm-up (opens the files)
        t0 = time.perf_counter()
        for _ in range(batches):
            next(it)
        seconds = time.perf_counter() - t0
    except Exception as e:  # noqa: BLE001 - a backend that cannot load is a result here
        return {"backend": backend, "error": str(e).strip().splitlines()[0][:200]}
    frames = batch_size * batches * cfg.window * len(CAMERAS)
    return {
        "backend": backend,
        "samples_per_s": round(batch_size * batches / seconds, 2),
        "decoded_frames_per_s": round(frames / seconds, 1),
        "window": cfg.window,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backends", nargs="+", default=["pyav", "torchcodec"])
    ap.add_argument("--vcodec", default="libsvtav1", help="LeRobot's default; feelworld-convert's too")
    ap.add_argument("--size", type=int, nargs=2, default=[240, 320], metavar=("H", "W"))
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--batches", type=int, default=6)
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = write_dataset(Path(tmp) / "ds", args.episodes, args.frames, tuple(args.size), args.vcodec)
        # Backends alternate, `--repeats` rounds: the first reads of the files are slower (the
        # page cache), whichever backend reads first; the best round of each is reported.
        runs = [
            time_backend(root, b, args.batch_size, args.batches, args.workers)
            for _ in range(args.repeats)
            for b in args.backends
        ]
    rows = []
    for b in args.backends:
        mine = [r for r in runs if r["backend"] == b]
        ok = [r for r in mine if "error" not in r]
        best = max(ok, key=lambda r: r["samples_per_s"]) if ok else mine[0]
        rows.append({**best, "rounds_samples_per_s": [r.get("samples_per_s") for r in mine]})
    out = {"vcodec": args.vcodec, "size": args.size, "workers": args.workers, "rows": rows}
    print(json.dumps(out, indent=1))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
