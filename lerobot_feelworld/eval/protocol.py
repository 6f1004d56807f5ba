"""The oracle's planning protocol and its state cost's weights: plain data, no MuJoCo and no torch,
so that the `twin_oracle` policy config (imported with the plugin) takes its defaults from here."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StateWeights:
    """Weights of the state cost's parts: per cm of the tool point and of the opening, per rad of
    the tool's axes (the object's position weighs 1 per cm)."""

    tool: float = 3.0
    opening: float = 10.0
    orientation: float = 3.0

    @classmethod
    def parse(cls, text: str) -> StateWeights:
        parts = text.split(",")
        try:
            values = [float(v) for v in parts]
        except ValueError:
            values = []
        if len(values) != 3 or any(v <= 0 for v in values):
            raise ValueError(f"--weights takes three positive numbers TOOL,OPENING,ORIENTATION, got {text!r}")
        return cls(*values)


# The tasks whose schedule waits for alignment before it descends (mm): the USB socket's
# clearance is 0.2 mm per side.
ALIGN_MM = {"usb": 0.3}
GOAL_PACE = ("usb",)
TOOL_SCALES = ("auto", "data", "goal")


@dataclass
class Protocol:
    """The planning protocol measured: the policy's knobs, by the config's names."""

    goal_schedule: str = "every:3"
    goal_budget: int = 0  # 0 = the schedule's spacing (`goals.resolve_budget`)
    goal_reach: float = 0.25  # mean |s - g| of the weighted state
    cem_samples: int = 48
    cem_horizon: int = 4
    cem_elites: int = 8
    cem_iterations: int = 4
    cem_init_std: float = 0.3  # in `cem_init_std_unit`s
    cem_init_std_unit: str = (
        "normalised"  # of the expert demonstrations' action std, or "step" (the per-step bound)
    )
    cem_min_std: float = 0.05  # normalised
    cem_return: str = "best"
    cem_warm_start: bool = False
    n_action_steps: int = 2
    episode_length: int = 50
    # The space the CEM searches (`planning.action_space`; the policy config's fields of the same
    # names): "tool" (bounded tool-point displacements and gripper changes, in units of the
    # expert's per-step change, through the arm's IK) or "joint" (absolute joint targets).
    # An entry that lowers the object (an insertion's descent) becomes current only once the
    # object is within this many mm (horizontal) of the current entry's: the schedule does not
    # descend while misaligned. 0 = off; -1 = the task's default (`ALIGN_MM`).
    goal_align_mm: float = -1.0
    # Tool space: the displacement's unit at each replan. "data": the data's per-step change (the
    # expert's 90th percentile, 12 mm); "goal": the pace the schedule asks for there, max(the
    # expert's step between the current entry and the next, the distance to the current entry
    # over the horizon), within [tool_min_scale_mm, the data's]: near the socket the expert moves
    # 1-3 mm a step, not the 12 mm of its approach; "auto": "goal" for the tasks of `GOAL_PACE`
    # (usb), "data" otherwise (chip seed 500003 missed with "goal", lifted with "data").
    tool_scale: str = "auto"
    tool_min_scale_mm: float = 0.5
    planner_action_space: str = "tool"
    # `planning.action_space.ToolSettings`' defaults, repeated here to keep this module free of
    # torch (test_tool_settings_have_one_set_of_defaults holds them equal).
    tool_init_std: float = 0.5
    tool_step_bound: float = 1.5
    tool_sample_yaw: bool = False
    tool_min_std_mm: float = 0.1
    tool_min_std_gripper_mm: float = 0.2
    tool_ik_iters: int = 2
    # The latent cost only (`--cost latent`, `twin_oracle --policy.cost=latent`): the Eq. 15 mode
    # (`planning.costs`) the checkpoint's planner costs with; the state cost has no modes.
    # "visual_only": with the true contact as the gate, Eq. 15's tactile term ("contact_aware",
    # the checkpoint default, w 0.1) is paid only by candidates that touch, so near the grasp it
    # ranks not touching first. Measured on chip with `--pixel-tokens 4` (N 48 / I 4 / H 4,
    # every:3): contact_aware 3/10 on the held-out seeds 510000-510009 (the gripper closed 0.5-1.3
    # cm behind the expert's at step 25, the tool 0.6-1.2 cm above the chip when it closed: 3
    # missed, 4 dropped); visual_only 5/5 on the tuning seeds 500000-500004 and 9/10 on
    # 510000-510009 (contact at steps 24-26 on every seed; docs/closed_loop.md).
    planner_cost: str = "visual_only"

    def latent_knobs(self) -> dict:
        """The knobs a checkpoint's own planner takes for the latent cost, by its config's names:
        all but `STATE_COST_ONLY`, which are in the state cost's units or have no field there
        (the checkpoint keeps its own `goal_reach`, a distance in its visual latents)."""
        return {k: v for k, v in self.__dict__.items() if k not in STATE_COST_ONLY}


# Protocol fields the latent cost does not take: `goal_reach` is a distance in the weighted
# privileged state (0.25 there would be compared with a visual latent's mean |z - g|); the
# alignment wait and the tool scale's pace read the privileged state; `episode_length` is the
# run's, not the planner's.
STATE_COST_ONLY = ("episode_length", "goal_reach", "goal_align_mm", "tool_scale", "tool_min_scale_mm")
