"""One contact-aware CEM replan per size preset, cached context vs full recompute.

    python benchmarks/bench_plan.py                      # tiny and small on CPU / GPU
    python benchmarks/bench_plan.py --presets base       # add the paper-size predictor

Prints, per preset: ms per replan at (N, H, K, I), the same for the naive reference that
recomputes context plus imagined frames at every step (as DINO-WM and V-JEPA 2-AC do), their
ratio, model FLOPs per replan, achieved FLOP/s against the measured matmul peak, and the replan
time as N and H grow. Planning starts from encoder latents: the one encoder pass per new frame
is not included. Weights are random (speed does not depend on them). A reference replan that
would take longer than --max-reference-seconds is timed over fewer iterations and scaled by
I (iterations do identical work); the output says so.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from lerobot_feelworld.configuration_feelworld import PRESETS, FeelWorldConfig
from lerobot_feelworld.planning.latent_planner import PlannerSettings, plan
from lerobot_feelworld.world_model.model import FeelWorldModel, Frames

from common import count_flops, describe_device, matmul_peak, sync, timed

ENCODER_DIM = {"tiny": 32, "small": 96, "base": 1024}  # V-JEPA 2 hidden size per preset
N_VIEWS, N_SENSORS, CONTEXT = 2, 2, 9


def build(preset: str, device, dtype):
    p = PRESETS[preset]
    tokens = N_VIEWS * p["visual_pool_grid"] ** 2
    model = (
        FeelWorldModel(
            visual_dim=ENCODER_DIM[preset],
            n_visual_tokens=tokens,
            tactile_dim=p["tactile_dim"],
            n_sensors=N_SENSORS,
            state_dim=7,
            action_dim=7,
            dim=p["dim"],
            depth=p["depth"],
            heads=p["heads"],
        )
        .to(device, dtype)
        .eval()
    )
    g = torch.Generator().manual_seed(0)

    def rnd(*shape):
        return torch.randn(*shape, generator=g).to(device, dtype)

    ctx = Frames(
        visual=rnd(1, CONTEXT, tokens, ENCODER_DIM[preset]),
        tactile=rnd(1, CONTEXT, N_SENSORS, p["tactile_dim"]),
        state=rnd(1, CONTEXT, 7),
        contact=torch.tensor([[0.0] * 6 + [1.0] * 3], device=device, dtype=dtype),
    )
    goal = (rnd(tokens, ENCODER_DIM[preset]), rnd(N_SENSORS, p["tactile_dim"]))
    params = sum(t.numel() for t in model.parameters())
    return model, ctx, rnd(1, CONTEXT - 1, 7), goal, params, tokens


def bench_preset(preset: str, settings: PlannerSettings, device, dtype, peak: float, args) -> dict:
    model, ctx, past, goal, params, tokens = build(preset, device, dtype)

    def replan(s=settings, reference=False):
        return plan(
            model,
            ctx,
            past,
            *goal,
            s,
            generator=torch.Generator(device=device).manual_seed(0),
            reference=reference,
        )

    one_iter = PlannerSettings(**{**settings.__dict__, "iterations": 1})
    replan(one_iter)  # warm-up
    t_iter = timed(lambda: replan(one_iter), device, repeat=1)
    repeat = 3 if t_iter * settings.iterations < 20 else 1
    t_cached = timed(replan, device, repeat=repeat)
    flops = count_flops(lambda: replan(one_iter)) * settings.iterations
    # Reference: full recompute of context + imagined frames at every step.
    t_ref_iter = timed(lambda: replan(one_iter, reference=True), device, repeat=1)
    if t_ref_iter * settings.iterations <= args.max_reference_seconds:
        t_ref, ref_note = timed(lambda: replan(reference=True), device, repeat=1), "measured"
    else:
        t_ref, ref_note = (
            t_ref_iter * settings.iterations,
            f"1 iteration measured x {settings.iterations}",
        )
    ref_flops = count_flops(lambda: replan(one_iter, reference=True)) * settings.iterations
    row = {
        "params": params,
        "visual_tokens_per_frame": tokens,
        "ms_per_replan": t_cached * 1e3,
        "reference_ms_per_replan": t_ref * 1e3,
        "reference_timing": ref_note,
        "speedup_vs_reference": t_ref / t_cached,
        "flops_per_replan": flops,
        "reference_flops_per_replan": ref_flops,
        "achieved_flops": flops / t_cached,
        "fraction_of_matmul_peak": flops / t_cached / peak,
        "meets_333ms": t_cached <= 0.333,
    }
    print(
        f"[{preset}] {params / 1e6:.2f}M params, {tokens}+{N_SENSORS} tokens/frame | "
        f"N={settings.samples} H={settings.horizon} K={settings.elites} I={settings.iterations}: "
        f"{row['ms_per_replan']:.1f} ms/replan; reference {row['reference_ms_per_replan']:.1f} ms ({ref_note}); "
        f"speed-up x{row['speedup_vs_reference']:.1f}; {flops / 1e9:.2f} GFLOP/replan "
        f"(reference {ref_flops / 1e9:.2f}); {row['achieved_flops'] / 1e9:.1f} GFLOP/s = "
        f"{100 * row['fraction_of_matmul_peak']:.1f}% of peak; 333 ms target {'met' if row['meets_333ms'] else 'missed'}"
    )
    if not args.no_scaling:
        scale = {}
        for n in (50, 100, 200, 400):
            s = PlannerSettings(**{**settings.__dict__, "samples": n, "iterations": 1})
            replan(s)
            scale[f"N={n}"] = timed(lambda s=s: replan(s), device) * settings.iterations * 1e3
        for h in (2, 4, 6, 8):
            s = PlannerSettings(**{**settings.__dict__, "horizon": h, "iterations": 1})
            replan(s)
            scale[f"H={h}"] = timed(lambda s=s: replan(s), device) * settings.iterations * 1e3
        row["scaling_ms_per_replan"] = scale
        print(
            f"[{preset}] ms/replan (1 iteration x {settings.iterations}): "
            + ", ".join(f"{k}: {v:.1f}" for k, v in scale.items())
        )
    sync(device)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="+", default=["tiny", "small"])
    ap.add_argument("--samples", type=int, default=400)
    ap.add_argument("--horizon", type=int, default=6)
    ap.add_argument("--elites", type=int, default=8)
    ap.add_argument("--iterations", type=int, default=8)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--dtype", default=None, help="float32 or bfloat16 (default: bf16 on CUDA, fp32 on CPU)")
    ap.add_argument("--max-reference-seconds", type=float, default=60.0)
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument("--json", help="also write the results to this file")
    args = ap.parse_args()
    device = torch.device(args.device)
    dtype = (
        getattr(torch, args.dtype)
        if args.dtype
        else (torch.bfloat16 if device.type == "cuda" else torch.float32)
    )
    peak = matmul_peak(device, dtype)
    print(f"device: {describe_device(device)}, dtype {dtype}, measured matmul peak {peak / 1e9:.1f} GFLOP/s")
    settings = FeelWorldConfig(
        cem_samples=args.samples,
        cem_horizon=args.horizon,
        cem_elites=args.elites,
        cem_iterations=args.iterations,
    ).planner_settings()
    results = {
        "device": describe_device(device),
        "dtype": str(dtype),
        "matmul_peak_flops": peak,
        "presets": {},
    }
    for preset in args.presets:
        results["presets"][preset] = bench_preset(preset, settings, device, dtype, peak, args)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    print(f"done at {time.strftime('%Y-%m-%d %H:%M:%S')}")


if __name__ == "__main__":
    main()
