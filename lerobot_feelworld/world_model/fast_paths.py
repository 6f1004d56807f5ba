"""The fast paths of the dynamics' attention, beside the plain reference path in `dynamics`.

Each computes the same function as the plain path (`tests/integration/test_planning_kernels.py`
checks the equivalence); which one runs is chosen by the caller's `Kernels.fast_paths`, passed
down as an argument. They apply with gradients off only (planning and evaluation rollouts).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from lerobot_feelworld.world_model.rope import rope_matrix

# Below this many keys, PyTorch's CPU softmax over the last dimension takes a slow
# non-vectorised path (about x10 at 8 keys on the benchmark machine, `benchmarks/bench_plan.py`'s
# notes); `softmax_last` then computes it from exp and sum instead.
SMALL_SOFTMAX = 16


def softmax_last(x: Tensor) -> Tensor:
    """Softmax over the last dimension; the same values as `x.softmax(-1)`, fast for few keys."""
    if x.shape[-1] >= SMALL_SOFTMAX or x.is_cuda:
        return x.softmax(dim=-1)
    e = (x - x.amax(dim=-1, keepdim=True)).exp()
    return e / e.sum(dim=-1, keepdim=True)


def small_attention(q: Tensor, k: Tensor, v: Tensor) -> Tensor:
    """softmax(q k^T / sqrt(hd)) v from explicit matmuls: faster than SDPA on CPU for fewer than
    `SMALL_SOFTMAX` keys (the tiny presets' 8-token frames)."""
    hd = q.shape[-1]
    return softmax_last((q * (1.0 / math.sqrt(hd))) @ k.transpose(-1, -2)) @ v


def rotated_qkv(module, position: int, hd: int) -> tuple[Tensor, Tensor]:
    """qkv weight and bias with the RoPE rotation of `position` (and the 1/sqrt(hd) score
    scale) folded into their query and key rows; memoised per position until the weights
    change (gradients are off on this path)."""
    w, bias = module.qkv.weight, module.qkv.bias
    weights = (w.data_ptr(), w._version, bias._version, w.dtype, w.device)
    if module._rotated_for != weights or len(module._rotated) > 512:
        module._rotated.clear()  # new or changed weights
        module._rotated_for = weights
    hit = module._rotated.get(position)
    if hit is not None:
        return hit
    with torch.autocast(w.device.type, enabled=False):  # memoised in the weights' dtype
        module._rotated[position] = _rotate_qkv_weights(module, position, hd)
    return module._rotated[position]


def _rotate_qkv_weights(module, position: int, hd: int) -> tuple[Tensor, Tensor]:
    w, bias = module.qkv.weight, module.qkv.bias
    m = rope_matrix(position, hd, device=w.device, dtype=w.dtype)
    d = w.shape[1]
    wq, wk, wv = w.view(3, module.heads, hd, d).unbind(0)
    bq, bk, bv = bias.view(3, module.heads, hd).unbind(0)
    scale = 1.0 / math.sqrt(hd)
    # (3, D_in, D_out) and (3, 1, D_out): one batched matmul gives q, k, v each contiguous.
    w_rot = torch.stack(
        [torch.einsum("ji,hjd->hid", m, wq) * scale, torch.einsum("ji,hjd->hid", m, wk), wv]
    )
    w_rot = w_rot.reshape(3, d, d).transpose(1, 2).contiguous()
    b_rot = torch.stack([(bq @ m) * scale, bk @ m, bv]).reshape(3, 1, d)
    return w_rot, b_rot


def single_frame(module, x: Tensor, cache, start: int, window: int) -> Tensor:
    """`TemporalAttention` of one frame (B, 1, P, D) against `cache` (a `LayerCache`), with the
    RoPE rotation folded into the projection weights and the frame's keys in a ring written in
    place; the same function as the plain path (tested)."""
    b, _, p, d = x.shape
    h = module.heads
    hd = d // h
    w_rot, b_rot = rotated_qkv(module, start, hd)
    x = x.reshape(1, b * p, d).expand(3, b * p, d)
    q, k, v = torch.baddbmm(b_rot, x, w_rot).view(3, b, p, h, hd).unbind(0)  # (B, P, h, hd)
    slots = window - 1
    if cache.own_k is not None:  # frames of an earlier multi-frame step: into the ring
        own_k, own_v = cache.own_k[:, :, :, -slots:] if slots else None, cache.own_v[:, :, :, -slots:]
        cache.own_k = cache.own_v = None
        if slots:
            n = own_k.shape[3]
            cache.ring_k = own_k.new_empty(slots, *own_k.shape[:3], hd)
            cache.ring_v = own_v.new_empty(slots, *own_v.shape[:3], hd)
            cache.ring_k[:n] = own_k.permute(3, 0, 1, 2, 4)
            cache.ring_v[:n] = own_v.permute(3, 0, 1, 2, 4)
            cache.ring_n, cache.ring_next = n, 0
    n_shared, n_ring = cache.shared_k.shape[3] if cache.shared_k is not None else 0, cache.ring_n
    parts = []
    if n_shared:
        bs = cache.shared_k.shape[0]
        r = b // bs
        qf = q.view(bs, r, p, h, hd).permute(0, 2, 3, 1, 4)  # (Bs, P, h, r, hd)
        s_shared = (qf @ cache.shared_k.transpose(-1, -2)).permute(0, 3, 1, 2, 4)  # (Bs, r, P, h, ns)
        parts.append(s_shared.reshape(b, p, h, n_shared))
    if n_ring:  # one dot product per (row, position, head) and slot
        parts.append(torch.einsum("bphd,sbphd->bphs", q, cache.ring_k[:n_ring]))
    parts.append((q * k).sum(-1, keepdim=True))  # the frame itself
    attn = softmax_last(torch.cat(parts, dim=-1)) if len(parts) > 1 else torch.ones_like(parts[0])
    y = attn[..., -1:] * v
    if n_shared:
        a = (
            attn[..., :n_shared].reshape(bs, r, p, h, n_shared).permute(0, 2, 3, 1, 4)
        )  # (Bs, P, h, r, ns)
        y = y + (a @ cache.shared_v).permute(0, 3, 1, 2, 4).reshape(b, p, h, hd)
    for i in range(n_ring):  # slot by slot: contiguous reads, in place
        y.addcmul_(attn[..., n_shared + i : n_shared + i + 1], cache.ring_v[i])
    # Append this frame; drop the oldest held frame once window - 1 are held.
    if slots:
        if cache.ring_k is None:
            cache.ring_k = k.new_empty(slots, b, p, h, hd)
            cache.ring_v = v.new_empty(slots, b, p, h, hd)
        full = n_shared + n_ring == slots
        if full and n_shared:
            cache.trim_shared(n_shared - 1)
        slot = cache.ring_next if n_ring == slots else n_ring
        cache.ring_k[slot] = k
        cache.ring_v[slot] = v
        if n_ring == slots:
            cache.ring_next = (slot + 1) % slots
        else:
            cache.ring_n += 1
    return module.out(y.reshape(b, 1, p, d))
