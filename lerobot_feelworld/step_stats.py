"""The data's per-control-step change: how far one step of the demonstrations moves the tool and
the gripper, the unit in which the tool-space planner samples (`planning.action_space.ToolSpace`).

Computed from the action sequences of a dataset's episodes (absolute Imeta-Y1 commands: 6 joints
in rad, the gripper opening in mm), through the arm's forward kinematics: |delta tool point| (m),
|delta yaw| of the tool's x axis about the world z (rad), |delta gripper| (mm), each as the
`QUANTILE` of the steps in which it changes at all (a demonstration holds still for many steps:
the quantile over every step would be 0 for the gripper). Fallbacks (`planning.action_space.
ToolStepScale`'s defaults) where the data never changes a quantity (the expert never yaws within
an episode).

The same file gives the default per-step bound of the commands (`action_step_bound`): a high
quantile of |a_{t+1} - a_t| per action dimension over every step of the data, times a margin,
capped at the robot's own bound (`features.IMETA_Y1_MAX_STEP_DELTA`) and floored at a fraction of
it (a joint the data never moves may still move a little under a tool-space plan).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld import kinematics
from lerobot_feelworld.planning.action_space import ToolStepScale

logger = logging.getLogger(__name__)

QUANTILE = 0.9
# A step "changes" a quantity above these (m, rad, mm): below is the recorder's noise.
MOVING = (2e-4, 2e-3, 0.05)


# `action_step_bound`'s defaults: the quantile of |a_{t+1} - a_t| over every step, its margin, and
# its floor as a fraction of the robot's bound.
BOUND_QUANTILE = 0.99
BOUND_MARGIN = 2.0
BOUND_FLOOR = 0.1


def action_step_bound(
    episodes: list[np.ndarray], quantile: float = BOUND_QUANTILE, margin: float = BOUND_MARGIN
) -> np.ndarray:
    """The per-step bound (A,) of the commands in `episodes`, each (T, A): `margin` times the
    `quantile` of |a_{t+1} - a_t| over every step, per dimension, within [BOUND_FLOOR x the
    robot's bound, the robot's bound] for an Imeta-Y1 layout (one arm or two)."""
    steps = [np.abs(np.diff(np.asarray(a, dtype=np.float64), axis=0)) for a in episodes if len(a) > 1]
    if not steps:
        raise ValueError("a per-step bound needs at least one episode of two or more frames")
    width = {s.shape[1] for s in steps}
    if len(width) != 1:
        raise ValueError(f"every episode's actions need the same width, got widths {sorted(width)}")
    bound = margin * np.quantile(np.concatenate(steps), quantile, axis=0)
    robot = F.robot_step_bound(bound.shape[0])
    if robot is not None:
        robot = np.asarray(robot)
        bound = np.clip(bound, BOUND_FLOOR * robot, robot)
    return bound


def _yaw(rot: np.ndarray) -> np.ndarray:
    return np.arctan2(rot[..., 1, 0], rot[..., 0, 0])


def tool_step_scale(episodes: list[np.ndarray], quantile: float = QUANTILE) -> ToolStepScale:
    """The per-step scale of the tool and the gripper over `episodes`, each (T, 7) actions."""
    default = ToolStepScale()
    dp, dyaw, dg = [], [], []
    for actions in episodes:
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != kinematics.N_JOINTS + 1:
            raise ValueError(
                f"tool step statistics need (T, 7) Imeta-Y1 actions per episode, got shape {a.shape}"
            )
        if len(a) < 2:
            continue
        p, r = (x.numpy() for x in kinematics.forward(torch.from_numpy(a[:, : kinematics.N_JOINTS])))
        dp.append(np.linalg.norm(np.diff(p, axis=0), axis=-1))
        dyaw.append(np.abs(np.angle(np.exp(1j * np.diff(_yaw(r))))))
        dg.append(np.abs(np.diff(a[:, -1])))

    def q(values: list[np.ndarray], floor: float, fallback: float) -> float:
        v = np.concatenate(values) if values else np.zeros(0)
        v = v[v > floor]
        return float(np.quantile(v, quantile)) if len(v) else fallback

    return ToolStepScale(
        position_m=q(dp, MOVING[0], default.position_m),
        yaw_rad=q(dyaw, MOVING[1], default.yaw_rad),
        gripper_mm=q(dg, MOVING[2], default.gripper_mm),
    )


def dataset_episode_actions(root: str | Path) -> list[np.ndarray]:
    """The action sequences (T, A) of every episode of the LeRobot dataset at `root` (its parquet
    files under `data/`), in frame order."""
    import pyarrow.parquet as pq

    files = sorted(Path(root).glob("data/*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"no parquet files under {Path(root) / 'data'} (a LeRobot v3.0 dataset?)")
    episodes: dict[int, list[tuple[int, np.ndarray]]] = {}
    for path in files:
        table = pq.read_table(path, columns=[F.ACTION_KEY, "episode_index", "frame_index"])
        actions = np.asarray(table.column(F.ACTION_KEY).to_pylist(), dtype=np.float64)
        for e, f, a in zip(
            table.column("episode_index").to_pylist(),
            table.column("frame_index").to_pylist(),
            actions,
            strict=True,
        ):
            episodes.setdefault(int(e), []).append((int(f), a))
    return [
        np.stack([a for _, a in sorted(rows, key=lambda r: r[0])]) for _, rows in sorted(episodes.items())
    ]


@dataclass(frozen=True)
class StepStatistics:
    """What a policy stores of its training dataset's per-step change: the tool space's unit
    (None where the action is not the Imeta-Y1's 7 values) and the commands' per-step bound (A,)
    (None where it is not an Imeta-Y1 layout)."""

    tool_scale: ToolStepScale | None
    bound: np.ndarray | None


def dataset_step_statistics(root: str | Path) -> StepStatistics | None:
    """`tool_step_scale` and `action_step_bound` of the dataset at `root`, read once and logged;
    None (logged) when it cannot be read."""
    try:
        episodes = dataset_episode_actions(root)
    except (FileNotFoundError, KeyError, ValueError, OSError) as err:
        logger.warning("no per-step statistics from the dataset at %s: %s", root, err)
        return None
    width = episodes[0].shape[1] if episodes else 0
    scale = tool_step_scale(episodes) if width == kinematics.N_JOINTS + 1 else None
    bound = action_step_bound(episodes) if width and F.robot_step_bound(width) is not None else None
    if scale is None:
        logger.info("no tool step statistics: the dataset's action is not the Imeta-Y1's 7 values")
    else:
        logger.info(
            "per-step change of the dataset's actions (%d episodes, %.0fth percentile of moving steps): tool "
            "%.1f mm, yaw %.3f rad, gripper %.2f mm",
            len(episodes), 100 * QUANTILE, 1000 * scale.position_m, scale.yaw_rad, scale.gripper_mm,
        )  # fmt: skip
    if bound is not None:
        logger.info(
            "per-step bound of the commands from the dataset (%.1f x the %.0fth percentile of |a[t+1] - a[t]|, "
            "within %.0f-100%% of the robot's): %s",
            BOUND_MARGIN, 100 * BOUND_QUANTILE, 100 * BOUND_FLOOR, np.round(bound, 4).tolist(),
        )  # fmt: skip
    return StepStatistics(scale, bound)
