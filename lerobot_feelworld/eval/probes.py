"""Read-outs of the dynamics taken with forward hooks, for evaluation only (Fig. 5 d).

`GatedContribution` measures how much touch changes vision in each block: the visual tokens'
update `g_t * CrossAttn(z^o, z^tau, z^tau)` (Eq. 12, `Block.visual_from_tactile` times the
gate). With one tactile token per sensor the softmax weights sum to one and say nothing, so
the norm of the gated update is what is reported, per camera view (the visual tokens are the
views' pooled tokens concatenated in camera order). The hooks exist only inside the `with`
block: planning never pays for them.
"""

from __future__ import annotations

from torch import Tensor, nn


class GatedContribution:
    """Context manager over a `Dynamics`; after each forward, `last()` gives (B, T, V): the
    mean over a view's tokens of ||g * update||_2, averaged over blocks."""

    def __init__(self, dynamics: nn.Module, n_views: int):
        self.blocks = [b for b in dynamics.blocks if hasattr(b, "visual_from_tactile")]
        self.n_views = n_views
        self._handles = []
        self._gate: dict[int, Tensor | None] = {}
        self._update: dict[int, Tensor] = {}

    @property
    def available(self) -> bool:
        return bool(self.blocks)

    def __enter__(self) -> GatedContribution:
        for i, block in enumerate(self.blocks):
            self._handles.append(block.register_forward_pre_hook(self._pre_hook(i)))
            self._handles.append(block.visual_from_tactile.register_forward_hook(self._hook(i)))
        return self

    def __exit__(self, *exc) -> None:
        for h in self._handles:
            h.remove()
        self._handles.clear()

    def _pre_hook(self, i: int):
        def hook(module, args):
            zo, gate = args[0], args[2]  # Block.forward(zo, zt, gate, cache, start, window)
            self._gate[i] = None if gate is None else gate.reshape(-1)
            self._shape = zo.shape[:2]

        return hook

    def _hook(self, i: int):
        def hook(module, args, out):
            self._update[i] = out.detach()  # (B*T, S, D)

        return hook

    def last(self) -> Tensor:
        """(B, T, V) gated update norms of the most recent forward pass."""
        per_block = []
        for i in range(len(self.blocks)):
            upd = self._update[i]
            norm = upd.norm(dim=-1)  # (B*T, S)
            g = self._gate[i]
            if g is not None:
                norm = norm * g.to(norm.dtype)[:, None]
            bt, s = norm.shape
            per_block.append(norm.view(bt, self.n_views, s // self.n_views).mean(-1))
        b, t = self._shape
        return sum(per_block).div(len(per_block)).view(b, t, self.n_views)
