"""The pieces of `feelworld-pretrain-visual` alone: masks, the context encoder, SIGReg, the EMA
target (no gradient reaches it; it moves only by the EMA rule)."""

from __future__ import annotations

import torch

from lerobot_feelworld.eval.pretrain_visual import (
    MaskedLatentPrediction,
    PretrainSettings,
    block_masks,
    build_model,
    ema_update,
    encode_tokens,
    momentum_at,
    sigreg,
)
from lerobot_feelworld.presets import PRESETS
from lerobot_feelworld.world_model.encoders import IMAGENET_MEAN, IMAGENET_STD, pixel_values

ARCH = PRESETS["tiny"]["vision_encoder_arch"]  # 32 px, patch 8: a 4 x 4 token grid


def _pixels(b: int = 4, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    mean, std = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return pixel_values(torch.rand(b, 3, 32, 32, generator=g), 32, mean, std)


def test_block_masks_split_the_grid_into_context_and_one_target_rectangle():
    g = torch.Generator().manual_seed(0)
    ctx, tgt = block_masks(64, 4, (2, 3), g)
    assert ctx.shape == (64, 10) and tgt.shape == (64, 6)
    for c, t in zip(ctx.tolist(), tgt.tolist(), strict=True):
        assert sorted(c + t) == list(range(16))  # a partition of the 16 tokens
        rows, cols = {i // 4 for i in t}, {i % 4 for i in t}
        assert len(rows) == 2 and len(cols) == 3 and max(rows) - min(rows) == 1 and max(cols) - min(cols) == 2
    assert len({tuple(t) for t in tgt.tolist()}) > 1  # the block moves from frame to frame


def test_context_encoder_on_every_token_is_the_encoder():
    model = build_model(ARCH, 32, 0).eval()
    x = _pixels()
    want = model.encoder(pixel_values_videos=x).last_hidden_state
    torch.testing.assert_close(encode_tokens(model.encoder, x), want)
    every = torch.arange(16).expand(4, 16)
    torch.testing.assert_close(encode_tokens(model.encoder, x, every), want)
    # A context of some tokens keeps their positions: it is not the first tokens' encoding.
    some = torch.tensor([[1, 5, 6, 11]]).expand(4, 4)
    assert not torch.allclose(encode_tokens(model.encoder, x, some), want[:, :4], atol=1e-3)


def test_sigreg_is_small_for_a_gaussian_and_large_for_collapsed_or_anisotropic_latents():
    g = torch.Generator().manual_seed(0)
    gauss = torch.randn(512, 32, generator=g)
    collapsed = torch.ones(512, 32) * 0.3
    squashed = gauss * torch.linspace(0.05, 1.0, 32)
    wide = gauss * 2
    s_gauss, s_coll, s_squash, s_wide = (
        sigreg(z, torch.Generator().manual_seed(1)) for z in (gauss, collapsed, squashed, wide)
    )
    # A sample of N(0, I) scores about 1 (the statistic is scaled by the batch size).
    assert s_gauss < 2.0
    assert s_coll > 100 * s_gauss and s_squash > 20 * s_gauss and s_wide > 50 * s_gauss


def test_momentum_ramps_from_its_start_to_one():
    assert momentum_at(0, 11, 0.99) == 0.99
    assert abs(momentum_at(5, 11, 0.99) - 0.995) < 1e-12
    assert momentum_at(10, 11, 0.99) == 1.0


def test_the_target_encoder_gets_no_gradient_and_moves_only_by_the_ema_rule():
    torch.manual_seed(0)
    obj = MaskedLatentPrediction(build_model(ARCH, 32, 0), PretrainSettings(steps=10, ema=0.9)).train()
    assert all(not p.requires_grad for p in obj.target.parameters())
    assert not {id(p) for p in obj.target.parameters()} & {id(p) for p in obj.trained_parameters()}
    before = {k: v.clone() for k, v in obj.target.state_dict().items()}
    opt = torch.optim.SGD(obj.trained_parameters(), lr=0.5)
    loss = obj.loss(torch.rand(8, 3, 32, 32), torch.Generator().manual_seed(0))
    opt.zero_grad()
    loss.backward()
    assert all(p.grad is None for p in obj.target.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in obj.model.encoder.parameters())
    opt.step()
    # The optimiser step changed the context encoder, not the target.
    assert all(torch.equal(before[k], v) for k, v in obj.target.state_dict().items())
    online = {k: v.clone() for k, v in obj.model.encoder.state_dict().items()}
    assert any(not torch.equal(before[k], online[k]) for k in before)
    obj.after_step(0)  # momentum 0.9 at step 0
    for k, v in obj.target.state_dict().items():
        torch.testing.assert_close(v, 0.9 * before[k] + 0.1 * online[k])
    # The saved model's encoder is the target's copy, not the context encoder.
    saved = obj.trained_model().encoder.state_dict()
    assert all(torch.equal(saved[k], v) for k, v in obj.target.state_dict().items())


def test_ema_update_is_a_convex_combination():
    a, b = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    wa, wb = a.weight.detach().clone(), b.weight.detach().clone()
    ema_update(a, b, 0.75)
    torch.testing.assert_close(a.weight.detach(), 0.75 * wa + 0.25 * wb)
