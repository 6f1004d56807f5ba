"""Configs of the reference policies (`twin_expert`, `twin_oracle`, `random_actions`), registered
with LeRobot.

The module names follow LeRobot's convention (`configuration_*` -> `modeling_*`, `processor_*`),
by which `make_policy` finds the policy class and its processors.
"""

from __future__ import annotations

from dataclasses import astuple, dataclass, field

from lerobot.configs import PreTrainedConfig
from lerobot.optim import AdamWConfig

from lerobot_feelworld import features as F
from lerobot_feelworld.eval.protocol import Protocol, StateWeights

# The observation key of the env's privileged expert action (`sim.config.EXPERT_ACTION_KEY`).
EXPERT_ACTION_KEY = "observation.expert_action"
# The observation key of the env's full physics state (`sim.config.TWIN_STATE_KEY`).
TWIN_STATE_KEY = "observation.twin_state"


@dataclass
class _ReferenceConfig(PreTrainedConfig):
    """No weights, nothing to train: acting only."""

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=0.0)

    def get_scheduler_preset(self) -> None:
        return None

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None


@PreTrainedConfig.register_subclass("twin_expert")
@dataclass
class TwinExpertConfig(_ReferenceConfig):
    """Replays the twin's scripted expert (`sim.expert.Expert`), which reads the privileged
    simulation state; the env computes its action and passes it as `observation.expert_action`
    (`--env.expert_action=true`). The upper reference of Table III."""

    def validate_features(self) -> None:
        if EXPERT_ACTION_KEY not in self.input_features:
            raise ValueError(
                f"twin_expert needs '{EXPERT_ACTION_KEY}' among the input features: run it on "
                "--env.type=imeta_y1_sim with --env.expert_action=true"
            )


@PreTrainedConfig.register_subclass("twin_oracle")
@dataclass
class TwinOracleConfig(_ReferenceConfig):
    """The twin as a perfect world model: the project's CEM planner (`eval.oracle.OraclePlanner`,
    the same `cem`, bounds, per-step limit and goal schedule as `feelworld-oracle`) plans through a
    private copy of the twin restored from the env's `observation.twin_state`
    (`--env.twin_state=true`) at every step, with the privileged `state` cost against the
    scripted expert's states on the episode's own seed. The upper bound of a planning protocol
    in Table III. The defaults are `feelworld-oracle`'s measured protocol (`eval.protocol.Protocol`).

    `cost=latent` with `checkpoint=PATH` (a trained `feelworld` checkpoint): that checkpoint's own
    planner plans through the twin in its latent space (`eval.oracle.LatentTwinOracle`): each
    candidate is stepped in the twin, its frames rendered and encoded by the checkpoint's frozen
    encoders, and costed by its Eq. 15 with the true contact as the gate, toward the expert's
    goal schedule on the episode's seed; the protocol's knobs below replace the checkpoint's
    own (so both costs run one protocol). The upper bound of that checkpoint's representation."""

    # The twin's task. None: the env's, read from its `twin_state` channel at the first step (a
    # given task that differs from the channel's is refused, naming both flags).
    task: str | None = None
    cost: str = "state"  # "state": privileged state cost; "latent": a checkpoint's latent cost
    checkpoint: str | None = None  # the feelworld checkpoint of cost=latent (a local folder)
    # The private twin's render size for cost=latent (None: the checkpoint's input image size).
    image_size: int | None = None
    # The protocol's knobs, by the policy config's names; defaults from `eval.protocol.Protocol`.
    goal_schedule: str = Protocol.goal_schedule
    goal_budget: int = Protocol.goal_budget
    goal_reach: float = Protocol.goal_reach
    cem_samples: int = Protocol.cem_samples
    cem_horizon: int = Protocol.cem_horizon
    cem_elites: int = Protocol.cem_elites
    cem_iterations: int = Protocol.cem_iterations
    cem_init_std: float = Protocol.cem_init_std
    cem_init_std_unit: str = Protocol.cem_init_std_unit
    cem_min_std: float = Protocol.cem_min_std
    cem_return: str = Protocol.cem_return
    cem_warm_start: bool = Protocol.cem_warm_start
    n_action_steps: int = Protocol.n_action_steps
    goal_align_mm: float = Protocol.goal_align_mm
    tool_scale: str = Protocol.tool_scale
    tool_min_scale_mm: float = Protocol.tool_min_scale_mm
    planner_action_space: str = Protocol.planner_action_space
    tool_init_std: float = Protocol.tool_init_std
    tool_step_bound: float = Protocol.tool_step_bound
    tool_sample_yaw: bool = Protocol.tool_sample_yaw
    tool_min_std_mm: float = Protocol.tool_min_std_mm
    tool_min_std_gripper_mm: float = Protocol.tool_min_std_gripper_mm
    tool_ik_iters: int = Protocol.tool_ik_iters
    # cost=latent only: the checkpoint's Eq. 15 mode (`Protocol.planner_cost`, where the measured
    # reason is); the knobs of `eval.protocol.STATE_COST_ONLY` do not reach the checkpoint.
    planner_cost: str = Protocol.planner_cost
    # The state cost's weights per cm of tool point and opening and per rad of the tool's axes.
    state_weights: list[float] = field(default_factory=lambda: list(astuple(StateWeights())))
    # Seeds of the scripted expert's runs whose action statistics normalise the plan (as a
    # demonstration dataset's statistics do the learned policy's); keep them apart from eval seeds.
    stats_seeds: list[int] = field(default_factory=lambda: list(range(8)))

    def __post_init__(self) -> None:
        super().__post_init__()
        from lerobot_feelworld.goals import parse_schedule
        from lerobot_feelworld.planning.costs import COSTS
        from lerobot_feelworld.sim.tasks import TASKS

        if self.task is not None and self.task not in TASKS:
            raise ValueError(f"twin_oracle: task must be one of {sorted(TASKS)}, got {self.task!r}")
        if self.cost not in ("state", "latent"):
            raise ValueError(f"twin_oracle: cost must be 'state' or 'latent', got {self.cost!r}")
        if self.cost == "latent" and not self.checkpoint:
            raise ValueError(
                "twin_oracle: cost=latent needs --policy.checkpoint=PATH (a trained feelworld checkpoint)"
            )
        if self.cost == "latent" and not (
            self.goal_schedule == "final" or self.goal_schedule.startswith("every:")
        ):
            raise ValueError(
                f"twin_oracle: cost=latent takes the expert's goals, final or every:K, got {self.goal_schedule!r}"
            )
        parse_schedule(self.goal_schedule)
        if self.cem_init_std_unit not in ("normalised", "step"):
            raise ValueError(
                f"twin_oracle: cem_init_std_unit must be normalised or step, got {self.cem_init_std_unit!r}"
            )
        if self.cem_return not in ("best", "mean"):
            raise ValueError(f"twin_oracle: cem_return must be best or mean, got {self.cem_return!r}")
        if self.tool_scale not in ("auto", "data", "goal"):
            raise ValueError(f"twin_oracle: tool_scale must be auto, data or goal, got {self.tool_scale!r}")
        if self.planner_cost not in COSTS:
            raise ValueError(f"twin_oracle: planner_cost must be one of {COSTS}, got {self.planner_cost!r}")
        if len(self.state_weights) != 3 or min(self.state_weights) <= 0:
            raise ValueError(
                f"twin_oracle: state_weights takes three positive numbers, got {self.state_weights}"
            )
        if not self.stats_seeds:
            raise ValueError("twin_oracle: stats_seeds must name at least one seed")

    def validate_features(self) -> None:
        if TWIN_STATE_KEY not in self.input_features:
            raise ValueError(
                f"twin_oracle needs '{TWIN_STATE_KEY}' among the input features: run it on "
                "--env.type=imeta_y1_sim with --env.twin_state=true"
            )


@PreTrainedConfig.register_subclass("random_actions")
@dataclass
class RandomActionsConfig(_ReferenceConfig):
    """Uniformly random absolute targets in [action_low, action_high] (the data contract's joint
    limits and gripper stroke by default), one per step; the env's per-tick bound limits how far
    the arm moves toward each. The lower reference of Table III."""

    action_low: list[float] = field(default_factory=lambda: list(F.IMETA_Y1_ACTION_LOW))
    action_high: list[float] = field(default_factory=lambda: list(F.IMETA_Y1_ACTION_HIGH))
    seed: int = 0  # of the policy's own generator (episodes draw in turn from it)

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.action_low) != len(self.action_high):
            raise ValueError(
                f"action_low and action_high need the same length, got {len(self.action_low)} and "
                f"{len(self.action_high)}"
            )
        bad = [i for i, (lo, hi) in enumerate(zip(self.action_low, self.action_high, strict=True)) if lo > hi]
        if bad:
            raise ValueError(f"action_low must be <= action_high, not at indices {bad}")

    def validate_features(self) -> None:
        action = self.output_features.get(F.ACTION_KEY)
        if action is None or action.shape[0] != len(self.action_low):
            raise ValueError(
                f"random_actions has {len(self.action_low)} action bounds; the env's action is "
                f"{None if action is None else tuple(action.shape)}"
            )
