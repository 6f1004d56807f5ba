"""Loss terms of FeelWorld (Eq. 5, 6, 8, 9, 10, 14), one pure function each.

Every term takes a frame mask (B, T) of valid targets (LeRobot pads frames past the episode
ends) and averages over the valid frames only; a term with no valid frame is 0.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def _masked_mean(per_frame: Tensor, mask: Tensor) -> Tensor:
    """per_frame (B, T) averaged over mask (B, T) == True; 0 if the mask is empty."""
    mask = mask.to(per_frame.dtype)
    return (per_frame * mask).sum() / mask.sum().clamp(min=1.0)


def l1_latent_loss(pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """||pred - sg(target)||_1, averaged over features and valid frames (Eq. 6 and 9).

    pred, target (B, T, ...) ; mask (B, T).
    """
    err = (pred - target.detach()).abs().flatten(2).mean(-1)
    return _masked_mean(err, mask)


def inverse_dynamics_loss(pred_action: Tensor, action: Tensor, mask: Tensor) -> Tensor:
    """||a_hat - a||^2 of the inverse-dynamics head, averaged over action dimensions and valid
    steps; pred_action, action (B, T, A) normalised, mask (B, T)."""
    err = (pred_action - action).pow(2).mean(-1)
    return _masked_mean(err, mask)


def contact_loss(logits: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """BCE(c_hat, c) (Eq. 5); logits, target (B, T)."""
    bce = F.binary_cross_entropy_with_logits(logits, target.to(logits.dtype), reduction="none")
    return _masked_mean(bce, mask)


def focal_loss(logits: Tensor, target: Tensor, alpha: float, gamma: float) -> Tensor:
    """Binary focal loss per element (Eq. 8): -alpha_t (1 - p_t)^gamma log p_t.

    alpha weights the positive class, 1 - alpha the negative one.
    """
    target = target.to(logits.dtype)
    log_p = F.logsigmoid(logits)
    log_1mp = F.logsigmoid(-logits)
    log_pt = target * log_p + (1 - target) * log_1mp
    pt = log_pt.exp()
    alpha_t = target * alpha + (1 - target) * (1 - alpha)
    return -alpha_t * (1 - pt).pow(gamma) * log_pt


def slip_loss(
    logits: Tensor, slip: Tensor, contact: Tensor, mask: Tensor, alpha: float, gamma: float
) -> Tensor:
    """Focal slip loss over the valid frames with contact c_{t+1} = 1 only (Eq. 8)."""
    in_contact = mask & (contact > 0.5)
    return _masked_mean(focal_loss(logits, slip, alpha, gamma), in_contact)


def combine(terms: dict[str, Tensor], weights: dict[str, float]) -> Tensor:
    """Weighted sum of the terms present in `terms` (Eq. 10: L_vis + l_tau L_tis + ...)."""
    total = torch.zeros((), device=next(iter(terms.values())).device)
    for name, value in terms.items():
        total = total + weights.get(name, 1.0) * value
    return total
