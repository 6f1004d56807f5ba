"""Wiring of the world model and the planner: each test here fails if one connection breaks
(an equation dropped, a config value lost on the way, a label shifted by a frame, a gradient
cut, a parameter left untrained). Expected values are computed by hand in this file, not by
the code under test.

Tiny random-initialised configs (preset `tiny`): these tests check the mechanics, not features.
"""

from __future__ import annotations

import math

import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.world_model.kernels import Kernels
from lerobot_feelworld.world_model.model import Frames

from helpers import tiny_config, tiny_policy, training_batch

_policy = tiny_policy


def _spy_steps(model):
    """Record the frames fed to and the predictions of every `model.step` call."""
    calls: list[tuple[Frames, object]] = []
    inner = model.step

    def spy(frames, actions, cache=None, slip_past=None, **kw):
        out = inner(frames, actions, cache, slip_past, **kw)
        calls.append((frames, out))
        return out

    model.step = spy
    return calls


# Hand-written loss terms (independent of lerobot_feelworld.world_model.losses).
def _l1(pred, target):
    return (pred - target).abs().mean().item()


def _bce(logits, y):
    p = torch.sigmoid(logits.double())
    y = y.double()
    return (-(y * p.log() + (1 - y) * (1 - p).log())).mean().item()


def _focal_mean(logits, y, alpha, gamma):
    if y.numel() == 0:
        return 0.0
    p = torch.sigmoid(logits.double())
    y = y.double()
    p_t = torch.where(y > 0.5, p, 1 - p)
    a_t = torch.where(y > 0.5, torch.full_like(p, alpha), torch.full_like(p, 1 - alpha))
    return (-a_t * (1 - p_t) ** gamma * p_t.log()).mean().item()


# Eq. 11 and Eq. 12
def test_touch_reads_vision_through_eq11():
    """With the gate closed, a frame's tactile prediction depends on its visual tokens only
    through Eq. 11 (temporal attention stays within a token position)."""
    pol = _policy()
    batch = training_batch(pol.config, contact=0.0)
    with torch.no_grad():
        frames = pol.world.encode(batch).slice(slice(0, 1))
        other = Frames(frames.visual + 1.0, frames.tactile, frames.state, frames.contact)
        a = pol.model.step(frames, batch[F.ACTION_KEY][:, :1])
        b = pol.model.step(other, batch[F.ACTION_KEY][:, :1])
    assert (a.tactile - b.tactile).abs().max() > 1e-4


def test_eq12_reads_the_touch_tokens_after_eq11():
    pol = _policy()
    block = pol.model.dynamics.blocks[0]
    seen = {}
    h1 = block.tactile_from_visual.register_forward_hook(
        lambda m, args, out: seen.update(tac_in=args[0], tac_update=out)
    )
    h2 = block.visual_from_tactile.register_forward_pre_hook(lambda m, args: seen.update(kv=args[1]))
    h3 = block.norm_tq.register_forward_pre_hook(lambda m, args: seen.update(tac_raw=args[0]))
    try:
        batch = training_batch(pol.config, contact=1.0)
        with torch.no_grad():
            pol.model.teacher_forcing(pol.world.encode(batch), batch[F.ACTION_KEY])
            expected = block.norm_vkv(seen["tac_raw"] + seen["tac_update"])
    finally:
        for h in (h1, h2, h3):
            h.remove()
    assert torch.allclose(seen["kv"], expected, atol=1e-6)
    assert not torch.allclose(seen["kv"], block.norm_vkv(seen["tac_raw"]), atol=1e-4)


# The loss, through the config, by hand
def test_loss_terms_and_weights_from_the_config_by_hand():
    kw = dict(
        lambda_tactile=0.7,
        lambda_contact=0.2,
        lambda_slip=0.4,
        lambda_rollout=0.9,
        focal_alpha=0.6,
        focal_gamma=1.5,
        n_context=3,
        rollout_steps=3,
    )
    pol = _policy(**kw)
    cfg = pol.config
    c, k = cfg.n_context, cfg.slip_kernel
    batch = training_batch(cfg, batch=3, seed=4)
    batch[F.CONTACT_KEY][:] = 1.0  # slip counts only in contact: make every frame count
    calls = _spy_steps(pol.model)
    try:
        with torch.no_grad():
            total, terms = pol.forward(batch)
    finally:
        del pol.model.step
    with torch.no_grad():
        frames = pol.world.encode(batch)
    tf = calls[0][1]
    roll = [out for _, out in calls[2:]]
    assert len(roll) == cfg.rollout_steps
    slip = batch[F.SLIP_KEY][..., 0]
    contact = batch[F.CONTACT_KEY][..., 0]
    # Teacher forcing predicts frames 1..W-1 from 0..W-2; its slip labels are those of frames
    # 1..W-1, counted where the slip head saw a full window of K outputs.
    tf_terms = {
        "vis": _l1(tf.visual, frames.visual[:, 1:]),
        "tis": _l1(tf.tactile, frames.tactile[:, 1:]),
        "contact": _bce(tf.contact_logit, contact[:, 1:]),
        "slip": _focal_mean(tf.slip_logit[:, k - 1 :], slip[:, k:], 0.6, 1.5),
    }
    r_vis = torch.cat([o.visual for o in roll], 1)
    r_tac = torch.cat([o.tactile for o in roll], 1)
    r_con = torch.cat([o.contact_logit for o in roll], 1)
    r_slip = torch.cat([o.slip_logit for o in roll], 1)
    roll_terms = {
        "vis": _l1(r_vis, frames.visual[:, c:]),
        "tis": _l1(r_tac, frames.tactile[:, c:]),
        "contact": _bce(r_con, contact[:, c:]),
        "slip": _focal_mean(r_slip, slip[:, c:], 0.6, 1.5),
    }
    for name in tf_terms:
        assert terms[f"tf_{name}"] == pytest.approx(tf_terms[name], rel=1e-4, abs=1e-6), name
        assert terms[f"roll_{name}"] == pytest.approx(roll_terms[name], rel=1e-4, abs=1e-6), name

    def weighted(t):
        return t["vis"] + 0.7 * t["tis"] + 0.2 * t["contact"] + 0.4 * t["slip"]

    assert terms["tf"] == pytest.approx(weighted(tf_terms), rel=1e-4)
    assert terms["rollout"] == pytest.approx(weighted(roll_terms), rel=1e-4)
    assert total.item() == pytest.approx(weighted(tf_terms) + 0.9 * weighted(roll_terms), rel=1e-4)


def test_slip_loss_skips_teacher_forcing_outputs_without_a_full_window():
    pol = _policy()
    k = pol.config.slip_kernel
    batch = training_batch(pol.config, contact=1.0)
    changed = {key: v.clone() for key, v in batch.items()}
    changed[F.SLIP_KEY][:, 1:k] = 1.0 - changed[F.SLIP_KEY][:, 1:k]  # labels of outputs 0..K-2
    later = {key: v.clone() for key, v in batch.items()}
    later[F.SLIP_KEY][:, k] = 1.0 - later[F.SLIP_KEY][:, k]  # label of output K-1
    with torch.no_grad():
        a, b, c = (pol.forward(x)[1]["tf_slip"] for x in (batch, changed, later))
    assert a == b
    assert a != c


# Rollout training
def test_rollout_feeds_back_predictions_with_their_gradient():
    pol = _policy()
    pol.train()
    calls = _spy_steps(pol.model)
    try:
        total, _ = pol.forward(training_batch(pol.config))
    finally:
        del pol.model.step
        pol.eval()
    step1_out, step2_in = calls[2][1], calls[3][0]
    (g,) = torch.autograd.grad(step2_in.visual.sum(), step1_out.visual, allow_unused=True)
    assert g is not None and g.abs().sum() > 0
    (g,) = torch.autograd.grad(step2_in.tactile.sum(), step1_out.tactile, allow_unused=True)
    assert g is not None and g.abs().sum() > 0


def test_context_noise_has_the_configured_sigma_on_observed_and_imagined_frames():
    sigma = 0.05
    pol = _policy(context_noise_std=sigma)
    batch = training_batch(pol.config, batch=8)
    pol.train()
    calls = _spy_steps(pol.model)
    try:
        with torch.no_grad():
            pol.forward(batch)
            clean = pol.world.encode(batch)
    finally:
        del pol.model.step
        pol.eval()
    c = pol.config.n_context
    tf_in, prefix_in = calls[0][0], calls[1][0]
    assert torch.equal(tf_in.visual, clean.visual[:, :-1])  # teacher forcing reads clean frames
    observed = torch.cat([(prefix_in.visual - clean.visual[:, : c - 1]).flatten()])
    imagined = (calls[3][0].visual - calls[2][1].visual).flatten()
    imagined_tac = (calls[3][0].tactile - calls[2][1].tactile).flatten()
    for name, eps in (("observed", observed), ("imagined", imagined), ("imagined tactile", imagined_tac)):
        assert eps.std().item() == pytest.approx(sigma, rel=0.15), name
        assert abs(eps.mean().item()) < 3 * sigma / math.sqrt(eps.numel()) + 1e-4, name


# Encoders stay frozen
def test_frozen_encoders_get_no_gradient_and_stay_in_eval_mode():
    pol = _policy()
    pol.train()
    try:
        total, _ = pol.forward(training_batch(pol.config))
        total.backward()
        for enc in (pol.vision_encoder, pol.tactile_encoder):
            assert all(not m.training for m in enc.modules()), type(enc).__name__
            for name, p in enc.named_parameters():
                assert not p.requires_grad and p.grad is None, name
        assert not any(p is q for p in pol.get_optim_params() for q in pol.vision_encoder.parameters())
        assert pol.model.training  # the dynamics does train
    finally:
        pol.eval()


# Every parameter a plan or a long rollout reads has been trained
def _grad_mask(params, grads):
    return {
        n: (g != 0) if g is not None else torch.zeros_like(p, dtype=torch.bool)
        for (n, p), g in zip(params, grads, strict=True)
    }


@pytest.mark.e2e
@pytest.mark.parametrize("horizon", [6, 80])
def test_every_weight_a_plan_or_long_rollout_reads_is_trained(horizon):
    """Paper settings (C = 9, R = 4): after one training step, each weight entry that an H = 6
    plan or an 80-step rollout depends on has received gradient."""
    pol = _policy(n_context=9, rollout_steps=4, cem_horizon=6, cem_samples=8, cem_elites=2)
    params = [(n, p) for n, p in pol.model.named_parameters() if p.requires_grad]
    batch = training_batch(pol.config, batch=2, seed=1)
    pol.train()
    total, _ = pol.forward(batch)
    trained = _grad_mask(params, torch.autograd.grad(total, [p for _, p in params], allow_unused=True))
    pol.eval()
    with torch.no_grad():
        frames = pol.world.encode(batch)
    c = pol.config.n_context
    plan = torch.randn(4, horizon, 7, generator=torch.Generator().manual_seed(2))
    pred = pol.model.rollout(frames.slice(slice(0, c)), batch[F.ACTION_KEY][:, : c - 1], plan)
    out = sum(t.sum() for t in (pred.visual, pred.tactile, pred.contact_logit, pred.slip_logit))
    read = _grad_mask(params, torch.autograd.grad(out, [p for _, p in params], allow_unused=True))
    untrained = {n: int((read[n] & ~trained[n]).sum()) for n, _ in params if (read[n] & ~trained[n]).any()}
    assert not untrained, f"weights read at H={horizon} but never trained: {untrained}"


# Long rollouts
@pytest.mark.e2e
@pytest.mark.parametrize("fast", [True, False], ids=["fast_paths", "plain_path"])
def test_long_rollout_keeps_a_bounded_cache_and_equals_full_recompute(fast):
    pol = _policy()
    kernels = Kernels(fast_paths=fast)
    window = pol.model.dynamics.window
    batch = training_batch(pol.config)
    with torch.no_grad():
        frames = pol.world.encode(batch)
    c = pol.config.n_context
    ctx, past = frames.slice(slice(0, c)), batch[F.ACTION_KEY][:, : c - 1]
    held = []
    inner = pol.model.step

    def spy(fr, actions, cache=None, slip_past=None, kernels=None):
        assert kernels is not None and kernels.fast_paths is fast  # the caller's kernels reach every step
        out = inner(fr, actions, cache, slip_past, kernels=kernels)
        if cache is not None:
            held.append(cache.held())
        return out

    pol.model.step = spy
    try:
        plan = torch.randn(2, 80, 7, generator=torch.Generator().manual_seed(3))
        with torch.no_grad():
            long = pol.model.rollout(ctx, past, plan, kernels=kernels)
    finally:
        del pol.model.step
    assert long.visual.shape[1] == 80 and torch.isfinite(long.visual).all()
    assert max(held) == window - 1 and len(held) == 81  # prefix + 80 steps
    with torch.no_grad():
        short = pol.model.rollout(ctx, past, plan[:, : 3 * window], kernels=kernels)
        reference = pol.model.rollout_reference(ctx, past, plan[:, : 3 * window], kernels)
    for name in ("visual", "tactile", "contact_logit", "slip_logit"):
        assert torch.allclose(getattr(short, name), getattr(reference, name), atol=1e-4), name
        assert torch.allclose(getattr(short, name), getattr(long, name)[:, : 3 * window], atol=1e-5), name


def test_temporal_window_reaches_the_model_and_is_bounded_by_training():
    assert _policy(temporal_window=2).model.dynamics.window == 2
    assert _policy().model.dynamics.window == 3 + 2 - 1  # n_context + rollout_steps - 1
    with pytest.raises(ValueError, match="temporal_window"):
        tiny_config(temporal_window=5)
