"""FeelWorld: a visuo-tactile world model with contact-aware CEM planning, for LeRobot."""

from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.video import quiet_torchcodec_fallback

quiet_torchcodec_fallback()

__all__ = ["FeelWorldConfig"]
