"""The planning fast paths compute what the plain path computes, and the config reaches them.

Fast paths (`Kernels.fast_paths`, from `planner_fast_paths`; `world_model/fast_paths.py`): RoPE folded into the projection weights
and a ring cache for single-frame steps, small-key attention and softmax from exp/sum, SDPA for
masked multi-frame temporal attention; `planner_precision="bfloat16"`: the imagined rollouts
under bf16 autocast. Tiny random-initialised models: these check the arithmetic, not features.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.world import label
from lerobot_feelworld.world_model import dynamics, fast_paths
from lerobot_feelworld.world_model.dynamics import TemporalAttention, rope_matrix, rotate, softmax_last
from lerobot_feelworld.world_model.kernels import CPU_CHUNK_ELEMENTS, REFERENCE_KERNELS, Kernels
from lerobot_feelworld.world_model.model import Frames

from helpers import adaln_policy, plan_latents, tiny_policy, training_batch

ROOT = Path(__file__).resolve().parents[2]


def _context(pol, seed=0):
    batch = training_batch(pol.config, batch=2, seed=seed)
    with torch.no_grad():
        frames = pol.world.encode(batch)
    c = pol.config.n_context
    return frames.slice(slice(0, c)), batch[F.ACTION_KEY][:, : c - 1], frames, batch


# Action conditioning: "add", and AdaLN-zero with its modulation drawn at random (an untrained
# AdaLN-zero block is the identity, on which every path would agree).
BUILDERS = {"add": tiny_policy, "adaln": adaln_policy}


def _goal(frames):
    return frames.visual[0, -1], None if frames.tactile is None else frames.tactile[0, -1]


# Pure pieces
def test_rope_matrix_is_the_rotation():
    x = torch.randn(5, 16, dtype=torch.float64)
    for pos in (0, 3, 41):
        m = rope_matrix(pos, 16, dtype=torch.float64)
        assert torch.allclose(x @ m, rotate(x, torch.tensor([pos])), atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 7, 15, 16, 40])
def test_softmax_last_equals_softmax(n):
    x = torch.randn(64, 3, n) * 20
    if n > 1:
        x[0, 0, 0] = -float("inf")  # a masked key
    assert torch.allclose(softmax_last(x), x.softmax(-1), atol=1e-6)


# Fast == plain
@pytest.mark.parametrize(
    "ablation,cost",
    [
        ("full", "contact_aware"),
        ("full", "naive"),
        ("no_hierarchical", "naive"),
        ("visual_only", "visual_only"),
    ],
)
@pytest.mark.parametrize("conditioning", BUILDERS)
def test_fast_paths_plan_what_the_plain_path_plans(ablation, cost, conditioning):
    pol = BUILDERS[conditioning](
        ablation=ablation, planner_cost=cost, cem_samples=32, cem_iterations=3, cem_horizon=4
    )
    assert pol.world.kernels.fast_paths is True  # the default
    fast, plain = plan_latents(pol), plan_latents(pol, fast_paths=False)
    assert torch.allclose(fast.best, plain.best, atol=1e-5)
    assert torch.allclose(fast.best_cost, plain.best_cost, rtol=1e-5)
    assert pol.world.kernels.fast_paths  # the plain plan ran on a copy: nothing was switched


@pytest.mark.e2e
@pytest.mark.parametrize("chunk", [1, 5, 13])
def test_chunked_candidates_plan_what_all_at_once_plans(chunk):
    """`planner_chunk`: candidates imagined chunk by chunk (the last one shorter), two context
    rows, give the plan, the mean and the per-iteration diagnostics of all at once."""
    pol = tiny_policy(cem_samples=16, cem_iterations=3, cem_horizon=4)
    whole, chunked = plan_latents(pol, chunk=16), plan_latents(pol, chunk=chunk)
    assert torch.allclose(chunked.best, whole.best, atol=1e-5)
    assert torch.allclose(chunked.mean, whole.mean, atol=1e-5)
    assert torch.allclose(chunked.best_cost, whole.best_cost, rtol=1e-5)
    for a, b in zip(chunked.history, whole.history, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            assert torch.allclose(a[k], b[k], rtol=1e-5, atol=1e-6), k


def test_planner_chunk_reaches_the_imagined_rollouts(monkeypatch):
    """The config's chunk sets the batch of each `imagine` call; 0 = `Kernels.chunk_for`'s choice."""
    from lerobot_feelworld.world_model.model import FeelWorldModel

    batches = []
    inner = FeelWorldModel.imagine

    def spy(self, state, plan, **kw):
        batches.append(plan.shape[0])
        return inner(self, state, plan, **kw)

    monkeypatch.setattr(FeelWorldModel, "imagine", spy)
    _policy_plan(planner_chunk=5, cem_samples=12, cem_iterations=2)
    assert batches == [2 * 5, 2 * 5, 2 * 2] * 2  # two context rows, 12 candidates, 2 iterations
    batches.clear()
    pol = _policy_plan(planner_chunk=0, cem_samples=12, cem_iterations=2)
    auto = pol.world.chunk(12, "cpu")
    assert auto >= 12 and batches == [2 * 12] * 2  # tiny: all at once


def test_auto_chunk_bounds_one_activation_on_cpu_only():
    pol = tiny_policy()
    dyn = pol.model.dynamics
    per_candidate = (dyn.visual_pos.shape[2] + dyn.n_sensors) * dyn.visual_pos.shape[3]
    n = pol.world.chunk(10**6, "cpu")
    assert n == CPU_CHUNK_ELEMENTS // per_candidate
    assert n * per_candidate <= CPU_CHUNK_ELEMENTS < (n + 1) * per_candidate
    assert pol.world.chunk(7, "cpu") == 7
    assert pol.world.chunk(10**6, "cuda") == 10**6
    assert Kernels(chunk=5).chunk_for(10**6, per_candidate, "cpu") == 5  # a set chunk wins


def test_planner_chunk_is_validated():
    with pytest.raises(ValueError, match="planner_chunk"):
        tiny_policy(planner_chunk=-1)


@pytest.mark.parametrize("conditioning", BUILDERS)
def test_fast_rollout_equals_plain_over_three_windows(conditioning):
    """Past the window the ring overwrites its oldest slot and the shared context is trimmed."""
    pol = BUILDERS[conditioning]()
    ctx, past, _, _ = _context(pol)
    steps = 3 * pol.model.dynamics.window
    plan = torch.randn(2 * 5, steps, 7, generator=torch.Generator().manual_seed(3))
    out = {}
    for fast in (True, False):
        with torch.no_grad():
            out[fast] = pol.model.rollout(ctx, past, plan, kernels=Kernels(fast_paths=fast))
    for name in ("visual", "tactile", "contact_logit", "slip_logit"):
        assert torch.allclose(getattr(out[True], name), getattr(out[False], name), atol=1e-5), name


@pytest.mark.parametrize("conditioning", BUILDERS)
def test_training_loss_and_gradients_are_the_same_on_both_paths(conditioning):
    """Training reads the masked SDPA temporal attention on the fast path, the explicit mask on
    the plain one; the rollout term takes the plain single-frame path either way (gradients)."""
    pol = BUILDERS[conditioning](rollout_steps=2)
    batch = training_batch(pol.config, batch=2, seed=4)
    pol.train()
    grads = {}
    frames = pol.world.encode(batch)
    valid = torch.ones(frames.visual.shape[:2], dtype=torch.bool)
    for fast in (True, False):
        pol.zero_grad()
        total, _ = pol.model.losses(
            frames, batch[F.ACTION_KEY], valid, n_context=pol.config.n_context, weights=pol.loss_weights(),
            slip=label(batch, F.SLIP_KEY), noise_std=0.01, focal_alpha=0.95, focal_gamma=2.0,
            generator=torch.Generator().manual_seed(0), kernels=Kernels(fast_paths=fast),
        )  # fmt: skip
        total.backward()
        grads[fast] = (total.detach(), [p.grad.clone() for p in pol.model.parameters() if p.grad is not None])
    assert torch.allclose(grads[True][0], grads[False][0], rtol=1e-5)
    assert len(grads[True][1]) == len(grads[False][1]) > 0
    for a, b in zip(grads[True][1], grads[False][1], strict=True):
        assert torch.allclose(a, b, atol=1e-5)


def test_rotated_weights_follow_the_weights():
    """The per-position memo of the rotated qkv weights is dropped when the weights change."""
    pol = tiny_policy()
    ctx, past, _, _ = _context(pol)
    plan = torch.randn(2, 3, 7, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        before = pol.model.rollout(ctx, past, plan).visual
        for m in pol.model.modules():
            if isinstance(m, TemporalAttention):
                m.qkv.weight.mul_(1.5)
        after = pol.model.rollout(ctx, past, plan).visual
        plain = pol.model.rollout(ctx, past, plan, kernels=REFERENCE_KERNELS).visual
    assert not torch.allclose(before, after, atol=1e-3)
    assert torch.allclose(after, plain, atol=1e-5)


# Wiring: the config's switches reach the kernels
def _policy_plan(**overrides):
    """A tiny policy with `overrides`, after one `FeelWorldPolicy.plan` toward a batch frame."""
    pol = tiny_policy(**overrides)
    ctx, past, frames, _ = _context(pol)
    pol.goal.get().visual.copy_(_goal(frames)[0])
    pol.goal.get().tactile.copy_(_goal(frames)[1])
    pol.plan(ctx, past)
    return pol


def test_planner_fast_paths_reaches_the_single_frame_path(monkeypatch):
    calls = []
    inner = fast_paths.single_frame

    def spy(*a, **kw):
        calls.append(1)
        return inner(*a, **kw)

    monkeypatch.setattr(fast_paths, "single_frame", spy)
    ran = {}
    for fast in (True, False):
        calls.clear()
        _policy_plan(planner_fast_paths=fast)
        ran[fast] = len(calls)
    assert ran[True] > 0 and ran[False] == 0


def test_planner_precision_bfloat16_runs_the_rollouts_under_autocast(monkeypatch):
    from lerobot_feelworld.world import WorldModel

    seen = []
    inner = WorldModel.cost

    def spy(self, pred, *a, **kw):
        seen.append(pred.visual.dtype)
        return inner(self, pred, *a, **kw)

    monkeypatch.setattr(WorldModel, "cost", spy)
    results = {}
    for precision in ("float32", "bfloat16"):
        pol = tiny_policy(planner_precision=precision, cem_iterations=1, cem_samples=64)
        ctx, past, frames, _ = _context(pol)
        pol.goal.get().visual.copy_(_goal(frames)[0])
        pol.goal.get().tactile.copy_(_goal(frames)[1])
        seen.clear()
        results[precision] = pol.plan(ctx, past)
        assert set(seen) == {torch.float32 if precision == "float32" else torch.bfloat16}
    # Stated tolerance: bf16 keeps 8 bits of mantissa; over a 3-step rollout and Eq. 15 the best
    # cost stays within 3% of the float32 one (same seed, so the same candidates).
    a, b = results["float32"].best_cost, results["bfloat16"].best_cost
    assert torch.isfinite(b).all()
    assert torch.allclose(a, b, rtol=3e-2)


def test_planner_precision_is_validated():
    with pytest.raises(ValueError, match="planner_precision"):
        tiny_policy(planner_precision="float16")


def test_small_softmax_threshold_decides_the_attention_path(monkeypatch):
    """Below `SMALL_SOFTMAX` keys the fast attention skips SDPA; at or above it, uses it."""
    calls = []
    inner = torch.nn.functional.scaled_dot_product_attention
    monkeypatch.setattr(
        dynamics.F, "scaled_dot_product_attention", lambda *a, **k: calls.append(1) or inner(*a, **k)
    )
    att = dynamics.Attention(16, 2).eval()
    with torch.no_grad():
        att(torch.randn(3, 4, 16), torch.randn(3, dynamics.SMALL_SOFTMAX - 1, 16))
        assert not calls
        att(torch.randn(3, 4, 16), torch.randn(3, dynamics.SMALL_SOFTMAX, 16))
        assert calls


# The benchmark's GPU path needs no LeRobot and no MuJoCo
@pytest.mark.e2e
def test_bench_plan_runs_without_lerobot(tmp_path):
    code = (
        "import sys, runpy; sys.modules['lerobot'] = None; sys.modules['mujoco'] = None; "
        f"sys.argv = ['bench_plan.py', '--presets', 'tiny', '--samples', '16', '--iterations', '1', "
        f"'--no-scaling', '--threads', '1', '--hold-memory', '--json', {str(tmp_path / 'out.json')!r}]; "
        "runpy.run_path('bench_plan.py', run_name='__main__')"
    )
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT / "benchmarks",
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    import json

    row = json.loads((tmp_path / "out.json").read_text())["presets"]["tiny"]
    assert row["max_abs_plan_difference_fast_vs_plain"] < 1e-5
    assert row["ms_per_replan"] > 0 and row["plain_ms_per_replan"] > 0
    assert row["candidates_per_chunk"] == 16  # tiny: all at once
    assert row["held_memory_ms_per_replan"] > 0  # glibc here


def test_planner_compile_reaches_the_blocks_of_imagined_frames(monkeypatch):
    """`planner_compile` routes the per-frame steps of imagined frames through the world
    model's own `Kernels.step` compile (here a recording stand-in for torch.compile; the real
    compile is the e2e test's), built once per `Kernels` value, nothing process-wide."""
    names = []

    def fake(fn, dynamic=False):
        names.append(fn.__name__)
        return fn

    monkeypatch.setattr(torch, "compile", fake)
    seen = {}
    for on in (True, False):
        names.clear()
        pol = _policy_plan(planner_compile=on)
        seen[on] = list(names)
        assert pol.world.kernels.compile is on
        pol.plan(*_context(pol)[:2])  # a second plan compiles nothing again
        assert list(names) == seen[on]
    assert sorted(seen[True]) == ["feed", "mix"] and seen[False] == []


def test_mixed_multi_and_single_frame_steps_equal_the_plain_path():
    """Frames of a multi-frame step move into the ring at the next single-frame step, and the
    ring back into time order at the next multi-frame step (`LayerCache.unring`); past the
    window either way. The same steps on the plain path give the same predictions."""
    pol = tiny_policy()
    _, _, frames, batch = _context(pol)
    frames = Frames.cat([frames, frames, frames])  # a longer sequence (content does not matter)
    actions = torch.cat([batch[F.ACTION_KEY]] * 4, dim=1)
    window = pol.model.dynamics.window
    chunks = [2, 1, 1, 2, 1, 1, 1, 1]  # frames per step; more than `window` frames in all
    assert sum(chunks) > window and sum(chunks) <= frames.visual.shape[1]
    out = {}
    for fast in (True, False):
        cache, t, preds = dynamics.KVCache.empty(pol.model.depth), 0, []
        with torch.no_grad():
            for n in chunks:
                step = pol.model.step(
                    frames.slice(slice(t, t + n)), actions[:, t : t + n], cache, kernels=Kernels(fast_paths=fast)
                )
                preds.append(step.visual)
                t += n
                assert cache.held() <= window - 1
        out[fast] = torch.cat(preds, dim=1)
    assert torch.allclose(out[True], out[False], atol=1e-5)


@pytest.mark.e2e  # seconds: an env, a policy and four control steps
def test_bench_eval_overhead_splits_the_loop():
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}", "HF_HUB_OFFLINE": "1"}
    proc = subprocess.run(
        [sys.executable, "bench_eval_overhead.py", "--steps", "6", "--size", "32", "--cem-samples", "8",
         "--cem-iterations", "1", "--threads", "1"],
        cwd=ROOT / "benchmarks", env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    start = proc.stdout.index("{")
    report = json.loads(proc.stdout[start : proc.stdout.rindex("}") + 1])
    assert report["cem"] == [8, 6, 8, 1] and report["steps"] == 6 and report["replans_timed"] == 2
    per = report["per_replan_ms"]
    assert per["cem"] > 0 and per["env_step"] > 0 and per["policy_outside_cem"] >= 0
