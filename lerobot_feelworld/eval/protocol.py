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
    planner_action_space: str = "tool"
    tool_init_std: float = 0.5
    tool_step_bound: float = 1.5
    tool_sample_yaw: bool = False
    tool_min_std_mm: float = 0.1
    tool_min_std_gripper_mm: float = 0.2
    tool_ik_iters: int = 2
