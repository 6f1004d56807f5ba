"""Per-replan traces of the receding-horizon planner (`--policy.plan_trace_path`, Fig. 6).

When `FeelWorldConfig.plan_trace_path` is set, every replan of `FeelWorldPolicy.plan` appends
one JSON line per batch row to that file:

    episode          count of plans that started an episode (replan 0) in this process, from 0
    replan, step     replanning cycle of the episode and the control step it starts at
    goal_index       the goal schedule's entry this replan planned toward (`goal_schedule`; 0 for `final`)
    row              batch row (env index under `lerobot-eval --eval.batch_size`)
    cost             total Eq. 15 cost of the executed (best) plan, and its parts:
    visual_cost, tactile_cost, slip_cost   (gated and summed over the horizon, as the planner counts them)
    gated_steps      number of horizon steps the planner's cost gated in (its `planner_cost` mode)
    contact_prob     predicted contact probability c_hat over the horizon (H values; [] without a contact head)
    gate             the model's hard gate 1[c_hat >= gate_threshold] over the horizon
    observed_contact the sensor's contact at the replan (g_0), or null

The executed plan is imagined once more for the trace (one extra rollout of one sequence per
row), so the trace costs a little time and is off by default.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import Tensor

from lerobot_feelworld.planning.cem import CEMResult
from lerobot_feelworld.planning.latent_planner import PlannerSettings
from lerobot_feelworld.world import Goal, WorldModel
from lerobot_feelworld.world_model.model import Frames


class PlanTrace:
    """Appends the trace lines of one policy to `path` (the folder is created)."""

    def __init__(self, path: str | Path, n_action_steps: int):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.n_action_steps = n_action_steps
        self.episode = -1
        self.replan = 0

    def new_episode(self) -> None:
        """Called by the policy's `reset`: the next replan is replan 0 of a new episode."""
        self.replan = 0

    @torch.inference_mode()
    def record(
        self,
        world: WorldModel,
        context: Frames,
        past_actions: Tensor,
        result: CEMResult,
        goal: Goal,
        settings: PlannerSettings,
        goal_index: int = 0,
    ) -> list[dict]:
        if self.replan == 0:
            self.episode += 1
        best = result.best  # (B, H, A)
        b = best.shape[0]
        # The world model's own kernels and precision, so that the cost is the one the planner saw.
        pred = world.imagine(world.prepare_context(context, past_actions), best.to(context.visual.dtype))
        total, parts = world.cost(pred, b, goal, settings)  # (B, 1)
        contact = None if pred.contact_logit is None else torch.sigmoid(pred.contact_logit)  # (B, H)
        lines = []
        for row in range(b):
            c = [] if contact is None else [round(float(x), 4) for x in contact[row]]
            lines.append(
                {
                    "episode": self.episode,
                    "replan": self.replan,
                    "goal_index": goal_index,
                    "step": self.replan * self.n_action_steps,
                    "row": row,
                    "cost": float(total[row, 0]),
                    "visual_cost": float(parts["visual"][row, 0]),
                    "tactile_cost": float(parts["tactile"][row, 0]),
                    "slip_cost": float(parts["slip"][row, 0]),
                    "gated_steps": int(parts["gate"][row, 0]),
                    "contact_prob": c,
                    "gate": [int(x >= settings.gate_threshold) for x in c],
                    "observed_contact": None if context.contact is None else float(context.contact[row, -1]),
                }
            )
        with open(self.path, "a") as f:
            f.writelines(json.dumps(line) + "\n" for line in lines)
        self.replan += 1
        return lines
