"""Kinematics of the Imeta-Y1 arm: forward kinematics, the tool point's Jacobian and a batched
damped-least-squares IK, over the vendor URDF's description only (no simulator world).

The description (joint origins, rpy, axes, limits, the base height and the tool point between the
finger pads) is the one the MuJoCo twin is built from (`sim/model.py`), so the twin, the real arm
(`robots/imeta_y1`) and the planner's tool-space action space (`planning/action_space.py`) share
this module. Everything is batched over leading dimensions and runs in float64 torch.

Frames: the world frame of the twin (z up, base `BASE_HEIGHT` above the table). A pose is the tool
point's position p (..., 3) in m and the tool frame's rotation R (..., 3, 3) (columns: the tool's
x, y, z axes in the world; z points from Link6 along the fingers).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from lerobot_feelworld.sim.model import ARM_JOINTS, BASE_HEIGHT, TCP_FROM_LINK6

N_JOINTS = len(ARM_JOINTS)
JOINT_LOW = tuple(float(j[4][0]) for j in ARM_JOINTS)
JOINT_HIGH = tuple(float(j[4][1]) for j in ARM_JOINTS)


def _rpy_matrix(rpy: tuple[float, float, float]) -> Tensor:
    """URDF rpy (fixed axes X, then Y, then Z): R = Rz(y) Ry(p) Rx(r)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return torch.tensor(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ],
        dtype=torch.float64,
    )


# Fixed parts of the chain: per joint, the origin (3,), its rotation (3, 3) and the axis (3,).
_ORIGIN_P = torch.tensor([j[1] for j in ARM_JOINTS], dtype=torch.float64)  # (6, 3)
_ORIGIN_R = torch.stack([_rpy_matrix(j[2]) for j in ARM_JOINTS])  # (6, 3, 3)
_AXES = torch.tensor([j[3] for j in ARM_JOINTS], dtype=torch.float64)  # (6, 3)


# Every Y1 joint turns about its frame's z axis (+z or -z): the rotation is Rz(sign * q).
if not all(abs(a[0]) == 0 and abs(a[1]) == 0 and abs(a[2]) == 1 for a in _AXES.tolist()):
    raise RuntimeError("kinematics: every joint axis must be +-z of its frame (URDF)")
_SIGNS = _AXES[:, 2].tolist()


def _z_rotation(angle: Tensor) -> Tensor:
    """Rotation matrices (..., 3, 3) about z by `angle` (...)."""
    c, s = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], -1).view(*angle.shape, 3, 3)


def _chain(q: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Joint frames of the chain at q (..., 6): joint positions (..., 6, 3), their world axes
    (..., 6, 3), and the tool point's position (..., 3) and rotation (..., 3, 3)."""
    q = q.to(torch.float64)
    dev = q.device
    p = torch.zeros(*q.shape[:-1], 3, dtype=q.dtype, device=dev)
    p[..., 2] = BASE_HEIGHT
    rot = torch.eye(3, dtype=q.dtype, device=dev).expand(*q.shape[:-1], 3, 3)
    positions, axes = [], []
    for i in range(N_JOINTS):
        p = p + (rot @ _ORIGIN_P[i].to(dev))
        rot = rot @ _ORIGIN_R[i].to(dev)
        positions.append(p)
        axes.append(rot @ _AXES[i].to(dev))
        rot = rot @ _z_rotation(_SIGNS[i] * q[..., i])
    tcp = p + rot[..., :, 2] * TCP_FROM_LINK6
    return torch.stack(positions, -2), torch.stack(axes, -2), tcp, rot


def forward(q: Tensor) -> tuple[Tensor, Tensor]:
    """The tool point's pose at joint angles q (..., 6) rad: position (..., 3) m, rotation (..., 3, 3)."""
    _, _, tcp, rot = _chain(q)
    return tcp, rot


def jacobian(q: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The tool point's geometric Jacobian (..., 6, 6) (rows: linear velocity, then angular; columns:
    joints) at q (..., 6), with the pose it was taken at (position, rotation)."""
    positions, axes, tcp, rot = _chain(q)
    lin = torch.linalg.cross(axes, tcp.unsqueeze(-2) - positions, dim=-1)  # (..., 6, 3)
    return torch.cat([lin, axes], dim=-1).transpose(-1, -2), tcp, rot


def orientation_error(rot: Tensor, target: Tensor) -> Tensor:
    """Rotation error (..., 3) that turns `rot` toward `target` (both (..., 3, 3)), small-angle form
    0.5 sum_i r_i x t_i over the columns (zero when they agree)."""
    return 0.5 * torch.linalg.cross(rot, target, dim=-2).sum(-1)


def ik(
    pos: Tensor,
    rot: Tensor,
    q0: Tensor,
    *,
    iters: int = 60,
    damping: float = 1e-4,
    max_joint_step: float = 0.3,
    low: Tensor | tuple[float, ...] = JOINT_LOW,
    high: Tensor | tuple[float, ...] = JOINT_HIGH,
    tol_pos: float = 1e-5,
    tol_rot: float = 1e-4,
) -> Tensor:
    """Joint angles (..., 6) putting the tool point at `pos` (..., 3) with rotation `rot` (..., 3, 3),
    by damped least squares from `q0` (..., 6): dq = J^T (J J^T + damping I)^-1 e, each iteration's
    step clipped to `max_joint_step` rad per joint and the result to the joint limits. Stops when
    every problem is within `tol_pos` m and `tol_rot` rad (or after `iters`)."""
    q = q0.to(torch.float64).clone()
    pos, rot = pos.to(q), rot.to(q)
    low_t = torch.as_tensor(low, dtype=q.dtype, device=q.device)
    high_t = torch.as_tensor(high, dtype=q.dtype, device=q.device)
    eye = damping * torch.eye(6, dtype=q.dtype, device=q.device)
    for _ in range(iters):
        jac, p, r = jacobian(q)
        e_pos, e_rot = pos - p, orientation_error(r, rot)
        if bool((e_pos.norm(dim=-1) < tol_pos).all() and (e_rot.norm(dim=-1) < tol_rot).all()):
            break
        err = torch.cat([e_pos, e_rot], -1).unsqueeze(-1)  # (..., 6, 1)
        dq = (jac.transpose(-1, -2) @ torch.linalg.solve(jac @ jac.transpose(-1, -2) + eye, err)).squeeze(-1)
        q = torch.minimum(torch.maximum(q + dq.clamp(-max_joint_step, max_joint_step), low_t), high_t)
    return q


def linear_ik(pos: Tensor, rot: Tensor, q0: Tensor, damping: float = 1e-4) -> Tensor:
    """One damped-least-squares step from `q0` (B, 6) toward poses pos (B, ..., 3) / rot
    (B, ..., 3, 3), all with the Jacobian at q0: the starting guess for `ik` on many nearby
    targets at once (a plan's steps), (B, ..., 6)."""
    jac, p0, r0 = jacobian(q0)  # (B, 6, 6)
    eye = damping * torch.eye(6, dtype=jac.dtype, device=jac.device)
    pinv = jac.transpose(-1, -2) @ torch.linalg.inv(jac @ jac.transpose(-1, -2) + eye)  # (B, 6, 6)
    extra = pos.dim() - 2
    view = (pos.shape[0], *([1] * extra))
    err = torch.cat(
        [pos - p0.view(*view, 3), orientation_error(r0.view(*view, 3, 3).expand_as(rot), rot)], -1
    )
    return q0.view(*view, 6) + (pinv.view(*view, 6, 6) @ err.unsqueeze(-1)).squeeze(-1)


def yaw_rotation(yaw: Tensor) -> Tensor:
    """Rotations (..., 3, 3) about the world z axis by `yaw` (...) rad."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    zero, one = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], -1).view(*yaw.shape, 3, 3)
