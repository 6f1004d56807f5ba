"""The evaluation decoders' training loop (`eval.fit.fit`) on a least-squares problem."""

import math

import pytest
import torch

from lerobot_feelworld.eval.fit import fit


def _problem(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(64, 3, generator=g)
    w_true = torch.tensor([[1.0], [-2.0], [0.5]])
    return x, x @ w_true, w_true


def _run(steps: int, seed: int = 0, lr: float = 0.1):
    x, y, w_true = _problem()
    w = torch.nn.Parameter(torch.zeros(3, 1))
    drawn = []

    def batch_loss(g):
        idx = torch.randint(len(x), (16,), generator=g)
        drawn.append(idx)
        return (x[idx] @ w - y[idx]).pow(2).mean()

    losses = fit([w], batch_loss, steps=steps, lr=lr, seed=seed, desc="test")
    return losses, w.detach(), w_true, drawn


def test_fit_minimises_the_loss_with_one_entry_per_step():
    losses, w, w_true, drawn = _run(steps=300)
    assert len(losses) == len(drawn) == 300
    assert losses[-1] < 1e-3 * losses[0]
    assert torch.allclose(w, w_true, atol=0.05)


def test_the_seed_fixes_the_batches_and_the_result():
    a, wa, _, da = _run(steps=20, seed=3)
    b, wb, _, db = _run(steps=20, seed=3)
    c, _, _, dc = _run(steps=20, seed=4)
    assert a == b and torch.equal(wa, wb)
    assert all(torch.equal(p, q) for p, q in zip(da, db, strict=True))
    # One generator across the steps: the batches differ from step to step and from seed to seed.
    assert not torch.equal(da[0], da[1]) and not torch.equal(da[0], dc[0])


def test_adamw_steps_follow_the_cosine_schedule():
    # A constant gradient: each AdamW step moves the weight by (almost exactly) that step's
    # learning rate, lr * (1 + cos(pi * t / steps)) / 2 (weight decay 0.01 adds a little).
    w = torch.nn.Parameter(torch.zeros(1))
    seen = []

    def batch_loss(g):
        seen.append(float(w.detach()))
        return w.sum()

    steps, lr = 8, 0.1
    fit([w], batch_loss, steps=steps, lr=lr, seed=0, desc="test")
    seen.append(float(w.detach()))
    moves = [a - b for a, b in zip(seen, seen[1:], strict=False)]
    want = [lr * (1 + math.cos(math.pi * t / steps)) / 2 for t in range(steps)]
    assert moves == pytest.approx(want, rel=0.02)
