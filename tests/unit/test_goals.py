"""Planning goals from files: images per camera plus tactile point clouds."""

import numpy as np
import pytest
import torch
from PIL import Image

from lerobot_feelworld import features as F
from lerobot_feelworld.goals import goal_from_files
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

from helpers import CAMERAS, IMAGE_HW, N_POINTS, SENSORS, tiny_config


def _files(tmp_path, rng):
    images, clouds, obs = {}, {}, {}
    for cam in CAMERAS:
        arr = rng.integers(0, 256, size=(*IMAGE_HW, 3), dtype=np.uint8)
        images[cam] = tmp_path / f"{cam}.png"
        Image.fromarray(arr).save(images[cam])
        obs[F.image_key(cam)] = torch.from_numpy(arr).permute(2, 0, 1).float() / 255
    for sensor in SENSORS:
        pts = rng.normal(0, 2, size=(N_POINTS, 3)).astype(np.float32)
        clouds[sensor] = tmp_path / f"{sensor}.npy"
        np.save(clouds[sensor], pts)
        obs[F.tactile_key(sensor)] = torch.from_numpy(pts)
    return images, clouds, obs


def test_goal_from_files_equals_the_same_observation(tmp_path):
    images, clouds, obs = _files(tmp_path, np.random.default_rng(0))
    loaded = goal_from_files(images, clouds)
    assert set(loaded) == set(obs)
    for key in obs:
        assert torch.allclose(loaded[key], obs[key], atol=1e-6), key
    torch.manual_seed(0)
    pol = FeelWorldPolicy(tiny_config())
    pol.set_goal(loaded)
    goal_visual = pol.goal.get().visual.clone()
    pol.set_goal(obs)
    assert torch.allclose(goal_visual, pol.goal.get().visual, atol=1e-6)
    assert bool(pol.goal.is_set)


def test_bad_point_cloud_file_names_the_file(tmp_path):
    images, clouds, _ = _files(tmp_path, np.random.default_rng(1))
    bad = tmp_path / "bad.npy"
    np.save(bad, np.full((N_POINTS, 3), np.nan, dtype=np.float32))
    with pytest.raises(ValueError, match="bad.npy"):
        goal_from_files(images, {**clouds, SENSORS[0]: bad})
