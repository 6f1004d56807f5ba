"""Training throughput of FeelWorldPolicy on this machine, per size preset.

    python benchmarks/bench_train.py [--presets tiny small] [--batch-size 8] [--steps 5]

For each preset: samples/s of a full training step (forward with both losses, backward, AdamW)
with the frozen encoders run on the fly from images and point clouds, and with precomputed
latents (what `feelworld-cache-latents` provides); trainable and total parameter counts; FLOPs
per sample of one training step, counted by torch's FlopCounterMode. Inputs are synthetic
(2 cameras at --image-size, 2 sensors of --points points, 9-frame context + R = 4), weights
random: throughput does not depend on them.
"""

from __future__ import annotations

import argparse
import json

import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

from common import count_flops, describe_device, policy_features, timed


def batch_for(cfg: FeelWorldConfig, b: int, hw, points: int, device) -> dict:
    g = torch.Generator().manual_seed(0)
    w = cfg.window
    out = {k: torch.rand(b, w, 3, *hw, generator=g) for k in cfg.camera_keys}
    out[F.STATE_KEY] = torch.randn(b, w, 7, generator=g)
    out[F.ACTION_KEY] = torch.randn(b, w - 1, 7, generator=g)
    for s in cfg.tactile_sensors:
        out[F.tactile_key(s)] = torch.randn(b, w, points, 3, generator=g) * 5
    out[F.CONTACT_KEY] = (torch.rand(b, w, 1, generator=g) > 0.5).float()
    out[F.SLIP_KEY] = (torch.rand(b, w, 1, generator=g) > 0.9).float()
    return {k: v.to(device) for k, v in out.items()}


def bench_preset(preset: str, args, device) -> dict:
    inputs, outputs = policy_features(tuple(args.image_size), args.points)
    cfg = FeelWorldConfig(preset=preset, device=args.device, input_features=inputs, output_features=outputs)
    torch.manual_seed(0)
    policy = FeelWorldPolicy(cfg).to(device).train()
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    raw = batch_for(cfg, args.batch_size, args.image_size, args.points, device)
    with torch.no_grad():
        latents = policy.world.encode_latents(raw)
    cached = {k: v for k, v in raw.items() if not (k.startswith(F.IMAGE_PREFIX) or F.is_tactile_key(k))}
    cached.update(latents)

    def step(batch):
        loss, _ = policy.forward(batch)
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)

    row = {
        "trainable_params": sum(p.numel() for p in policy.parameters() if p.requires_grad),
        "total_params": sum(p.numel() for p in policy.parameters()),
    }
    for name, batch in (("on_the_fly", raw), ("precomputed_latents", cached)):
        step(batch)  # warm-up
        sec = timed(lambda batch=batch: [step(batch) for _ in range(args.steps)], device, repeat=1)
        row[f"samples_per_s_{name}"] = args.batch_size * args.steps / sec
        one = {k: v[:1] for k, v in batch.items()}
        row[f"train_flops_per_sample_{name}"] = count_flops(lambda one=one: step(one))
    row["latent_speedup"] = row["samples_per_s_precomputed_latents"] / row["samples_per_s_on_the_fly"]
    print(
        f"[{preset}] params {row['trainable_params'] / 1e6:.2f}M trainable / {row['total_params'] / 1e6:.2f}M total | "
        f"on the fly {row['samples_per_s_on_the_fly']:.1f} samples/s ({row['train_flops_per_sample_on_the_fly'] / 1e9:.2f} GFLOP/sample) | "
        f"precomputed latents {row['samples_per_s_precomputed_latents']:.1f} samples/s "
        f"({row['train_flops_per_sample_precomputed_latents'] / 1e9:.2f} GFLOP/sample) | x{row['latent_speedup']:.1f}"
    )
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="+", default=["tiny", "small"])
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--image-size", type=int, nargs=2, default=[240, 320], metavar=("H", "W"))
    ap.add_argument("--points", type=int, default=256)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--json")
    args = ap.parse_args()
    device = torch.device(args.device)
    print(
        f"device: {describe_device(device)}; batch {args.batch_size}; images {args.image_size}; {args.points} points"
    )
    results = {"device": describe_device(device), "presets": {}}
    for preset in args.presets:
        results["presets"][preset] = bench_preset(preset, args, device)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
