"""Prediction heads (Sec. III-B): H_v, H_tau, H_c and the causal slip head H_s."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class ContactHead(nn.Module):
    """H_c (Eq. 4): two-layer MLP, predicted tactile component -> contact logit."""

    def __init__(self, dim: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, 1))

    def forward(self, z_tactile: Tensor) -> Tensor:
        """z_tactile (B, T, D) -> logits (B, T)."""
        return self.net(z_tactile).squeeze(-1)


class SlipHead(nn.Module):
    """H_s (Eq. 7): causal 1-D convolution (kernel K) over the predicted tactile components.

    The output at step t sees the components t-K+1 .. t only. `past` carries the K-1 components
    before the first input, so that a rollout step by step gives what one pass over the whole
    sequence gives; without it the sequence is left-padded with zeros.
    """

    def __init__(self, dim: int, kernel: int):
        super().__init__()
        self.kernel = kernel
        self.conv = nn.Conv1d(dim, dim, kernel_size=kernel)
        self.out = nn.Linear(dim, 1)

    def forward(self, z_tactile: Tensor, past: Tensor | None = None) -> Tensor:
        """z_tactile (B, T, D), past (B, <=K-1, D) -> logits (B, T)."""
        b, _, d = z_tactile.shape
        need = self.kernel - 1
        past = z_tactile.new_zeros(b, 0, d) if past is None or need == 0 else past[:, -need:]
        x = torch.cat([past, z_tactile], dim=1).transpose(1, 2)  # (B, D, P+T)
        x = F.pad(x, (need - past.shape[1], 0))  # zeros before the first step
        y = F.gelu(self.conv(x)).transpose(1, 2)  # (B, T, D)
        return self.out(y).squeeze(-1)
