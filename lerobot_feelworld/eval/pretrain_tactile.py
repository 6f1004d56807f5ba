"""`feelworld-pretrain-tactile`: pretrain the tactile point-cloud encoder as an autoencoder.

Trains `PointCloudEncoder` (the layers of the policy's `TactileEncoder`) and a
`TactileDecoder` on every tactile cloud of a FeelWorld LeRobot dataset (all sensors share one
encoder, as in the policy), with the squared Chamfer distance as the reconstruction loss.
Writes into `--out`:

- `tactile_encoder.safetensors`: the encoder, loadable with `--policy.tactile_encoder=PATH` (the file, or `--out` itself);
- `tactile_decoder.safetensors`: the decoder (latents -> clouds), for `feelworld-eval
  --tactile-decoder`, with the fingerprint of the encoder it belongs to;
- `pretrain_tactile.json`: settings and the reconstruction Chamfer distance (mm) on the
  held-out episodes.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from lerobot_feelworld import features as F
from lerobot_feelworld.cli_common import add_dataset_args, check_dataset_args, log_to_console, one_line_errors
from lerobot_feelworld.eval import data as D
from lerobot_feelworld.eval import metrics as M
from lerobot_feelworld.eval.decoders import PointCloudEncoder, TactileDecoder, save_module
from lerobot_feelworld.eval.fit import fit
from lerobot_feelworld.world_model.encoders import TACTILE_ENCODER_FILE

logger = logging.getLogger(__name__)

ENCODER_FILE = TACTILE_ENCODER_FILE  # what --policy.tactile_encoder=OUT finds in the folder
DECODER_FILE = "tactile_decoder.safetensors"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="feelworld-pretrain-tactile", description=__doc__.split("\n\n")[0])
    add_dataset_args(p)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--latent-dim", type=int, default=16, help="d_tau (must match the policy's tactile_dim)")
    p.add_argument("--hidden", type=int, default=32, help="hidden width (the policy's tactile_hidden)")
    p.add_argument("--decoder-hidden", type=int, default=256)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--val-fraction", type=float, default=0.2, help="share of episodes held out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    args = p.parse_args(argv)
    check_dataset_args(p, args)
    return args


def load_clouds(ds, episodes: list[int]) -> tuple[Tensor, list[str]]:
    sensors = [F.sensor_of(k) for k in ds.meta.features if F.is_tactile_key(k)]
    if not sensors:
        raise ValueError(
            f"dataset {ds.root} has no tactile point clouds ('{F.TACTILE_PREFIX}<sensor>'); "
            f"its features are {sorted(ds.meta.features)}"
        )
    cols = D.columns(ds, [F.tactile_key(s) for s in sensors])
    clouds = torch.cat(
        [cols[F.tactile_key(s)][e] for s in sensors for e in episodes if e in cols[F.tactile_key(s)]]
    )
    D.check_finite("tactile clouds", clouds, str(ds.root))
    return clouds.float(), sensors


def train(args: argparse.Namespace) -> dict[str, Any]:
    from lerobot_feelworld.world_model.encoders import TactileEncoder

    ds = D.open_dataset(args.repo_id, args.dataset_root)
    train_eps, val_eps = D.split_episodes(list(D.episode_lengths(ds)), args.val_fraction)
    train_x, sensors = load_clouds(ds, train_eps)
    val_x = load_clouds(ds, val_eps)[0] if val_eps else train_x[:0]
    n_points = train_x.shape[1]
    logger.info(
        "Tactile clouds: %d train (episodes %s), %d held out (episodes %s), %d points, sensors %s",
        len(train_x),
        train_eps,
        len(val_x),
        val_eps,
        n_points,
        sensors,
    )
    torch.manual_seed(args.seed)
    enc = PointCloudEncoder(args.latent_dim, args.hidden).to(args.device)
    dec = TactileDecoder(args.latent_dim, n_points, args.decoder_hidden).to(args.device)

    def batch_loss(g: torch.Generator) -> Tensor:
        idx = torch.randint(len(train_x), (min(args.batch_size, len(train_x)),), generator=g)
        x = train_x[idx].to(args.device)
        d = torch.cdist(dec(enc(x)), x)
        return d.pow(2).min(2).values.mean() + d.pow(2).min(1).values.mean()  # squared Chamfer (mm^2)

    params = [*enc.parameters(), *dec.parameters()]
    losses = fit(params, batch_loss, steps=args.steps, lr=args.lr, seed=args.seed, desc="pretrain tactile")
    args.out.mkdir(parents=True, exist_ok=True)
    enc_path, dec_path = args.out / ENCODER_FILE, args.out / DECODER_FILE
    save_module(
        enc,
        enc_path,
        "feelworld_tactile_encoder",
        {"latent_dim": args.latent_dim, "hidden": args.hidden},
        None,
    )
    # The fingerprint the policy's TactileEncoder computes once it loads these weights.
    fingerprint = TactileEncoder(args.latent_dim, args.hidden, weights=enc_path).fingerprint()
    config = {"latent_dim": args.latent_dim, "n_points": n_points, "hidden": args.decoder_hidden}
    save_module(dec, dec_path, "feelworld_tactile_decoder", config, fingerprint)

    def chamfer_on(x: Tensor) -> float | None:
        if not len(x):
            return None
        with torch.no_grad():
            vals = [
                M.chamfer(dec(enc(x[i : i + 256].to(args.device))).cpu(), x[i : i + 256])
                for i in range(0, len(x), 256)
            ]
        return float(torch.cat(vals).mean())

    enc.eval(), dec.eval()
    report = {
        "dataset": str(args.dataset_root or args.repo_id),
        "sensors": sensors,
        "n_points": n_points,
        "latent_dim": args.latent_dim,
        "hidden": args.hidden,
        "steps": args.steps,
        "train_episodes": train_eps,
        "heldout_episodes": val_eps,
        "train_clouds": len(train_x),
        "heldout_clouds": len(val_x),
        "chamfer_mm_train": chamfer_on(train_x[:2048]),
        "chamfer_mm_heldout": chamfer_on(val_x),
        "chamfer_definition": "mean nearest-neighbour Euclidean distance, both directions summed (mm)",
        "final_train_loss_sq_chamfer_mm2": losses[-1] if losses else None,
        "encoder": str(enc_path),
        "decoder": str(dec_path),
        "encoder_fingerprint": fingerprint,
        "use_with": f"--policy.tactile_encoder={enc_path} --policy.tactile_dim={args.latent_dim} "
        f"--policy.tactile_hidden={args.hidden}",
    }
    (args.out / "pretrain_tactile.json").write_text(json.dumps(report, indent=2))
    return report


def main(argv: list[str] | None = None) -> None:
    log_to_console()
    args = parse_args(argv)
    with one_line_errors("feelworld-pretrain-tactile", ValueError, FileNotFoundError, KeyError):
        report = train(args)
    logger.info(
        "Held-out Chamfer %s mm (train %s mm); wrote %s and %s",
        report["chamfer_mm_heldout"],
        report["chamfer_mm_train"],
        report["encoder"],
        report["decoder"],
    )


if __name__ == "__main__":
    main()
