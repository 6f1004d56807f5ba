"""Goals from files (`--policy.goal_image_dir`): images a user took of the goal and the pads'
clouds, one entry or a numbered schedule. Each must give the same goal latents as `set_goal` on
the same images and clouds, in order, and say which file is missing."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from lerobot_feelworld import features as F

from helpers import CAMERAS, N_POINTS, SENSORS, observation, tiny_policy, training_batch


def _write_entry(folder, obs):
    folder.mkdir(parents=True, exist_ok=True)
    for cam in CAMERAS:
        img = (obs[F.image_key(cam)][0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        Image.fromarray(img).save(folder / f"{cam}.png")
    for s in SENSORS:
        np.save(folder / f"{s}.npy", obs[F.tactile_key(s)][0].numpy())


def _quantised(obs):
    """The observation as the PNG stores it (8-bit colour)."""
    out = dict(obs)
    for cam in CAMERAS:
        out[F.image_key(cam)] = (obs[F.image_key(cam)] * 255).round() / 255
    return out


def test_one_goal_from_files_equals_set_goal(tmp_path):
    pol = tiny_policy(goal_image_dir=str(tmp_path / "goal"))
    batch = training_batch(pol.config, batch=1)
    goal_obs = observation(batch, 4)
    _write_entry(tmp_path / "goal", goal_obs)
    pol.select_action(observation(batch, 0))  # the first plan loads the goal
    ref = tiny_policy()
    ref.set_goal(_quantised(goal_obs))
    assert torch.allclose(pol.goal.get().visual, ref.goal.get().visual, atol=1e-6)
    assert torch.allclose(pol.goal.get().tactile, ref.goal.get().tactile, atol=1e-6)


def test_numbered_folders_are_a_schedule_in_numeric_order(tmp_path):
    batch = training_batch(tiny_policy().config, batch=1)
    frames = {0: 2, 2: 3, 10: 4}  # "10" after "2" (numeric order; as text it would come first)
    for k, t in frames.items():
        _write_entry(tmp_path / "goal" / str(k), observation(batch, t))
    pol = tiny_policy(goal_image_dir=str(tmp_path / "goal"), goal_schedule="every:1", goal_budget=1)
    pol.select_action(observation(batch, 0))
    ref = tiny_policy()
    ref.set_goal_schedule([_quantised(observation(batch, t)) for t in frames.values()])
    assert len(pol.goal) == 3
    for i in range(3):
        assert torch.allclose(pol.goal.get(i).visual, ref.goal.get(i).visual, atol=1e-6), i


def test_missing_files_and_two_goal_sources_are_named(tmp_path):
    batch = training_batch(tiny_policy().config, batch=1)
    _write_entry(tmp_path / "goal", observation(batch, 4))
    (tmp_path / "goal" / f"{SENSORS[1]}.npy").unlink()
    pol = tiny_policy(goal_image_dir=str(tmp_path / "goal"))
    with pytest.raises(FileNotFoundError, match=f"{SENSORS[1]}.npy"):
        pol.select_action(observation(batch, 0))
    (tmp_path / "goal" / f"{CAMERAS[0]}.png").unlink()
    with pytest.raises(FileNotFoundError, match=f"camera '{CAMERAS[0]}'"):
        tiny_policy(goal_image_dir=str(tmp_path / "goal")).select_action(observation(batch, 0))
    _write_entry(tmp_path / "goal", observation(batch, 4))
    np.save(tmp_path / "goal" / f"{SENSORS[1]}.npy", np.zeros((N_POINTS, 2), np.float32))
    with pytest.raises(ValueError, match=r"\(N, 3\) point cloud"):
        tiny_policy(goal_image_dir=str(tmp_path / "goal")).select_action(observation(batch, 0))
    with pytest.raises(ValueError, match="goal_image_dir or goal_dataset_root"):
        tiny_policy(goal_image_dir=str(tmp_path / "goal"), goal_dataset_root=str(tmp_path))
