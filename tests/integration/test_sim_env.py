"""The `imeta_y1_sim` LeRobot environment: registration, what `preprocess_observation` makes of
its observations, its info, and one stock `lerobot-eval` episode of a tiny feelworld policy
trained on twin demonstrations."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

pytest.importorskip("mujoco")

from lerobot.envs.configs import EnvConfig  # noqa: E402

import lerobot_policy_feelworld  # noqa: E402,F401  (registers the env, as LeRobot's plugin import does)
from lerobot_feelworld import features as F  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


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


def _run(args, log: Path, cwd: Path, timeout=900):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "PYTHONPATH": str(ROOT)}
    with open(log, "w") as f:
        proc = subprocess.run(args, stdout=f, stderr=subprocess.STDOUT, env=env, timeout=timeout, cwd=cwd)
    text = log.read_text()
    assert proc.returncode == 0, text[-4000:]
    return text


@pytest.mark.e2e
def test_lerobot_eval_runs_a_tiny_policy_trained_on_twin_demos(tmp_path):
    """Twin demos -> feelworld-convert -> lerobot-train (tiny) -> stock lerobot-eval, closed loop."""
    _run(
        [
            sys.executable,
            "-m",
            "dataset_tools.sim_demos",
            "--task",
            "chip",
            "--episodes",
            "2",
            "--out",
            "raw",
            "--steps",
            "30",
            "--failure-share",
            "0",
            "--height",
            "48",
            "--width",
            "48",
            "--taxels",
            "8x8",
            "--no-progress",
        ],
        tmp_path / "demos.log",
        tmp_path,
    )
    _run(
        [
            sys.executable,
            "-m",
            "dataset_tools.convert",
            "--raw-dir",
            "raw",
            "--repo-id",
            "local/sim_chip",
            "--root",
            "ds",
            "--vcodec",
            "h264",
            "--no-progress",
        ],
        tmp_path / "convert.log",
        tmp_path,
    )
    _run(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=feelworld",
            "--policy.preset=tiny",
            "--policy.n_context=3",
            "--policy.rollout_steps=2",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--dataset.repo_id=local/sim_chip",
            "--dataset.root=ds",
            "--output_dir=train",
            "--steps=2",
            "--save_freq=2",
            "--batch_size=2",
            "--num_workers=0",
            "--wandb.enable=false",
            "--log_freq=1",
        ],
        tmp_path / "train.log",
        tmp_path,
    )
    log = _run(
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
        tmp_path,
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
