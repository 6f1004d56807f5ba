"""Planning: a pure CEM optimiser and the planning costs of Eq. 14. Knows nothing of LeRobot."""
