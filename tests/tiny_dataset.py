"""A tiny random LeRobot dataset in the FeelWorld data contract, written with LeRobot's own writer.

Independent of `dataset_tools`, so the policy tests do not depend on the converter.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_feelworld import features as F

from helpers import CAMERAS, IMAGE_HW, N_POINTS, SENSORS


def write_tiny_dataset(
    root: Path, episodes: int = 2, frames: int = 14, seed: int = 0, use_videos: bool = True
) -> Path:
    rng = np.random.default_rng(seed)
    feats = F.build_features(
        {c: IMAGE_HW for c in CAMERAS}, {s: N_POINTS for s in SENSORS}, use_videos=use_videos
    )
    ds = LeRobotDataset.create(
        repo_id="local/tiny_feelworld", fps=6, features=feats, root=root, robot_type="imeta_y1"
    )
    try:
        for _ in range(episodes):
            q = np.cumsum(rng.normal(0, 0.05, size=(frames, 7)), axis=0).astype(np.float32)
            contact = (np.arange(frames) >= frames // 2).astype(np.float32)
            for t in range(frames):
                frame = {
                    "task": "grasp the chip",
                    F.STATE_KEY: q[t],
                    F.ACTION_KEY: q[min(t + 1, frames - 1)],
                    F.CONTACT_KEY: contact[t : t + 1],
                    F.SLIP_KEY: np.array([float(contact[t] and rng.random() < 0.2)], dtype=np.float32),
                }
                for c in CAMERAS:
                    frame[F.image_key(c)] = rng.integers(0, 255, size=(*IMAGE_HW, 3), dtype=np.uint8)
                for s in SENSORS:
                    frame[F.tactile_key(s)] = (
                        rng.normal(0, 1, size=(N_POINTS, 3)) * (1 + 3 * contact[t])
                    ).astype(np.float32)
                ds.add_frame(frame)
            ds.save_episode()
    finally:
        ds.finalize()
    return root
