"""Configs of the reference policies (`twin_expert`, `random_actions`), registered with LeRobot.

The module names follow LeRobot's convention (`configuration_*` -> `modeling_*`, `processor_*`),
by which `make_policy` finds the policy class and its processors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import PreTrainedConfig
from lerobot.optim import AdamWConfig

from lerobot_feelworld import features as F

# The observation key of the env's privileged expert action (`sim.config.EXPERT_ACTION_KEY`).
EXPERT_ACTION_KEY = "observation.expert_action"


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
