"""The `imeta_y1` robot (Imeta-Y1 arm + DM tactile sensors) for LeRobot, backends `sim` and `sdk`.

Importing this package registers `--robot.type=imeta_y1`; LeRobot finds the `ImetaY1` class here
from the config's package. The MuJoCo twin and the vendor SDKs load only on `connect`.
"""

from .config_imeta_y1 import ImetaY1Config
from .imeta_y1 import ImetaY1

__all__ = ["ImetaY1", "ImetaY1Config"]
