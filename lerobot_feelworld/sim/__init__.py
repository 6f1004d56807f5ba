"""A MuJoCo twin of the Imeta-Y1 arm with tactile finger pads, three tasks, scripted experts and
the `imeta_y1_sim` LeRobot environment.

Offscreen rendering needs its GL backend chosen before `mujoco` is first imported, so this
package sets `MUJOCO_GL=egl` (Debian `libegl1 libgl1`) unless the user chose one;
`MUJOCO_GL=osmesa` (Debian `libosmesa6`) also sets `PYOPENGL_PLATFORM=osmesa`.
Nothing heavy is imported here.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
