"""`feelworld-convert --from-lerobot`: a dataset written by LeRobot's own recording path for the
`imeta_y1` robot (the features `lerobot-record` builds from `robot.observation_features` with
its own helpers, frames from its `build_dataset_frame`, LeRobot's writer) becomes the data
contract's layout; `features.folded_tactile_hint` recognises the folded layout."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.pipeline_features import aggregate_pipeline_dataset_features, create_initial_features
from lerobot.processor import make_default_processors
from lerobot.utils.constants import ACTION, OBS_STR
from lerobot.utils.feature_utils import build_dataset_frame, combine_feature_dicts, dataset_to_policy_features

import lerobot_policy_feelworld  # noqa: F401
from dataset_tools import convert as convert_cli
from dataset_tools.conversion import EPISODE_RECORD_KEYS
from dataset_tools.errors import RawDataError
from dataset_tools.from_lerobot import FromLeRobotConfig, convert_from_lerobot, parse_folded_state
from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.robots.imeta_y1 import ImetaY1, ImetaY1Config

GRID = [2, 3]
N = 6
H, W = 24, 32
FRAMES = (5, 4)  # frames per episode


def stock_features(robot) -> dict:
    """What `lerobot-record` (lerobot/scripts/lerobot_record.py) builds from the robot."""
    teleop_action, _, robot_obs = make_default_processors()
    return combine_feature_dicts(
        aggregate_pipeline_dataset_features(
            pipeline=teleop_action, initial_features=create_initial_features(action=robot.action_features)
        ),
        aggregate_pipeline_dataset_features(
            pipeline=robot_obs,
            initial_features=create_initial_features(observation=robot.observation_features),
        ),
    )


def observation(robot, ep: int, t: int) -> dict:
    """A robot observation whose every float names its slot: value = 100 * ep + slot + t / 64."""
    obs = {}
    floats = [k for k, v in robot.observation_features.items() if v is float]
    for slot, k in enumerate(floats):
        obs[k] = 100.0 * ep + slot + t / 64
    for j, k in enumerate(F.JOINT_NAMES):  # joints within the arm's limits
        obs[k] = 0.01 * t + 0.001 * j + 0.1 * ep
    obs["contact.pos"] = float(t >= 2)
    obs["slip.pos"] = float(t == 3)
    obs["cam_high"] = np.full((H, W, 3), (40 * t, 100 + 50 * ep, 50), np.uint8)
    return obs


@pytest.fixture(scope="module")
def stock(tmp_path_factory):
    robot = ImetaY1(ImetaY1Config(image_height=H, image_width=W, tactile_grid=GRID, sim_cameras=["cam_high"]))
    root = tmp_path_factory.mktemp("stock") / "ds"
    feats = stock_features(robot)
    ds = LeRobotDataset.create(
        "local/stock", 6, root=root, robot_type=robot.name, features=feats, use_videos=True
    )
    obs_all = []
    try:
        for ep, frames in enumerate(FRAMES):
            obs_all.append([])
            for t in range(frames):
                obs = observation(robot, ep, t)
                act = {k: obs[k] + 0.5 for k in robot.action_features}
                frame = {
                    **build_dataset_frame(ds.features, obs, prefix=OBS_STR),
                    **build_dataset_frame(ds.features, act, prefix=ACTION),
                    "task": f"grasp {ep}",
                }
                ds.add_frame(frame)
                obs_all[-1].append(obs)
            ds.save_episode()
    finally:
        ds.finalize()
    return robot, root, feats, obs_all


@pytest.fixture(scope="module")
def converted(stock, tmp_path_factory):
    _, src, _, _ = stock
    out = tmp_path_factory.mktemp("out") / "ds"
    convert_cli.main(["--from-lerobot", str(src), "--repo-id", "local/contract", "--root", str(out)])
    return out, LeRobotDataset("local/contract", root=out)


def test_stock_layout_is_1545_values_for_the_default_robot():
    feats = stock_features(ImetaY1(ImetaY1Config()))
    assert tuple(feats[F.STATE_KEY]["shape"]) == (1545,)
    assert feats[F.STATE_KEY]["names"] == F.folded_state_names(F.DEFAULT_TACTILE_SENSORS, 256)


@pytest.mark.e2e
def test_converted_features_are_the_contract(converted):
    _, ds = converted
    ft = ds.meta.features
    assert ft[F.STATE_KEY]["shape"] == (7,) and ft[F.STATE_KEY]["names"] == list(F.JOINT_NAMES)
    assert ft[F.ACTION_KEY]["shape"] == (7,)
    for s in F.DEFAULT_TACTILE_SENSORS:
        assert ft[F.tactile_key(s)]["shape"] == (3 * N,)
        assert ft[F.tactile_key(s)]["names"] == {F.TACTILE_POINTS_NAME: [N, 3]}
    assert ft[F.CONTACT_KEY]["shape"] == (1,) and ft[F.SLIP_KEY]["shape"] == (1,)
    assert ft[F.image_key("cam_high")]["dtype"] == "video"
    assert ds.num_episodes == len(FRAMES) and ds.num_frames == sum(FRAMES)


def test_every_value_lands_in_its_contract_slot(stock, converted):
    robot, _, _, obs_all = stock
    _, ds = converted
    i = 0
    for ep, frames in enumerate(FRAMES):
        for t in range(frames):
            obs, item = obs_all[ep][t], ds[i]
            np.testing.assert_array_equal(
                item[F.STATE_KEY].numpy(), np.array([obs[k] for k in F.JOINT_NAMES], np.float32)
            )
            np.testing.assert_array_equal(
                item[F.ACTION_KEY].numpy(), np.array([obs[k] + 0.5 for k in F.JOINT_NAMES], np.float32)
            )
            for s in F.DEFAULT_TACTILE_SENSORS:
                want = np.array(
                    [obs[k] for k in F.folded_tactile_names(s, N)], np.float32
                )  # x0, y0, z0, x1 ...
                np.testing.assert_array_equal(item[F.tactile_key(s)].numpy(), want, err_msg=f"{ep} {t} {s}")
            assert item[F.CONTACT_KEY].item() == obs["contact.pos"]
            assert item[F.SLIP_KEY].item() == obs["slip.pos"]
            assert item["task"] == f"grasp {ep}"
            rgb = item[F.image_key("cam_high")].numpy()[:, H // 2, W // 2] * 255
            np.testing.assert_allclose(rgb, obs["cam_high"][0, 0], atol=12, err_msg=f"episode {ep} frame {t}")
            i += 1


def test_episode_records_are_written_like_the_converter(converted):
    root, _ = converted
    lines = [json.loads(x) for x in (root / "meta" / "feelworld_episodes.jsonl").read_text().splitlines()]
    assert [r["episode_index"] for r in lines] == [0, 1]
    assert [r["frames"] for r in lines] == list(FRAMES)
    assert [r["task"] for r in lines] == ["grasp 0", "grasp 1"]
    assert set(lines[0]) == {"episode_index", *EPISODE_RECORD_KEYS}
    assert lines[0]["origin"] == "real" and lines[0]["outcome"] is None


def test_policy_accepts_the_converted_dataset_and_not_the_stock_one(stock, converted):
    _, _, stock_feats, _ = stock
    _, ds = converted

    def config(dataset_features):
        pf = dataset_to_policy_features(dataset_features)
        inputs = {k: v for k, v in pf.items() if v.type is not FeatureType.ACTION}
        outputs = {k: v for k, v in pf.items() if v.type is FeatureType.ACTION}
        return FeelWorldConfig(preset="tiny", device="cpu", input_features=inputs, output_features=outputs)

    config(ds.meta.features).validate_features()
    assert config(ds.meta.features).tactile_sensors == list(F.DEFAULT_TACTILE_SENSORS)
    with pytest.raises(ValueError, match="feelworld-convert --from-lerobot"):
        config(stock_feats).validate_features()


def test_hint_recognises_the_folded_layout(stock, converted):
    _, _, stock_feats, _ = stock
    _, ds = converted
    hint = F.folded_tactile_hint(stock_feats)  # dataset features: by names
    assert hint is not None and "--from-lerobot" in hint and f"has {7 + 6 * N + 2} values" in hint
    policy = dataset_to_policy_features(stock_feats)  # what the policy config sees: shapes only
    assert "feelworld-convert --from-lerobot" in F.folded_tactile_hint(policy)
    assert F.folded_tactile_hint(ds.meta.features) is None
    assert F.folded_tactile_hint(dataset_to_policy_features(ds.meta.features)) is None
    seven = {F.STATE_KEY: PolicyFeature(FeatureType.STATE, (7,))}
    assert F.folded_tactile_hint(seven) is None  # a vision-only dataset: the old message stays
    for width in (12, 14):  # up to two arms' width: never taken for folded (12 = 9 + 3 fits the rule)
        assert F.folded_tactile_hint({F.STATE_KEY: PolicyFeature(FeatureType.STATE, (width,))}) is None
    assert F.folded_tactile_hint({F.STATE_KEY: PolicyFeature(FeatureType.STATE, (1545,))}) is not None


def test_rerun_skips_finished_episodes(stock, converted):
    _, src, _, _ = stock
    root, _ = converted
    report = convert_from_lerobot(FromLeRobotConfig(src_root=src, repo_id="local/contract", root=root))
    assert report.already_done == len(FRAMES) and report.converted == []
    assert report.episodes == len(FRAMES)


def test_a_contract_dataset_is_refused_with_a_one_line_error(converted, tmp_path, capsys):
    root, _ = converted
    with pytest.raises(SystemExit) as e:
        convert_cli.main(["--from-lerobot", str(root), "--repo-id", "x/y", "--root", str(tmp_path / "o")])
    msg = str(e.value)
    assert "\n" not in msg and "info.json" in msg and "observation.tactile." in msg


def test_parse_names_the_missing_value():
    names = F.folded_state_names(["left_finger"], 2)
    lay = parse_folded_state(names, "info.json")
    assert lay.points == {"left_finger": 2} and lay.contact == len(names) - 2 and lay.slip == len(names) - 1
    np.testing.assert_array_equal(lay.tactile["left_finger"], np.arange(7, 13))
    shuffled = names[::-1]
    lay = parse_folded_state(shuffled, "info.json")  # any order: by name
    assert shuffled[lay.tactile["left_finger"][4]] == "tactile.left_finger.p001.y.pos"
    with pytest.raises(RawDataError, match=r"tactile.left_finger.p001.y.pos"):
        parse_folded_state([n for n in names if n != "tactile.left_finger.p001.y.pos"], "info.json")
    with pytest.raises(RawDataError, match=r"no slip.pos"):
        parse_folded_state(names[:-1], "info.json")
    with pytest.raises(RawDataError, match=r"'wrist.vel'"):
        parse_folded_state([*names, "wrist.vel"], "info.json")


# ------------------------------------------------------------ training on the stock layout as it is


def _stock_policy(stock, **overrides):
    """The policy as stock `lerobot-train` builds it: LeRobot's `make_policy` on the dataset's metadata."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    _, src, _, _ = stock
    meta = LeRobotDatasetMetadata("local/stock", root=src)
    kw = dict(
        preset="tiny", device="cpu", n_context=3, rollout_steps=2, cameras=["cam_high"], push_to_hub=False
    )
    torch.manual_seed(0)
    return make_policy(FeelWorldConfig(**{**kw, **overrides}), ds_meta=meta), meta


def test_make_policy_unfolds_a_stock_recorded_dataset(stock):
    policy, meta = _stock_policy(stock)
    ins = policy.config.input_features
    assert tuple(ins[F.STATE_KEY].shape) == (7,)
    for s in F.DEFAULT_TACTILE_SENSORS:
        assert tuple(ins[F.tactile_key(s)].shape) == (N, 3)
    assert tuple(ins[F.CONTACT_KEY].shape) == (1,) and tuple(ins[F.SLIP_KEY].shape) == (1,)
    assert policy.sensors == list(F.DEFAULT_TACTILE_SENSORS)
    # The joints' statistics reach the model: q_{t+1} - E[q] = a_t - E[a], mapped between the two
    # normalisations (the fixture's actions are the joints + 0.5: the mean offset, not a shift).
    q, a = meta.stats[F.STATE_KEY], meta.stats[F.ACTION_KEY]
    q_std = np.maximum(q["std"][:7], 1e-8)
    scale = np.maximum(a["std"], 1e-8) / q_std
    np.testing.assert_allclose(policy.model.action_to_state_scale.numpy(), scale, rtol=1e-5)
    assert not policy.model.action_to_state_shift.any()


def test_the_pre_processor_splits_a_stock_batch_before_normalising_and_the_policy_trains(stock):
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.policies.factory import make_pre_post_processors

    robot, src, _, obs_all = stock
    policy, meta = _stock_policy(stock)
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    ds = LeRobotDataset(
        "local/stock", root=src, delta_timestamps=resolve_delta_timestamps(policy.config, meta)
    )
    batch = torch.utils.data.default_collate([ds[2], ds[6]])  # episode 0 frame 2, episode 1 frame 1
    out = pre(batch)
    q = meta.stats[F.STATE_KEY]
    ctx = policy.config.n_context - 1  # the current frame's position in the window
    for b, (ep, t) in enumerate([(0, 2), (1, 1)]):
        obs = obs_all[ep][t]
        joints = np.array([obs[k] for k in F.JOINT_NAMES], np.float32)
        want = (joints - q["mean"][:7]) / (q["std"][:7] + 1e-8)
        np.testing.assert_allclose(out[F.STATE_KEY][b, ctx].numpy(), want, rtol=1e-4, atol=1e-4)
        for s in F.DEFAULT_TACTILE_SENSORS:
            cloud = np.array([obs[k] for k in F.folded_tactile_names(s, N)], np.float32).reshape(N, 3)
            np.testing.assert_array_equal(out[F.tactile_key(s)][b, ctx].numpy(), cloud, err_msg=f"{s}")
        assert out[F.CONTACT_KEY][b, ctx].item() == obs["contact.pos"]
        assert out[F.SLIP_KEY][b, ctx].item() == obs["slip.pos"]
    policy.train()
    loss, _ = policy.forward(out)
    assert torch.isfinite(loss)
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.model.parameters())


def test_goal_from_a_stock_recorded_dataset_is_unfolded(stock):
    from lerobot_feelworld.goals import goal_from_dataset, goal_schedule_from_dataset

    _, src, _, obs_all = stock
    keys = [F.image_key("cam_high"), *(F.tactile_key(s) for s in F.DEFAULT_TACTILE_SENSORS)]
    goal = goal_from_dataset(repo_id="local/stock", root=src, episode=1, frame=-1, keys=keys)
    obs = obs_all[1][-1]
    for s in F.DEFAULT_TACTILE_SENSORS:
        cloud = np.array([obs[k] for k in F.folded_tactile_names(s, N)], np.float32).reshape(N, 3)
        np.testing.assert_array_equal(goal[F.tactile_key(s)].numpy(), cloud)
    # The phases schedule reads contact and gripper from the folded state.
    from lerobot_feelworld.goals import schedule_frames

    ep0 = obs_all[0]
    frames = schedule_frames(
        "phases", len(ep0), [o["contact.pos"] for o in ep0], [o[F.JOINT_NAMES[6]] for o in ep0]
    )
    assert len(frames) >= 3  # pre-contact, first contact, ..., last: contact was found
    goals = goal_schedule_from_dataset(
        repo_id="local/stock", root=src, episode=0, schedule="phases", keys=keys
    )
    assert len(goals) == len(frames)
    for goal, t in zip(goals, frames, strict=True):
        s = F.DEFAULT_TACTILE_SENSORS[0]
        cloud = np.array([ep0[t][k] for k in F.folded_tactile_names(s, N)], np.float32).reshape(N, 3)
        np.testing.assert_array_equal(goal[F.tactile_key(s)].numpy(), cloud, err_msg=f"frame {t}")


def test_a_folded_state_in_another_order_is_refused_by_name(stock):
    _, _, feats, _ = stock
    shuffled = {**feats, F.STATE_KEY: {**feats[F.STATE_KEY], "names": feats[F.STATE_KEY]["names"][::-1]}}
    cfg = FeelWorldConfig(preset="tiny", device="cpu")
    with pytest.raises(ValueError, match=r"observation.state'\]\.names.*feelworld-convert --from-lerobot"):
        cfg.set_dataset_feature_metadata(shuffled)


def test_fine_tuning_a_checkpoint_on_a_stock_recorded_dataset(stock, tmp_path):
    """`lerobot-train --policy.path=CKPT` on a stock recording: LeRobot then rebuilds the processors
    from the checkpoint and overrides the normaliser's stats with the dataset's own, whose state is
    1545 wide (lerobot_train.py, fine-tuning branch, as in LeRobot 0.6.1)."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    robot, src, _, obs_all = stock
    policy, meta = _stock_policy(stock)
    pre, post = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    ckpt = tmp_path / "pretrained_model"
    policy.save_pretrained(ckpt)
    pre.save_pretrained(ckpt)
    post.save_pretrained(ckpt)

    cfg = PreTrainedConfig.from_pretrained(ckpt)
    cfg.pretrained_path = ckpt
    tuned = make_policy(cfg, ds_meta=meta)
    norm = {"features": {**cfg.input_features, **cfg.output_features}, "norm_map": cfg.normalization_mapping}
    pre2, post2 = make_pre_post_processors(
        policy_cfg=cfg,
        pretrained_path=ckpt,
        dataset_stats=meta.stats,
        preprocessor_overrides={
            "device_processor": {"device": "cpu"},
            "normalizer_processor": {**norm, "stats": meta.stats},
            "rename_observations_processor": {"rename_map": {}},
        },
        postprocessor_overrides={
            "unnormalizer_processor": {
                "features": cfg.output_features, "norm_map": cfg.normalization_mapping, "stats": meta.stats
            }
        },
    )  # fmt: skip
    ds = LeRobotDataset("local/stock", root=src, delta_timestamps=resolve_delta_timestamps(cfg, meta))
    out = pre2(torch.utils.data.default_collate([ds[2], ds[6]]))
    q = meta.stats[F.STATE_KEY]
    ctx = cfg.n_context - 1
    for b, (ep, t) in enumerate([(0, 2), (1, 1)]):
        obs = obs_all[ep][t]
        joints = np.array([obs[k] for k in F.JOINT_NAMES], np.float32)
        want = (joints - q["mean"][:7]) / (q["std"][:7] + 1e-8)
        np.testing.assert_allclose(out[F.STATE_KEY][b, ctx].numpy(), want, rtol=1e-4, atol=1e-4)
    tuned.train()
    loss, _ = tuned.forward(out)
    assert torch.isfinite(loss)
    # The post-processor maps the action back with the action's statistics.
    a = meta.stats[F.ACTION_KEY]
    act = post2(torch.zeros(1, 7))
    np.testing.assert_allclose(act[0].numpy(), a["mean"], rtol=1e-5, atol=1e-5)
