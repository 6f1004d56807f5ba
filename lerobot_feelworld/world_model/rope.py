"""Rotary position embeddings (RoPE) of the temporal attention: see `dynamics`' module notes."""

from __future__ import annotations

import torch
from torch import Tensor

ROPE_BASE = 10000.0


def _rope_angles(positions: Tensor, hd: int) -> Tensor:
    """(T, hd/2) angles positions * theta_i, theta_i = ROPE_BASE^(-2i/hd), in float64 (exact
    for long rollouts)."""
    half = hd // 2
    inv_freq = ROPE_BASE ** (-torch.arange(half, dtype=torch.float64, device=positions.device) / half)
    return positions.to(torch.float64)[:, None] * inv_freq[None]


def rotate(x: Tensor, positions: Tensor) -> Tensor:
    """RoPE: x (..., T, hd) with feature pairs (i, i + hd/2) rotated by positions (T,) * theta_i.
    The dot product of a rotated query and key then depends on their positions only through
    the difference."""
    hd = x.shape[-1]
    half = hd // 2
    angles = _rope_angles(positions, hd)
    cos, sin = angles.cos().to(x.dtype), angles.sin().to(x.dtype)
    x1, x2 = x[..., :half], x[..., half : 2 * half]
    rotated = torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1)
    return rotated if 2 * half == hd else torch.cat([rotated, x[..., 2 * half :]], dim=-1)


def rope_matrix(position: int, hd: int, *, device=None, dtype=torch.float32) -> Tensor:
    """(hd, hd) M with rotate(x, [position]) == x @ M for row vectors x (..., hd)."""
    half = hd // 2
    angles = _rope_angles(torch.tensor([position], device=device), hd)[0]
    cos, sin = angles.cos(), angles.sin()
    m = torch.eye(hd, dtype=torch.float64, device=device)
    i = torch.arange(half, device=device)
    m[i, i], m[i + half, i + half] = cos, cos
    m[i + half, i], m[i, i + half] = -sin, sin
    return m.to(dtype)
