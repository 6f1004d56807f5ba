"""Where the time of a `lerobot-eval` episode goes: the CEM against everything around it.

    python benchmarks/bench_eval_overhead.py                                  # tiny, N 32 / I 2
    python benchmarks/bench_eval_overhead.py --preset realtime_cpu --cem-samples 400 --cem-iterations 8

The loop is `lerobot-eval`'s for one episode of the twin env (`imeta_y1_sim`, built by LeRobot's
env factory, goal from the expert's run): LeRobot's `preprocess_observation`, the policy's
pre-processor, `select_action` (a CEM replan every `n_action_steps` steps, which encodes the
observation, updates the history and plans), the post-processor and the env's step (physics,
two cameras rendered, the tactile read). Each part is timed; the CEM is `FeelWorldPolicy.plan`
(the planner's own work: context preparation, rollouts, costs, the CEM update). Reported: per
replan cycle the CEM's time, the policy's time outside it (encoding, guard, history, goal
schedule), LeRobot's conversion and the processors, the env's step, and their ratios to the
CEM. Random weights (speed does not depend on them).

Seen on this 2-core CPU, one torch thread, 96 x 96 px, chip seed 500000, every:3 goals, with a
closed-loop run sharing the machine (per replan cycle of 2 control steps; the first cycle dropped):

| preset, N / H / K / I | CEM | policy outside the CEM | + processors | env steps (physics, render) |
| --- | --- | --- | --- | --- |
| tiny, 32 / 6 / 8 / 2 (the demo's) | 74 ms | 30 ms (41%) | 44% | 100 ms (135%) |
| realtime_cpu, 64 / 6 / 8 / 4 | 228 ms | 34 ms (15%) | 16% | 93 ms (41%) |
| realtime_cpu, 400 / 6 / 8 / 8 (the closed-loop recipe's) | 2386 ms | 39 ms (2%) | 2% | 99 ms (4%) |

`bench_plan.py --presets realtime_cpu --samples 400 --iterations 8 --threads 1` measured 2178 ms
per replan in the same minutes: inside `lerobot-eval`'s loop a replan cycle takes 1.16x that
(2524 ms), not the 3x seen at the tiny preset. The policy's time outside the CEM is one encoder
pass per control step (the history needs every frame) and the goal schedule's check; it is a
fixed 30-40 ms, so its share falls as the CEM grows.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

import lerobot_policy_feelworld  # noqa: F401  (registers the env)
from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig

from common import describe_device, random_policy


def build(args, env_cfg):
    n = env_cfg.taxels[0] * env_cfg.taxels[1]
    hw = (env_cfg.image_height, env_cfg.image_width)
    inputs, outputs = F.policy_features({c: hw for c in env_cfg.cameras}, {s: n for s in F.DEFAULT_TACTILE_SENSORS})
    kw = dict(preset=args.preset, device="cpu", input_features=inputs, output_features=outputs,
              cameras=list(env_cfg.cameras), cem_samples=args.cem_samples, cem_iterations=args.cem_iterations,
              goal_schedule="every:3", goal_budget=4)  # fmt: skip
    if args.cem_horizon:
        kw["cem_horizon"] = args.cem_horizon
    cfg = FeelWorldConfig(**kw)
    return (cfg, *random_policy(cfg))


def run(args) -> dict:
    from lerobot.envs.configs import EnvConfig
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import preprocess_observation

    env_cfg = EnvConfig.get_choice_class("imeta_y1_sim")(
        task=args.task, image_height=args.size, image_width=args.size, goal_from_expert=True,
        goal_schedule="every:3", episode_length=args.steps,
    )  # fmt: skip
    cfg, policy, pre, post = build(args, env_cfg)
    cem_s: list[float] = []
    plan = policy.plan

    def timed_plan(*a, **k):
        t = time.perf_counter()
        out = plan(*a, **k)
        cem_s.append(time.perf_counter() - t)
        return out

    policy.plan = timed_plan
    vec = make_env(env_cfg, n_envs=1)[env_cfg.type][0]
    parts = {"convert": [], "preprocess": [], "select_action": [], "postprocess": [], "env_step": []}
    replanned = []
    try:
        obs, _ = vec.reset(seed=[args.seed])
        policy.reset()
        for _ in range(args.steps):
            t0 = time.perf_counter()
            batch = preprocess_observation(obs)
            t1 = time.perf_counter()
            batch = pre(batch)
            t2 = time.perf_counter()
            n_cem = len(cem_s)
            with torch.no_grad():
                action = policy.select_action(batch)
            t3 = time.perf_counter()
            action = post(action).numpy()
            t4 = time.perf_counter()
            obs, _, terminated, _, _ = vec.step(action)
            t5 = time.perf_counter()
            for k, v in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
                parts[k].append(v)
            replanned.append(len(cem_s) > n_cem)
            if terminated[0]:
                break
    finally:
        vec.close()
    # The first replan includes one-off set-up (lazy allocations, the compile memo): dropped.
    steps = len(replanned)
    first_cycle = cfg.n_action_steps
    keep = slice(first_cycle, steps)
    cycles = sum(replanned[keep])
    cem = float(sum(cem_s[1:]))
    policy_outside = float(sum(parts["select_action"][keep])) - cem
    around = {k: float(sum(v[keep])) for k, v in parts.items() if k != "select_action"}
    out = {
        "preset": args.preset,
        "cem": [cfg.cem_samples, cfg.cem_horizon, cfg.cem_elites, cfg.cem_iterations],
        "image": args.size,
        "steps": steps,
        "replans_timed": cycles,
        "per_replan_ms": {
            "cem": 1e3 * cem / cycles,
            "policy_outside_cem": 1e3 * policy_outside / cycles,
            **{k: 1e3 * v / cycles for k, v in around.items()},
        },
    }
    out["ratio_to_cem"] = {
        "policy_outside_cem": policy_outside / cem,
        "policy_and_processors": (policy_outside + around["convert"] + around["preprocess"] + around["postprocess"]) / cem,
        "env_step": around["env_step"] / cem,
    }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--task", default="chip")
    ap.add_argument("--size", type=int, default=96, help="camera image height = width (px)")
    ap.add_argument("--steps", type=int, default=20, help="control steps of the episode")
    ap.add_argument("--cem-samples", type=int, default=32)
    ap.add_argument("--cem-iterations", type=int, default=2)
    ap.add_argument("--cem-horizon", type=int, default=0, help="0: the config's default")
    ap.add_argument("--seed", type=int, default=500000)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"device: {describe_device(torch.device('cpu'))}; {args.size}x{args.size} px, 2 cameras")
    r = run(args)
    print(json.dumps(r, indent=1))
    per = r["per_replan_ms"]
    print(
        f"{r['preset']} N,H,K,I={r['cem']}: per replan CEM {per['cem']:.1f} ms, policy outside the CEM "
        f"{per['policy_outside_cem']:.1f} ms ({100 * r['ratio_to_cem']['policy_outside_cem']:.0f}%), with the "
        f"processors {100 * r['ratio_to_cem']['policy_and_processors']:.0f}%, env steps "
        f"{per['env_step']:.1f} ms ({100 * r['ratio_to_cem']['env_step']:.0f}%)"
    )


if __name__ == "__main__":
    main()
