"""Planning costs (Eq. 15 and the baselines of Table III).

J(A) = sum_k D_v(o_hat_k, o_goal) + g_k (w_tau D_tau(h_hat_k, h_goal) + w_s s_hat_k)

with D_v, D_tau mean absolute (L1) distances in latent space and g_k the hard gate
1[c_hat_k >= threshold] (`contact_aware`), 1 everywhere (`naive`) or 0 everywhere
(`visual_only`, the V-JEPA 2 baseline).
"""

from __future__ import annotations

import torch
from torch import Tensor

COSTS = ("contact_aware", "visual_only", "naive")
# What a step with no predicted contact pays for touch in the contact-aware cost: "zero" (Eq. 15:
# nothing, so near a grasp a candidate that stays off the object is charged less than one that
# touches) or "free_pad" (w_tau times the distance from an untouched pad's tactile latent to the
# goal's: touching is never dearer than not touching for the same visual progress).
BEFORE_CONTACT = ("zero", "free_pad")


def planning_cost(
    visual: Tensor,
    goal_visual: Tensor,
    *,
    mode: str = "contact_aware",
    tactile: Tensor | None = None,
    goal_tactile: Tensor | None = None,
    contact_prob: Tensor | None = None,
    slip_prob: Tensor | None = None,
    w_tactile: float = 1.0,
    w_slip: float = 1.0,
    threshold: float = 0.5,
    before_contact: str = "zero",
    free_tactile: Tensor | None = None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """Cost of each candidate.

    visual (..., H, S, D_v) predicted visual latents, goal_visual (S, D_v);
    tactile (..., H, M, d_tau), goal_tactile (M, d_tau); contact_prob, slip_prob (..., H).
    Returns the total (...,) and its parts: "visual", "tactile", "slip" (each summed over the
    horizon, gated) and "gate" (the number of gated steps).

    `before_contact` "free_pad" (contact-aware only) charges each ungated step w_tactile times
    the distance from `free_tactile` (M, d_tau), an untouched pad's latent, to the goal's.
    """
    if mode not in COSTS:
        raise ValueError(f"mode must be one of {COSTS}, got {mode!r}")
    if before_contact not in BEFORE_CONTACT:
        raise ValueError(f"tactile_before_contact must be one of {BEFORE_CONTACT}, got {before_contact!r}")
    d_visual = (visual - goal_visual).abs().flatten(-2).mean(-1)  # (..., H)
    zeros = torch.zeros_like(d_visual)
    if mode == "visual_only":
        gate = zeros
    elif mode == "naive":
        gate = torch.ones_like(d_visual)
    else:
        if contact_prob is None:
            raise ValueError("the contact-aware cost needs the predicted contact probability")
        gate = (contact_prob >= threshold).to(d_visual.dtype)
    d_tactile = zeros if tactile is None else (tactile - goal_tactile).abs().flatten(-2).mean(-1)
    slip = zeros if slip_prob is None else slip_prob.to(d_visual.dtype)
    tactile_cost = (gate * w_tactile * d_tactile).sum(-1)
    if mode == "contact_aware" and before_contact == "free_pad" and tactile is not None:
        if free_tactile is None:
            raise ValueError("tactile_before_contact='free_pad' needs an untouched pad's tactile latent")
        d_free = (free_tactile - goal_tactile).abs().mean()  # the same for every ungated step
        tactile_cost = tactile_cost + ((1 - gate) * w_tactile * d_free).sum(-1)
    slip_cost = (gate * w_slip * slip).sum(-1)
    visual_cost = d_visual.sum(-1)
    total = visual_cost + tactile_cost + slip_cost
    return total, {"visual": visual_cost, "tactile": tactile_cost, "slip": slip_cost, "gate": gate.sum(-1)}
