"""The spaces the CEM searches in, each turning its samples into the robot's commands.

The CEM (`cem.cem`) samples variables z (B, N, H, D) of a space, asks the space to bound them
(`clip`) and to turn them into commands (`to_command`: normalised actions (B, N, H, A), what the
world model is trained on and what the robot executes), costs the commands and refits its
Gaussian on z. It holds no branch on the space.

- `JointSpace`: z are the normalised absolute joint / gripper targets themselves (Algorithm 1 of
  the paper), bounded to [low, high] and to a per-step change from the last command.
- `ToolSpace`: z are, per planned step, a tool-point displacement (x, y, z), optionally a yaw
  change, and a gripper change, in units of the data's per-step change (`scale`), as the field's
  planners sample bounded end-effector deltas (V-JEPA 2-AC, jepa-wms). Each sequence is
  integrated from the last command's tool pose (orientation held, only yaw changes) and turned
  into absolute joint targets by the damped-least-squares IK of `lerobot_feelworld.kinematics`,
  step by step, each step from the joints of the step before.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from lerobot_feelworld import kinematics

ACTION_SPACES = ("auto", "tool", "joint")


def clip_sequences(
    cand: Tensor,
    *,
    low: Tensor | None = None,
    high: Tensor | None = None,
    start: Tensor | None = None,
    max_delta: Tensor | None = None,
) -> Tensor:
    """Clip candidate sequences (B, N, H, A) to [low, high] (A,) and, with `max_delta` (A,),
    to a change of at most max_delta per step, starting from `start` (B, A).

    Steps are clipped in order, each against the clipped step before it, so the sequence that
    is evaluated is one the robot can execute. Bounds win over the change limit where the two
    disagree (a start outside the bounds).
    """
    if max_delta is None:
        return cand if low is None and high is None else cand.clamp(min=low, max=high)
    if start is None:
        raise ValueError("a per-step change limit needs the start action (B, A) it counts from")
    prev = start.unsqueeze(1)  # (B, 1, A)
    steps = []
    for k in range(cand.shape[2]):
        step = torch.minimum(torch.maximum(cand[:, :, k], prev - max_delta), prev + max_delta)
        if low is not None or high is not None:
            step = step.clamp(min=low, max=high)
        steps.append(step)
        prev = step
    return torch.stack(steps, dim=2)


@dataclass
class JointSpace:
    """z = normalised absolute actions (A,) per step; bounds and the per-step limit in the same
    units (see `clip_sequences`)."""

    dim: int
    low: Tensor | None = None
    high: Tensor | None = None
    start: Tensor | None = None  # (B, A), the last command
    max_delta: Tensor | None = None  # (A,)

    def clip(self, z: Tensor) -> Tensor:
        return clip_sequences(z, low=self.low, high=self.high, start=self.start, max_delta=self.max_delta)

    def to_command(self, z: Tensor) -> Tensor:
        return z

    def hold(self, batch: int, horizon: int, centre: Tensor) -> Tensor:
        """The plan that holds `centre` (B, A) (normalised), (B, H, A)."""
        return centre.unsqueeze(1).expand(batch, horizon, -1)


@dataclass(frozen=True)
class ToolStepScale:
    """The data's per-control-step change of the tool (`step_stats.StepStats`): one unit of z."""

    position_m: float = 0.012  # |delta tool point| (m)
    yaw_rad: float = 0.05
    gripper_mm: float = 4.0


class ToolSpace:
    """z per step: (dx, dy, dz[, dyaw], dgripper) in units of `scale`; see the module notes.

    `start` (B, 7) is the last command in the dataset's units (6 joints rad, gripper mm);
    `action_mean`, `action_std` (7,) map commands to the normalised units the model and the
    robot's post-processor take. `bound` is the per-step limit in units of `scale`: the
    displacement is clipped to a ball of radius bound x position_m, the yaw and gripper changes
    to +-bound x their scale. Joint targets are clipped to `joint_low` / `joint_high` (rad) and,
    with `joint_max_delta` (6,) rad, to that change per step; the gripper's change per step to
    `gripper_max_delta` (mm) and the opening to [gripper_low, gripper_high] (mm). `ik_iters` DLS iterations
    on every step at once, from a first-order guess (`kinematics.linear_ik`)."""

    def __init__(
        self,
        start: Tensor,
        action_mean: Tensor,
        action_std: Tensor,
        *,
        scale: ToolStepScale = ToolStepScale(),
        bound: float = 1.5,
        yaw: bool = False,
        joint_low: tuple[float, ...] | Tensor = kinematics.JOINT_LOW,
        joint_high: tuple[float, ...] | Tensor = kinematics.JOINT_HIGH,
        joint_max_delta: Tensor | None = None,
        gripper_max_delta: float | None = None,
        gripper_low: float = 0.0,
        gripper_high: float = 80.0,
        ik_iters: int = 2,
    ):
        if start.shape[-1] != kinematics.N_JOINTS + 1:
            raise ValueError(
                f"tool-space planning needs the Imeta-Y1 action (6 joints + gripper, 7 values); got "
                f"{start.shape[-1]} (use planner_action_space=joint)"
            )
        if bound <= 0:
            raise ValueError(f"the tool-space step bound must be > 0, got {bound}")
        self.dtype, self.device = start.dtype, start.device
        self.start = start.to(torch.float64)  # (B, 7), dataset units
        self.action_mean = action_mean.to(torch.float64)
        self.action_std = action_std.to(torch.float64)
        self.scale, self.bound, self.yaw, self.ik_iters = scale, float(bound), yaw, ik_iters
        self.dim = 5 if yaw else 4
        self.p0, self.r0 = kinematics.forward(self.start[:, : kinematics.N_JOINTS])  # (B, 3), (B, 3, 3)
        self.joint_low = torch.as_tensor(joint_low, dtype=torch.float64, device=self.device)
        self.joint_high = torch.as_tensor(joint_high, dtype=torch.float64, device=self.device)
        self.joint_max_delta = None if joint_max_delta is None else joint_max_delta.to(torch.float64)
        self.gripper_low, self.gripper_high = gripper_low, gripper_high
        self.gripper_max_delta = gripper_max_delta

    def clip(self, z: Tensor) -> Tensor:
        """The displacement into its ball, the yaw and gripper changes into +-bound."""
        pos = z[..., :3]
        norm = pos.norm(dim=-1, keepdim=True)
        pos = pos * (self.bound / norm.clamp(min=self.bound))
        rest = z[..., 3:].clamp(-self.bound, self.bound)
        return torch.cat([pos, rest], dim=-1)

    def to_command(self, z: Tensor) -> Tensor:
        """Normalised absolute commands (B, N, H, 7) of the tool-space sequences z (B, N, H, D)."""
        b, n, h, _ = z.shape
        z = z.to(torch.float64)
        target_p = self.p0[:, None, None] + torch.cumsum(z[..., :3] * self.scale.position_m, dim=2)
        rot = self.r0[:, None, None].expand(b, n, h, 3, 3)
        if self.yaw:
            yaw = torch.cumsum(z[..., 3] * self.scale.yaw_rad, dim=2)
            rot = kinematics.yaw_rotation(yaw) @ rot
        d_grip = z[..., -1] * self.scale.gripper_mm
        if self.gripper_max_delta is not None:
            d_grip = d_grip.clamp(-self.gripper_max_delta, self.gripper_max_delta)
        grip = (self.start[:, None, None, -1] + torch.cumsum(d_grip, dim=2)).clamp(
            self.gripper_low, self.gripper_high
        )
        # Every step at once: a first-order guess from the last command's Jacobian, then
        # `ik_iters` damped-least-squares iterations on all N x H targets in one batch.
        q0 = self.start[:, : kinematics.N_JOINTS]
        guess = kinematics.linear_ik(target_p, rot, q0).clamp(self.joint_low, self.joint_high)
        q_all = kinematics.ik(
            target_p, rot, guess, iters=self.ik_iters, low=self.joint_low, high=self.joint_high
        )
        if self.joint_max_delta is not None:  # the per-step bound, step by step from the last command
            q, joints = q0[:, None].expand(b, n, -1), []
            for k in range(h):
                q = torch.minimum(
                    torch.maximum(q_all[:, :, k], q - self.joint_max_delta), q + self.joint_max_delta
                )
                joints.append(q)
            q_all = torch.stack(joints, dim=2)
        command = torch.cat([q_all, grip.unsqueeze(-1)], dim=-1)
        return ((command - self.action_mean) / self.action_std).to(self.dtype)

    def hold(self, batch: int, horizon: int, centre: Tensor | None = None) -> Tensor:
        """The plan that holds the last command: no displacement, no gripper change (B, H, D)."""
        return torch.zeros(batch, horizon, self.dim, dtype=self.dtype, device=self.device)


@dataclass(frozen=True)
class ToolSettings:
    """The tool space's knobs; each field is the policy config's field `tool_<name>`."""

    init_std: float = 0.5
    step_bound: float = 1.5
    sample_yaw: bool = False
    min_std_mm: float = 0.1
    min_std_gripper_mm: float = 0.2
    ik_iters: int = 2

    @classmethod
    def from_config(cls, config) -> ToolSettings:
        return cls(**{f: getattr(config, f"tool_{f}") for f in cls.__dataclass_fields__})


def resolve_kind(kind: str, action_dim: int) -> str:
    """`planner_action_space` with "auto" resolved: tool for the Imeta-Y1's 7-D action."""
    if kind == "auto":
        return "tool" if action_dim == kinematics.N_JOINTS + 1 else "joint"
    if kind not in ACTION_SPACES:
        raise ValueError(f"planner_action_space must be one of {ACTION_SPACES}, got {kind!r}")
    return kind


def build_space(
    kind: str,
    start: Tensor,
    action_mean: Tensor,
    action_std: Tensor,
    *,
    low: Tensor | None,
    high: Tensor | None,
    max_delta: Tensor | None,
    scale: ToolStepScale,
    tool: ToolSettings,
    joint_init_std: float | Tensor,
    joint_min_std: float,
) -> tuple[JointSpace | ToolSpace, float | Tensor, float | Tensor]:
    """The space of `kind` ("tool" / "joint", resolved) planning from the last command `start`
    (B, A), with its sigma_0 and std floor in its own variables. `low`, `high`, `max_delta` (A,)
    and `start` are in normalised units (the planner's); `action_mean` / `action_std` (A,) map
    them to the dataset's."""
    if kind == "joint":
        space = JointSpace(start.shape[-1], low=low, high=high, start=start, max_delta=max_delta)
        return space, joint_init_std, joint_min_std
    mean, std = action_mean.to(start), action_std.to(start)

    def dataset_units(x: Tensor | None) -> Tensor | None:
        return None if x is None else x.to(start) * std + mean

    lo, hi = dataset_units(low), dataset_units(high)
    step = None if max_delta is None else max_delta.to(start) * std
    n = kinematics.N_JOINTS
    space = ToolSpace(
        dataset_units(start), mean, std, scale=scale, bound=tool.step_bound, yaw=tool.sample_yaw,
        joint_low=kinematics.JOINT_LOW if lo is None else torch.maximum(lo[:n], torch.tensor(kinematics.JOINT_LOW).to(lo)),
        joint_high=kinematics.JOINT_HIGH if hi is None else torch.minimum(hi[:n], torch.tensor(kinematics.JOINT_HIGH).to(hi)),
        joint_max_delta=None if step is None else step[:n],
        gripper_max_delta=None if step is None else float(step[n]),
        gripper_low=0.0 if lo is None else float(lo[n].clamp(min=0.0)),
        gripper_high=80.0 if hi is None else float(hi[n].clamp(max=80.0)),
        ik_iters=tool.ik_iters,
    )  # fmt: skip
    floor = [tool.min_std_mm / (1000.0 * scale.position_m)] * 3
    if tool.sample_yaw:
        floor.append(1e-3 / scale.yaw_rad)
    floor.append(tool.min_std_gripper_mm / scale.gripper_mm)
    return space, tool.init_std, torch.tensor(floor, dtype=start.dtype, device=start.device)
