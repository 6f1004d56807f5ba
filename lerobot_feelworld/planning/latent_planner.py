"""Contact-aware CEM through a world model (Algorithm 1): objective = imagined rollout + cost.

The world model is anything with `prepare_context`, `imagine`, `imagine_reference`, `cost` and
`chunk` (`lerobot_feelworld.world.WorldModel`; the twin oracle plans through the same code). The
context is processed once per replan and shared by all candidates and iterations; each
iteration imagines all N candidates in batched calls, `chunk` candidates at a time.
`reference=True` instead recomputes the whole sequence at every imagined step, as DINO-WM and
V-JEPA 2-AC do; it gives the same plan and serves as the speed baseline.
"""

from __future__ import annotations

from dataclasses import MISSING, dataclass, fields
from functools import partial

import torch
from torch import Tensor

from lerobot_feelworld.planning.cem import CEMResult, cem
from lerobot_feelworld.world_model.model import Frames


@dataclass(frozen=True)
class PlannerSettings:
    """The CEM and cost settings. Each field is the config field of the same name, which holds
    the default (the paper's value): `from_config` reads them by name."""

    cem_samples: int
    cem_horizon: int
    cem_elites: int
    cem_iterations: int
    cem_init_std: float
    cem_min_std: float
    planner_cost: str
    w_tactile: float
    w_slip: float
    gate_threshold: float
    tactile_before_contact: str = "zero"
    cem_noise_beta: float = 0.0

    @classmethod
    def from_config(cls, config) -> PlannerSettings:
        """By name; a field with a default may be missing from `config` (a protocol that does
        not set it) and then takes the default."""
        return cls(
            **{
                f.name: getattr(config, f.name)
                if f.default is MISSING
                else getattr(config, f.name, f.default)
                for f in fields(cls)
            }
        )


@torch.inference_mode()
def plan(
    world,
    context: Frames,
    past_actions: Tensor,
    goal,
    settings: PlannerSettings,
    *,
    low: Tensor | None = None,
    high: Tensor | None = None,
    generator: torch.Generator | None = None,
    init_mean: Tensor | None = None,
    start: Tensor | None = None,
    max_delta: Tensor | None = None,
    init_std: Tensor | float | None = None,
    min_std: Tensor | float | None = None,
    space=None,
    reference: bool = False,
) -> CEMResult:
    """Plan H actions for each of the B context rows (B, C) toward `goal` (a `world.Goal`).

    low / high (A,), start (B, A), max_delta (A,), init_mean (B, H, A) and init_std ((A,), which
    replaces `settings.cem_init_std`) are in normalised action units (see `cem.cem`). `space` (an
    `action_space` object, with `init_std` / `min_std` and `init_mean` in its variables) replaces
    the joint space those make."""
    b = context.visual.shape[0]
    action_dim = past_actions.shape[-1]
    if reference:
        imagine = partial(world.imagine_reference, context, past_actions)
    else:
        imagine = partial(world.imagine, world.prepare_context(context, past_actions))  # once per replan
    chunk = world.chunk(settings.cem_samples, context.visual.device.type)

    def objective(cand: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        # Candidates are independent: imagine and cost them chunk by chunk (B, n <= chunk).
        costs, parts = [], []
        for i in range(0, cand.shape[1], chunk):
            part = cand[:, i : i + chunk]
            flat = part.reshape(b * part.shape[1], *part.shape[2:])  # (B*n, H, A), rows grouped
            cost, terms = world.cost(imagine(flat), b, goal, settings)
            costs.append(cost)
            parts.append(terms)
        if len(costs) == 1:
            return costs[0], parts[0]
        return torch.cat(costs, dim=1), {k: torch.cat([t[k] for t in parts], dim=1) for k in parts[0]}

    return cem(
        objective,
        batch=b,
        horizon=settings.cem_horizon,
        action_dim=action_dim,
        samples=settings.cem_samples,
        elites=settings.cem_elites,
        iterations=settings.cem_iterations,
        init_std=settings.cem_init_std if init_std is None else init_std,
        min_std=settings.cem_min_std if min_std is None else min_std,
        init_mean=init_mean,
        low=low,
        high=high,
        start=start,
        max_delta=max_delta,
        generator=generator,
        device=context.visual.device,
        dtype=context.visual.dtype,
        space=space,
        noise_beta=settings.cem_noise_beta,
    )
