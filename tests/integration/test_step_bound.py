"""The per-step bound of the commands from the training data (`action_max_delta_source='data'`):
measured from a dataset LeRobot's own writer made, stored with the checkpoint, reaching the
planner's clip, overridden by an explicit `action_max_delta`, and warned about only when it
clips an executed command."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.planning import latent_planner
from lerobot_feelworld.step_stats import BOUND_FLOOR, action_step_bound

from helpers import observation, tiny_config, tiny_policy, training_batch


def test_the_bound_is_a_quantile_of_every_step_times_the_margin_within_the_robots():
    robot = np.asarray(F.IMETA_Y1_MAX_STEP_DELTA)
    steps = np.zeros((101, 7))
    steps[:, 0] = np.linspace(0.0, 0.1, 101)  # |delta| 0.000 .. 0.100 rad
    steps[:, 1] = 0.2  # 2 x 0.2 = 0.4 > the robot's 0.25: capped
    steps[:, 6] = np.linspace(0.0, 4.0, 101)  # mm
    actions = np.cumsum(np.vstack([np.zeros((1, 7)), steps]), axis=0)  # joint 5 (index 4) never moves
    bound = action_step_bound([actions], quantile=0.5, margin=2.0)
    assert bound[0] == pytest.approx(2 * 0.05)  # the median of every step (the still one too), doubled
    assert bound[1] == pytest.approx(robot[1])
    assert bound[4] == pytest.approx(BOUND_FLOOR * robot[4])  # never moves: the floor, not 0
    assert bound[6] == pytest.approx(2 * 2.0)
    two_arms = action_step_bound([np.hstack([actions, actions])], quantile=0.5, margin=2.0)
    np.testing.assert_allclose(two_arms, np.concatenate([bound, bound]))
    with pytest.raises(ValueError, match="same width"):
        action_step_bound([actions, actions[:, :6]])


def _policy_on(root, **overrides):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    torch.manual_seed(0)
    meta = LeRobotDatasetMetadata("local/tiny_feelworld", root=root)
    return FeelWorldPolicy(tiny_config(**overrides), dataset_meta=SimpleNamespace(root=meta.root, stats=None))


def _expected_from_lerobot(root) -> np.ndarray:
    """The bound computed from the dataset as LeRobot itself reads it (not our parquet reader)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/tiny_feelworld", root=root)
    a = np.asarray(ds.hf_dataset[F.ACTION_KEY], dtype=np.float64)
    ep = np.asarray(ds.hf_dataset["episode_index"])
    steps = np.concatenate([np.abs(np.diff(a[ep == e], axis=0)) for e in np.unique(ep)])
    robot = np.asarray(F.IMETA_Y1_MAX_STEP_DELTA)
    return np.clip(2.0 * np.quantile(steps, 0.99, axis=0), BOUND_FLOOR * robot, robot)


@pytest.fixture(scope="module")
def lerobot_dataset(tmp_path_factory):
    from tiny_dataset import write_tiny_dataset

    return write_tiny_dataset(tmp_path_factory.mktemp("ds") / "tiny", episodes=2, frames=14, use_videos=False)


@pytest.mark.e2e  # seconds: writes a LeRobot dataset
def test_the_datasets_bound_reaches_the_plan_and_travels_with_the_checkpoint(
    lerobot_dataset, tmp_path, monkeypatch
):
    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    pol = _policy_on(lerobot_dataset, action_max_delta_source="data")
    expected = _expected_from_lerobot(lerobot_dataset)
    np.testing.assert_allclose(pol.data_step_bound.numpy(), expected, rtol=1e-5)
    # the policy's dataset is a random walk of 0.05 per step: its bound lies below the robot's
    assert (pol.data_step_bound[:6] < torch.tensor(F.IMETA_Y1_MAX_STEP_DELTA[:6])).any()
    seen = []
    real = latent_planner.plan

    def spy(*a, **kw):
        seen.append(kw["space"])
        return real(*a, **kw)

    monkeypatch.setattr(latent_planner, "plan", spy)
    batch = training_batch(pol.config, batch=1)
    pol.set_goal(observation(batch, 4))
    pol.select_action(observation(batch, 0))
    space = seen[-1]  # tool space (7-D): its joint and gripper bounds are the data's, in dataset units
    torch.testing.assert_close(space.joint_max_delta.float(), torch.tensor(expected[:6], dtype=torch.float32))
    assert space.gripper_max_delta == pytest.approx(expected[6], rel=1e-5)

    pol.save_pretrained(tmp_path / "ckpt")
    back = FeelWorldPolicy.from_pretrained(tmp_path / "ckpt")
    torch.testing.assert_close(back.data_step_bound, pol.data_step_bound)
    torch.testing.assert_close(back.max_delta, pol.max_delta)
    # an explicit bound overrides the data's; "robot" takes the robot's
    given = [0.05] * 6 + [1.0]
    back.config.action_max_delta = given
    torch.testing.assert_close(back.max_delta * back.action_std, torch.tensor(given))
    back.config.action_max_delta, back.config.action_max_delta_source = None, "robot"
    torch.testing.assert_close(back.max_delta * back.action_std, torch.tensor(F.IMETA_Y1_MAX_STEP_DELTA))


def test_the_stored_bound_is_the_planners_and_without_one_the_robots():
    pol = tiny_policy(action_max_delta_source="data")
    assert not bool(pol.data_step_bound.any())
    torch.testing.assert_close(pol.max_delta * pol.action_std, torch.tensor(F.IMETA_Y1_MAX_STEP_DELTA))
    data = torch.tensor([0.03, 0.05, 0.07, 0.09, 0.025, 0.04, 6.0])
    pol.data_step_bound.copy_(data)
    torch.testing.assert_close(pol.max_delta * pol.action_std, data)
    space, *_ = pol.search_space(*_context(pol))
    torch.testing.assert_close(space.joint_max_delta.float(), data[:6])
    assert space.gripper_max_delta == pytest.approx(6.0)


def _context(pol):
    batch = training_batch(pol.config, batch=1)
    pol.reset()
    pol.observe(observation(batch, 0))
    context, _ = pol.history.context()
    return context, None


def _episode_log(pol, caplog, steps: int) -> list[str]:
    batch = training_batch(pol.config, batch=1)
    pol.set_goal(observation(batch, 4))
    pol.reset()
    with caplog.at_level(logging.WARNING, logger="lerobot_feelworld.modeling_feelworld"):
        for t in range(steps):
            pol.select_action(observation(batch, min(t, 4)))
    return [r.getMessage() for r in caplog.records if "per-step bound clipped" in r.getMessage()]


def test_the_warning_comes_only_when_the_bound_clips_and_counts_how_often(caplog):
    quick = dict(planner_action_space="joint", cem_init_std=2.0, cem_samples=8, cem_iterations=1)
    tight = tiny_policy(action_max_delta=[1e-3] * 7, **quick)
    warned = _episode_log(tight, caplog, steps=5)
    assert warned and "clipped 1 of the 2 commands" in warned[0]
    assert tight._bound_hits >= 4 and len(warned) == 1 + int(np.log2(tight._bound_hits))  # 1, 2, 4, ...
    caplog.clear()
    loose = tiny_policy(action_max_delta=[1e3] * 7, **quick)
    assert _episode_log(loose, caplog, steps=5) == [] and loose._bound_hits == 0


def test_feelworld_record_warns_only_when_the_robot_would_clip_the_plan():
    from dataset_tools.record import bound_mismatch

    robot = list(F.IMETA_Y1_MAX_STEP_DELTA)
    pol = tiny_policy(action_max_delta_source="data")
    assert bound_mismatch(pol, robot) is None  # no data: the robot's own bound
    pol.data_step_bound.copy_(torch.tensor([0.03, 0.05, 0.07, 0.09, 0.025, 0.04, 6.0]))
    assert bound_mismatch(pol, robot) is None  # within the robot's
    assert "not within the robot's" in bound_mismatch(pol, [0.25] * 6 + [4.0])  # gripper 6 > 4 mm
    assert "[None" not in bound_mismatch(pol, [0.25] * 6 + [4.0])
    assert "None is not within" in bound_mismatch(tiny_policy(action_max_delta_source="none"), robot)
