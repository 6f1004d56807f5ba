"""The data's per-control-step change: how far one step of the demonstrations moves the tool and
the gripper, the unit in which the tool-space planner samples (`planning.action_space.ToolSpace`).

Computed from the action sequences of a dataset's episodes (absolute Imeta-Y1 commands: 6 joints
in rad, the gripper opening in mm), through the arm's forward kinematics: |delta tool point| (m),
|delta yaw| of the tool's x axis about the world z (rad), |delta gripper| (mm), each as the
`QUANTILE` of the steps in which it changes at all (a demonstration holds still for many steps:
the quantile over every step would be 0 for the gripper). Fallbacks (`planning.action_space.
ToolStepScale`'s defaults) where the data never changes a quantity (the expert never yaws within
an episode).
"""

from __future__ import annotations

import logging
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


def dataset_tool_step_scale(root: str | Path) -> ToolStepScale | None:
    """`tool_step_scale` of the dataset at `root`; None (logged) when its actions are not the
    Imeta-Y1's 7 values or it cannot be read."""
    try:
        episodes = dataset_episode_actions(root)
    except (FileNotFoundError, KeyError, ValueError, OSError) as err:
        logger.warning("no per-step statistics from the dataset at %s: %s", root, err)
        return None
    if not episodes or episodes[0].shape[1] != kinematics.N_JOINTS + 1:
        logger.info("no tool step statistics: the dataset's action is not the Imeta-Y1's 7 values")
        return None
    scale = tool_step_scale(episodes)
    logger.info(
        "per-step change of the dataset's actions (%d episodes, %.0fth percentile of moving steps): tool "
        "%.1f mm, yaw %.3f rad, gripper %.2f mm",
        len(episodes), 100 * QUANTILE, 1000 * scale.position_m, scale.yaw_rad, scale.gripper_mm,
    )  # fmt: skip
    return scale
