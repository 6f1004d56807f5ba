"""Planning goals from a dataset frame or from files."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from lerobot_feelworld import features as F

logger = logging.getLogger(__name__)


def goal_from_dataset(
    *, repo_id: str | None, root: str | Path | None, episode: int, frame: int, keys: list[str]
) -> dict[str, Tensor]:
    """Observation `keys` of frame `frame` (negative counts from the end, -1 = last frame) of
    episode `episode` of a LeRobot dataset (local `root`, or `repo_id` from the Hub cache)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id or Path(root).name, root=root, episodes=[episode])
    n = ds.num_frames
    if not -n <= frame < n:
        raise IndexError(f"goal frame {frame} is outside episode {episode} of {root or repo_id} ({n} frames)")
    item = ds[frame % n]
    missing = [k for k in keys if k not in item]
    if missing:
        raise KeyError(f"goal dataset {root or repo_id} has no {missing} (has {sorted(item)})")
    logger.info("Planning goal: episode %d frame %d of %s", episode, frame % n, root or repo_id)
    return {k: item[k] for k in keys}


def goal_from_files(images: dict[str, str | Path], tactile: dict[str, str | Path]) -> dict[str, Tensor]:
    """Goal observation from image files (camera -> path) and point clouds (sensor -> .npy of
    shape (N, 3) in mm)."""
    from PIL import Image

    obs: dict[str, Tensor] = {}
    for cam, path in images.items():
        arr = np.asarray(Image.open(path).convert("RGB"), dtype=np.float32) / 255.0
        obs[F.image_key(cam)] = torch.from_numpy(arr).permute(2, 0, 1).contiguous()
    for sensor, path in tactile.items():
        pts = np.load(path)
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.isfinite(pts).all():
            raise ValueError(f"{path}: expected a finite (N, 3) point cloud, found shape {pts.shape}")
        obs[F.tactile_key(sensor)] = torch.from_numpy(pts.astype(np.float32))
    return obs
