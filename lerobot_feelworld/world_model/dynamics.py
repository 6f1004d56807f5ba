"""Spatio-temporal dynamics transformer with contact-gated asymmetric attention (Sec. III-C).

Each frame holds S visual tokens z^o (all views' pooled encoder tokens) and M tactile tokens
z^tau (one per tactile sensor). A block does, in order:

1. spatial self-attention among the visual tokens of a frame;
2. tactile tokens cross-attend the visual tokens (Eq. 11): z^tau += CrossAttn(z^tau, z^o, z^o);
3. visual tokens cross-attend the updated tactile tokens, scaled by the gate (Eq. 12):
   z^o += g_t * CrossAttn(z^o, z^tau, z^tau);
4. causal temporal self-attention of every token position over the frames (a visual position
   only ever attends the same visual position, a tactile one the same tactile one);
5. an MLP per token.

With g_t = 0 no information flows from touch into the visual stream. The `joint` mode (the
"w/o hierarchical" ablation) replaces 1-3 by plain self-attention over the concatenated
tokens, the `visual` mode drops the tactile tokens.

Conditioning. The frame's state and action, q_t and a_t, enter through one embedding c_t (a
small MLP), in one of two ways (`conditioning`):

- "add": c_t is added once to every input token, and reaches the output only through the
  residual stream (the paper's choice);
- "adaln": AdaLN-zero, as in DiT (Peebles & Xie 2023) and LeWM / jepa-wms' predictors: every
  sublayer of every block (each attention of steps 1-4 and the MLP) reads
  norm(x) * (1 + scale) + shift and adds gate * sublayer(...) to the stream, with shift, scale
  and gate per frame from c_t (SiLU, then one linear layer per block, zero-initialised, so that
  an untrained block is the identity). The action then acts in every block. c_t is not added
  to the tokens. A cross-attention modulates its query side only (its keys and values are the
  other stream, already modulated by the same c_t).

Time. The temporal attention encodes time with rotary position embeddings (RoPE) on its
queries and keys, applied where the scores are formed, and attends a sliding window of the
last `window` frames. Why:

- with RoPE a score depends only on the offset between the query's and the key's frame, and
  the window bounds that offset to 0 .. window-1. Teacher forcing over the training window
  reads every such offset, so every time relation a plan or a rollout of any length reads has
  been trained. An absolute position table would leave the positions past the training window
  untrained (random, weight-decayed rows), as a plan with C + H > C + R frames reads;
- a key is rotated once, by its own absolute frame index, when it is computed: cached keys stay
  valid forever, and nothing is re-based as the window slides (re-basing absolute positions
  would invalidate the cache);
- the window bounds the cache, so an open-loop rollout costs the same per step at step 80 as at
  step 1.

Temporal attention keeps a key/value cache, so that the context frames of a plan are processed
once and shared by every candidate (`KVCache.share`); frames that leave the window are dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lerobot_feelworld.world_model import fast_paths
from lerobot_feelworld.world_model.fast_paths import SMALL_SOFTMAX, softmax_last  # noqa: F401 (re-exported)
from lerobot_feelworld.world_model.kernels import DEFAULT_KERNELS, Kernels
from lerobot_feelworld.world_model.rope import rope_matrix, rotate  # noqa: F401 (re-exported)

MODES = ("gated", "joint", "visual")
CONDITIONINGS = ("add", "adaln")


class Attention(nn.Module):
    """Multi-head attention of `xq` (B, Lq, D) over `xkv` (B, Lk, D).

    `scaled_dot_product_attention`, except with `fast` (the default), gradients off and fewer
    than `SMALL_SOFTMAX` keys on CPU, where `fast_paths.small_attention` is faster (the tiny
    presets' 8-token frames)."""

    def __init__(self, dim: int, heads: int, dropout: float = 0.0):
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)
        self.dropout = dropout

    def forward(self, xq: Tensor, xkv: Tensor, fast: bool = True) -> Tensor:
        b, lq, d = xq.shape
        hd = d // self.heads
        q = self.q(xq).view(b, lq, self.heads, hd).transpose(1, 2)
        k, v = self.kv(xkv).view(b, -1, 2, self.heads, hd).permute(2, 0, 3, 1, 4)
        small = fast and k.shape[2] < SMALL_SOFTMAX and not xq.is_cuda and not torch.is_grad_enabled()
        if small:
            y = fast_paths.small_attention(q, k, v)
        else:
            y = F.scaled_dot_product_attention(q, k, v, dropout_p=self.dropout if self.training else 0.0)
        return self.out(y.transpose(1, 2).reshape(b, lq, d))


@dataclass
class LayerCache:
    """Keys / values of past frames for one layer.

    `shared_k/v` (Bs, P, heads, T, head_dim) hold frames common to a group of rows; `own_k/v`
    (B, P, heads, T, head_dim) each row's frames, which follow the shared ones in time. A query
    batch B must be a multiple of Bs, rows grouped as [row0 x r, row1 x r, ...]. Keys are
    stored already rotated (RoPE) by their absolute frame index.

    Single-frame steps (imagined steps) keep a row's own frames in a ring of window - 1 slots
    instead (`ring_k`, `ring_v` (slots, B, P, heads, head_dim), slot-major so that a step's
    write and each slot's read are contiguous): one in-place write per step, no concatenation.
    The ring's frames are not kept in time order; a single query needs no order (every key
    carries its own rotation and every held frame is inside the window).
    """

    shared_k: Tensor | None = None
    shared_v: Tensor | None = None
    own_k: Tensor | None = None
    own_v: Tensor | None = None
    ring_k: Tensor | None = None
    ring_v: Tensor | None = None
    ring_n: int = 0  # ring slots filled
    ring_next: int = 0  # slot of the oldest ring frame once the ring is full

    def held(self) -> tuple[int, int]:
        """Number of (shared, own) frames held."""
        ns = 0 if self.shared_k is None else self.shared_k.shape[3]
        no = (0 if self.own_k is None else self.own_k.shape[3]) + self.ring_n
        return ns, no

    def unring(self) -> None:
        """Move the ring's frames, in time order, to `own_k/v` (before a multi-frame step)."""
        if not self.ring_n:
            self.ring_k = self.ring_v = None
            return
        slots = self.ring_k.shape[0]
        start = self.ring_next if self.ring_n == slots else 0
        order = [(start + i) % slots for i in range(self.ring_n)]
        k = self.ring_k[order].permute(1, 2, 3, 0, 4)  # (B, P, h, n, hd)
        v = self.ring_v[order].permute(1, 2, 3, 0, 4)
        self.own_k = k if self.own_k is None else torch.cat([self.own_k, k], dim=3)
        self.own_v = v if self.own_v is None else torch.cat([self.own_v, v], dim=3)
        self.ring_k = self.ring_v = None
        self.ring_n = self.ring_next = 0

    def trim_shared(self, keep: int) -> None:
        """Keep only the last `keep` shared frames."""
        n_shared = self.held()[0]
        if keep < n_shared:
            self.shared_k = self.shared_k[:, :, :, n_shared - keep :] if keep else None
            self.shared_v = self.shared_v[:, :, :, n_shared - keep :] if keep else None


@dataclass
class KVCache:
    layers: list[LayerCache] = field(default_factory=list)
    length: int = 0  # frames processed so far: the absolute index of the next frame

    @classmethod
    def empty(cls, depth: int) -> KVCache:
        return cls(layers=[LayerCache() for _ in range(depth)], length=0)

    def held(self) -> int:
        """Frames held (at most window - 1): the last `held()` of the `length` processed."""
        return sum(self.layers[0].held()) if self.layers else 0

    def share(self) -> KVCache:
        """A cache whose frames are all shared: its rows can be broadcast to many candidates."""
        layers = []
        for lc in self.layers:
            lc = replace(lc)
            lc.unring()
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
        """A copy that can be extended without changing this cache (rings, written in place,
        are copied; the rest is shared)."""
        layers = []
        for lc in self.layers:
            lc = replace(lc)
            if lc.ring_k is not None:
                lc.ring_k, lc.ring_v = lc.ring_k.clone(), lc.ring_v.clone()
            layers.append(lc)
        return KVCache(layers=layers, length=self.length)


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


def _window_mask(q_pos: Tensor, k_pos: Tensor, window: int) -> Tensor:
    """(Tq, Tk) True where the query frame may attend the key frame: causal, offset < window."""
    offset = q_pos[:, None] - k_pos[None, :]
    return (offset >= 0) & (offset < window)


class TemporalAttention(nn.Module):
    """Causal self-attention of each token position over the last `window` frames, with RoPE
    time and a key/value cache.

    Two paths give the same result (tested): the plain one (any number of frames, RoPE applied
    to the projected queries and keys, explicit window mask) and, with `fast` (default), for
    single-frame steps with a cache and gradients off (every imagined step of a plan or an
    evaluation rollout; training rollouts take the plain path, the ring is written in place): the rotation
    folded into the projection weights of that frame index, the frame's own keys in a ring
    written in place, no mask (every held frame is inside the window by construction), and
    `scaled_dot_product_attention` for multi-frame calls without a shared cache (training,
    the context prefix).
    """

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)
        # `fast_paths.rotated_qkv`'s memo of rotated weights per frame index (weights-keyed).
        self._rotated: dict[int, tuple[Tensor, Tensor]] = {}
        self._rotated_for: tuple | None = None

    def forward(
        self, x: Tensor, cache: LayerCache | None, start: int, window: int, fast: bool = True
    ) -> Tensor:
        """x (B, T, P, D), frames start .. start+T-1 -> (B, T, P, D).

        With a cache, the frames it holds are the ones just before `start`; this call's keys and
        values are appended and frames that no later query can reach (offset >= window) dropped.
        """
        if fast and cache is not None and x.shape[1] == 1 and not torch.is_grad_enabled():
            return fast_paths.single_frame(self, x, cache, start, window)
        if cache is not None:
            cache.unring()
        b, t, p, d = x.shape
        hd = d // self.heads
        q, k, v = self.qkv(x).view(b, t, p, 3, self.heads, hd).permute(3, 0, 2, 4, 1, 5)  # (B, P, h, T, hd)
        pos = torch.arange(start, start + t, device=x.device)
        k = rotate(k, pos)
        n_shared, n_own = cache.held() if cache is not None else (0, 0)
        if n_own:
            k_own, v_own = torch.cat([cache.own_k, k], dim=3), torch.cat([cache.own_v, v], dim=3)
        else:
            k_own, v_own = k, v
        own_pos = torch.arange(start - n_own, start + t, device=x.device)
        own_mask = _window_mask(pos, own_pos, window)
        if fast and not n_shared:
            y = F.scaled_dot_product_attention(rotate(q, pos), k_own, v_own, attn_mask=own_mask)
        else:
            q = rotate(q, pos) * (1.0 / math.sqrt(hd))
            scores = q @ k_own.transpose(-1, -2)  # (B, P, h, T, T_own)
            scores = scores.masked_fill(~own_mask, float("-inf"))
            if n_shared:
                bs = cache.shared_k.shape[0]
                shared_pos = torch.arange(start - n_own - n_shared, start - n_own, device=x.device)
                shared_scores = _unfold(_fold(q, bs) @ cache.shared_k.transpose(-1, -2), b)
                shared_scores = shared_scores.masked_fill(
                    ~_window_mask(pos, shared_pos, window), float("-inf")
                )
                scores = torch.cat([shared_scores, scores], dim=-1)
            attn = scores.softmax(dim=-1)
            if n_shared:
                y = (
                    _unfold(_fold(attn[..., :n_shared], bs) @ cache.shared_v, b)
                    + attn[..., n_shared:] @ v_own
                )
            else:
                y = attn @ v_own
        if cache is not None:
            # Keep the last window - 1 frames: the next query (frame start + t) reaches no further.
            keep = window - 1
            own_keep = min(keep, k_own.shape[3])
            cache.own_k = k_own[:, :, :, k_own.shape[3] - own_keep :] if own_keep else None
            cache.own_v = v_own[:, :, :, v_own.shape[3] - own_keep :] if own_keep else None
            cache.trim_shared(keep - own_keep)
        y = y.permute(0, 3, 1, 2, 4).reshape(b, t, p, d)
        return self.out(y)

class Block(nn.Module):
    def __init__(
        self, dim: int, heads: int, mlp_ratio: float, mode: str, dropout: float = 0.0, adaln: bool = False
    ):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        self.norm_spatial = nn.LayerNorm(dim)
        self.spatial = Attention(dim, heads, dropout)
        if mode == "gated":
            self.norm_tq, self.norm_tkv = nn.LayerNorm(dim), nn.LayerNorm(dim)
            self.tactile_from_visual = Attention(dim, heads, dropout)  # Eq. 11
            self.norm_vq, self.norm_vkv = nn.LayerNorm(dim), nn.LayerNorm(dim)
            self.visual_from_tactile = Attention(dim, heads, dropout)  # Eq. 12
        self.norm_time = nn.LayerNorm(dim)
        self.temporal = TemporalAttention(dim, heads)
        self.norm_mlp = nn.LayerNorm(dim)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(
            nn.Linear(dim, hidden), nn.GELU(), nn.Dropout(dropout), nn.Linear(hidden, dim)
        )
        # AdaLN-zero (module docstring): (shift, scale, gate) of each sublayer from c_t, in the
        # order spatial, [tactile_from_visual, visual_from_tactile,] temporal, mlp.
        self.n_sublayers = 5 if mode == "gated" else 3
        self.modulation = None
        if adaln:
            self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 3 * self.n_sublayers * dim))
            nn.init.zeros_(self.modulation[1].weight)
            nn.init.zeros_(self.modulation[1].bias)

    def forward(
        self,
        zo: Tensor,
        zt: Tensor | None,
        gate: Tensor | None,
        cache: LayerCache | None,
        start: int,
        window: int,
        kernels: Kernels = DEFAULT_KERNELS,
        cond: Tensor | None = None,
    ) -> tuple[Tensor, Tensor | None]:
        """zo (B, T, S, D), zt (B, T, M, D) or None, gate (B, T) or None, cond (B, T, D) the
        frames' state-and-action embedding (read with AdaLN only); frames start ..."""
        s, m = zo.shape[2], 0 if zt is None else zt.shape[2]
        mod = None
        if self.modulation is not None:
            if cond is None:
                raise ValueError("an AdaLN block needs the frames' state-and-action embedding `cond` (B, T, D)")
            # 3 x n_sublayers tensors (B, T, 1, D), broadcast over the frame's tokens.
            mod = self.modulation(cond).unsqueeze(2).chunk(3 * self.n_sublayers, dim=-1)
        # Steps 1-3 and 5 are per frame and of fixed shape over a plan's imagined steps: with
        # `kernels.compile` they run through torch.compile there (step 4 keeps its cache in Python).
        imagined = zo.shape[1] == 1 and cache is not None and not torch.is_grad_enabled()
        mix, feed = (kernels.step(Block.mix), kernels.step(Block.feed)) if imagined else (Block.mix, Block.feed)
        fast = kernels.fast_paths
        x = mix(self, zo, zt, gate, fast, mod)
        i = self.n_sublayers - 2  # the temporal attention's modulation
        h = _modulate(self.norm_time(x), mod, i)
        x = _residual(x, self.temporal(h, cache, start, window, fast), mod, i)
        x = feed(self, x, mod)
        return x[:, :, :s], (x[:, :, s:] if m else None)

    def mix(
        self,
        zo: Tensor,
        zt: Tensor | None,
        gate: Tensor | None,
        fast: bool = True,
        mod: tuple[Tensor, ...] | None = None,
    ) -> Tensor:
        """Steps 1-3 (or the joint self-attention): the tokens of each frame -> (B, T, S+M, D)."""
        b, t, s, d = zo.shape
        m = 0 if zt is None else zt.shape[2]
        if mod is not None:  # per frame (B, T, 1, D) -> (B*T, 1, D), as the tokens below
            mod = tuple(x.flatten(0, 1) for x in mod)
        if self.mode == "joint":
            x = torch.cat([zo, zt], dim=2).flatten(0, 1)  # (B*T, S+M, D)
            h = _modulate(self.norm_spatial(x), mod, 0)
            x = _residual(x, self.spatial(h, h, fast), mod, 0)
            return x.view(b, t, s + m, d)
        o = zo.flatten(0, 1)  # (B*T, S, D)
        h = _modulate(self.norm_spatial(o), mod, 0)
        o = _residual(o, self.spatial(h, h, fast), mod, 0)
        if self.mode != "gated":
            return o.view(b, t, s, d)
        tac = zt.flatten(0, 1)  # (B*T, M, D)
        y = self.tactile_from_visual(_modulate(self.norm_tq(tac), mod, 1), self.norm_tkv(o), fast)
        tac = _residual(tac, y, mod, 1)
        g = gate.reshape(b * t, 1, 1).to(o.dtype)
        y = self.visual_from_tactile(_modulate(self.norm_vq(o), mod, 2), self.norm_vkv(tac), fast)
        o = _residual(o, g * y, mod, 2)
        return torch.cat([o.view(b, t, s, d), tac.view(b, t, m, d)], dim=2)

    def feed(self, x: Tensor, mod: tuple[Tensor, ...] | None = None) -> Tensor:
        """Step 5: the MLP per token."""
        i = self.n_sublayers - 1
        return _residual(x, self.mlp(_modulate(self.norm_mlp(x), mod, i)), mod, i)


def _modulate(h: Tensor, mod: tuple[Tensor, ...] | None, i: int) -> Tensor:
    """AdaLN's input of sublayer i: norm(x) * (1 + scale_i) + shift_i (h itself without AdaLN)."""
    if mod is None:
        return h
    return h * (1 + mod[3 * i + 1]) + mod[3 * i]


def _residual(x: Tensor, y: Tensor, mod: tuple[Tensor, ...] | None, i: int) -> Tensor:
    """The residual update of sublayer i: x + gate_i * y (x + y without AdaLN)."""
    if mod is None:
        return x + y
    return x + mod[3 * i + 2] * y


class Dynamics(nn.Module):
    """W_theta (Eq. 1): frames (z_t, g_t, q_t, a_t) -> predicted next-frame tokens.

    `window` is the number of frames the temporal attention reaches (the frame itself and the
    window - 1 before it); see the module docstring for the choice of time encoding.
    """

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
        window: int,
        mode: str,
        dropout: float = 0.0,
        conditioning: str = "add",
    ):
        super().__init__()
        if conditioning not in CONDITIONINGS:
            raise ValueError(f"conditioning must be one of {CONDITIONINGS}, got {conditioning!r}")
        self.mode = mode
        self.conditioning = conditioning
        self.depth = depth
        if window < 1:
            raise ValueError(f"window must be >= 1 frame, got {window}")
        self.window = window
        self.visual_in = nn.Linear(visual_dim, dim)
        self.visual_pos = nn.Parameter(torch.randn(1, 1, n_visual_tokens, dim) * 0.02)
        self.n_sensors = 0 if mode == "visual" else n_sensors
        if self.n_sensors:
            self.tactile_in = nn.Linear(tactile_dim, dim)
            self.tactile_pos = nn.Parameter(torch.randn(1, 1, n_sensors, dim) * 0.02)
        # The embedding c_t of proprioception q_t and the 7-D action a_t: added to every token
        # ("add") or modulating every block ("adaln"); see the module docstring.
        self.condition = nn.Sequential(nn.Linear(state_dim + action_dim, dim), nn.GELU(), nn.Linear(dim, dim))
        adaln = conditioning == "adaln"
        self.blocks = nn.ModuleList(Block(dim, heads, mlp_ratio, mode, dropout, adaln) for _ in range(depth))
        self.norm_out = nn.LayerNorm(dim)

    def forward(
        self,
        visual: Tensor,
        tactile: Tensor | None,
        state: Tensor,
        action: Tensor,
        gate: Tensor | None,
        cache: KVCache | None = None,
        kernels: Kernels = DEFAULT_KERNELS,
    ) -> tuple[Tensor, Tensor | None]:
        """visual (B, T, S, Dv), tactile (B, T, M, d_tau), state / action (B, T, 7), gate (B, T).

        Returns the predicted next-frame components z^o (B, T, S, D) and z^tau (B, T, M, D).
        With a cache, the T frames follow the cached ones in time and the cache is extended.
        Time enters only in the temporal attention (RoPE), so any number of frames is accepted.
        """
        t = visual.shape[1]
        t0 = cache.length if cache is not None else 0
        cond = self.condition(torch.cat([state, action], dim=-1))  # c_t (B, T, D)
        # "add": c_t on every input token; "adaln": c_t modulates every block instead.
        added = cond.unsqueeze(2) if self.conditioning == "add" else 0  # (B, T, 1, D)
        zo = self.visual_in(visual) + self.visual_pos + added
        zt = None
        if self.n_sensors:
            zt = self.tactile_in(tactile) + self.tactile_pos + added
        for i, block in enumerate(self.blocks):
            layer = cache.layers[i] if cache is not None else None
            zo, zt = block(zo, zt, gate, layer, t0, self.window, kernels, cond)
        if cache is not None:
            cache.length = t0 + t
        zo = self.norm_out(zo)
        zt = self.norm_out(zt) if zt is not None else None
        return zo, zt
