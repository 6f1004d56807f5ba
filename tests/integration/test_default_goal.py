"""The default planning goal: a checkpoint loaded with `--policy.path` and no goal flag takes its
goal from its training dataset (the `train_config.json` that lerobot-train writes into
`pretrained_model/`), logs one line saying which dataset, episode and frame and how to change
it, refuses with the paths it tried when the dataset or the file is not there, and refuses a
goal episode of another twin task than `--env.task`.

The checkpoints here are a tiny random-initialised policy whose `pretrained_path` points at a
folder holding only `train_config.json`, as LeRobot's `--policy.path` sets it."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.goals import TRAIN_CONFIG_FILE, twin_task_names
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

from helpers import tiny_config
from tiny_dataset import write_tiny_dataset

REPO = "local/tiny_feelworld"
TASK = "grasp the chip"  # what write_tiny_dataset records


def checkpoint(tmp_path: Path, dataset: dict) -> Path:
    """`<out>/checkpoints/last/pretrained_model/` holding a train_config.json with `dataset`."""
    ckpt = tmp_path / "train" / "checkpoints" / "last" / "pretrained_model"
    ckpt.mkdir(parents=True)
    (ckpt / TRAIN_CONFIG_FILE).write_text(json.dumps({"dataset": dataset, "steps": 40}))
    return ckpt


def policy_of(ckpt: Path | None, **overrides) -> FeelWorldPolicy:
    torch.manual_seed(0)
    return FeelWorldPolicy(tiny_config(pretrained_path=ckpt, **overrides)).eval()


def test_no_flag_and_no_checkpoint_names_the_goal_flags():
    with pytest.raises(
        RuntimeError, match=r"no planning goal.*--policy\.goal_dataset_root.*--policy\.goal_image_dir"
    ):
        policy_of(None)._ensure_goal()


def test_a_checkpoint_without_train_config_names_the_paths_tried(tmp_path):
    ckpt = tmp_path / "pretrained_model"
    ckpt.mkdir()
    with pytest.raises(FileNotFoundError) as err:
        policy_of(ckpt)._ensure_goal()
    msg = str(err.value)
    assert str(ckpt / TRAIN_CONFIG_FILE) in msg and str(tmp_path / TRAIN_CONFIG_FILE) in msg
    assert "--policy.goal_dataset_root" in msg and "\n" not in msg


def test_a_moved_training_dataset_names_the_path_tried_and_the_flags(tmp_path):
    gone = tmp_path / "moved_away"
    pol = policy_of(checkpoint(tmp_path, {"repo_id": REPO, "root": str(gone)}))
    with pytest.raises(FileNotFoundError) as err:
        pol._ensure_goal()
    msg = str(err.value)
    assert str(gone / "meta" / "info.json") in msg and TRAIN_CONFIG_FILE in msg
    assert "--policy.goal_dataset_root" in msg and "--policy.goal_image_dir" in msg
    assert not pol.goal.is_set


def test_a_train_config_without_a_dataset_is_refused_by_name(tmp_path):
    pol = policy_of(checkpoint(tmp_path, {"streaming": True}))
    with pytest.raises(ValueError, match=r"train_config\.json: its 'dataset' names no repo_id or root"):
        pol._ensure_goal()


@pytest.fixture(scope="module")
def tiny_ds(tmp_path_factory) -> Path:
    return write_tiny_dataset(tmp_path_factory.mktemp("goal") / "ds", episodes=2, frames=6)


def _last_frame_visual(pol: FeelWorldPolicy, root: Path, episode: int) -> torch.Tensor:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(REPO, root=root, episodes=[episode], video_backend="pyav")
    last = ds[ds.num_frames - 1]
    with torch.no_grad():
        return pol.world.goal({k: last[k].unsqueeze(0) for k in pol.goal_keys}).visual


@pytest.mark.e2e  # writes a dataset (seconds)
def test_the_default_goal_is_the_training_datasets_and_says_so(tiny_ds, tmp_path, caplog):
    pol = policy_of(checkpoint(tmp_path, {"repo_id": REPO, "root": str(tiny_ds)}))
    with caplog.at_level(logging.INFO, logger="lerobot_feelworld.goals"):
        pol._ensure_goal({"task": [TASK]})  # the robot's free-text task, the same as recorded
    assert pol.goal.is_set and len(pol.goal) == 1
    torch.testing.assert_close(
        pol.goal.get().visual, _last_frame_visual(pol, tiny_ds, 0).reshape(pol.goal.get().visual.shape)
    )
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("Planning goal")]
    assert len(lines) == 1, lines
    line = lines[0]
    assert f"episode 0 frame 5 of {tiny_ds}" in line and "chosen by default" in line
    assert (
        TRAIN_CONFIG_FILE in line and "--policy.goal_episode" in line and "--policy.goal_dataset_root" in line
    )
    # A flag still wins: episode 1, and the log does not say "by default".
    caplog.clear()
    flagged = policy_of(pol.config.pretrained_path, goal_dataset_root=str(tiny_ds), goal_episode=1)
    with caplog.at_level(logging.INFO, logger="lerobot_feelworld.goals"):
        flagged._ensure_goal()
    torch.testing.assert_close(
        flagged.goal.get().visual,
        _last_frame_visual(flagged, tiny_ds, 1).reshape(flagged.goal.get().visual.shape),
    )
    assert "episode 1" in caplog.text and "chosen by default" not in caplog.text


@pytest.mark.e2e  # writes a dataset (seconds)
def test_a_goal_of_another_twin_task_is_refused(tiny_ds, tmp_path, caplog):
    usb = next(d for d, name in twin_task_names().items() if name == "usb")
    pol = policy_of(checkpoint(tmp_path, {"repo_id": REPO, "root": str(tiny_ds)}))
    with pytest.raises(ValueError) as err:
        pol._ensure_goal({"task": [usb], F.STATE_KEY: torch.zeros(1, 7)})
    msg = str(err.value)
    assert (
        "--env.task=usb" in msg
        and TASK in msg
        and "episode 0 of" in msg
        and "--policy.goal_dataset_root" in msg
    )
    assert not pol.goal.is_set
    # A robot's task text that differs only warns (it is free text, not a twin task).
    with caplog.at_level(logging.WARNING, logger="lerobot_feelworld.goals"):
        pol._ensure_goal({"task": ["pick up the chip, please"]})
    assert pol.goal.is_set and "records task 'grasp the chip'" in caplog.text
