"""MJCF of the Imeta-Y1 twin: arm, parallel gripper with tactile pads, cameras, and one task's objects.

Dimensions (see CARD.md, "Simulated twin"):
- Joint origins, axes, limits and link masses are the vendor URDF's (`y1_with_gripper_0912`,
  public `IMETA-Robotics/y1_sdk`), listed in DESIGN.md. Links are capsules between successive
  joint origins: the URDF meshes are not public for every link.
- The gripper is fixed at Link6's frame and points along its +z axis (the axis of joint 6).
  Its two fingers slide symmetrically; the opening (gap between the two pad faces) is the
  state's gripper value in mm, 0-80 mm as the real stroke. Gripper and fingers weigh 0.172 kg.
- The finger pads (16 x 12 mm, as the synthetic DM pads of `feelworld-synth`) are separate
  collision geoms; the tactile model reads MuJoCo's contacts on them (`tactile.py`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

BASE_HEIGHT = 0.06675  # m, base above the world (URDF)

# (name, origin xyz (m), origin rpy (rad), axis, limits (rad), child mass (kg)), from the URDF.
ARM_JOINTS: tuple[tuple[str, tuple, tuple, tuple, tuple, float], ...] = (
    ("joint_1", (0, 0, 0), (0, 0, 0), (0, 0, -1), (-3.0, 3.0), 0.893),
    ("joint_2", (0.00075, 0, 0.055), (1.5708, 0, 0), (0, 0, 1), (-3.5, 0.2), 0.988),
    ("joint_3", (-0.28, 0, 0), (0, 0, 0), (0, 0, 1), (-0.2, 4.1), 0.799),
    ("joint_4", (0.215, 0.063, 0), (0, 0, 0), (0, 0, 1), (-2.5, 1.7), 0.444),
    ("joint_5", (0.080817, 0.05072, 0.00025), (1.5708, 0, -0.015918), (0, 0, 1), (-2.0, 2.0), 0.363),
    ("joint_6", (0.0235, 0, 0.044), (3.1416, 1.5708, 3.1416), (0, 0, 1), (-3.0, 3.0), 0.479),
)
JOINT_EFFORT = (30.0, 100.0, 30.0, 10.0, 10.0, 10.0)  # N m, URDF

GRIPPER_STROKE_M = 0.080  # largest opening between the pad faces
GRIPPER_BASE_LEN = 0.045  # m along the tool axis, from Link6's frame to the finger roots
FINGER_LEN = 0.050  # m along the tool axis
PAD_HALF = (0.008, 0.006, 0.001)  # pad half sizes: along the tool axis, across, thickness (m)
PAD_CENTRE_FROM_TIP = 0.010  # m, pad centre above the finger tip
FINGER_KP = 1000.0  # N/m, finger position servo: the grip force is about KP x the squeeze per finger
FINGER_FORCE_LIMIT = 40.0  # N, largest finger force
TCP_FROM_LINK6 = GRIPPER_BASE_LEN + FINGER_LEN - PAD_CENTRE_FROM_TIP  # tool point: between the pads


def rpy_to_quat(rpy: tuple[float, float, float]) -> np.ndarray:
    """URDF rpy (fixed-axis X, then Y, then Z) -> MuJoCo quaternion (w, x, y, z)."""
    r, p, y = rpy
    cr, sr = math.cos(r / 2), math.sin(r / 2)
    cp, sp = math.cos(p / 2), math.sin(p / 2)
    cy, sy = math.cos(y / 2), math.sin(y / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def _v(x) -> str:
    return " ".join(f"{float(a):.6g}" for a in x)


def _lookat(pos, target) -> str:
    """MuJoCo camera `xyaxes` looking from `pos` at `target`, image up towards +z."""
    fwd = np.asarray(target, float) - np.asarray(pos, float)
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, (0, 0, 1.0))
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    return _v(np.concatenate([x, y]))


# One default image size and camera set for everything the twin renders: the demos of
# `feelworld-sim-demos`, the `imeta_y1_sim` env (class, gym ids and LeRobot's env config) and the
# robot's sim backend, so a policy trained on the demos takes the env's and the robot's frames as
# they come. 224 x 224 is the visual encoders' input size, and renders about 2x faster than
# 480 x 640 on CPU (CARD.md).
TWIN_IMAGE_HEIGHT = 224
TWIN_IMAGE_WIDTH = 224
TWIN_CAMERAS: tuple[str, ...] = ("cam_high", "cam_right_wrist")


@dataclass(frozen=True)
class RenderSize:
    height: int = TWIN_IMAGE_HEIGHT
    width: int = TWIN_IMAGE_WIDTH


def _arm_xml() -> str:
    """Nested bodies of the arm, the gripper and its pads (opened in order, closed at the end)."""
    out = []
    for i, (name, xyz, rpy, axis, lim, mass) in enumerate(ARM_JOINTS):
        child = ARM_JOINTS[i + 1][1] if i + 1 < len(ARM_JOINTS) else (0, 0, GRIPPER_BASE_LEN * 0.3)
        link = f"link{i + 1}"
        out.append(f'<body name="{link}" pos="{_v(xyz)}" quat="{_v(rpy_to_quat(rpy))}" gravcomp="1">')
        out.append(
            f'<joint name="{name}" axis="{_v(axis)}" range="{lim[0]} {lim[1]}" damping="2" armature="0.05"/>'
        )
        length = float(np.linalg.norm(child))
        if length > 1e-3:
            out.append(
                f'<geom type="capsule" fromto="0 0 0 {_v(child)}" size="0.028" mass="{mass}" '
                f'material="arm" contype="0" conaffinity="0"/>'
            )
        else:
            out.append(
                f'<geom type="sphere" size="0.03" mass="{mass}" material="arm" contype="0" conaffinity="0"/>'
            )
    # Gripper at Link6's frame, pointing along +z.
    b, f = GRIPPER_BASE_LEN, FINGER_LEN
    pz = b + f - PAD_CENTRE_FROM_TIP
    out.append(
        f'<geom name="gripper_base" type="box" size="0.045 0.018 {b / 2}" pos="0 0 {b / 2}" mass="0.1" '
        'material="grip" contype="0" conaffinity="0"/>'
    )
    out.append(f'<site name="tcp" pos="0 0 {pz}" size="0.003" rgba="1 0 0 0"/>')
    out.append('<camera name="cam_right_wrist" pos="0.0 -0.055 0.02" xyaxes="1 0 0 0 -0.95 0.3" fovy="70"/>')
    for side, sgn in (("left", 1), ("right", -1)):
        # Finger slides along Link6's x axis; its pad faces the other finger. At q = 0 the pad face
        # sits on the tool axis; q = opening / 2.
        out.append(f'<body name="{side}_finger" pos="0 0 {b}">')
        out.append(
            f'<joint name="{side}_finger" type="slide" axis="{sgn} 0 0" range="0 {GRIPPER_STROKE_M / 2}" '
            'damping="5" armature="0.02"/>'
        )
        t = PAD_HALF[2]
        out.append(
            f'<geom type="box" size="0.004 0.008 {f / 2}" pos="{sgn * (2 * t + 0.004)} 0 {f / 2}" mass="0.036" '
            'material="grip" friction="0.8 0.01 0.001"/>'
        )
        # Pad: x = across the pad (tool-axis direction), y = across, z = pad normal (towards the
        # other finger, out of the gel). The pad frame is the site `<side>_pad`.
        pad_pos = (sgn * t, 0, f - PAD_CENTRE_FROM_TIP)
        # Rotation that maps the pad's z to -sgn * x of the finger, x to the tool axis z.
        if sgn > 0:
            pad_axes = "0 0 1 0 1 0"  # x_pad = +z, y_pad = +y -> z_pad = x_pad cross y_pad = -x
        else:
            pad_axes = "0 0 1 0 -1 0"  # x_pad = +z, y_pad = -y -> z_pad = +x
        out.append(
            f'<geom name="{side}_pad" type="box" size="{PAD_HALF[2]} {PAD_HALF[1]} {PAD_HALF[0]}" '
            f'pos="{_v(pad_pos)}" mass="0.002" material="pad" friction="1 0.01 0.001" condim="4" '
            'solref="0.01 1" solimp="0.6 0.95 0.003"/>'
        )
        out.append(
            f'<site name="{side}_pad" pos="{_v((0, 0, pad_pos[2]))}" xyaxes="{pad_axes}" size="0.001"/>'
        )
        out.append("</body>")
    out.extend("</body>" for _ in ARM_JOINTS)
    return "\n".join(out)


def build_mjcf(
    objects_xml: str,
    size: RenderSize | None = None,
    timestep: float = 1.0 / 600.0,
    equality_xml: str = "",
) -> str:
    """The scene: table, arm, cameras, `objects_xml` (worldbody elements of one task) and
    `equality_xml` (its equality constraints)."""
    size = RenderSize() if size is None else size
    return f"""
<mujoco model="imeta_y1_twin">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <global offwidth="{max(size.width, 640)}" offheight="{max(size.height, 480)}"/>
    <quality shadowsize="0"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.5 0.45" rgb2="0.5 0.45 0.4" width="64" height="64"/>
    <material name="table" texture="grid" texrepeat="8 8"/>
    <material name="arm" rgba="0.85 0.85 0.88 1"/>
    <material name="grip" rgba="0.2 0.2 0.22 1"/>
    <material name="pad" rgba="0.9 0.8 0.2 1"/>
  </asset>
  <default>
    <geom solimp="0.95 0.99 0.001" solref="0.004 1"/>
  </default>
  <worldbody>
    <light pos="0.3 -0.3 1.2" dir="-0.2 0.2 -1" diffuse="0.8 0.8 0.8"/>
    <light pos="0.3 0.5 1.0" dir="0 -0.4 -1" diffuse="0.4 0.4 0.4"/>
    <geom name="table" type="plane" size="1 1 0.02" material="table"/>
    <camera name="cam_high" pos="0.85 0 0.55" xyaxes="{_lookat((0.85, 0, 0.55), (0.36, 0, 0.03))}" fovy="45"/>
    <camera name="cam_left_wrist" pos="0.40 0.45 0.30" xyaxes="{_lookat((0.40, 0.45, 0.30), (0.36, 0, 0.03))}" fovy="45"/>
    <body name="base_link" pos="0 0 {BASE_HEIGHT}">
      <geom type="cylinder" size="0.05 {BASE_HEIGHT / 2}" pos="0 0 {-BASE_HEIGHT / 2}" material="arm" contype="0" conaffinity="0"/>
      {_arm_xml()}
    </body>
    {objects_xml}
  </worldbody>
  <equality>
    {equality_xml}
  </equality>
  <actuator>
    {"".join(f'<position name="{n}" joint="{n}" kp="{400 * e / 30:.6g}" kv="{8 * e / 30:.6g}" forcerange="{-e} {e}" ctrlrange="{lim[0]} {lim[1]}"/>' for (n, _, _, _, lim, _), e in zip(ARM_JOINTS, JOINT_EFFORT, strict=True))}
    <position name="left_finger" joint="left_finger" kp="{FINGER_KP}" kv="20" forcerange="{-FINGER_FORCE_LIMIT} {FINGER_FORCE_LIMIT}" ctrlrange="0 {GRIPPER_STROKE_M / 2}"/>
    <position name="right_finger" joint="right_finger" kp="{FINGER_KP}" kv="20" forcerange="{-FINGER_FORCE_LIMIT} {FINGER_FORCE_LIMIT}" ctrlrange="0 {GRIPPER_STROKE_M / 2}"/>
  </actuator>
</mujoco>
"""


def expert_schedule_step(spec: str) -> int:
    """K of "every:K" (0 for "final"), refusing anything else by name."""
    if spec == "final":
        return 0
    kind, _, k = spec.partition(":")
    if kind != "every" or not k.isdigit() or int(k) < 1:
        raise ValueError(f"goal_schedule must be 'final' or 'every:K' with K >= 1, got {spec!r}")
    return int(k)
