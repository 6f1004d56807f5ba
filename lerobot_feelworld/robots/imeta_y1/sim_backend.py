"""`--robot.backend=sim`: the robot on the MuJoCo twin (`sim.core.TwinSim`).

Simulated time advances one control step (five 30 Hz ticks) per executed or held action; the
per-tick commands come from the robot's safety module, the same `ActionSafety` the twin and its
gym env use. The scene is reset (seeded) at `connect` and at each `reset_scene`.
"""

from __future__ import annotations

import logging

import numpy as np

from lerobot_feelworld.sim.core import TwinSim
from lerobot_feelworld.sim.model import RenderSize

from .backend import Backend, Reading
from .config_imeta_y1 import ImetaY1Config

logger = logging.getLogger(__name__)

# Connected sim robots by robot id, so that the scripted teleoperator (the twin's expert, which
# reads the simulation state) drives the robot's own scene and starts its episodes.
LIVE: dict = {}


class SimBackend(Backend):
    def __init__(self, config: ImetaY1Config):
        self.config = config
        self.sim = TwinSim(
            config.task,
            image_size=RenderSize(config.image_height, config.image_width),
            taxels=tuple(config.tactile_grid),
        )
        self.ticks_per_step = self.sim.safety.limits.ticks_per_step
        self.seed = int(config.seed)
        self.sim.reset(self.seed)
        self.cameras: dict = {}

    def read(self) -> Reading:
        sim = self.sim
        pads = sim.tactile()
        return Reading(
            state=sim.state(),
            images={cam: sim.render(cam) for cam in self.config.sim_cameras},
            tactile={s: pads[s].points for s in self.config.tactile_sensors},
            contact=sim.contact(),
            slip=sim.slip(),
        )

    def command(self) -> np.ndarray:
        return self.sim.command.copy()

    def execute(self, ticks: np.ndarray) -> None:
        for cmd in ticks:
            self.sim.tick(cmd)

    def hold(self) -> None:
        held = self.sim.command.copy()
        for _ in range(self.ticks_per_step):
            self.sim.tick(held)

    def reset(self, seed: int) -> None:
        self.seed = int(seed)
        self.sim.reset(self.seed)
        logger.info("twin scene reset (task %s, seed %d)", self.config.task, self.seed)

    def outcome(self) -> str:
        return self.sim.outcome()

    def close(self) -> None:
        self.sim.close()
