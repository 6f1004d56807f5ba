"""Teleoperators of the `imeta_y1` robot (`imeta_y1_scripted`, `imeta_y1_leader`)."""

from .config_imeta_y1_teleop import ImetaY1LeaderConfig, ImetaY1ScriptedConfig
from .imeta_y1_teleop import ImetaY1Leader, ImetaY1Scripted

__all__ = ["ImetaY1Leader", "ImetaY1LeaderConfig", "ImetaY1Scripted", "ImetaY1ScriptedConfig"]
