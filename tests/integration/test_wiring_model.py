"""The cached rollout's slip window with a context longer than the slip head's kernel: the slip
head must read the *latest* K-1 context components (as the full recompute does), not the first."""

from __future__ import annotations

import torch

from lerobot_feelworld import features as F

from helpers import tiny_policy, training_batch


def test_slip_window_of_a_long_context_is_its_latest_frames():
    pol = tiny_policy(n_context=6, rollout_steps=1)
    k = pol.model.slip_kernel
    assert k > 1 and pol.config.n_context - 1 > k - 1  # the prefix is longer than the window
    batch = training_batch(pol.config, batch=1, seed=3)
    c = pol.config.n_context
    with torch.no_grad():
        frames = pol.world.encode(batch)
        ctx, past = frames.slice(slice(0, c)), batch[F.ACTION_KEY][:, : c - 1]
        plan = torch.randn(2, 2, 7, generator=torch.Generator().manual_seed(1))
        cached = pol.model.rollout(ctx, past, plan)
        reference = pol.model.rollout_reference(ctx, past, plan)
        state = pol.model.prepare_context(ctx, past)
        prefix = pol.model.step(ctx.slice(slice(0, c - 1)), past)
    torch.testing.assert_close(state.slip_past, prefix.z_tactile[:, -(k - 1) :])
    torch.testing.assert_close(cached.slip_logit, reference.slip_logit, atol=1e-5, rtol=1e-4)
