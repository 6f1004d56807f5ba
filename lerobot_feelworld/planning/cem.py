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

from lerobot_feelworld.planning.action_space import JointSpace, clip_sequences

__all__ = ["CEMResult", "cem", "clip_sequences", "colored_noise_matrix"]


def colored_noise_matrix(horizon: int, beta: float) -> Tensor:
    """M (H, H) such that white @ M.T is noise with power spectrum 1 / f^beta along the horizon
    and unit variance at every step (iCEM's coloured noise, Pinneri et al. 2020): beta 0 is the
    identity (white), beta 2 is close to a random walk, correlated from step to step. A circulant
    filter of the real FFT, so every step has the same variance."""
    if beta == 0 or horizon < 2:
        return torch.eye(horizon, dtype=torch.float64)
    freqs = torch.fft.rfftfreq(horizon, dtype=torch.float64)
    freqs[0] = freqs[1]  # the mean component weighted as the lowest frequency
    gain = freqs.pow(-beta / 2)
    eye = torch.eye(horizon, dtype=torch.float64)
    m = torch.fft.irfft(torch.fft.rfft(eye, dim=0) * gain[:, None], n=horizon, dim=0)  # columns: responses
    return m / m.pow(2).sum(dim=1, keepdim=True).sqrt()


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
    # The same in the space's own variables (`action_space`): (B, H, D). In joint space they are
    # the commands; a warm start shifts these.
    best_variables: Tensor | None = None
    mean_variables: Tensor | None = None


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
    min_std: float | Tensor = 0.0,
    init_mean: Tensor | None = None,
    low: Tensor | None = None,
    high: Tensor | None = None,
    start: Tensor | None = None,
    max_delta: Tensor | None = None,
    generator: torch.Generator | None = None,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
    space=None,
    noise_beta: float = 0.0,
) -> CEMResult:
    """Minimise `objective` over action sequences.

    Each iteration samples N sequences of the space's variables from N(mean, std^2), bounds
    them (`space.clip`), turns them into commands (`space.to_command`, (B, N, H, A)), evaluates
    them all in one call, and refits mean and std to the K lowest-cost ones (std floored at
    `min_std`). `space` is an `action_space` object; None is `JointSpace` with `low`, `high`
    (A,), `start` (B, A) and `max_delta` (A,) (`clip_sequences`). `init_mean` (B, H, D) is mu_0
    (default 0). `best` and `mean` of the result are commands; `best_variables` and
    `mean_variables` the same in the space's variables. The best sequence over
    all iterations is returned, so that more iterations never give a worse result (Algorithm 1
    returns the best of the last iteration; keeping the best so far can only lower the cost).

    Candidates with a non-finite cost are never elites; if every candidate of a problem has a
    non-finite cost, a ValueError is raised rather than returning an arbitrary sequence.

    `noise_beta` > 0 draws the noise coloured along the horizon (`colored_noise_matrix`): the
    same marginal std, steps correlated (smoother sequences); 0 is white, as Algorithm 1.
    """
    if not 1 <= elites <= samples:
        raise ValueError(f"elites must be in [1, samples={samples}], got {elites}")
    if space is None:
        space = JointSpace(action_dim, low=low, high=high, start=start, max_delta=max_delta)
    shape = (batch, horizon, space.dim)
    mean = (
        torch.zeros(shape, device=device, dtype=dtype)
        if init_mean is None
        else init_mean.to(device, dtype).clone()
    )
    std = torch.as_tensor(init_std, device=device, dtype=dtype).expand(shape).clone()
    best = mean.clone()
    best_command = space.to_command(space.clip(mean.unsqueeze(1)))[:, 0]
    best_cost = torch.full((batch,), float("inf"), device=device, dtype=dtype)
    history: list[dict[str, Tensor]] = []
    rows = torch.arange(batch, device=device)
    colour = None if noise_beta == 0 else colored_noise_matrix(horizon, noise_beta).to(device, dtype)
    for _ in range(iterations):
        noise = torch.randn((batch, samples, *shape[1:]), generator=generator, device=device, dtype=dtype)
        if colour is not None:  # (B, N, H, D): mix the steps of each sequence
            noise = torch.einsum("ts,bnsd->bntd", colour, noise)
        z = space.clip(mean.unsqueeze(1) + std.unsqueeze(1) * noise)  # (B, N, H, D)
        cand = space.to_command(z)  # (B, N, H, A)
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
        elite = z[rows[:, None], elite_idx]  # (B, K, H, D)
        mean = elite.mean(dim=1)
        std = elite.std(dim=1, unbiased=False).clamp(min=min_std) if elites > 1 else std.clamp(min=min_std)
        it_best = elite_cost[:, 0]
        improved = it_best < best_cost
        best = torch.where(improved[:, None, None], elite[:, 0], best)
        best_command = torch.where(improved[:, None, None], cand[rows, elite_idx[:, 0]], best_command)
        best_cost = torch.where(improved, it_best, best_cost)
        record = {"best_cost": best_cost.clone(), "iteration_best_cost": it_best}
        for name, value in info.items():
            record[name] = value[rows, elite_idx[:, 0]]
        history.append(record)
    mean_command = (
        mean if isinstance(space, JointSpace) else space.to_command(space.clip(mean.unsqueeze(1)))[:, 0]
    )
    return CEMResult(
        best=best_command, best_cost=best_cost, mean=mean_command, std=std, history=history,
        best_variables=best, mean_variables=mean,
    )  # fmt: skip
