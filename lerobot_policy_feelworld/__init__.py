"""Entry point LeRobot discovers: importing it registers the `feelworld` policy and the
`imeta_y1_sim` environment.

LeRobot imports every installed distribution whose name starts with `lerobot_policy_`, by that
exact name; this module registers the config (`feelworld`) and the processor steps, and makes
the torchcodec -> PyAV fallback say so once.
"""

from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.processor_feelworld import FeelWorldBatchStep
from lerobot_feelworld.sim.config import ImetaY1SimEnvConfig
from lerobot_feelworld.video import quiet_torchcodec_fallback

quiet_torchcodec_fallback()

__all__ = ["FeelWorldBatchStep", "FeelWorldConfig", "ImetaY1SimEnvConfig"]
