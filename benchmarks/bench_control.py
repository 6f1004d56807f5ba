"""Control-loop timing of the `imeta_y1` robot on its sim backend with the feelworld policy.

    python benchmarks/bench_control.py                       # tiny preset, paper's CEM settings
    python benchmarks/bench_control.py --presets tiny small --ticks 24 --cem-samples 64

Per control tick (one action at 6 fps), the wall time in: observation (the twin's tick is not
in it: rendering, tactile read, the robot's float features), pre-processing (contract layout,
tensors, the policy's pre-processor), planning (`select_action`: a CEM replan every
`n_action_steps` ticks, a queued action otherwise; the post-processor), and action
(`send_action`: safety checks and the twin's five 30 Hz ticks). Then the share of ticks whose
observation-to-action time exceeds the 6 fps deadline (1/6 s). Weights are random (speed does not
depend on them); the goal is the first observation. The `base` preset's planning share on a
GPU comes from benchmarks/bench_plan.py.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

import lerobot_policy_feelworld  # noqa: F401
from dataset_tools.record import contract_observation, policy_batch
from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.robots.imeta_y1 import ImetaY1, ImetaY1Config

from common import describe_device, random_policy

DEADLINE_S = 1 / 6


def build(args, preset: str, robot: ImetaY1):
    from lerobot.configs.types import FeatureType, PolicyFeature

    c = robot.config
    inputs = {
        F.image_key(cam): PolicyFeature(FeatureType.VISUAL, (3, c.image_height, c.image_width))
        for cam in c.sim_cameras
    }
    inputs[F.STATE_KEY] = PolicyFeature(FeatureType.STATE, (7,))
    for s in c.tactile_sensors:
        inputs[F.tactile_key(s)] = PolicyFeature(FeatureType.STATE, (c.n_points, 3))
    inputs[F.CONTACT_KEY] = PolicyFeature(FeatureType.STATE, (1,))
    inputs[F.SLIP_KEY] = PolicyFeature(FeatureType.STATE, (1,))
    kw = dict(preset=preset, device="cpu", input_features=inputs, cameras=list(c.sim_cameras))
    kw["output_features"] = {F.ACTION_KEY: PolicyFeature(FeatureType.ACTION, (7,))}
    if args.cem_samples:
        kw["cem_samples"] = args.cem_samples
    if args.cem_iterations:
        kw["cem_iterations"] = args.cem_iterations
    cfg = FeelWorldConfig(**kw)
    return (cfg, *random_policy(cfg))


def run(args, preset: str) -> dict:
    robot = ImetaY1(
        ImetaY1Config(
            image_height=args.size,
            image_width=args.size,
            tactile_grid=[16, 16],
            planner_deadline_s=DEADLINE_S,
        )
    )
    robot.connect()
    cfg, policy, pre, post = build(args, preset, robot)
    goal = pre(policy_batch(contract_observation(robot, robot.get_observation()), robot.config.n_points))
    policy.set_goal(goal)
    rows = []
    try:
        for _ in range(args.ticks):
            t0 = time.perf_counter()
            obs = robot.get_observation()
            t1 = time.perf_counter()
            batch = pre(policy_batch(contract_observation(robot, obs), robot.config.n_points))
            t2 = time.perf_counter()
            queued = len(policy._action_queue)
            with torch.no_grad():
                action = post(policy.select_action(batch)).reshape(-1).numpy()
            t3 = time.perf_counter()
            missed = robot.n_missed
            robot.send_action(dict(zip(F.JOINT_NAMES, action.tolist(), strict=True)))
            t4 = time.perf_counter()
            rows.append(
                {
                    "observation": t1 - t0,
                    "preprocess": t2 - t1,
                    "planning": t3 - t2,
                    "action": t4 - t3,
                    "replanned": queued == 0,
                    "missed": robot.n_missed > missed,
                }
            )
    finally:
        robot.disconnect()
    rows = rows[1:]  # the first tick includes one-off set-up (lazy allocations)
    mean = {
        k: float(np.mean([r[k] for r in rows])) for k in ("observation", "preprocess", "planning", "action")
    }
    replan = [r["planning"] for r in rows if r["replanned"]]
    return {
        "preset": preset,
        "cem": [cfg.cem_samples, cfg.cem_horizon, cfg.cem_elites, cfg.cem_iterations],
        "ticks": len(rows),
        "mean_s": mean,
        "replan_s": float(np.median(replan)) if replan else None,
        "replans_s": [round(x, 3) for x in replan],  # in order: the context fills up over the first ticks
        "missed_share": float(np.mean([r["missed"] for r in rows])),
        "deadline_s": DEADLINE_S,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="+", default=["tiny"])
    ap.add_argument("--ticks", type=int, default=13)
    ap.add_argument("--size", type=int, default=96, help="camera image height = width (px)")
    ap.add_argument("--cem-samples", type=int, default=0, help="0: the preset's default")
    ap.add_argument("--cem-iterations", type=int, default=0, help="0: the preset's default")
    args = ap.parse_args()
    print(
        f"device: {describe_device(torch.device('cpu'))}; images {args.size}x{args.size}, 2 cameras, 2 x 256 taxels"
    )
    print(
        f"{'preset':8} {'N,H,K,I':16} {'obs ms':>8} {'pre ms':>8} {'plan ms':>8} {'act ms':>8} {'replan ms':>10} {'missed':>7}"
    )
    results = []
    for preset in args.presets:
        r = run(args, preset)
        results.append(r)
        m = r["mean_s"]
        print(
            f"{preset:8} {str(r['cem']):16} {1e3 * m['observation']:8.1f} {1e3 * m['preprocess']:8.1f} "
            f"{1e3 * m['planning']:8.1f} {1e3 * m['action']:8.1f} {1e3 * (r['replan_s'] or 0):10.1f} "
            f"{100 * r['missed_share']:6.0f}%"
        )
    print(json.dumps(results))


if __name__ == "__main__":
    main()
