"""Planning: a pure CEM optimiser and the planning costs of Eq. 15. Knows nothing of LeRobot."""
