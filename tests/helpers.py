"""Shared builders for the tests: tiny random-initialised configs and batches, and the tiny command
lines (twin demos -> dataset, `lerobot-train` of a `tiny` policy) the end-to-end tests run.

The `tiny` preset uses random-initialised encoders: these tests check the code, not features.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
CAMERAS = ("cam_high", "cam_left_wrist")
SENSORS = ("left_finger", "right_finger")
N_POINTS = 32
IMAGE_HW = (24, 32)
# The data contract's non-image keys of one observation, as the robot and the recorder give them.
CONTRACT_KEYS = (F.STATE_KEY, *(F.tactile_key(s) for s in SENSORS), F.CONTACT_KEY, F.SLIP_KEY)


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
        # The helpers' synthetic statistics are not the robot's units: plans here are unbounded
        # unless a test sets the bound (the defaults, from the data or the Imeta-Y1's, are tested
        # on their own).
        action_max_delta_source="none",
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


def plan_latents(pol: FeelWorldPolicy, seed: int = 0, batch: int = 2, plan_seed: int = 1, **changes):
    """CEM from a training batch's context toward its last frame, through
    `latent_planner.plan` with the policy's settings and `changes`: planner settings (e.g.
    cem_samples=8) or kernel choices (e.g. fast_paths=False), the latter on a copy of the
    policy's world model."""
    import copy
    from dataclasses import fields, replace

    from lerobot_feelworld.planning import latent_planner
    from lerobot_feelworld.world import Goal
    from lerobot_feelworld.world_model.kernels import Kernels

    kernel_names = {f.name for f in fields(Kernels) if f.init}
    kernel_changes = {k: v for k, v in changes.items() if k in kernel_names}
    data = training_batch(pol.config, batch=batch, seed=seed)
    with torch.no_grad():
        frames = pol.world.encode(data)
    c = pol.config.n_context
    goal = Goal(frames.visual[0, -1], None if frames.tactile is None else frames.tactile[0, -1])
    settings = replace(pol.planner_settings(), **{k: v for k, v in changes.items() if k not in kernel_names})
    world = pol.world
    if kernel_changes:
        world = copy.copy(world)
        world.kernels = replace(world.kernels, **kernel_changes)
    return latent_planner.plan(
        world,
        frames.slice(slice(0, c)),
        data[F.ACTION_KEY][:, : c - 1],
        goal,
        settings,
        generator=torch.Generator().manual_seed(plan_seed),
    )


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


def this_checkout_first() -> dict[str, str]:
    """`env_extra` that makes a subprocess import this checkout's packages before installed ones."""
    return {"PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


def twin_dataset(work: Path, task: str, repo_id: str, steps: int, timeout: int = 900) -> Path:
    """Two successful twin demos of `steps` control steps (`feelworld-sim-demos`, 48 x 48 images,
    8 x 8 taxels) converted with `feelworld-convert` (h264) into `work / "ds"`; logs in `work`."""
    raw, root = work / "raw", work / "ds"
    demos = ["--task", task, "--episodes", "2", "--out", str(raw), "--steps", str(steps), "--failure-share", "0",
             "--height", "48", "--width", "48", "--taxels", "8x8", "--no-progress"]  # fmt: skip
    convert = [
        "--raw-dir",
        str(raw),
        "--repo-id",
        repo_id,
        "--root",
        str(root),
        "--vcodec",
        "h264",
        "--no-progress",
    ]
    env = this_checkout_first()
    run_logged([sys.executable, "-m", "dataset_tools.sim_demos", *demos], work / "demos.log", env, timeout)
    run_logged([sys.executable, "-m", "dataset_tools.convert", *convert], work / "convert.log", env, timeout)
    return root


def tiny_train_flags(
    repo_id: str, root, out, steps: int = 2, save_freq: int = 2, n_context: int = 3
) -> list[str]:
    """Flags of the stock `lerobot-train` for a `tiny` feelworld policy on CPU: batch 2, no
    workers, no W&B, a log line every step."""
    return [
        "--policy.type=feelworld",
        "--policy.preset=tiny",
        f"--policy.n_context={n_context}",
        "--policy.rollout_steps=2",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        f"--dataset.repo_id={repo_id}",
        f"--dataset.root={root}",
        f"--output_dir={out}",
        f"--steps={steps}",
        f"--save_freq={save_freq}",
        "--batch_size=2",
        "--num_workers=0",
        "--wandb.enable=false",
        "--log_freq=1",
    ]


def adaln_policy(seed: int = 0, scale: float = 0.2, **overrides) -> FeelWorldPolicy:
    """A tiny policy with `action_conditioning="adaln"` whose zero-initialised modulation weights
    are drawn at random (std `scale`): an untrained AdaLN-zero block is the identity, so the
    paths that must agree under AdaLN (fast and plain, cached and not) are compared on blocks
    that do compute something."""
    pol = tiny_policy(seed, action_conditioning="adaln", **overrides)
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for block in pol.model.dynamics.blocks:
            for p in block.modulation.parameters():
                p.copy_(torch.randn(p.shape, generator=g) * scale)
    return pol
