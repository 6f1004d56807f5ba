"""The `imeta_y1_sim` LeRobot environment: registration, what `preprocess_observation` makes of
its observations, its info, and one stock `lerobot-eval` episode of a tiny feelworld policy
trained on twin demonstrations."""

import json

import numpy as np
import pytest

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

pytest.importorskip("mujoco")

from lerobot.envs.configs import EnvConfig  # noqa: E402

import lerobot_policy_feelworld  # noqa: E402,F401  (registers the env, as LeRobot's plugin import does)
from lerobot_feelworld import features as F  # noqa: E402

from helpers import BIN, run_logged, this_checkout_first, tiny_train_flags, twin_dataset  # noqa: E402


def _cfg(**kw):
    return EnvConfig.get_choice_class("imeta_y1_sim")(**kw)


def test_config_fps_gym_id_and_features():
    cfg = _cfg(task="usb", image_height=40, image_width=56, taxels=[4, 8])
    assert cfg.fps == 6 and cfg.episode_length == 50
    assert cfg.gym_id == "feelworld/imeta_y1_sim_usb-v0"
    from lerobot.envs.utils import env_to_policy_features

    feats = env_to_policy_features(cfg)
    assert feats[F.image_key("cam_high")].shape == (3, 40, 56)
    assert feats[F.tactile_key("left_finger")].shape == (32, 3)
    assert set(feats) == {
        F.ACTION_KEY,
        F.STATE_KEY,
        F.CONTACT_KEY,
        F.SLIP_KEY,
        F.image_key("cam_high"),
        F.image_key("cam_right_wrist"),
        F.tactile_key("left_finger"),
        F.tactile_key("right_finger"),
    }


def test_observations_reach_the_policy_under_the_contracts_names():
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import preprocess_observation

    cfg = _cfg(task="fruit", image_height=32, image_width=48, taxels=[4, 4], episode_length=7)
    vec = make_env(cfg, n_envs=1)["imeta_y1_sim"][0]
    try:
        obs, info = vec.reset(seed=[1])
        assert vec.call("_max_episode_steps")[0] == 7  # --env.episode_length reaches the time limit
        assert vec.call("task_description")[0].startswith("Pick up the soft fruit")
        batch = preprocess_observation(obs)
        shapes = {k: tuple(v.shape) for k, v in batch.items()}
        assert shapes == {
            F.image_key("cam_high"): (1, 3, 32, 48),
            F.image_key("cam_right_wrist"): (1, 3, 32, 48),
            F.STATE_KEY: (1, 7),
            F.CONTACT_KEY: (1, 1),
            F.SLIP_KEY: (1, 1),
            F.tactile_key("left_finger"): (1, 16, 3),
            F.tactile_key("right_finger"): (1, 16, 3),
        }
        assert info["outcome"][0] == "missed" and not info["is_success"][0]
        np.testing.assert_allclose(batch[F.STATE_KEY][0, 6].item(), 70.0, atol=0.5)  # mm
        sim = vec.envs[0].unwrapped.sim
        # The observation is the twin's state; contact is the OR of the pads.
        obs, *_ = vec.step(obs["agent_pos"])
        np.testing.assert_allclose(obs["agent_pos"][0], sim.state())
        assert obs["contact"][0, 0] == float(sim.contact())
    finally:
        vec.close()


@pytest.mark.e2e
def test_info_outcome_and_termination_on_failure():
    from lerobot_feelworld.sim.env import ImetaY1SimEnv
    from lerobot_feelworld.sim.expert import Expert

    env = ImetaY1SimEnv("chip", image_height=24, image_width=24, cameras=("cam_high",), taxels=(4, 4))
    try:
        env.reset(seed=0)
        expert = Expert(env.sim, "strong")
        for _ in range(60):
            _, reward, terminated, truncated, info = env.step(expert.act())
            if terminated:
                break
        assert terminated and info["outcome"] == "broken" and reward == 0.0
        env.reset(seed=0)
        expert = Expert(env.sim)
        for _ in range(60):
            _, reward, terminated, _, info = env.step(expert.act())
            if terminated:
                break
        assert terminated and info["outcome"] == "success" and info["is_success"] and reward == 1.0
        assert env.render().shape == (24, 24, 3)
    finally:
        env.close()


@pytest.mark.e2e
def test_lerobot_eval_runs_a_tiny_policy_trained_on_twin_demos(tmp_path):
    """Twin demos -> feelworld-convert -> lerobot-train (tiny) -> stock lerobot-eval, closed loop."""
    twin_dataset(tmp_path, "chip", "local/sim_chip", steps=30)
    env = this_checkout_first()
    train = tiny_train_flags("local/sim_chip", "ds", "train")
    run_logged([str(BIN / "lerobot-train"), *train], tmp_path / "train.log", env, 900)
    log = run_logged(
        [
            str(BIN / "lerobot-eval"),
            "--policy.path=train/checkpoints/last/pretrained_model",
            "--policy.goal_dataset_root=ds",
            "--policy.goal_dataset_repo_id=local/sim_chip",
            "--policy.cem_samples=8",
            "--policy.cem_elites=2",
            "--policy.cem_iterations=1",
            "--policy.device=cpu",
            "--env.type=imeta_y1_sim",
            "--env.task=chip",
            "--env.image_height=48",
            "--env.image_width=48",
            "--env.taxels=[8,8]",
            "--env.episode_length=6",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
            "--output_dir=eval",
        ],
        tmp_path / "eval.log",
        env,
        900,
    )
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    overall = info["overall"]
    assert overall["n_episodes"] == 1 and 0.0 <= overall["pc_success"] <= 100.0
    video = tmp_path / "eval" / "videos" / "imeta_y1_sim_0" / "eval_episode_0.mp4"
    assert video.exists() and video.stat().st_size > 1000
    assert "Planning goal: episode 0" in log  # the goal came from --policy.goal_dataset_root
    assert info["per_task"][0]["metrics"]["successes"] == [overall["pc_success"] == 100.0]
    import av

    with av.open(str(video)) as c:
        frames = sum(1 for _ in c.decode(video=0))
    assert frames == 6  # LeRobot keeps one frame per step up to the end: --env.episode_length reached it


def test_render_is_the_observed_frame_of_the_present_state_rendered_once(monkeypatch):
    """lerobot-eval's video frame (`render()`) is the render camera's frame of the observation just
    returned, not a second render of the same state; after a step it is the new state's frame."""
    from lerobot_feelworld.sim.env import ImetaY1SimEnv
    from lerobot_feelworld.sim.expert import Expert

    env = ImetaY1SimEnv("chip", image_height=24, image_width=24, cameras=("cam_right_wrist", "cam_high"), taxels=(4, 4))
    try:
        obs, _ = env.reset(seed=2)
        calls = []
        real = env.sim.render
        monkeypatch.setattr(env.sim, "render", lambda cam: calls.append(cam) or real(cam))
        first = env.render()
        assert calls == [] and np.array_equal(first, obs["pixels"]["cam_high"])
        expert = Expert(env.sim, None, np.random.default_rng(2))
        for _ in range(12):
            obs, *_ = env.step(expert.act())
        frame = env.render()
        assert np.array_equal(frame, obs["pixels"]["cam_high"]) and np.array_equal(frame, real("cam_high"))
        assert not np.array_equal(frame, first)  # the arm moved: a new frame
        assert calls.count("cam_high") == 12  # one per step: the observation's
        frame[:] = 0  # the caller's copy
        assert np.array_equal(env.render(), obs["pixels"]["cam_high"])
    finally:
        env.close()
