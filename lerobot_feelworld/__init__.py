"""FeelWorld: a visuo-tactile world model with contact-aware CEM planning, for LeRobot."""

from lerobot_feelworld.configuration_feelworld import FeelWorldConfig

__all__ = ["FeelWorldConfig"]
