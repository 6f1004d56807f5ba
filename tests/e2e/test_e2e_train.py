"""End to end: the stock `lerobot-train --policy.type=feelworld` on a tiny generated dataset,
then `from_pretrained`, a forward pass, a resume, and a two-process run."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from lerobot_feelworld import features as F

from helpers import BIN, observation, run_logged, tiny_train_flags
from tiny_dataset import write_tiny_dataset

pytestmark = pytest.mark.e2e

REPO = "local/tiny_feelworld"
CEM = ["--policy.cem_samples=16", "--policy.cem_elites=4", "--policy.cem_iterations=2"]


def _train(root: Path, out: Path, repo_id: str = REPO, steps: int = 2) -> list[str]:
    """The stock lerobot-train command of a tiny policy (a checkpoint every 2 steps)."""
    return [str(BIN / "lerobot-train"), *tiny_train_flags(repo_id, root, out, steps=steps), *CEM]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("data") / "tiny")


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    work = tmp_path_factory.mktemp("train")
    out = work / "out"
    log = run_logged(_train(dataset, out, steps=4), work / "train.log")
    return out, log


@pytest.fixture(scope="module")
def checkpoint(trained) -> Path:
    return trained[0] / "checkpoints" / "last" / "pretrained_model"


def test_lerobot_train_writes_checkpoints_that_load(trained, checkpoint, dataset):
    out, log = trained
    assert "tf_vis" in log and "roll_slip" in log  # every loss term is logged
    assert "torchcodec" not in log or log.count("torchcodec") == 1  # the fallback is said once
    assert json.loads((checkpoint / "config.json").read_text())["type"] == "feelworld"

    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    policy = FeelWorldPolicy.from_pretrained(checkpoint)
    cfg = policy.config
    fps = 6
    delta = {k: [i / fps for i in cfg.observation_delta_indices] for k in cfg.input_features}
    delta[F.ACTION_KEY] = [i / fps for i in cfg.action_delta_indices]
    ds = LeRobotDataset("local/tiny_feelworld", root=dataset, delta_timestamps=delta, video_backend="pyav")
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(checkpoint))
    batch = torch.utils.data.default_collate([ds[3], ds[20]])
    batch = pre(batch)
    with torch.no_grad():
        loss, terms = policy.forward(batch)
    assert torch.isfinite(loss) and set(terms) >= {"tf_vis", "tf_tis", "tf_contact", "tf_slip", "rollout"}
    # The trained weights differ from a fresh initialisation: training happened and was saved.
    first = FeelWorldPolicy.from_pretrained(out / "checkpoints" / "000002" / "pretrained_model")
    assert not torch.equal(first.model.visual_head.weight, policy.model.visual_head.weight)
    # Plan one action from a dataset frame toward the episode's last frame.
    item = ds[5]
    policy.set_goal(
        {k: item[k][-1] for k in (*cfg.camera_keys, *(F.tactile_key(s) for s in cfg.tactile_sensors))}
    )
    obs = observation(torch.utils.data.default_collate([item]), -1)
    action = post(policy.select_action(pre(obs)))
    assert action.shape == (1, 7) and torch.isfinite(action).all()


def test_resume_continues_from_the_checkpoint(trained, tmp_path):
    out, _ = trained
    copy = tmp_path / "out"
    shutil.copytree(out, copy, symlinks=True)
    cfg_path = copy / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["output_dir"] = str(copy)
    cfg_path.write_text(json.dumps(cfg))
    log = run_logged(
        [str(BIN / "lerobot-train"), f"--config_path={cfg_path}", "--resume=true", "--steps=6"],
        tmp_path / "resume.log",
    )
    assert "step:5" in log and "step:1 " not in log  # continues at step 5, does not restart
    assert (copy / "checkpoints" / "000006" / "pretrained_model" / "model.safetensors").is_file()


def test_two_process_data_parallel_training(dataset, tmp_path):
    log = run_logged(
        [
            str(BIN / "torchrun"),
            "--nproc_per_node=2",
            "--master_port=29533",
            *_train(dataset, tmp_path / "out"),
        ],
        tmp_path / "ddp.log",
    )
    assert "Effective batch size: 2 x 2 = 4" in log
    assert (tmp_path / "out" / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors").is_file()


def test_feelworld_plan_reports_curves_gate_and_action_distance(checkpoint, dataset, tmp_path):
    from lerobot_feelworld.plan_cli import main

    args = [
        "--policy-path",
        str(checkpoint),
        "--dataset-root",
        str(dataset),
        "--repo-id",
        "local/tiny_feelworld",
    ]
    main(
        [
            *args,
            "--episode",
            "1",
            "--frame",
            "4",
            "--policy.cem_samples=32",
            "--policy.cem_iterations=3",
            "--out",
            str(tmp_path),
        ]
    )
    report = json.loads((tmp_path / "plan.json").read_text())
    curves = report["cost_per_iteration"]
    assert len(curves["best_so_far"]) == 3 and len(curves["iteration_best_tactile"]) == 3
    assert all(b <= a for a, b in zip(curves["best_so_far"], curves["best_so_far"][1:], strict=False))
    assert len(report["gate_over_horizon"]) == 6 and set(report["gate_over_horizon"]) <= {0.0, 1.0}
    assert report["goal_frame"] == 13 and report["demonstrated_steps_compared"] == 6
    assert report["action_l1_planned_vs_demonstrated_normalised"] > 0
    assert (tmp_path / "plan.png").stat().st_size > 10_000
    with pytest.raises(SystemExit, match="feelworld-plan: error: --goal-frame 100 is outside"):
        main([*args, "--episode", "1", "--goal-frame", "100", "--out", str(tmp_path / "bad")])


def test_goal_from_the_dataset_through_config(checkpoint, dataset):
    """The goal given by flags (as with `lerobot-rollout --policy.goal_dataset_root=...`)."""
    from dataclasses import replace

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    policy = FeelWorldPolicy.from_pretrained(checkpoint)
    assert not bool(policy.goal.is_set)
    policy.config = replace(policy.config, goal_dataset_root=str(dataset), goal_episode=1, goal_frame=-1)
    ds = LeRobotDataset("local/tiny_feelworld", root=dataset, video_backend="pyav")
    obs = {
        k: v.unsqueeze(0)
        for k, v in ds[3].items()
        if k.startswith(F.OBS_PREFIX) and isinstance(v, torch.Tensor)
    }
    policy.select_action(obs)
    last = ds[27]  # episode 1 holds frames 14..27
    want = policy.world.encode_latents({k: last[k].unsqueeze(0) for k in policy.goal_keys})[
        F.VISUAL_LATENT_KEY
    ][0]
    assert torch.allclose(policy.goal.get().visual, want, atol=1e-6)


def test_lerobot_train_on_a_latent_cache(dataset, tmp_path):
    """feelworld-cache-latents, then the stock lerobot-train reads the latents (no video, no
    encoder passes); without the cameras named, the policy says which flag to pass."""
    cache = tmp_path / "cache"
    run_logged(
        [
            str(BIN / "feelworld-cache-latents"),
            f"--repo-id={REPO}",
            f"--root={dataset}",
            f"--out-root={cache}",
            "--preset=tiny",
            "--cameras=cam_high,cam_left_wrist",
            "--no-progress",
        ],
        tmp_path / "cache.log",
    )
    latents = f"{REPO}_latents"
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    refused = subprocess.run(
        _train(cache, tmp_path / "no_cams", latents), capture_output=True, text=True, env=env
    )
    assert refused.returncode != 0 and "--policy.cameras" in refused.stdout + refused.stderr
    log = run_logged(
        [*_train(cache, tmp_path / "out", latents), '--policy.cameras=["cam_high","cam_left_wrist"]'],
        tmp_path / "train.log",
    )
    assert "tf_vis" in log
    assert (tmp_path / "out" / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors").is_file()


def test_python_example_runs_on_a_checkpoint(checkpoint, dataset, tmp_path):
    example = Path(__file__).parents[2] / "examples" / "plan_from_python.py"
    log = run_logged(
        [
            sys.executable,
            str(example),
            str(checkpoint),
            str(dataset),
            "--repo-id",
            "local/tiny_feelworld",
            "--steps",
            "3",
        ],
        tmp_path / "example.log",
    )
    assert log.count("t=") == 3 and "plan cost" in log
