"""The FeelWorld world model: frozen encoders, contact-gated dynamics, heads and losses.

Knows nothing of planning, LeRobot's policy classes or robots.
"""
