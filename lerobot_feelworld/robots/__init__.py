"""Robots for LeRobot: `imeta_y1` (Imeta-Y1 arm with DM tactile sensors), see `robots/imeta_y1`."""
