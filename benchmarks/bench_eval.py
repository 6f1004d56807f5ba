"""Evaluation throughput of `feelworld-eval` on this machine: frames/s for each metric family.

    python benchmarks/bench_eval.py [--preset tiny] [--frames 64] [--image-size 64 64] [--points 256]

Families: model predictions (one-step windows and 10-step rollouts, latent space), latent
metrics (L1 / PSNR / SSIM), visual decoding plus pixel PSNR / SSIM / MAE, LPIPS (AlexNet),
FID features (Inception-v3 at 299 px), tactile decoding plus Chamfer, contact / slip
classification with onset errors. Every network here is random-initialised: throughput does
not depend on the weights, and none of the numbers is a metric value.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.eval import metrics as M
from lerobot_feelworld.eval.decoders import TactileDecoder, VisualDecoder
from lerobot_feelworld.eval.evaluate import windows
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy
from lerobot_feelworld.world_model.model import Frames

from common import describe_device, policy_features, timed


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="tiny")
    p.add_argument("--frames", type=int, default=64, help="frames per measurement")
    p.add_argument("--image-size", type=int, nargs=2, default=(64, 64))
    p.add_argument("--points", type=int, default=256)
    p.add_argument("--device", default="cpu")
    p.add_argument("--skip-fid", action="store_true")
    args = p.parse_args()
    dev = torch.device(args.device)
    torch.manual_seed(0)
    torch.set_grad_enabled(False)
    n = args.frames
    hw = tuple(args.image_size)
    inputs, outputs = policy_features(hw, args.points)
    cfg = FeelWorldConfig(
        preset=args.preset, device=args.device, input_features=inputs, output_features=outputs
    )
    policy = FeelWorldPolicy(cfg).to(dev).eval()
    model = policy.world.model
    c = cfg.n_context
    s_tok = model.dynamics.visual_pos.shape[2]
    d_v = model.visual_head.out_features
    n_views = len(policy.camera_keys)
    t = n + c + 10
    frames = Frames(
        visual=torch.randn(1, t, s_tok, d_v, device=dev),
        tactile=torch.randn(1, t, len(policy.sensors), cfg.sizes.tactile_dim, device=dev),
        state=torch.randn(1, t, 7, device=dev),
        contact=(torch.rand(1, t, device=dev) > 0.5).float(),
    )
    actions = torch.randn(1, t, 7, device=dev)
    rows: dict[str, float] = {}

    def one_step():
        for i in range(0, n, 16):
            ctx, past, plan = windows(frames, actions, list(range(i, min(i + 16, n))), c, 1)
            model.rollout(ctx, past, plan)

    def rollout10():
        for i in range(0, n // 10, 16):
            ctx, past, plan = windows(frames, actions, list(range(i, min(i + 16, n // 10))), c, 10)
            model.rollout(ctx, past, plan)

    one_step()
    rows["predict_one_step_frames_per_s"] = n / timed(one_step, dev)
    rows["predict_rollout10_frames_per_s"] = (n // 10) * 10 / timed(rollout10, dev)

    pred, true = torch.randn(n, s_tok, d_v), torch.randn(n, s_tok, d_v)
    rows["latent_metrics_frames_per_s"] = n / timed(
        lambda: M.latent_image_metrics(pred, true, n_views, 6.0), dev
    )

    vdec = (
        VisualDecoder(d_v, s_tok // n_views, n_views, hw, patch=8, dim=128, depth=2, heads=4).to(dev).eval()
    )
    tok = torch.randn(n, s_tok // n_views, d_v, device=dev)
    view = torch.zeros(n, dtype=torch.long, device=dev)
    real = torch.rand(n, 3, *hw)

    def pixel():
        img = vdec(tok, view).cpu()
        M.psnr(img, real), M.ssim(img, real), M.mae(img, real)

    pixel()
    rows["decode_and_pixel_metrics_frames_per_s"] = n / timed(pixel, dev)
    img = torch.rand(n, 3, *hw)
    rows["pixel_metrics_only_frames_per_s"] = n / timed(lambda: (M.psnr(img, real), M.ssim(img, real)), dev)

    import lpips
    import torchvision

    lp = lpips.LPIPS(net="alex", pretrained=True, pnet_rand=True, verbose=False).eval().to(dev)
    lp_in = img * 2 - 1, real * 2 - 1
    lp(*(x.to(dev) for x in lp_in))
    rows["lpips_alexnet_frames_per_s"] = n / timed(lambda: lp(*(x.to(dev) for x in lp_in)), dev)

    if not args.skip_fid:
        inc = (
            torchvision.models.inception_v3(weights=None, aux_logits=True, init_weights=False).eval().to(dev)
        )
        inc.fc = torch.nn.Identity()
        x = torch.nn.functional.interpolate(img[:16], size=(299, 299), mode="bilinear").to(dev)
        inc(x)
        rows["fid_inception_features_frames_per_s"] = 16 / timed(lambda: inc(x), dev, repeat=1)

    tdec = TactileDecoder(cfg.sizes.tactile_dim, args.points).to(dev).eval()
    h = torch.randn(n * 2, cfg.sizes.tactile_dim, device=dev)
    clouds = torch.randn(n * 2, args.points, 3)
    rows["tactile_decode_and_chamfer_clouds_per_s"] = (
        2 * n / timed(lambda: M.chamfer(tdec(h).cpu(), clouds), dev)
    )

    rng = np.random.default_rng(0)
    seqs_t = [rng.random(200) > 0.5 for _ in range(50)]
    seqs_p = [rng.random(200) > 0.5 for _ in range(50)]

    def contact():
        M.binary_classification(np.concatenate(seqs_t), np.concatenate(seqs_p))
        M.transition_errors(seqs_t, seqs_p, "onset"), M.transition_errors(seqs_t, seqs_p, "offset")

    rows["contact_slip_metrics_frames_per_s"] = 200 * 50 / timed(contact, dev)
    print(
        json.dumps(
            {
                "device": describe_device(dev),
                "preset": args.preset,
                "frames": n,
                "image_size": hw,
                "points": args.points,
                "n_context": c,
                "visual_tokens": s_tok,
                **{k: round(v, 1) for k, v in rows.items()},
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
