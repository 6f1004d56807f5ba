"""The training loop of the evaluation decoders (`feelworld-pretrain-tactile`,
`feelworld-train-decoder`): AdamW with a cosine schedule over a fixed number of steps."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import torch
from torch import Tensor


def fit(
    params: Iterable[torch.nn.Parameter],
    batch_loss: Callable[[torch.Generator], Tensor],
    *,
    steps: int,
    lr: float,
    seed: int,
    desc: str,
    after_step: Callable[[int], None] | None = None,
) -> list[float]:
    """Minimise `batch_loss(g)` for `steps` steps; `g` (seeded with `seed`) draws the batches.
    `after_step(step)` runs after each optimiser step (the visual pretraining's EMA update).

    Returns the loss of every step. The progress bar shows the latest loss every 50 steps.
    """
    from tqdm import tqdm

    opt = torch.optim.AdamW(list(params), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    g = torch.Generator().manual_seed(seed)
    losses: list[float] = []
    for step in (bar := tqdm(range(steps), desc=desc)):
        loss = batch_loss(g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if after_step is not None:
            after_step(step)
        losses.append(loss.item())
        if step % 50 == 0:
            bar.set_postfix(loss=f"{losses[-1]:.4g}", refresh=False)
    return losses
