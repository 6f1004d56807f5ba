"""`feelworld-pretrain-visual --objective lewm` alone: the AdaLN-zero predictor is the identity
until trained, the loss reads the actions, windows stay inside an episode, SIGReg's weight
reaches the loss, and the gradient reaches the encoder through inputs and targets."""

from __future__ import annotations

import pytest
import torch

from lerobot_feelworld.eval import pretrain_visual as pv
from lerobot_feelworld.eval.pretrain_visual import (
    ActionConditionedPredictor,
    NextEmbeddingPrediction,
    PretrainSettings,
    build_model,
    lewm_windows,
)
from lerobot_feelworld.presets import PRESETS

ARCH = PRESETS["tiny"]["vision_encoder_arch"]  # 32 px, patch 8: a 4 x 4 token grid, width 32


def _objective(depth: int = 1, **settings) -> NextEmbeddingPrediction:
    s = PretrainSettings(objective="lewm", predictor_depth=depth, **settings)
    torch.manual_seed(1)
    return NextEmbeddingPrediction(build_model(ARCH, 32, 0), s, action_dim=7)


def _clip(b: int = 6, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Frames (B, 4, 3, 32, 32) in [0, 1] and actions (B, 3, 7)."""
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 4, 3, 32, 32, generator=g), torch.randn(b, 3, 7, generator=g)


def _shuffled(actions: torch.Tensor) -> torch.Tensor:
    """The same actions, each window's in another window's place (a derangement of the batch)."""
    return actions.roll(1, dims=0)


def _prediction(obj, frames, actions) -> torch.Tensor:
    return obj.loss_terms(frames, actions, torch.Generator().manual_seed(0))["prediction"]


def test_untrained_predictor_is_the_identity_on_its_stream_whatever_the_actions():
    torch.manual_seed(0)
    pred = ActionConditionedPredictor(16, 4, 7, depth=2, heads=2, mlp_ratio=2.0, history=3)
    x, a = torch.randn(3, 3, 4, 16), torch.randn(3, 3, 7)
    assert torch.equal(pred.stream(x, a), x)  # zero gates: every block adds 0
    assert torch.equal(pred(x, a), pred(x, _shuffled(a)))
    # Non-zero modulation: the blocks act, and the action is read in each.
    for block in pred.blocks:
        torch.nn.init.normal_(block.modulation[1].weight, std=0.1)
    assert not torch.allclose(pred.stream(x, a), x)
    assert not torch.allclose(pred(x, a), pred(x, _shuffled(a)))
    for i, block in enumerate(pred.blocks):  # every block's modulation reads the action embedding
        mod = block.modulation(pred.action_embed(a))
        assert not torch.allclose(mod, block.modulation(pred.action_embed(_shuffled(a)))), i


def test_predictor_is_causal_in_time():
    torch.manual_seed(0)
    pred = ActionConditionedPredictor(16, 4, 7, depth=2, heads=2, mlp_ratio=2.0, history=3)
    for block in pred.blocks:
        torch.nn.init.normal_(block.modulation[1].weight, std=0.1)
    x, a = torch.randn(2, 3, 4, 16), torch.randn(2, 3, 7)
    x2, a2 = x.clone(), a.clone()
    x2[:, 2], a2[:, 2] = torch.randn(2, 4, 16), torch.randn(2, 7)  # change only the last frame
    y, y2 = pred(x, a), pred(x2, a2)
    assert torch.allclose(y[:, :2], y2[:, :2], atol=1e-6) and not torch.allclose(y[:, 2], y2[:, 2])


def test_loss_reads_the_actions_once_the_predictor_has_trained():
    obj = _objective()
    frames, actions = _clip()
    with torch.no_grad():  # untrained: zero gates, the actions cannot matter
        assert torch.equal(_prediction(obj, frames, actions), _prediction(obj, frames, _shuffled(actions)))
    opt = torch.optim.AdamW(obj.trained_parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(3):
        opt.zero_grad()
        obj.loss(frames, actions, g).backward()
        opt.step()
    with torch.no_grad():
        true = _prediction(obj, frames, actions)
        shuffled = _prediction(obj, frames, _shuffled(actions))
        zero = _prediction(obj, frames, torch.zeros_like(actions))
    assert abs(true - shuffled) > 1e-4 * true and abs(true - zero) > 1e-4 * true, (true, shuffled, zero)
    assert len(obj.terms) == 3 and set(obj.terms[0]) == {"prediction", "sigreg"}


def test_sigreg_weight_reaches_the_loss(monkeypatch):
    frames, actions = _clip()
    assert PretrainSettings(objective="lewm").sigreg_weight == 0.09  # LeWM's lambda by default
    assert PretrainSettings(objective="sigreg").sigreg_weight == 0.1
    seen = []

    def spy(z, g, directions=256, knots=17):
        seen.append((tuple(z.shape), directions))
        return torch.tensor(2.0)

    monkeypatch.setattr(pv, "sigreg", spy)
    for w in (0.09, 0.5):
        obj = _objective(sigreg_weight=w, sigreg_directions=64)
        with torch.no_grad():
            loss = obj.loss(frames, actions, torch.Generator().manual_seed(0))
            pred = _prediction(obj, frames, actions)
        assert loss.item() == pytest.approx(pred.item() + w * 2.0, rel=1e-6)
    # Once per frame position, on the batch's flattened pooled latents (B, 2 * 2 * 32).
    assert seen[:4] == [((6, 128), 64)] * 4


def test_loss_is_prediction_plus_weighted_sigreg_of_every_frame_position():
    obj = _objective(sigreg_weight=0.3)
    frames, actions = _clip()
    with torch.no_grad():
        loss = obj.loss(frames, actions, torch.Generator().manual_seed(5))
        z = obj.encode(frames)  # (B, 4, P, D)
        g = torch.Generator().manual_seed(5)
        flat = z.transpose(2, 3).flatten(2)
        sig = torch.stack([pv.sigreg(flat[:, t], g) for t in range(4)]).mean()
        pred = (obj.predictor(z[:, :3], actions) - z[:, 1:]).pow(2).mean()
    assert z.shape == (6, 4, 4, 32)
    assert loss.item() == pytest.approx((pred + 0.3 * sig).item(), rel=1e-5)
    assert sig.item() > 0.01  # a random encoder's latents are not N(0, I)


def test_gradient_reaches_the_latents_through_inputs_and_targets():
    """No stop-gradient (LeWM): the target frame's latents and the context's both get gradient."""
    obj = _objective()
    for block in obj.predictor.blocks:
        torch.nn.init.normal_(block.modulation[1].weight, std=0.1)
    z = torch.randn(2, 4, 4, 32, requires_grad=True)
    obj.prediction_loss(z, torch.randn(2, 3, 7)).backward()
    per_frame = z.grad.abs().sum(dim=(0, 2, 3))
    assert (per_frame > 0).all(), per_frame  # frame 3 is only a target, frame 0 only an input
    assert not hasattr(obj, "target")  # no EMA copy of the encoder


def test_windows_stay_inside_an_episode():
    lengths, views, size = [5, 2, 6, 4, 3], 3, 4
    frames, steps = lewm_windows(lengths, views, size)
    episode_of_step = torch.repeat_interleave(torch.arange(len(lengths)), torch.tensor(lengths))
    # A window sliding over the concatenated 20 steps would start at 17 places per camera, 11 of
    # them across a boundary; only the 6 inside an episode are kept.
    assert len(frames) == sum(max(0, n - size + 1) for n in lengths) * views == 6 * views
    for f, t in zip(frames.tolist(), steps.tolist(), strict=True):
        assert len(set(episode_of_step[t].tolist())) == 1, t  # one episode
        assert t == list(range(t[0], t[0] + size))  # consecutive
        assert len({i % views for i in f}) == 1 and [i // views for i in f] == t  # one camera
    assert len({tuple(f) for f in frames.tolist()}) == len(frames)
    assert lewm_windows([3, 2], 2, 4)[0].shape == (0, 4)  # too short: no window


def test_lewm_without_windows_is_refused():
    frames = torch.zeros(8, 3, 32, 32, dtype=torch.uint8)
    with pytest.raises(ValueError, match="windows of 4 consecutive frames"):
        pv.pretrain(frames, torch.zeros(0, 2), ARCH, 32, PretrainSettings(objective="lewm", steps=1))
