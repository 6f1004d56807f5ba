"""Entry point LeRobot discovers: importing it registers the `feelworld` policy.

LeRobot imports every installed distribution whose name starts with `lerobot_policy_`, by that
exact name; this module only forwards to the real package.
"""

from lerobot_feelworld import FeelWorldConfig  # noqa: F401  (registers `feelworld`)

__all__ = ["FeelWorldConfig"]
