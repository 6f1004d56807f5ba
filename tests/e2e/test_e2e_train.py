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

from helpers import observation, run_logged
from tiny_dataset import write_tiny_dataset

pytestmark = pytest.mark.e2e

BIN = Path(sys.executable).parent
COMMON = [
    "--policy.type=feelworld",
    "--policy.preset=tiny",
    "--policy.n_context=3",
    "--policy.rollout_steps=2",
    "--policy.cem_samples=16",
    "--policy.cem_elites=4",
    "--policy.cem_iterations=2",
    "--policy.device=cpu",
    "--policy.push_to_hub=false",
    "--dataset.repo_id=local/tiny_feelworld",
    "--batch_size=2",
    "--num_workers=0",
    "--wandb.enable=false",
    "--log_freq=1",
]


def _run(args, log: Path, env_extra=None, timeout=600) -> str:
    return run_logged(args, log, env_extra, timeout)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("data") / "tiny")


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    work = tmp_path_factory.mktemp("train")
    out = work / "out"
    log = _run(
        [
            str(BIN / "lerobot-train"),
            *COMMON,
            f"--dataset.root={dataset}",
            f"--output_dir={out}",
            "--steps=4",
            "--save_freq=2",
        ],
        work / "train.log",
    )
    return out, log


def test_lerobot_train_writes_checkpoints_that_load(trained, dataset):
    out, log = trained
    assert "tf_vis" in log and "roll_slip" in log  # every loss term is logged
    assert "torchcodec" not in log or log.count("torchcodec") == 1  # the fallback is said once
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((ckpt / "config.json").read_text())["type"] == "feelworld"

    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    policy = FeelWorldPolicy.from_pretrained(ckpt)
    cfg = policy.config
    fps = 6
    delta = {k: [i / fps for i in cfg.observation_delta_indices] for k in cfg.input_features}
    delta[F.ACTION_KEY] = [i / fps for i in cfg.action_delta_indices]
    ds = LeRobotDataset("local/tiny_feelworld", root=dataset, delta_timestamps=delta, video_backend="pyav")
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(ckpt))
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
    log = _run(
        [str(BIN / "lerobot-train"), f"--config_path={cfg_path}", "--resume=true", "--steps=6"],
        tmp_path / "resume.log",
    )
    assert "step:5" in log and "step:1 " not in log  # continues at step 5, does not restart
    assert (copy / "checkpoints" / "000006" / "pretrained_model" / "model.safetensors").is_file()


def test_two_process_data_parallel_training(dataset, tmp_path):
    log = _run(
        [
            str(BIN / "torchrun"),
            "--nproc_per_node=2",
            "--master_port=29533",
            str(BIN / "lerobot-train"),
            *COMMON,
            f"--dataset.root={dataset}",
            f"--output_dir={tmp_path / 'out'}",
            "--steps=2",
            "--save_freq=2",
        ],
        tmp_path / "ddp.log",
    )
    assert "Effective batch size: 2 x 2 = 4" in log
    assert (tmp_path / "out" / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors").is_file()


def test_feelworld_plan_reports_curves_gate_and_action_distance(trained, dataset, tmp_path):
    from lerobot_feelworld.plan_cli import main

    out, _ = trained
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    args = ["--policy-path", str(ckpt), "--dataset-root", str(dataset), "--repo-id", "local/tiny_feelworld"]
    main(
        [
            *args,
            "--episode",
            "1",
            "--frame",
            "4",
            "--samples",
            "32",
            "--iterations",
            "3",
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


def test_goal_from_the_dataset_through_config(trained, dataset):
    """The goal given by flags (as with `lerobot-rollout --policy.goal_dataset_root=...`)."""
    from dataclasses import replace

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    out, _ = trained
    policy = FeelWorldPolicy.from_pretrained(out / "checkpoints" / "last" / "pretrained_model")
    assert not bool(policy.goal_is_set)
    policy.config = replace(policy.config, goal_dataset_root=str(dataset), goal_episode=1, goal_frame=-1)
    ds = LeRobotDataset("local/tiny_feelworld", root=dataset, video_backend="pyav")
    obs = {
        k: v.unsqueeze(0)
        for k, v in ds[3].items()
        if k.startswith(F.OBS_PREFIX) and isinstance(v, torch.Tensor)
    }
    policy.select_action(obs)
    last = ds[27]  # episode 1 holds frames 14..27
    want = policy.encode_observations({k: last[k].unsqueeze(0) for k in policy.goal_keys})[
        F.VISUAL_LATENT_KEY
    ][0]
    assert torch.allclose(policy.goal_visual, want, atol=1e-6)


def test_lerobot_train_on_a_latent_cache(dataset, tmp_path):
    """feelworld-cache-latents, then the stock lerobot-train reads the latents (no video, no
    encoder passes); without the cameras named, the policy says which flag to pass."""
    cache = tmp_path / "cache"
    _run(
        [
            str(BIN / "feelworld-cache-latents"),
            "--repo-id=local/tiny_feelworld",
            f"--root={dataset}",
            f"--out-root={cache}",
            "--preset=tiny",
            "--cameras=cam_high,cam_left_wrist",
            "--no-progress",
        ],
        tmp_path / "cache.log",
    )
    args = [
        str(BIN / "lerobot-train"),
        *COMMON,
        f"--dataset.root={cache}",
        "--dataset.repo_id=local/tiny_feelworld_latents",
    ]
    args += ["--steps=2", "--save_freq=2"]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    refused = subprocess.run(
        [*args, f"--output_dir={tmp_path / 'no_cams'}"], capture_output=True, text=True, env=env
    )
    assert refused.returncode != 0 and "--policy.cameras" in refused.stdout + refused.stderr
    log = _run(
        [*args, f"--output_dir={tmp_path / 'out'}", '--policy.cameras=["cam_high","cam_left_wrist"]'],
        tmp_path / "train.log",
    )
    assert "tf_vis" in log
    assert (tmp_path / "out" / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors").is_file()


def test_python_example_runs_on_a_checkpoint(trained, dataset, tmp_path):
    out, _ = trained
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    example = Path(__file__).parents[2] / "examples" / "plan_from_python.py"
    log = _run(
        [
            sys.executable,
            str(example),
            str(ckpt),
            str(dataset),
            "--repo-id",
            "local/tiny_feelworld",
            "--steps",
            "3",
        ],
        tmp_path / "example.log",
    )
    assert log.count("t=") == 3 and "plan cost" in log
