"""Cross-entropy method over a diagonal Gaussian on action sequences (Algorithm 1).

A pure optimiser: it takes an objective, samples, keeps elites and refits. It knows nothing of
robots, cameras, devices or logging. Problems are batched: B independent problems, N
candidates each, sequences of H actions of size A.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

# objective(actions (B, N, H, A)) -> costs (B, N), or (costs, {name: (B, N)}) for diagnostics.
Objective = Callable[[Tensor], Tensor | tuple[Tensor, dict[str, Tensor]]]


@dataclass
class CEMResult:
    best: Tensor  # (B, H, A) lowest-cost sequence found over all iterations
    best_cost: Tensor  # (B,)
    mean: Tensor  # (B, H, A) final Gaussian mean
    std: Tensor  # (B, H, A) final Gaussian std
    # Per iteration: best cost so far, the iteration's best cost, and the diagnostics of the
    # iteration's best candidate, each (B,).
    history: list[dict[str, Tensor]] = field(default_factory=list)


def clip_sequences(
    cand: Tensor,
    *,
    low: Tensor | None = None,
    high: Tensor | None = None,
    start: Tensor | None = None,
    max_delta: Tensor | None = None,
) -> Tensor:
    """Clip candidate sequences (B, N, H, A) to [low, high] (A,) and, with `max_delta` (A,),
    to a change of at most max_delta per step, starting from `start` (B, A).

    Steps are clipped in order, each against the clipped step before it, so the sequence that
    is evaluated is one the robot can execute. Bounds win over the change limit where the two
    disagree (a start outside the bounds).
    """
    if max_delta is None:
        return cand if low is None and high is None else cand.clamp(min=low, max=high)
    if start is None:
        raise ValueError("a per-step change limit needs the start action (B, A) it counts from")
    prev = start.unsqueeze(1)  # (B, 1, A)
    steps = []
    for k in range(cand.shape[2]):
        step = torch.minimum(torch.maximum(cand[:, :, k], prev - max_delta), prev + max_delta)
        if low is not None or high is not None:
            step = step.clamp(min=low, max=high)
        steps.append(step)
        prev = step
    return torch.stack(steps, dim=2)


def cem(
    objective: Objective,
    *,
    batch: int,
    horizon: int,
    action_dim: int,
    samples: int,
    elites: int,
    iterations: int,
    init_std: float | Tensor = 1.0,
    min_std: float = 0.0,
    init_mean: Tensor | None = None,
    low: Tensor | None = None,
    high: Tensor | None = None,
    start: Tensor | None = None,
    max_delta: Tensor | None = None,
    generator: torch.Generator | None = None,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
) -> CEMResult:
    """Minimise `objective` over action sequences.

    Each iteration samples N sequences from N(mean, std^2), clips them (`clip_sequences`: to
    [low, high] (A,) and, with `max_delta`, to that change per step from `start` (B, A)),
    evaluates them all in one call, and refits mean and std to the K lowest-cost ones (std
    floored at `min_std`). `init_mean` (B, H, A) is mu_0 (default 0). The best sequence over
    all iterations is returned, so that more iterations never give a worse result (Algorithm 1
    returns the best of the last iteration; keeping the best so far can only lower the cost).

    Candidates with a non-finite cost are never elites; if every candidate of a problem has a
    non-finite cost, a ValueError is raised rather than returning an arbitrary sequence.
    """
    if not 1 <= elites <= samples:
        raise ValueError(f"elites must be in [1, samples={samples}], got {elites}")
    shape = (batch, horizon, action_dim)
    mean = (
        torch.zeros(shape, device=device, dtype=dtype)
        if init_mean is None
        else init_mean.to(device, dtype).clone()
    )
    std = torch.as_tensor(init_std, device=device, dtype=dtype).expand(shape).clone()
    best = mean.clone()
    best_cost = torch.full((batch,), float("inf"), device=device, dtype=dtype)
    history: list[dict[str, Tensor]] = []
    rows = torch.arange(batch, device=device)
    for _ in range(iterations):
        noise = torch.randn((batch, samples, *shape[1:]), generator=generator, device=device, dtype=dtype)
        cand = mean.unsqueeze(1) + std.unsqueeze(1) * noise  # (B, N, H, A)
        cand = clip_sequences(cand, low=low, high=high, start=start, max_delta=max_delta)
        out = objective(cand)
        costs, info = out if isinstance(out, tuple) else (out, {})
        costs = costs.to(dtype)
        finite = torch.isfinite(costs)
        if not finite.any(dim=1).all():
            bad = (~finite.any(dim=1)).nonzero().flatten().tolist()
            raise ValueError(
                f"every one of the {samples} candidates has a non-finite cost (problems {bad}): "
                "the model's predictions or the goal hold NaN / inf"
            )
        costs = torch.where(finite, costs, torch.full_like(costs, float("inf")))
        elite_cost, elite_idx = costs.topk(elites, dim=1, largest=False)  # (B, K)
        elite = cand[rows[:, None], elite_idx]  # (B, K, H, A)
        mean = elite.mean(dim=1)
        std = elite.std(dim=1, unbiased=False).clamp(min=min_std) if elites > 1 else std.clamp(min=min_std)
        it_best = elite_cost[:, 0]
        improved = it_best < best_cost
        best = torch.where(improved[:, None, None], elite[:, 0], best)
        best_cost = torch.where(improved, it_best, best_cost)
        record = {"best_cost": best_cost.clone(), "iteration_best_cost": it_best}
        for name, value in info.items():
            record[name] = value[rows, elite_idx[:, 0]]
        history.append(record)
    return CEMResult(best=best, best_cost=best_cost, mean=mean, std=std, history=history)
