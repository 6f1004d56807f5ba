"""Reference policies of the closed-loop benchmark, run by stock `lerobot-eval` like any policy.

    --policy.type=twin_expert     the twin's scripted expert (upper reference); needs the env's
                                  privileged `--env.expert_action=true`
    --policy.type=twin_oracle     the project's CEM planner with the twin itself as the world model
                                  (upper bound of a planning protocol); needs `--env.twin_state=true`
    --policy.type=random_actions  uniformly random absolute joint / gripper targets (lower reference)

Neither has weights or learns anything: `forward` refuses to train.
"""

from .configuration_reference import RandomActionsConfig, TwinExpertConfig, TwinOracleConfig

__all__ = ["RandomActionsConfig", "TwinExpertConfig", "TwinOracleConfig"]
