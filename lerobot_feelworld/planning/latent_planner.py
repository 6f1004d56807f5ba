"""Contact-aware CEM through the world model (Algorithm 1): objective = rollout + Eq. 15 cost.

The context is processed once per replan (`FeelWorldModel.prepare_context`) and shared by all
candidates and iterations; each iteration imagines all N candidates in one batched call per
step. `reference=True` instead recomputes the whole sequence at every imagined step, as
DINO-WM and V-JEPA 2-AC do; it gives the same plan and serves as the speed baseline.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial

import torch
from torch import Tensor

from lerobot_feelworld.planning.cem import CEMResult, cem
from lerobot_feelworld.planning.costs import planning_cost
from lerobot_feelworld.world_model.model import FeelWorldModel, Frames, Prediction


@dataclass(frozen=True)
class PlannerSettings:
    """CEM and cost settings; `FeelWorldConfig.planner_settings()` builds them from the config,
    which holds the defaults (the paper's values)."""

    samples: int
    horizon: int
    elites: int
    iterations: int
    init_std: float
    min_std: float
    cost: str
    w_tactile: float
    w_slip: float
    threshold: float
    fast_paths: bool  # the attention fast paths (`Dynamics.set_fast`); False = plain reference
    precision: str  # "float32", or "bfloat16": imagined rollouts under bf16 autocast
    compile: bool  # torch.compile of the per-frame steps of imagined frames
    chunk: int = 0  # candidates imagined at once per context row; 0 = `auto_chunk`


PRECISIONS = ("float32", "bfloat16")

# On CPU the imagined rollouts are memory-bound: `auto_chunk` imagines the candidates in chunks
# whose per-token activations (tokens x width floats) stay within this many elements (1 MiB of
# float32, half the benchmark CPU's per-core L2), so that the elementwise work between the
# matmuls (LayerNorm, GELU, residuals, the cache) runs from cache, not from memory.
CPU_CHUNK_ELEMENTS = 1 << 18


def auto_chunk(model: FeelWorldModel, samples: int, device_type: str) -> int:
    """Candidates per chunk for `chunk=0`: all of them on GPU; on CPU as many as keep one
    activation (candidates x tokens per frame x width) within `CPU_CHUNK_ELEMENTS`."""
    if device_type != "cpu":
        return samples
    dyn = model.dynamics
    per_candidate = (dyn.visual_pos.shape[2] + dyn.n_sensors) * dyn.visual_pos.shape[3]
    return max(1, min(samples, CPU_CHUNK_ELEMENTS // per_candidate))


@contextmanager
def kernels(model: FeelWorldModel, settings: PlannerSettings, device_type: str) -> Iterator[None]:
    """The fast-path and compile switches and the autocast of `settings` for one plan."""
    if settings.precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {settings.precision!r}")
    before = model.dynamics.fast, model.dynamics.compiled
    model.dynamics.set_fast(settings.fast_paths)
    model.dynamics.set_compiled(settings.compile)
    try:
        if settings.precision == "bfloat16":
            with torch.autocast(device_type, dtype=torch.bfloat16):
                yield
        else:
            yield
    finally:
        model.dynamics.set_fast(before[0])
        model.dynamics.set_compiled(before[1])


def candidate_cost(
    pred: Prediction, b: int, goal_visual: Tensor, goal_tactile: Tensor | None, s: PlannerSettings
) -> tuple[Tensor, dict[str, Tensor]]:
    """Predictions of (B*N, H) candidates -> cost (B, N) and its parts."""

    def rows(t: Tensor | None) -> Tensor | None:
        return None if t is None else t.view(b, -1, *t.shape[1:])

    def f32(t: Tensor | None) -> Tensor | None:  # costs are summed in float32 under autocast too
        return None if t is None else t.float()

    contact = None if pred.contact_logit is None else torch.sigmoid(f32(pred.contact_logit))
    slip = None if pred.slip_logit is None else torch.sigmoid(f32(pred.slip_logit))
    return planning_cost(
        f32(rows(pred.visual)),
        goal_visual,
        mode=s.cost,
        tactile=f32(rows(pred.tactile)),
        goal_tactile=goal_tactile,
        contact_prob=rows(contact),
        slip_prob=rows(slip),
        w_tactile=s.w_tactile,
        w_slip=s.w_slip,
        threshold=s.threshold,
    )


@torch.inference_mode()
def plan(
    model: FeelWorldModel,
    context: Frames,
    past_actions: Tensor,
    goal_visual: Tensor,
    goal_tactile: Tensor | None,
    settings: PlannerSettings,
    *,
    low: Tensor | None = None,
    high: Tensor | None = None,
    generator: torch.Generator | None = None,
    init_mean: Tensor | None = None,
    start: Tensor | None = None,
    max_delta: Tensor | None = None,
    reference: bool = False,
) -> CEMResult:
    """Plan H actions for each of the B context rows (B, C) toward the goal latents.

    low / high (A,), start (B, A), max_delta (A,) and init_mean (B, H, A) are in normalised
    action units (see `cem.cem`)."""
    b = context.visual.shape[0]
    action_dim = past_actions.shape[-1]
    # One switch of kernels and autocast for the whole search (CEM's own ops are elementwise
    # and float32; the costs are summed in float32).
    with kernels(model, settings, context.visual.device.type):
        if reference:
            imagine = partial(model.rollout_reference, context, past_actions)
        else:
            imagine = partial(model.imagine, model.prepare_context(context, past_actions))  # once per replan

        chunk = settings.chunk or auto_chunk(model, settings.samples, context.visual.device.type)
        if chunk < 0:
            raise ValueError(f"planner chunk must be >= 0 candidates (0 = auto), got {chunk}")

        def objective(cand: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
            # Candidates are independent: imagine and cost them chunk by chunk (B, n <= chunk).
            costs, parts = [], []
            for i in range(0, cand.shape[1], chunk):
                part = cand[:, i : i + chunk]
                flat = part.reshape(b * part.shape[1], *part.shape[2:])  # (B*n, H, A), rows grouped
                cost, terms = candidate_cost(imagine(flat), b, goal_visual, goal_tactile, settings)
                costs.append(cost)
                parts.append(terms)
            if len(costs) == 1:
                return costs[0], parts[0]
            return torch.cat(costs, dim=1), {k: torch.cat([t[k] for t in parts], dim=1) for k in parts[0]}

        return cem(
            objective,
            batch=b,
            horizon=settings.horizon,
            action_dim=action_dim,
            samples=settings.samples,
            elites=settings.elites,
            iterations=settings.iterations,
            init_std=settings.init_std,
            min_std=settings.min_std,
            init_mean=init_mean,
            low=low,
            high=high,
            start=start,
            max_delta=max_delta,
            generator=generator,
            device=context.visual.device,
            dtype=context.visual.dtype,
        )
