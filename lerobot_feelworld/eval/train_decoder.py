"""`feelworld-train-decoder`: a ViT decoder from frozen visual-encoder latents to pixels.

Encodes the frames of a FeelWorld LeRobot dataset with a checkpoint's frozen visual encoder
(every camera the checkpoint reads) and trains a `VisualDecoder` to reconstruct them (L1 +
MSE). One decoder serves every checkpoint that shares that encoder and camera set: the file
records the encoder's fingerprint, and `feelworld-eval` refuses a checkpoint with another. The
decoder is used only for metrics and pictures. Writes `--out` (safetensors) and a JSON next to
it with the held-out reconstruction PSNR / SSIM (the ceiling of the pixel metrics).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as TF

from lerobot_feelworld import features as F
from lerobot_feelworld.cli_common import add_dataset_args, check_dataset_args, log_to_console, one_line_errors
from lerobot_feelworld.eval import data as D
from lerobot_feelworld.eval import metrics as M
from lerobot_feelworld.eval.decoders import VisualDecoder, save_module
from lerobot_feelworld.eval.fit import fit

logger = logging.getLogger(__name__)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="feelworld-train-decoder", description=__doc__.split("\n\n")[0])
    p.add_argument("--policy-path", required=True, help="checkpoint whose visual encoder and cameras to use")
    add_dataset_args(p)
    p.add_argument("--out", type=Path, required=True, help="decoder file to write (.safetensors)")
    p.add_argument(
        "--image-size", help="HxW of the decoded frames (default: the dataset's, cut to the patch)"
    )
    p.add_argument("--patch", type=int, default=8)
    p.add_argument("--dim", type=int, default=128)
    p.add_argument("--depth", type=int, default=2)
    p.add_argument("--heads", type=int, default=4)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--val-fraction", type=float, default=0.2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    args = p.parse_args(argv)
    check_dataset_args(p, args)
    return args


def _hw(args, ds, key: str) -> tuple[int, int]:
    if args.image_size:
        try:
            h, w = (int(v) for v in args.image_size.lower().split("x"))
        except ValueError:
            raise ValueError(f"--image-size must be HxW, got {args.image_size!r}") from None
    else:
        h, w = ds.meta.features[key]["shape"][:2]
        h, w = max(args.patch, h // args.patch * args.patch), max(args.patch, w // args.patch * args.patch)
    return h, w


def encode_dataset(policy, ds, episodes: list[int], hw, device: str, root, repo_id):
    """-> tokens (N, V, P, D_v) and images (N, V, 3, H, W) of every frame of the episodes."""
    from tqdm import tqdm

    toks, imgs = [], []
    for e in tqdm(episodes, desc="encode frames"):
        eds = D.open_dataset(repo_id, root, episodes=[e])
        raw = D.episode_tensors(eds, list(policy.camera_keys))
        with torch.no_grad():  # each view separately, as the policy's encode_observations does
            lat = [
                torch.cat(
                    [
                        policy.world.vision_encoder(raw[k][i : i + 32].to(device)).cpu()
                        for i in range(0, len(raw[k]), 32)
                    ]
                )
                for k in policy.camera_keys
            ]
        toks.append(torch.stack(lat, 1))
        views = [
            TF.interpolate(
                raw[k].float(), size=hw, mode="bilinear", antialias=True, align_corners=False
            ).clamp(0, 1)
            for k in policy.camera_keys
        ]
        imgs.append(torch.stack(views, 1))
    return torch.cat(toks), torch.cat(imgs)


def train(args: argparse.Namespace) -> dict[str, Any]:
    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    policy = FeelWorldPolicy.from_pretrained(args.policy_path).to(args.device).eval()
    ds = D.open_dataset(args.repo_id, args.dataset_root)
    missing = [k for k in policy.camera_keys if k not in ds.meta.features]
    if missing:
        raise ValueError(
            f"checkpoint {args.policy_path} reads cameras {missing} that dataset {ds.root} does not have "
            f"(it has {sorted(k for k in ds.meta.features if k.startswith(F.IMAGE_PREFIX))})"
        )
    hw = _hw(args, ds, policy.camera_keys[0])
    train_eps, val_eps = D.split_episodes(list(D.episode_lengths(ds)), args.val_fraction)
    x_tr, y_tr = encode_dataset(policy, ds, train_eps, hw, args.device, args.dataset_root, args.repo_id)
    x_va, y_va = (
        encode_dataset(policy, ds, val_eps, hw, args.device, args.dataset_root, args.repo_id)
        if val_eps
        else (None, None)
    )
    n, v, p, d = x_tr.shape
    config = {
        "latent_dim": d,
        "n_tokens": p,
        "n_views": v,
        "image_hw": list(hw),
        "patch": args.patch,
        "dim": args.dim,
        "depth": args.depth,
        "heads": args.heads,
    }
    torch.manual_seed(args.seed)
    dec = VisualDecoder(**{**config, "image_hw": hw}).to(args.device)

    def batch_loss(g: torch.Generator) -> torch.Tensor:
        i = torch.randint(n, (args.batch_size,), generator=g)
        view = torch.randint(v, (args.batch_size,), generator=g)
        tok, img = x_tr[i, view].to(args.device), y_tr[i, view].to(args.device)
        out = dec(tok, view.to(args.device))
        return (out - img).abs().mean() + (out - img).pow(2).mean()

    losses = fit(
        dec.parameters(), batch_loss, steps=args.steps, lr=args.lr, seed=args.seed, desc="train decoder"
    )
    loss_v = losses[-1] if losses else None

    def quality(x, y) -> dict[str, float] | None:
        if x is None:
            return None
        dec.eval()
        with torch.no_grad():
            tok = x.flatten(0, 1).to(args.device)
            view = torch.arange(v).repeat(x.shape[0]).to(args.device)
            out = torch.cat([dec(tok[j : j + 64], view[j : j + 64]).cpu() for j in range(0, len(tok), 64)])
        real = y.flatten(0, 1)
        return {
            "psnr": float(M.psnr(out, real).mean()),
            "ssim": float(M.ssim(out, real).mean()),
            "mae": float(M.mae(out, real).mean()),
        }

    encoder = policy.world.vision_encoder.fingerprint()
    cameras = [F.camera_of(k) for k in policy.camera_keys]
    save_module(dec, args.out, "feelworld_visual_decoder", {**config, "cameras": cameras}, encoder)
    report = {
        "decoder": str(args.out),
        "policy_path": str(args.policy_path),
        "dataset": str(args.dataset_root or args.repo_id),
        "cameras": cameras,
        "encoder": encoder,
        "config": config,
        "steps": args.steps,
        "final_loss": loss_v,
        "train_episodes": train_eps,
        "heldout_episodes": val_eps,
        "reconstruction_train": quality(x_tr[:256], y_tr[:256]),
        "reconstruction_heldout": quality(x_va, y_va),
    }
    args.out.with_suffix(".json").write_text(json.dumps(report, indent=2))
    return report


def main(argv: list[str] | None = None) -> None:
    log_to_console()
    args = parse_args(argv)
    with one_line_errors("feelworld-train-decoder", ValueError, FileNotFoundError, KeyError):
        report = train(args)
    logger.info("Wrote %s (held-out reconstruction %s)", report["decoder"], report["reconstruction_heldout"])


if __name__ == "__main__":
    main()
