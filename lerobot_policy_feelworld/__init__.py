"""Entry point LeRobot discovers: importing it registers the `feelworld` policy, the
`imeta_y1_sim` environment, the `imeta_y1` robot and its teleoperators, and the closed-loop
benchmark's reference policies (`twin_expert`, `twin_oracle`, `random_actions`).

LeRobot imports every installed distribution whose name starts with `lerobot_policy_`, by that
exact name; this module registers the config (`feelworld`) and the processor steps, and makes
the torchcodec -> PyAV fallback say so once.
"""

from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.processor_feelworld import FeelWorldBatchStep
from lerobot_feelworld.reference import RandomActionsConfig, TwinExpertConfig, TwinOracleConfig
from lerobot_feelworld.robots.imeta_y1 import ImetaY1Config
from lerobot_feelworld.sim.config import ImetaY1SimEnvConfig
from lerobot_feelworld.teleoperators import ImetaY1ScriptedConfig
from lerobot_feelworld.video import quiet_torchcodec_fallback

quiet_torchcodec_fallback()

__all__ = [
    "FeelWorldBatchStep",
    "FeelWorldConfig",
    "ImetaY1Config",
    "ImetaY1ScriptedConfig",
    "ImetaY1SimEnvConfig",
    "RandomActionsConfig",
    "TwinExpertConfig",
    "TwinOracleConfig",
]
