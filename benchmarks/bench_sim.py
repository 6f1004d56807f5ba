"""Benchmark (not a test): the MuJoCo twin's speed and its expert's figures.

    python benchmarks/bench_sim.py [--seeds 20] [--demo-episodes 3] [--eval] [--work /tmp/feelworld_bench_sim]

1. Physics: raw physics steps/s (600 Hz steps, no tactile, no task monitor) and full 30 Hz ticks/s
   (physics + task force monitor + tactile read-out), as multiples of real time.
2. Rendering: frames/s per camera at 480x640 and at 224x224 (MuJoCo's renderer, MUJOCO_GL backend).
3. Experts: success rate of the unperturbed expert over `--seeds` seeds per task, and the step at
   which it succeeds; share of contact and slip frames (30 Hz) per task, unperturbed and with
   the default failure share.
4. Demos/min per task with `feelworld-sim-demos`' defaults (96 control steps, 224x224, two cameras).
5. With `--eval`: the wall time of one `lerobot-eval` episode (50 steps) of a `tiny` policy
   (trained for 2 steps on twin demos) at the default and at a small CEM budget.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import lerobot_feelworld.sim  # noqa: F401  (GL backend before mujoco)
from dataset_tools import sim_demos
from lerobot_feelworld.sim.core import TwinSim
from lerobot_feelworld.sim.expert import Expert
from lerobot_feelworld.sim.model import RenderSize

TASKS = ("chip", "fruit", "usb")


def machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs visible, MUJOCO_GL={os.environ['MUJOCO_GL']}"


def bench_physics(sim: TwinSim, seconds: float = 2.0) -> dict:
    import mujoco

    sim.reset(0)
    n = int(seconds * 600)
    t = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(sim.model, sim.data)
    raw = n / (time.perf_counter() - t)
    sim.reset(0)
    ticks = int(seconds * 30)
    t = time.perf_counter()
    for _ in range(ticks):
        sim.tick(sim.command)
        sim.tactile()
    tick_rate = ticks / (time.perf_counter() - t)
    return {
        "physics_steps_per_s": raw,
        "x_real_time_physics": raw / 600,
        "ticks_per_s": tick_rate,
        "x_real_time_ticks": tick_rate / 30,
    }


def bench_render(task: str, size: RenderSize, frames: int = 30) -> dict:
    sim = TwinSim(task, image_size=size)
    try:
        out = {}
        for cam in ("cam_high", "cam_left_wrist", "cam_right_wrist"):
            sim.render(cam)
            t = time.perf_counter()
            for _ in range(frames):
                sim.tick(sim.command)
                sim.render(cam)
            dt = time.perf_counter() - t
            out[cam] = frames / dt
        return out
    finally:
        sim.close()


def bench_expert(task: str, seeds: int, steps: int = 96) -> dict:
    sim = TwinSim(task)
    outcomes, first_success, contact, slip, frames = [], [], 0, 0, 0
    try:
        for seed in range(1000, 1000 + seeds):
            sim.reset(seed)
            ex = Expert(sim, None, np.random.default_rng(seed))
            first = None
            for k in range(steps):
                for cmd in sim.control_ticks(ex.act()):
                    contact += sim.contact()
                    slip += sim.slip()
                    frames += 1
                    sim.tick(cmd)
                if first is None and sim.outcome() == "success":
                    first = k + 1
            outcomes.append(sim.outcome())
            if first is not None:
                first_success.append(first)
    finally:
        sim.close()
    return {
        "success_rate": outcomes.count("success") / len(outcomes),
        "outcomes": {o: outcomes.count(o) for o in set(outcomes)},
        "success_step_median": float(np.median(first_success)) if first_success else None,
        "success_step_max": int(max(first_success)) if first_success else None,
        "contact_frames": contact / frames,
        "slip_frames": slip / frames,
    }


def bench_demos(task: str, episodes: int, work: Path) -> dict:
    cfg = sim_demos.DemoConfig(task=task, seed=1)
    out = work / f"demos_{task}"
    if out.exists():
        for p in out.glob("episode_*.hdf5"):
            p.unlink()
    t = time.perf_counter()
    summaries = sim_demos.generate(out, episodes, cfg, progress=False)
    dt = time.perf_counter() - t
    frames = sum(s["frames"] for s in summaries)
    return {
        "demos_per_min": 60 * episodes / dt,
        "seconds_per_demo": dt / episodes,
        "outcomes": [s["outcome"] for s in summaries],
        "perturbations": [s["perturbation"] for s in summaries],
        "contact_frames": sum(s["contact_frames"] for s in summaries) / frames,
        "slip_frames": sum(s["slip_frames"] for s in summaries) / frames,
    }


def bench_eval(work: Path) -> dict:
    root = str(Path(__file__).resolve().parents[1])  # this checkout first, as the tests do
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "WANDB_MODE": "disabled",
        "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]),
    }
    bin_ = Path(sys.executable).parent

    def run(args, log):
        with open(work / log, "w") as f:
            subprocess.run(args, stdout=f, stderr=subprocess.STDOUT, env=env, cwd=work, check=True)

    # Two successful demos, written as `feelworld-sim-demos --steps 60 --failure-share 0` writes them.
    raw = work / "eval_raw"
    for old in raw.glob("episode_*.hdf5"):
        old.unlink()
    sim_demos.generate(raw, 2, sim_demos.DemoConfig(task="chip", steps=60, failure_share=0.0), progress=False)
    run(
        [
            sys.executable,
            "-m",
            "dataset_tools.convert",
            "--raw-dir",
            "eval_raw",
            "--repo-id",
            "local/bench_sim",
            "--root",
            "eval_ds",
            "--vcodec",
            "h264",
            "--no-progress",
        ],
        "convert.log",
    )
    run(
        [
            str(bin_ / "lerobot-train"),
            "--policy.type=feelworld",
            "--policy.preset=tiny",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--dataset.repo_id=local/bench_sim",
            "--dataset.root=eval_ds",
            "--output_dir=eval_train",
            "--steps=2",
            "--save_freq=2",
            "--batch_size=2",
            "--num_workers=0",
            "--wandb.enable=false",
        ],
        "train.log",
    )
    out = {}
    for name, cem in (
        ("default_cem_N400_I8", []),
        ("cem_N32_I2", ["--policy.cem_samples=32", "--policy.cem_iterations=2"]),
    ):
        d = work / f"eval_{name}"
        run(
            [
                str(bin_ / "lerobot-eval"),
                "--policy.path=eval_train/checkpoints/last/pretrained_model",
                "--policy.goal_dataset_root=eval_ds",
                "--policy.goal_dataset_repo_id=local/bench_sim",
                *cem,
                "--policy.device=cpu",
                "--env.type=imeta_y1_sim",
                "--env.task=chip",
                "--env.image_height=224",
                "--env.image_width=224",
                "--eval.n_episodes=1",
                "--eval.batch_size=1",
                f"--output_dir={d.name}",
            ],
            f"{d.name}.log",
        )
        info = json.loads((d / "eval_info.json").read_text())["overall"]
        out[name] = {"eval_ep_s": info["eval_ep_s"], "pc_success": info["pc_success"]}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--demo-episodes", type=int, default=3)
    ap.add_argument("--eval", action="store_true")
    ap.add_argument("--work", type=Path, default=Path("/tmp/feelworld_bench_sim"))
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    report = {"machine": machine()}
    sim = TwinSim("chip")
    report["physics_chip"] = bench_physics(sim)
    sim.close()
    report["render_fps_480x640_chip"] = bench_render("chip", RenderSize(480, 640))
    report["render_fps_224x224_chip"] = bench_render("chip", RenderSize(224, 224))
    for task in TASKS:
        report[f"expert_{task}"] = bench_expert(task, args.seeds)
        report[f"demos_{task}"] = bench_demos(task, args.demo_episodes, args.work)
        print(task, json.dumps(report[f"expert_{task}"]), json.dumps(report[f"demos_{task}"]), flush=True)
    if args.eval:
        report["lerobot_eval_episode"] = bench_eval(args.work)
    print(json.dumps(report, indent=1))
    (args.work / "bench_sim.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
