"""What a backend of the `imeta_y1` robot provides (the robot itself applies the safety rules)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Reading:
    state: np.ndarray  # (7,) joints (rad) + gripper opening (mm)
    images: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> (H, W, 3) uint8 RGB
    tactile: dict[str, np.ndarray] = field(default_factory=dict)  # sensor -> (N, 3) mm, pad frame
    contact: bool = False
    slip: bool = False


class Backend:
    """Interface: `read`, `command`, `execute`, `hold`, `reset`, `close`."""

    def read(self) -> Reading:
        raise NotImplementedError

    def command(self) -> np.ndarray:
        """The command now held, (7,)."""
        raise NotImplementedError

    def execute(self, ticks: np.ndarray) -> None:
        """Execute one control step given as its per-tick commands (ticks, 7), already checked."""
        raise NotImplementedError

    def hold(self) -> None:
        """Keep the held command for one control step."""
        raise NotImplementedError

    def reset(self, seed: int) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass
