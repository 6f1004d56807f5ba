"""The Imeta-Y1 recorder's HDF5 layout and the FeelWorld tactile extension, as constants.

Both the reader (`imeta_hdf5.py`) and the synthetic generator (`synth.py`) take every path
from here, so that what the generator writes is what the reader reads. The layout is documented
for users in `TACTILE_EXTENSION.md`.

Official layout (IMETA recorder, one file per episode, 30 Hz, no timestamps):

    episode_<i>.hdf5
      attrs["task"]                      str
      /observation/state                 float32 (T, 7)   6 joints (rad) + gripper (mm)
                                         (T, 14) two arms: right arm's 7, then the left's
      /observation/velocity              float32 (T, 7)   optional
      /observation/effort                float32 (T, 7)   optional
      /action                            float32 (T, 7)   (T, 14) for two arms
      /observation/images/<camera>       vlen uint8 (T,)  one JPEG per frame, holding RGB
                                         as cv2.imencode writes an RGB array (see imeta_hdf5)

Tactile extension (FeelWorld, attrs["feelworld_tactile_version"] = "1"):

      /observation/tactile/<sensor>/points   float32 (T_s, N, 3) mm, sensor frame
                                             (or vlen float32 (T_s,), 3*N values per frame)
      /observation/tactile/<sensor>/contact  uint8 (T_s,)  sensor API contact flag
      /observation/tactile/<sensor>/slip     uint8 (T_s,)  sensor API slip flag
      /timestamps/state                      float64 (T,)   optional, seconds
      /timestamps/images/<camera>            float64 (T_c,) optional
      /timestamps/tactile/<sensor>           float64 (T_s,) optional
      attrs["skip_static_data"]              bool, optional (recorder option was on)
      attrs["feelworld_origin"]              "synthetic" | "twin", optional (absent: a real robot)

What happened in the episode, where the writer knows it (the twin's `feelworld-sim-demos`;
real recordings have none of these; the converter carries them into the dataset's
`meta/feelworld_episodes.jsonl`):

      attrs["outcome"]                       str: "success", or the failure (broken, bruised, ...)
      attrs["perturbation"]                  str: "none", or how the attempt was perturbed
      attrs["sim_seed"]                      int: the twin's seed of the episode
      attrs["sim_hidden"]                    str: JSON object of the twin's hidden properties
"""

from __future__ import annotations

import re

RAW_FPS = 30.0
EPISODE_GLOB = "episode_*.hdf5"
EPISODE_RE = re.compile(r"^episode_(\d+)\.hdf5$")

ATTR_TASK = "task"
ATTR_TACTILE_VERSION = "feelworld_tactile_version"
TACTILE_VERSION = "1"
ATTR_SKIP_STATIC = "skip_static_data"
ATTR_RAW_FPS = "fps"  # optional; the official recorder does not write it (30 Hz is assumed)
# Where the data comes from: "synthetic" (feelworld-synth), "twin" (the MuJoCo twin's demo
# writer); absent in the official recorder's files, which are read as "real" (a real robot).
ATTR_ORIGIN = "feelworld_origin"
ORIGINS = ("real", "twin", "synthetic")
# The episode's outcome, written by `feelworld-sim-demos` (the names its `ATTR_*` constants hold).
ATTR_OUTCOME = "outcome"
ATTR_PERTURBATION = "perturbation"
ATTR_SIM_SEED = "sim_seed"
ATTR_SIM_HIDDEN = "sim_hidden"

STATE = "/observation/state"
VELOCITY = "/observation/velocity"
EFFORT = "/observation/effort"
ACTION = "/action"
IMAGES = "/observation/images"
TACTILE = "/observation/tactile"
TIMESTAMPS = "/timestamps"

POINTS = "points"
CONTACT = "contact"
SLIP = "slip"

JOINT_DIM = 7  # one arm: 6 joints + gripper
# Joint widths the recorder writes: one arm, or two (`two_master_slave`: the right arm's 7
# values, then the left arm's 7; cameras `cam_right_wrist`, `cam_high`, `came_left_wrist`, sic).
JOINT_DIMS = (JOINT_DIM, 2 * JOINT_DIM)
TWO_ARM_CAMERAS = ("cam_right_wrist", "cam_high", "came_left_wrist")


def image_path(camera: str) -> str:
    return f"{IMAGES}/{camera}"


def tactile_path(sensor: str, field: str) -> str:
    return f"{TACTILE}/{sensor}/{field}"


def timestamps_state() -> str:
    return f"{TIMESTAMPS}/state"


def timestamps_image(camera: str) -> str:
    return f"{TIMESTAMPS}/images/{camera}"


def timestamps_tactile(sensor: str) -> str:
    return f"{TIMESTAMPS}/tactile/{sensor}"


def episode_index_of(name: str) -> int | None:
    m = EPISODE_RE.match(name)
    return int(m.group(1)) if m else None
