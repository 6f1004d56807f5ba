"""Spatio-temporal dynamics transformer with contact-gated asymmetric attention (Sec. III-C).

Each frame holds S visual tokens z^o (all views' pooled encoder tokens) and M tactile tokens
z^tau (one per tactile sensor). A block does, in order:

1. spatial self-attention among the visual tokens of a frame;
2. tactile tokens cross-attend the visual tokens (Eq. 6): z^tau += CrossAttn(z^tau, z^o, z^o);
3. visual tokens cross-attend the updated tactile tokens, scaled by the gate (Eq. 7):
   z^o += g_t * CrossAttn(z^o, z^tau, z^tau);
4. causal temporal self-attention of every token position over the frames (a visual position
   only ever attends the same visual position, a tactile one the same tactile one);
5. an MLP per token.

With g_t = 0 no information flows from touch into the visual stream. The `joint` mode (the
"w/o hierarchical" ablation) replaces 1-3 by plain self-attention over the concatenated
tokens, the `visual` mode drops the tactile tokens.

Temporal attention keeps a key/value cache, so that the context frames of a plan are processed
once and shared by every candidate (`KVCache.share`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn

MODES = ("gated", "joint", "visual")


class Attention(nn.Module):
    """Multi-head attention of `xq` (B, Lq, D) over `xkv` (B, Lk, D)."""

    def __init__(self, dim: int, heads: int, dropout: float = 0.0):
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)
        self.dropout = dropout

    def forward(self, xq: Tensor, xkv: Tensor) -> Tensor:
        b, lq, d = xq.shape
        hd = d // self.heads
        q = self.q(xq).view(b, lq, self.heads, hd).transpose(1, 2)
        k, v = self.kv(xkv).view(b, -1, 2, self.heads, hd).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v, dropout_p=self.dropout if self.training else 0.0)
        return self.out(y.transpose(1, 2).reshape(b, lq, d))


@dataclass
class LayerCache:
    """Keys / values of past frames for one layer, shaped (B, P, heads, T, head_dim).

    `shared` holds frames common to a group of rows (batch Bs); `own` holds each row's frames.
    A query batch B must be a multiple of Bs, rows grouped as [row0 x r, row1 x r, ...].
    """

    shared_k: Tensor | None = None
    shared_v: Tensor | None = None
    own_k: Tensor | None = None
    own_v: Tensor | None = None


@dataclass
class KVCache:
    layers: list[LayerCache] = field(default_factory=list)
    length: int = 0  # number of frames held

    @classmethod
    def empty(cls, depth: int) -> KVCache:
        return cls(layers=[LayerCache() for _ in range(depth)], length=0)

    def share(self) -> KVCache:
        """A cache whose frames are all shared: its rows can be broadcast to many candidates."""
        layers = []
        for lc in self.layers:
            ks = [t for t in (lc.shared_k, lc.own_k) if t is not None]
            vs = [t for t in (lc.shared_v, lc.own_v) if t is not None]
            if len({t.shape[0] for t in ks}) > 1:
                raise ValueError("cannot share a cache whose own frames are per-candidate")
            layers.append(
                LayerCache(
                    shared_k=torch.cat(ks, dim=3) if ks else None,
                    shared_v=torch.cat(vs, dim=3) if vs else None,
                )
            )
        return KVCache(layers=layers, length=self.length)

    def fork(self) -> KVCache:
        """A shallow copy that can be extended without changing this cache."""
        return KVCache(
            layers=[LayerCache(lc.shared_k, lc.shared_v, lc.own_k, lc.own_v) for lc in self.layers],
            length=self.length,
        )


def _fold(q: Tensor, bs: int) -> Tensor:
    """(B, P, h, Tq, hd) with B = Bs * r -> (Bs, P, h, r*Tq, hd): the r rows that share a
    cache row become extra queries, so one matmul serves them without copying the keys."""
    b, p, h, tq, hd = q.shape
    r = b // bs
    return q.view(bs, r, p, h, tq, hd).permute(0, 2, 3, 1, 4, 5).reshape(bs, p, h, r * tq, hd)


def _unfold(x: Tensor, b: int) -> Tensor:
    """Inverse of `_fold`: (Bs, P, h, r*Tq, X) -> (B, P, h, Tq, X)."""
    bs, p, h, rtq, d = x.shape
    r = b // bs
    return x.view(bs, p, h, r, rtq // r, d).permute(0, 3, 1, 2, 4, 5).reshape(b, p, h, rtq // r, d)


class TemporalAttention(nn.Module):
    """Causal self-attention of each token position over frames, with a key/value cache."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: Tensor, cache: LayerCache | None) -> Tensor:
        """x (B, T, P, D) -> (B, T, P, D); appends this call's keys / values to `cache`."""
        b, t, p, d = x.shape
        hd = d // self.heads
        q, k, v = self.qkv(x).view(b, t, p, 3, self.heads, hd).permute(3, 0, 2, 4, 1, 5)  # (B, P, h, T, hd)
        q = q * (1.0 / math.sqrt(hd))
        if cache is not None and cache.own_k is not None:
            k_own, v_own = torch.cat([cache.own_k, k], dim=3), torch.cat([cache.own_v, v], dim=3)
        else:
            k_own, v_own = k, v
        scores = q @ k_own.transpose(-1, -2)  # (B, P, h, T, T_own)
        t_own = k_own.shape[3]
        # Frame i of this call may attend own frames up to (t_own - t + i).
        causal = torch.ones(t, t_own, dtype=torch.bool, device=x.device).tril(diagonal=t_own - t)
        scores = scores.masked_fill(~causal, float("-inf"))
        shared = cache is not None and cache.shared_k is not None
        if shared:
            bs = cache.shared_k.shape[0]
            shared_scores = _unfold(_fold(q, bs) @ cache.shared_k.transpose(-1, -2), b)
            scores = torch.cat([shared_scores, scores], dim=-1)
        attn = scores.softmax(dim=-1)
        if shared:
            ts = cache.shared_k.shape[3]
            y = _unfold(_fold(attn[..., :ts], bs) @ cache.shared_v, b) + attn[..., ts:] @ v_own
        else:
            y = attn @ v_own
        if cache is not None:
            cache.own_k, cache.own_v = k_own, v_own
        y = y.permute(0, 3, 1, 2, 4).reshape(b, t, p, d)
        return self.out(y)


class Block(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float, mode: str, dropout: float = 0.0):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        self.norm_spatial = nn.LayerNorm(dim)
        self.spatial = Attention(dim, heads, dropout)
        if mode == "gated":
            self.norm_tq, self.norm_tkv = nn.LayerNorm(dim), nn.LayerNorm(dim)
            self.tactile_from_visual = Attention(dim, heads, dropout)  # Eq. 6
            self.norm_vq, self.norm_vkv = nn.LayerNorm(dim), nn.LayerNorm(dim)
            self.visual_from_tactile = Attention(dim, heads, dropout)  # Eq. 7
        self.norm_time = nn.LayerNorm(dim)
        self.temporal = TemporalAttention(dim, heads)
        self.norm_mlp = nn.LayerNorm(dim)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(
            nn.Linear(dim, hidden), nn.GELU(), nn.Dropout(dropout), nn.Linear(hidden, dim)
        )

    def forward(
        self, zo: Tensor, zt: Tensor | None, gate: Tensor | None, cache: LayerCache | None
    ) -> tuple[Tensor, Tensor | None]:
        """zo (B, T, S, D), zt (B, T, M, D) or None, gate (B, T) or None."""
        b, t, s, d = zo.shape
        m = 0 if zt is None else zt.shape[2]
        if self.mode == "joint":
            x = torch.cat([zo, zt], dim=2).flatten(0, 1)  # (B*T, S+M, D)
            h = self.norm_spatial(x)
            x = x + self.spatial(h, h)
            x = x.view(b, t, s + m, d)
        else:
            o = zo.flatten(0, 1)  # (B*T, S, D)
            h = self.norm_spatial(o)
            o = o + self.spatial(h, h)
            if self.mode == "gated":
                tac = zt.flatten(0, 1)  # (B*T, M, D)
                tac = tac + self.tactile_from_visual(self.norm_tq(tac), self.norm_tkv(o))
                g = gate.reshape(b * t, 1, 1).to(o.dtype)
                o = o + g * self.visual_from_tactile(self.norm_vq(o), self.norm_vkv(tac))
                x = torch.cat([o.view(b, t, s, d), tac.view(b, t, m, d)], dim=2)
            else:
                x = o.view(b, t, s, d)
        x = x + self.temporal(self.norm_time(x), cache)
        x = x + self.mlp(self.norm_mlp(x))
        return x[:, :, :s], (x[:, :, s:] if m else None)


class Dynamics(nn.Module):
    """W_theta (Eq. 1): frames (z_t, g_t, q_t, a_t) -> predicted next-frame tokens."""

    def __init__(
        self,
        *,
        visual_dim: int,
        n_visual_tokens: int,
        tactile_dim: int,
        n_sensors: int,
        state_dim: int,
        action_dim: int,
        dim: int,
        depth: int,
        heads: int,
        mlp_ratio: float,
        max_frames: int,
        mode: str,
        dropout: float = 0.0,
    ):
        super().__init__()
        self.mode = mode
        self.depth = depth
        self.max_frames = max_frames
        self.visual_in = nn.Linear(visual_dim, dim)
        self.visual_pos = nn.Parameter(torch.randn(1, 1, n_visual_tokens, dim) * 0.02)
        self.n_sensors = 0 if mode == "visual" else n_sensors
        if self.n_sensors:
            self.tactile_in = nn.Linear(tactile_dim, dim)
            self.tactile_pos = nn.Parameter(torch.randn(1, 1, n_sensors, dim) * 0.02)
        self.time_pos = nn.Parameter(torch.randn(max_frames, dim) * 0.02)
        # Conditioning on proprioception q_t and the 7-D action a_t, added to every token.
        self.condition = nn.Sequential(nn.Linear(state_dim + action_dim, dim), nn.GELU(), nn.Linear(dim, dim))
        self.blocks = nn.ModuleList(Block(dim, heads, mlp_ratio, mode, dropout) for _ in range(depth))
        self.norm_out = nn.LayerNorm(dim)

    def forward(
        self,
        visual: Tensor,
        tactile: Tensor | None,
        state: Tensor,
        action: Tensor,
        gate: Tensor | None,
        cache: KVCache | None = None,
    ) -> tuple[Tensor, Tensor | None]:
        """visual (B, T, S, Dv), tactile (B, T, M, d_tau), state / action (B, T, 7), gate (B, T).

        Returns the predicted next-frame components z^o (B, T, S, D) and z^tau (B, T, M, D).
        With a cache, the T frames follow the cached ones in time and the cache is extended.
        """
        b, t = visual.shape[:2]
        t0 = cache.length if cache is not None else 0
        if t0 + t > self.max_frames:
            raise ValueError(f"sequence of {t0 + t} frames exceeds max_frames={self.max_frames}")
        time = self.time_pos[t0 : t0 + t].view(1, t, 1, -1)
        cond = self.condition(torch.cat([state, action], dim=-1)).unsqueeze(2)  # (B, T, 1, D)
        zo = self.visual_in(visual) + self.visual_pos + time + cond
        zt = None
        if self.n_sensors:
            zt = self.tactile_in(tactile) + self.tactile_pos + time + cond
        for i, block in enumerate(self.blocks):
            zo, zt = block(zo, zt, gate, cache.layers[i] if cache is not None else None)
        if cache is not None:
            cache.length = t0 + t
        zo = self.norm_out(zo)
        zt = self.norm_out(zt) if zt is not None else None
        return zo, zt
