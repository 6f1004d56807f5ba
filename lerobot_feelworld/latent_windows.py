"""Training windows of a latent cache, held in memory (`--policy.in_memory_latents=true`).

Through `lerobot-train`, a latent cache (`feelworld-cache-latents`) is read by `LeRobotDataset`,
which queries the parquet table once per delta-timestamp key and item: most of a CPU step went
to loading, not to the model. With `in_memory_latents` the policy asks LeRobot for single frames
(no delta indices), loads the cache's columns once into tensors at construction, and builds each
sample's window itself from the batch's `index`, exactly as LeRobot would: frame `index + delta`
for each of the policy's deltas, clamped to the episode, `<key>_is_pad` where it falls outside;
state and action normalised as the pre-processor normalises them (mean / std, `eps`).

    windows = LatentWindows.load(root, keys, obs_deltas, action_deltas, stats)
    batch = windows.gather(batch["index"])   # {key: (B, W, ...), key + "_is_pad": (B, W)}
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from lerobot_feelworld import features as F

logger = logging.getLogger(__name__)

NORMALISED = (F.STATE_KEY, F.ACTION_KEY)


class LatentWindows:
    """Every frame of the listed columns of a dataset, as tensors, with each frame's episode bounds."""

    def __init__(
        self,
        columns: dict[str, Tensor],
        start: Tensor,
        end: Tensor,
        obs_deltas: Sequence[int],
        action_deltas: Sequence[int],
    ):
        self.columns, self.start, self.end = columns, start, end
        self.obs_deltas = torch.as_tensor(list(obs_deltas), dtype=torch.long)
        self.action_deltas = torch.as_tensor(list(action_deltas), dtype=torch.long)

    @classmethod
    def load(
        cls,
        root: str | Path,
        keys: Sequence[str],
        obs_deltas: Sequence[int],
        action_deltas: Sequence[int],
        stats: Mapping | None,
        eps: float = 1e-8,
    ) -> LatentWindows:
        """The columns `keys` of the dataset at `root` (its `data/` parquet files); state and action
        normalised with `stats` (mean, std). The table's `index` must run 0..N-1 (a whole dataset)."""
        from lerobot.datasets.io_utils import load_nested_dataset

        root = Path(root)
        table = load_nested_dataset(root / "data").with_format("numpy")
        index = np.asarray(table["index"], np.int64)
        order = np.argsort(index, kind="stable")
        if not np.array_equal(index[order], np.arange(len(index))):
            raise ValueError(
                f"{root / 'data'}: column 'index': expected the frames 0..{len(index) - 1} of a whole dataset, "
                f"found {len(index)} frames with indices {index.min()}..{index.max()}"
            )
        episode = np.asarray(table["episode_index"], np.int64)[order]
        change = np.flatnonzero(np.diff(episode)) + 1
        bounds = np.concatenate([[0], change, [len(episode)]])
        start = np.repeat(bounds[:-1], np.diff(bounds))
        end = np.repeat(bounds[1:], np.diff(bounds))
        columns = {}
        for key in keys:
            if key not in table.column_names:
                raise KeyError(
                    f"{root}: the dataset has no column '{key}' (has {sorted(table.column_names)})"
                )
            value = torch.from_numpy(np.ascontiguousarray(np.stack(table[key])[order], dtype=np.float32))
            if key in NORMALISED:
                if stats is None or key not in stats:
                    raise KeyError(f"in_memory_latents: no statistics for '{key}' to normalise it with")
                mean = torch.as_tensor(np.asarray(stats[key]["mean"]), dtype=torch.float32)
                std = torch.as_tensor(np.asarray(stats[key]["std"]), dtype=torch.float32)
                value = (value - mean) / (std + eps)
            columns[key] = value
        size = sum(v.numel() * v.element_size() for v in columns.values())
        logger.info(
            "Latent cache %s in memory: %d frames, %d columns, %.1f MiB",
            root,
            len(index),
            len(keys),
            size / 2**20,
        )
        return cls(columns, torch.from_numpy(start), torch.from_numpy(end), obs_deltas, action_deltas)

    def __len__(self) -> int:
        return len(self.start)

    def _window(self, index: Tensor, deltas: Tensor) -> tuple[Tensor, Tensor]:
        frames = index[:, None] + deltas[None, :]
        lo, hi = self.start[index][:, None], self.end[index][:, None]
        pad = (frames < lo) | (frames >= hi)
        return torch.minimum(torch.maximum(frames, lo), hi - 1), pad

    def gather(self, index: Tensor) -> dict[str, Tensor]:
        """The windows of the frames `index` (B,): every column over the observation deltas (the
        action over the action deltas), (B, W, ...), and `<key>_is_pad` (B, W)."""
        index = torch.as_tensor(index).reshape(-1).long().cpu()
        if index.numel() and (int(index.min()) < 0 or int(index.max()) >= len(self)):
            raise IndexError(f"frame index out of the cache's 0..{len(self) - 1}: {index.tolist()[:8]}")
        obs, obs_pad = self._window(index, self.obs_deltas)
        act, act_pad = self._window(index, self.action_deltas)
        out = {}
        for key, column in self.columns.items():
            rows, pad = (act, act_pad) if key == F.ACTION_KEY else (obs, obs_pad)
            out[key] = column[rows]
            out[key + F.PAD_SUFFIX] = pad
        return out
