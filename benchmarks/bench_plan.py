"""One contact-aware CEM replan per size preset: fast paths, plain path, full recompute.

    python benchmarks/bench_plan.py                      # tiny and small on CPU / GPU
    python benchmarks/bench_plan.py --presets base       # add the paper-size predictor
    python benchmarks/bench_plan.py --presets realtime_cpu --sweep-samples 100 200 400

Prints, per preset: ms per replan at (N, H, K, I) with the planning fast paths (the default,
candidates imagined in chunks on CPU, `planner_chunk`; also timed with all at once), with the
plain attention path (`planner_fast_paths=False`), and for the naive reference that
recomputes context plus imagined frames at every step (as DINO-WM and V-JEPA 2-AC do); their
ratios; the largest difference between the fast and the plain plan; model FLOPs per replan,
achieved FLOP/s against the measured matmul peak; and the replan time as N and H grow.
Planning starts from encoder latents: the one encoder pass per new frame is not included.

Imports only torch and the project's `presets`, `world_model` and `planning` modules (no
LeRobot, no MuJoCo), so that it runs on a bare GPU machine. Weights are random, at the
preset's sizes (for `base`: the V-JEPA 2 ViT-L latent width 1024); speed does not depend on
the weights. On CUDA the imagined rollouts run under bf16 autocast by default
(`--precision`), against the measured bf16 matmul peak. A reference replan that would take
longer than --max-reference-seconds is timed over fewer iterations and scaled by I
(iterations do identical work); the output says so.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import torch

from lerobot_feelworld.planning.latent_planner import PlannerSettings, plan
from lerobot_feelworld.presets import PRESETS
from lerobot_feelworld.world import Goal, WorldModel
from lerobot_feelworld.world_model.kernels import Kernels
from lerobot_feelworld.world_model.model import FeelWorldModel, Frames

from common import count_flops, describe_device, hold_freed_memory, matmul_peak, sync, timed


def encoder_dim(preset: str) -> int:
    """The V-JEPA 2 hidden size of a preset (ViT-L: 1024)."""
    arch = PRESETS[preset]["vision_encoder_arch"]
    return 1024 if arch is None else arch["hidden_size"]


N_VIEWS, N_SENSORS, CONTEXT = 2, 2, 9


def build(preset: str, device, dtype=torch.float32):
    p = PRESETS[preset]
    tokens = N_VIEWS * p["visual_pool_grid"] ** 2
    model = (
        FeelWorldModel(
            visual_dim=encoder_dim(preset),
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
        visual=rnd(1, CONTEXT, tokens, encoder_dim(preset)),
        tactile=rnd(1, CONTEXT, N_SENSORS, p["tactile_dim"]),
        state=rnd(1, CONTEXT, 7),
        contact=torch.tensor([[0.0] * 6 + [1.0] * 3], device=device, dtype=dtype),
    )
    goal = Goal(rnd(tokens, encoder_dim(preset)), rnd(N_SENSORS, p["tactile_dim"]))
    params = sum(t.numel() for t in model.parameters())
    return model, ctx, rnd(1, CONTEXT - 1, 7), goal, params, tokens


def world(model: FeelWorldModel, kernels: Kernels) -> WorldModel:
    """The planner's view of a bare dynamics model (no encoders: the benchmark feeds latents)."""
    sensors = [f"sensor{i}" for i in range(N_SENSORS)]
    return WorldModel(
        model=model, vision_encoder=None, tactile_encoder=None, camera_keys=[], sensors=sensors,
        tactile_points={}, n_context=CONTEXT, kernels=kernels,
    )  # fmt: skip


def bench_preset(preset: str, settings: PlannerSettings, kernels: Kernels, device, peak: float, args) -> dict:
    model, ctx, past, goal, params, tokens = build(preset, device)
    worlds: dict[Kernels, WorldModel] = {}

    def replan(s=settings, k=kernels, reference=False):
        w = worlds.setdefault(k, world(model, k))  # one world model (and compiled graph) per choice
        return plan(
            w,
            ctx,
            past,
            goal,
            s,
            generator=torch.Generator(device=device).manual_seed(0),
            reference=reference,
        )

    one_iter = replace(settings, cem_iterations=1)
    replan(one_iter)  # warm-up
    t_iter = timed(lambda: replan(one_iter), device, repeat=1)
    repeat = 3 if t_iter * settings.cem_iterations < 20 else 1
    t_fast = timed(replan, device, repeat=repeat)
    flops = count_flops(lambda: replan(one_iter)) * settings.cem_iterations
    # The plain attention path: same plan, no fast paths.
    plain = replace(kernels, fast_paths=False)
    replan(one_iter, plain)
    t_plain = timed(lambda: replan(k=plain), device, repeat=repeat)
    fast_plan, plain_plan = replan(), replan(k=plain)
    plan_diff = (fast_plan.best - plain_plan.best).abs().max().item()
    chunk = world(model, kernels).chunk(settings.cem_samples, device.type)
    if chunk < settings.cem_samples:  # the same fast paths with every candidate at once
        whole = replace(kernels, chunk=settings.cem_samples)
        replan(one_iter, whole)
        t_whole = timed(lambda: replan(k=whole), device, repeat=repeat)
    if args.compile:  # torch.compile of the imagined frames' per-frame steps
        compiled = replace(kernels, compile=True)
        start = time.perf_counter()
        replan(one_iter, compiled)
        compile_s = time.perf_counter() - start
        t_compiled = timed(lambda: replan(k=compiled), device, repeat=repeat)
        compiled_diff = (replan(k=compiled).best - fast_plan.best).abs().max().item()
    # Reference: full recompute of context + imagined frames at every step.
    t_ref_iter = timed(lambda: replan(one_iter, reference=True), device, repeat=1)
    if t_ref_iter * settings.cem_iterations <= args.max_reference_seconds:
        t_ref, ref_note = timed(lambda: replan(reference=True), device, repeat=1), "measured"
    else:
        t_ref, ref_note = t_ref_iter * settings.cem_iterations, f"1 iteration measured x {settings.cem_iterations}"
    ref_flops = count_flops(lambda: replan(one_iter, reference=True)) * settings.cem_iterations
    row = {
        "params": params,
        "visual_tokens_per_frame": tokens,
        "ms_per_replan": t_fast * 1e3,
        "plain_ms_per_replan": t_plain * 1e3,
        "reference_ms_per_replan": t_ref * 1e3,
        "reference_timing": ref_note,
        "speedup_vs_reference": t_ref / t_fast,
        "speedup_vs_plain": t_plain / t_fast,
        "max_abs_plan_difference_fast_vs_plain": plan_diff,
        "flops_per_replan": flops,
        "reference_flops_per_replan": ref_flops,
        "achieved_flops": flops / t_fast,
        "fraction_of_matmul_peak": flops / t_fast / peak,
        "meets_333ms": t_fast <= 0.333,
        "candidates_per_chunk": chunk,
    }
    chunk_note = f"all {settings.cem_samples} candidates at once"
    if chunk < settings.cem_samples:
        row["unchunked_ms_per_replan"] = t_whole * 1e3
        row["speedup_vs_unchunked"] = t_whole / t_fast
        chunk_note = (
            f"chunks of {chunk} candidates; all at once {t_whole * 1e3:.1f} ms (x{t_whole / t_fast:.2f})"
        )
    if args.compile:
        row.update(
            compiled_ms_per_replan=t_compiled * 1e3,
            compile_seconds_first_plan=compile_s,
            speedup_compiled_vs_fast=t_fast / t_compiled,
            max_abs_plan_difference_compiled_vs_fast=compiled_diff,
        )
        print(
            f"[{preset}] planner_compile: {t_compiled * 1e3:.1f} ms/replan (x{t_fast / t_compiled:.2f} "
            f"against the fast paths alone; first plan {compile_s:.0f} s with compilation; "
            f"plans differ by {compiled_diff:.1e})"
        )
    print(
        f"[{preset}] {params / 1e6:.2f}M params, {tokens}+{N_SENSORS} tokens/frame | "
        f"N={settings.cem_samples} H={settings.cem_horizon} K={settings.cem_elites} I={settings.cem_iterations}: "
        f"{row['ms_per_replan']:.1f} ms/replan ({chunk_note}); plain path {row['plain_ms_per_replan']:.1f} ms "
        f"(x{row['speedup_vs_plain']:.2f}, plans differ by {plan_diff:.1e}); "
        f"reference {row['reference_ms_per_replan']:.1f} ms ({ref_note}), x{row['speedup_vs_reference']:.1f}; "
        f"{flops / 1e9:.2f} GFLOP/replan (reference {ref_flops / 1e9:.2f}); "
        f"{row['achieved_flops'] / 1e9:.1f} GFLOP/s = {100 * row['fraction_of_matmul_peak']:.1f}% of peak; "
        f"333 ms target {'met' if row['meets_333ms'] else 'missed'}"
    )
    if not args.no_scaling:
        scale = {}
        for n in (50, 100, 200, 400):
            s = replace(settings, cem_samples=n, cem_iterations=1)
            replan(s)
            scale[f"N={n}"] = timed(lambda s=s: replan(s), device) * settings.cem_iterations * 1e3
        for h in (2, 4, 6, 8):
            s = replace(settings, cem_horizon=h, cem_iterations=1)
            replan(s)
            scale[f"H={h}"] = timed(lambda s=s: replan(s), device) * settings.cem_iterations * 1e3
        row["scaling_ms_per_replan"] = scale
        print(
            f"[{preset}] ms/replan (1 iteration x {settings.cem_iterations}): "
            + ", ".join(f"{k}: {v:.1f}" for k, v in scale.items())
        )
    if args.sweep_samples:
        sweep = {}
        for n in args.sweep_samples:
            s = replace(settings, cem_samples=n)
            replan(replace(s, cem_iterations=1))
            sweep[n] = timed(lambda s=s: replan(s), device) * 1e3
        row["sweep_ms_per_replan"] = sweep
        print(
            f"[{preset}] ms/replan at I={settings.cem_iterations}: "
            + ", ".join(f"N={n}: {v:.1f}{' (<= 333)' if v <= 333 else ''}" for n, v in sweep.items())
        )
    sync(device)
    return row


def bench_action_spaces(preset: str, settings: PlannerSettings, kernels: Kernels, device, repeat: int = 3) -> dict:
    """One replan in joint space and in tool space (`planning.action_space`) on the fast paths,
    and the tool space's own work (integrating the displacements and the batched IK for the
    N x H candidates of every iteration) timed alone: its share of a tool-space replan."""
    from lerobot_feelworld.planning.action_space import ToolSettings, ToolStepScale, build_space

    model, ctx, past, goal, _, _ = build(preset, device)
    ready = torch.tensor([0.0, -1.818, 1.422, -1.159, 0.0, -1.571, 40.0], device=device)  # the twin's ready pose
    mean, std = ready.clone(), torch.tensor([0.06, 0.1, 0.09, 0.16, 4e-3, 0.25, 13.9], device=device)
    start = torch.zeros(1, 7, device=device)  # normalised: the ready pose
    row = {}
    spaces = {}
    for kind in ("joint", "tool"):
        space, init_std, min_std = build_space(
            kind, start, mean, std, low=None, high=None, max_delta=None, scale=ToolStepScale(),
            tool=ToolSettings(), joint_init_std=settings.cem_init_std, joint_min_std=settings.cem_min_std,
        )  # fmt: skip
        spaces[kind] = space

        def replan(space=space, init_std=init_std, min_std=min_std):
            w = world(model, kernels)
            return plan(w, ctx, past, goal, settings, generator=torch.Generator().manual_seed(0), start=start,
                        init_mean=space.hold(1, settings.cem_horizon, start), init_std=init_std, min_std=min_std,
                        space=space)  # fmt: skip

        replan()  # warm-up
        row[f"{kind}_ms_per_replan"] = timed(replan, device, repeat=repeat) * 1e3
    tool = spaces["tool"]
    z = torch.randn(1, settings.cem_samples, settings.cem_horizon, tool.dim, generator=torch.Generator().manual_seed(0))

    def convert():
        for _ in range(settings.cem_iterations):
            tool.to_command(tool.clip(z.to(device)))

    convert()
    row["tool_space_ms_per_replan"] = timed(convert, device, repeat=repeat) * 1e3
    row["tool_space_share"] = row["tool_space_ms_per_replan"] / row["tool_ms_per_replan"]
    print(
        f"[{preset}] action spaces at N {settings.cem_samples} H {settings.cem_horizon} I {settings.cem_iterations}: "
        f"joint {row['joint_ms_per_replan']:.1f} ms/replan, tool {row['tool_ms_per_replan']:.1f} ms/replan "
        f"(x{row['tool_ms_per_replan'] / row['joint_ms_per_replan']:.2f}); the tool space's IK and integration "
        f"{row['tool_space_ms_per_replan']:.1f} ms = {100 * row['tool_space_share']:.1f}% of a tool-space replan"
    )
    return row


def bench_training(preset: str, device, precision: str, batch_size: int, steps: int) -> dict:
    """World-model training steps from latents (what `feelworld-cache-latents` gives): forward
    with teacher forcing and the R = 4 rollout, backward, AdamW; samples/s."""
    model, ctx, _, _, _, tokens = build(preset, device)
    model.train()
    p = PRESETS[preset]
    window = CONTEXT + 4
    g = torch.Generator().manual_seed(1)

    def rnd(*shape):
        return torch.randn(*shape, generator=g).to(device)

    frames = Frames(
        visual=rnd(batch_size, window, tokens, encoder_dim(preset)),
        tactile=rnd(batch_size, window, N_SENSORS, p["tactile_dim"]),
        state=rnd(batch_size, window, 7),
        contact=(rnd(batch_size, window) > 0).float(),
    )
    actions, slip = rnd(batch_size, window - 1, 7), (rnd(batch_size, window) > 1).float()
    valid = torch.ones(batch_size, window, dtype=torch.bool, device=device)
    weights = {"vis": 1.0, "tis": 1.0, "contact": 0.5, "slip": 0.5, "rollout": 1.0}
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step():
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bfloat16"):
            loss, _ = model.losses(
                frames,
                actions,
                valid,
                n_context=CONTEXT,
                weights=weights,
                slip=slip,
                noise_std=0.01,
                focal_alpha=0.25,
                focal_gamma=2.0,
            )
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)

    step()  # warm-up
    sec = timed(lambda: [step() for _ in range(steps)], device, repeat=1)
    row = {"batch_size": batch_size, "samples_per_s_from_latents": batch_size * steps / sec}
    print(
        f"[{preset}] training from latents: {row['samples_per_s_from_latents']:.1f} samples/s (batch {batch_size})"
    )
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="+", default=["tiny", "small"], choices=sorted(PRESETS))
    # Algorithm 1 at the paper's settings (FeelWorldConfig's defaults).
    ap.add_argument("--samples", type=int, default=400)
    ap.add_argument("--horizon", type=int, default=6)
    ap.add_argument("--elites", type=int, default=8)
    ap.add_argument("--iterations", type=int, default=8)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument(
        "--precision",
        choices=["float32", "bfloat16"],
        default=None,
        help="planner_precision (default: bfloat16 autocast on CUDA, float32 on CPU)",
    )
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    ap.add_argument("--max-reference-seconds", type=float, default=60.0)
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument(
        "--sweep-samples", type=int, nargs="*", default=[], help="also time full replans at these N"
    )
    ap.add_argument("--compile", action="store_true", help="also time planner_compile (torch.compile)")
    ap.add_argument(
        "--chunk", type=int, default=0, help="planner_chunk: candidates imagined at once (0 = auto)"
    )
    ap.add_argument(
        "--hold-memory",
        action="store_true",
        help="last, time the fast path again with freed memory held (glibc mallopt; see common.hold_freed_memory)",
    )
    ap.add_argument("--train", action="store_true", help="also time world-model training steps from latents")
    ap.add_argument("--train-batch-size", type=int, default=8)
    ap.add_argument("--json", help="also write the results to this file")
    ap.add_argument("--action-spaces", action="store_true",
                    help="also time a replan in joint and in tool space and the tool space's IK share")  # fmt: skip
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    precision = args.precision or ("bfloat16" if device.type == "cuda" else "float32")
    peak = matmul_peak(device, getattr(torch, precision))
    print(
        f"device: {describe_device(device)}, planner_precision {precision}, measured matmul peak {peak / 1e9:.1f} GFLOP/s"
    )
    settings = PlannerSettings(
        cem_samples=args.samples,
        cem_horizon=args.horizon,
        cem_elites=args.elites,
        cem_iterations=args.iterations,
        cem_init_std=1.0,
        cem_min_std=0.05,
        planner_cost="contact_aware",
        w_tactile=1.0,
        w_slip=1.0,
        gate_threshold=0.5,
    )
    kernels = Kernels(fast_paths=True, precision=precision, compile=False, chunk=args.chunk)
    results = {
        "device": describe_device(device),
        "precision": precision,
        "matmul_peak_flops": peak,
        "settings": {**settings.__dict__, "kernels": {"precision": precision, "chunk": args.chunk}},
        "presets": {},
    }
    for preset in args.presets:
        results["presets"][preset] = bench_preset(preset, settings, kernels, device, peak, args)
        if args.action_spaces:
            results["presets"][preset]["action_spaces"] = bench_action_spaces(preset, settings, kernels, device)
        if args.train:
            results["presets"][preset]["training"] = bench_training(
                preset, device, precision, args.train_batch_size, steps=3
            )
    if args.hold_memory and device.type == "cpu":
        # Last in the run, because it cannot be undone in this process.
        if not hold_freed_memory():
            raise SystemExit("--hold-memory needs glibc's mallopt, not found on this system")
        for preset in args.presets:
            model, ctx, past, goal, _, _ = build(preset, device)
            row = results["presets"][preset]

            def replan(model=model, ctx=ctx, past=past, goal=goal):
                w = world(model, kernels)
                return plan(w, ctx, past, goal, settings, generator=torch.Generator().manual_seed(0))

            replan()  # warm-up
            t = timed(replan, device, repeat=3 if row["ms_per_replan"] < 20e3 else 1)
            row["held_memory_ms_per_replan"] = t * 1e3
            row["held_memory_fraction_of_matmul_peak"] = row["flops_per_replan"] / t / peak
            print(
                f"[{preset}] with freed memory held (mallopt): {t * 1e3:.1f} ms/replan "
                f"(x{row['ms_per_replan'] / 1e3 / t:.2f} against the default malloc above), "
                f"{100 * row['held_memory_fraction_of_matmul_peak']:.1f}% of peak"
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    print(f"done at {time.strftime('%Y-%m-%d %H:%M:%S')}")


if __name__ == "__main__":
    main()
