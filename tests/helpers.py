"""Shared builders for the policy tests: tiny random-initialised configs and batches.

The `tiny` preset uses random-initialised encoders: these tests check the code, not features.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

CAMERAS = ("cam_high", "cam_left_wrist")
SENSORS = ("left_finger", "right_finger")
N_POINTS = 32
IMAGE_HW = (24, 32)


def tiny_config(**overrides) -> FeelWorldConfig:
    inputs, outputs = F.policy_features({c: IMAGE_HW for c in CAMERAS}, {s: N_POINTS for s in SENSORS})
    kwargs = dict(
        preset="tiny",
        device="cpu",
        n_context=3,
        rollout_steps=2,
        cem_samples=16,
        cem_elites=4,
        cem_iterations=2,
        cem_horizon=3,
        input_features=inputs,
        output_features=outputs,
    )
    kwargs.update(overrides)
    return FeelWorldConfig(**kwargs)


def tiny_policy(seed: int = 0, stats: dict | None = None, **overrides) -> FeelWorldPolicy:
    """A tiny random-initialised policy in eval mode (seeded), optionally with dataset stats."""
    torch.manual_seed(seed)
    return FeelWorldPolicy(tiny_config(**overrides), dataset_stats=stats).eval()


def training_batch(cfg: FeelWorldConfig, batch: int = 2, seed: int = 0, contact: float | None = None) -> dict:
    g = torch.Generator().manual_seed(seed)
    w = cfg.window
    out = {F.image_key(c): torch.rand(batch, w, 3, *IMAGE_HW, generator=g) for c in CAMERAS}
    out[F.STATE_KEY] = torch.randn(batch, w, 7, generator=g)
    out[F.ACTION_KEY] = torch.randn(batch, w - 1, 7, generator=g)
    for s in SENSORS:
        out[F.tactile_key(s)] = torch.randn(batch, w, N_POINTS, 3, generator=g) * 5
    if contact is None:
        out[F.CONTACT_KEY] = (torch.rand(batch, w, 1, generator=g) > 0.5).float()
    else:
        out[F.CONTACT_KEY] = torch.full((batch, w, 1), contact)
    out[F.SLIP_KEY] = (torch.rand(batch, w, 1, generator=g) > 0.7).float()
    out[F.STATE_KEY + F.PAD_SUFFIX] = torch.zeros(batch, w, dtype=torch.bool)
    return out


def observation(batch_item: dict, t: int) -> dict:
    """Frame t of a training batch as a single observation (B, ...)."""
    return {
        k: v[:, t]
        for k, v in batch_item.items()
        if k.startswith(F.OBS_PREFIX) and not k.endswith(F.PAD_SUFFIX)
    }


def run_logged(args: list[str], log: Path, env_extra: dict | None = None, timeout: int = 600) -> str:
    """Run a command line offline in `log`'s folder, its output into `log`; assert it succeeds
    (the message carries the log's tail) and return the log."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", **(env_extra or {})}
    with open(log, "w") as f:
        proc = subprocess.run(
            args, stdout=f, stderr=subprocess.STDOUT, env=env, timeout=timeout, cwd=log.parent
        )
    text = log.read_text()
    assert proc.returncode == 0, text[-4000:]
    return text
