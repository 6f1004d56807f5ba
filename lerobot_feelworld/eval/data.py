"""Reading whole episodes of a FeelWorld LeRobot dataset for evaluation and decoder training."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from lerobot_feelworld import features as F

logger = logging.getLogger(__name__)


def open_dataset(repo_id: str | None, root: str | Path | None, episodes: list[int] | None = None):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_feelworld.video import quiet_torchcodec_fallback, video_backend

    quiet_torchcodec_fallback()
    repo_id = repo_id or Path(root).name
    return LeRobotDataset(repo_id, root=root, episodes=episodes, video_backend=video_backend())


def episode_lengths(ds) -> dict[int, int]:
    eps = ds.meta.episodes
    return {int(i): int(n) for i, n in zip(eps["episode_index"], eps["length"], strict=True)}


def split_episodes(all_episodes: list[int], val_fraction: float) -> tuple[list[int], list[int]]:
    """The last `val_fraction` of the episodes (at least one, when there are two) are held out."""
    eps = sorted(all_episodes)
    n_val = max(1, round(len(eps) * val_fraction)) if len(eps) > 1 else 0
    return eps[: len(eps) - n_val], eps[len(eps) - n_val :]


def columns(ds, keys: list[str]) -> dict[str, dict[int, Tensor]]:
    """Non-video columns of the loaded episodes, per key and episode: (T, ...) tensors; point
    clouds as (T, N, 3) in either storage form (`points_view`).

    Reads the parquet data only (no video decoding)."""
    hf = ds.hf_dataset.with_format("torch")
    ep = torch.as_tensor(hf["episode_index"][:]).long()
    out: dict[str, dict[int, Tensor]] = {}
    for key in keys:
        col = hf[key][:]
        col = torch.stack(list(col)) if isinstance(col, list) else torch.as_tensor(col)
        col = points_view(ds, key, col)
        out[key] = {int(e): col[ep == e] for e in torch.unique(ep).tolist()}
    return out


def points_view(ds, key: str, col: Tensor) -> Tensor:
    """A tactile column (T, 3N) of the flat storage (the converter's default) as (T, N, 3); other
    columns, and clouds already (T, N, 3), unchanged."""
    if not F.is_tactile_key(key):
        return col
    return F.as_points(col, F.tactile_points_of(ds.meta.features[key]))


def episode_tensors(ds, keys: list[str], progress: bool = False) -> dict[str, Tensor]:
    """Every frame of a dataset opened on one episode, stacked: key -> (T, ...).

    Contact / slip labels come back as (T,) whatever shape LeRobot gives them."""
    from tqdm import tqdm

    items = [ds[i] for i in tqdm(range(len(ds)), desc="read frames", leave=False, disable=not progress)]
    out = {}
    for key in keys:
        if key not in items[0]:
            continue
        out[key] = points_view(ds, key, torch.stack([torch.as_tensor(it[key]) for it in items]))
        if key in F.LABEL_KEYS:
            out[key] = out[key].reshape(len(items))
    return out


def check_finite(name: str, x: Tensor | np.ndarray, where: str) -> None:
    t = torch.as_tensor(x)
    if not torch.isfinite(t).all():
        raise ValueError(f"{where}: '{name}' holds {int((~torch.isfinite(t)).sum())} NaN / inf values")
