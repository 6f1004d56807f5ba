"""The stock `lerobot-rollout` path, in process: LeRobot's own `hw_to_dataset_features` and
`build_dataset_frame` fold the robot's floats into `observation.state`; the feelworld
pre-processor's `feelworld_split_state` step gives back the data contract's keys, equal to what
`feelworld-record` stores; a 7-D state passes untouched."""

import numpy as np
import pytest
import torch

import lerobot_feelworld.sim  # noqa: F401

pytest.importorskip("mujoco")

from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot.utils.feature_utils import build_dataset_frame, hw_to_dataset_features  # noqa: E402

import lerobot_policy_feelworld  # noqa: E402,F401
from dataset_tools.record import contract_observation  # noqa: E402
from lerobot_feelworld import features as F  # noqa: E402
from lerobot_feelworld.processor_feelworld import (  # noqa: E402
    FeelWorldSplitStateStep,
    make_feelworld_pre_post_processors,
    split_state_step,
)
from lerobot_feelworld.robots.imeta_y1 import ImetaY1, ImetaY1Config  # noqa: E402

from helpers import CONTRACT_KEYS, tiny_config  # noqa: E402

N = 32  # helpers.N_POINTS
GRID = [4, 8]


@pytest.fixture(scope="module")
def robot_obs():
    r = ImetaY1(ImetaY1Config(image_height=24, image_width=32, tactile_grid=GRID, sim_cameras=["cam_high"]))
    r.connect()
    try:
        r.backend.sim.reset(0)
        # Press the pads so the clouds are not flat: close the gripper on the chip.
        for _ in range(3):
            r.get_observation()
        obs = r.get_observation()
        yield r, obs
    finally:
        r.disconnect()


def _stock_state(robot, obs):
    hw = {k: v for k, v in robot.observation_features.items() if v is float}
    feats = hw_to_dataset_features(hw, "observation")
    return torch.from_numpy(build_dataset_frame(feats, obs, prefix="observation")[F.STATE_KEY])


def test_stock_fold_then_split_gives_the_contract(robot_obs):
    robot, obs = robot_obs
    folded = _stock_state(robot, obs)
    assert folded.shape == (7 + 2 * 3 * N + 2,)
    cfg = tiny_config()
    step = split_state_step(cfg.input_features)
    out = step.observation({F.STATE_KEY: folded.unsqueeze(0)})
    want = contract_observation(robot, obs)
    for key in CONTRACT_KEYS:
        np.testing.assert_array_equal(out[key][0].numpy(), want[key], err_msg=key)


def test_every_float_lands_in_its_contract_slot(robot_obs):
    """Distinct values for every float (contact 0.25, slip 0.75): a swapped or shifted split fails."""
    robot, obs = robot_obs
    fake = dict(obs)
    for i, k in enumerate(k for k, v in robot.observation_features.items() if v is float):
        fake[k] = float(i)
    fake["contact.pos"], fake["slip.pos"] = 0.25, 0.75
    out = split_state_step(tiny_config().input_features).observation(
        {F.STATE_KEY: _stock_state(robot, fake)[None]}
    )
    assert out[F.CONTACT_KEY].item() == 0.25 and out[F.SLIP_KEY].item() == 0.75
    np.testing.assert_array_equal(out[F.STATE_KEY][0].numpy(), np.arange(7))
    left = out[F.tactile_key("left_finger")][0].numpy()
    assert left[1, 0] == 7 + 3 and left[1, 2] == 7 + 5  # point-major: p001.x, p001.z
    want = contract_observation(robot, fake)
    for key in (F.tactile_key("left_finger"), F.tactile_key("right_finger")):
        np.testing.assert_array_equal(out[key][0].numpy(), want[key])


def test_seven_wide_state_is_untouched_and_bad_width_named():
    step = FeelWorldSplitStateStep(tactile={F.tactile_key("a"): 2}, labels=list(F.LABEL_KEYS))
    s = torch.randn(3, 7)
    assert step.observation({F.STATE_KEY: s})[F.STATE_KEY] is s
    with pytest.raises(ValueError, match="has 9 values: expected 7 .* or 15"):
        step.observation({F.STATE_KEY: torch.randn(1, 9)})


def test_split_step_is_first_in_the_policy_preprocessor_and_saved(tmp_path):
    cfg = tiny_config()
    stats = {
        F.STATE_KEY: {"mean": torch.zeros(7), "std": torch.ones(7)},
        F.ACTION_KEY: {"mean": torch.zeros(7), "std": torch.ones(7)},
    }
    pre, _ = make_feelworld_pre_post_processors(cfg, stats)
    names = [type(s).__name__ for s in pre.steps]
    assert names.index("FeelWorldSplitStateStep") < names.index("FeelWorldTactilePointsStep")
    pre.save_pretrained(tmp_path)
    from lerobot.processor import PolicyProcessorPipeline

    loaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    step = next(s for s in loaded.steps if isinstance(s, FeelWorldSplitStateStep))
    assert step.tactile == {F.tactile_key("left_finger"): N, F.tactile_key("right_finger"): N}


def test_flat_tactile_policy_gets_points():
    cfg = tiny_config()
    inputs = dict(cfg.input_features)
    inputs[F.tactile_key("left_finger")] = PolicyFeature(FeatureType.STATE, (3 * N,))
    step = split_state_step(inputs)
    assert step.tactile[F.tactile_key("left_finger")] == N
