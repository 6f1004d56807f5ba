"""FeelWorld: a visuo-tactile world model with contact-aware CEM planning, for LeRobot.

Kept free of imports so that light modules (`features`, the dataset tools) load without LeRobot
and torch. Importing `lerobot_policy_feelworld` (what LeRobot does for installed plugins)
registers the `feelworld` policy and its processor steps.
"""
