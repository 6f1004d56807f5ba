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


# The default goal's pure parts: the training dataset read from train_config.json, and the task check.


def test_training_dataset_reads_lerobot_trains_config_inside_or_beside_pretrained_model(tmp_path):
    from lerobot_feelworld.goals import TRAIN_CONFIG_FILE, training_dataset

    ckpt = tmp_path / "last" / "pretrained_model"
    ckpt.mkdir(parents=True)
    (tmp_path / "last" / TRAIN_CONFIG_FILE).write_text('{"dataset": {"repo_id": "u/beside", "root": null}}')
    got = training_dataset(ckpt)
    assert (got.repo_id, got.root, got.default) == ("u/beside", None, True)
    (ckpt / TRAIN_CONFIG_FILE).write_text('{"dataset": {"repo_id": "u/inside", "root": "/data/inside"}}')
    got = training_dataset(ckpt)  # pretrained_model/train_config.json, where save_checkpoint writes it, wins
    assert (got.repo_id, got.root) == ("u/inside", "/data/inside")
    assert str(ckpt / TRAIN_CONFIG_FILE) in got.origin


def test_goal_flags_win_over_the_checkpoints_dataset(tmp_path):
    from lerobot_feelworld.goals import goal_source

    got = goal_source(None, "/data/goals", tmp_path / "no_such_checkpoint")
    assert (got.root, got.default) == ("/data/goals", False)


def test_a_goal_of_another_twin_task_is_refused_naming_both():
    from lerobot_feelworld.goals import check_goal_task, twin_task_names

    by_name = {name: d for d, name in twin_task_names().items()}
    assert set(by_name) == {"chip", "fruit", "usb"}
    check_goal_task(by_name["chip"], [by_name["chip"]], "episode 2 of ds")  # the same task: no error
    check_goal_task(None, [by_name["usb"]], "episode 2 of ds")  # the episode records no task
    check_goal_task(by_name["chip"], None, "episode 2 of ds")  # no task in the observation
    check_goal_task(by_name["chip"], [""], "episode 2 of ds")  # an env without a task
    with pytest.raises(ValueError, match=r"episode 2 of ds, an episode of task 'chip', but --env.task=usb"):
        check_goal_task(by_name["chip"], [by_name["chip"], by_name["usb"]], "episode 2 of ds")
    with pytest.raises(ValueError, match="--env.task=fruit"):
        check_goal_task("stack the cups", by_name["fruit"], "episode 0 of ds")


def test_a_robots_different_task_text_only_warns(caplog):
    from lerobot_feelworld.goals import check_goal_task

    with caplog.at_level("WARNING", logger="lerobot_feelworld.goals"):
        check_goal_task("grasp the chip", ["pick the chip"], "episode 0 of ds")
    assert "records task 'grasp the chip', this run's task is 'pick the chip'" in caplog.text
