"""FeelWorld: a visuo-tactile world model with contact-aware CEM planning, for LeRobot."""

from lerobot_feelworld.configuration_feelworld import FeelWorldConfig

# Registers the processor steps, so that a saved pipeline loads by registry name.
from lerobot_feelworld.processor_feelworld import FeelWorldBatchStep  # noqa: E402
from lerobot_feelworld.video import quiet_torchcodec_fallback

quiet_torchcodec_fallback()

__all__ = ["FeelWorldBatchStep", "FeelWorldConfig"]
