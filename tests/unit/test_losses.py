"""Loss terms against hand-computed values."""

import math

import torch

from lerobot_feelworld.world_model import losses as L


def test_l1_masks_frames_and_averages_features():
    pred = torch.tensor([[[1.0, 2.0], [0.0, 0.0]], [[3.0, 3.0], [5.0, 5.0]]])  # (B=2, T=2, 2)
    target = torch.zeros(2, 2, 2)
    mask = torch.tensor([[True, False], [True, True]])
    # per-frame mean |err|: [[1.5, -], [3, 5]] -> (1.5 + 3 + 5) / 3
    assert math.isclose(L.l1_latent_loss(pred, target, mask).item(), (1.5 + 3 + 5) / 3, rel_tol=1e-6)


def test_l1_stops_gradient_into_target():
    target = torch.ones(1, 1, 3, requires_grad=True)
    pred = torch.zeros(1, 1, 3, requires_grad=True)
    L.l1_latent_loss(pred, target, torch.ones(1, 1, dtype=torch.bool)).backward()
    assert target.grad is None and pred.grad is not None


def test_bce_hand_computed():
    logits = torch.tensor([[0.0, 2.0]])
    target = torch.tensor([[1.0, 0.0]])
    mask = torch.ones(1, 2, dtype=torch.bool)
    p = 1 / (1 + math.exp(-2.0))
    expected = (-math.log(0.5) - math.log(1 - p)) / 2
    assert math.isclose(L.contact_loss(logits, target, mask).item(), expected, rel_tol=1e-6)


def test_focal_hand_computed():
    alpha, gamma = 0.95, 2.0
    logit = 1.0
    p = 1 / (1 + math.exp(-logit))
    pos = -alpha * (1 - p) ** gamma * math.log(p)
    neg = -(1 - alpha) * p**gamma * math.log(1 - p)
    out = L.focal_loss(torch.tensor([logit, logit]), torch.tensor([1.0, 0.0]), alpha, gamma)
    assert torch.allclose(out, torch.tensor([pos, neg]), rtol=1e-6)


def test_focal_with_gamma_zero_alpha_half_is_half_bce():
    logits = torch.tensor([-1.3, 0.2, 2.5])
    y = torch.tensor([1.0, 0.0, 1.0])
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, y, reduction="none")
    assert torch.allclose(L.focal_loss(logits, y, 0.5, 0.0), 0.5 * bce, rtol=1e-6)


def test_slip_loss_ignores_frames_without_contact():
    logits = torch.tensor([[3.0, -3.0, 0.5]])
    slip = torch.tensor([[0.0, 1.0, 1.0]])
    mask = torch.ones(1, 3, dtype=torch.bool)
    contact = torch.tensor([[0.0, 0.0, 1.0]])
    only_last = L.focal_loss(logits[:, 2:], slip[:, 2:], 0.95, 2.0).mean()
    got = L.slip_loss(logits, slip, contact, mask, 0.95, 2.0)
    assert math.isclose(got.item(), only_last.item(), rel_tol=1e-6)
    # Changing the prediction on a c = 0 frame changes nothing.
    logits2 = logits.clone()
    logits2[0, 0] = -7.0
    assert L.slip_loss(logits2, slip, contact, mask, 0.95, 2.0).item() == got.item()
    # No contact anywhere: the term is 0.
    assert L.slip_loss(logits, slip, torch.zeros_like(contact), mask, 0.95, 2.0).item() == 0.0


def test_combine_weights():
    terms = {"vis": torch.tensor(1.0), "tis": torch.tensor(2.0), "contact": torch.tensor(3.0)}
    assert math.isclose(
        L.combine(terms, {"vis": 1.0, "tis": 0.3, "contact": 0.03}).item(), 1 + 0.6 + 0.09, rel_tol=1e-6
    )
