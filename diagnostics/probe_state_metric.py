"""Would a visual metric that follows the robot's state let a checkpoint plan? The visual term of
Eq. 15 measured in a linear read-out of the visual latents instead of their L1 distance.

A ridge map from a frame's visual latents (the checkpoint's own encoders and scale) to a state of
the robot (`--target`, below; by default what forward kinematics of its recorded joints gives) is fitted on
twin episodes of the scripted expert with Gaussian noise on its actions (`--fit-seeds`, none of
them probed or evaluated; the last one held out for the R^2). D_v then becomes the mean absolute
difference of the read-outs of the predicted and the goal frame, in the target's units;
the tactile and slip terms, the gate and the weights stay the checkpoint's. Both the model's cost
(`WorldModel.cost`) and the twin's true cost (`LatentTwinOracle.cost`) are measured this way.

    python diagnostics/probe_state_metric.py --policy-path CKPT --task chip --out probe.json \\
        [--seeds 400000:400002 --goal-ahead 3] [--episodes 400000:400010] [--oracle-episodes 400000]

- the ranking probe (`feelworld-ranking-probe`'s `run`) on `--seeds`, once with the latent L1 and
  once with the read-out metric, in one run;
- `--episodes`: closed-loop episodes of the checkpoint's own planner (its model, its CEM) with the
  read-out metric, the expert's goal schedule on each seed (`--env.goal_from_expert`'s goals);
- `--oracle-episodes`: the same with the twin as the dynamics (`run_latent_episode`).

This is a diagnostic, not the paper's method: the paper's D_v is the L1 distance of V-JEPA 2
latents. The read-out uses the recorded robot state, which a real Imeta-Y1 recording has too.

Seen on the 2-core CPU (2026-12-18): the closed-loop CPU recipe's full model on chip (realtime_cpu,
random-initialised visual encoder, 2 x 2 grid, z-scored latents, residual heads, 400 steps; seed
0 demonstrations), fitted on 30 noisy expert episodes (seeds 400100-400129, 1365 frames, 768
latent dimensions), probed on seeds 400000-400001 at steps 5, 15, 25, 30, goal 3 ahead, 56
candidates. Spearman: the model's cost against the twin's true cost; "true vs progress": the true
cost against the oracle's state cost toward the goal (what a perfect model would rank):

| D_v | held-out R^2 of the read-out | model vs true | true vs progress |
| --- | --- | --- | --- |
| the latents' L1 (the checkpoint's own) | | 0.160 | 0.766 |
| read-out, `tool` (tool point, opening) | 0.84 / 0.94 / 0.99 (x, y, z), 0.90 | 0.002 | 0.399 |
| read-out, `kinematic` (and the tool's axes; 20 fit seeds) | tool 0.67 / 0.43 / 0.97, opening 0.95, axes -5.0 to 0.58 | 0.086 | 0.382 |
| read-out, `state` (joints and gripper, normalised) | -1.4 to 0.90 | -0.088 | 0.204 |

A linear read-out ranks worse than the L1 it replaces, for a perfect model too. A likely reason
(the candidates' spread was not measured): its error on a frame, 0.5-0.9 cm of tool point (R^2
0.94 and 0.84 of a 2.0 and 2.3 cm spread), is as large as the differences between one plan's
candidates, where the L1 over 768 dimensions averages such errors out.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import time

import numpy as np
import torch

import lerobot_policy_feelworld  # noqa: F401  (registers the env and policies)
from lerobot_feelworld import features as F
from lerobot_feelworld.cli_common import policy_overrides
from lerobot_feelworld.eval import oracle as O
from lerobot_feelworld.eval import ranking as R
from lerobot_feelworld.world import WorldModel

logger = logging.getLogger("probe_state_metric")
# Read-out targets: "state", the recorded `observation.state` as the policy normalises it (joints,
# gripper); "kinematic", the oracle's weighted tool point, opening and tool axes (what forward
# kinematics of the recorded joints gives, 3 per cm, 10 per cm, 3 per unit); "privileged", those
# and the object's position (1 per cm), which a real recording does not have; "tool", the tool
# point and the opening only.
TARGETS = ("state", "kinematic", "tool", "privileged")


def seeds_of(text: str) -> list[int]:
    """A:B (a range) or a,b,c as `feelworld-oracle --seeds` takes them; '' is none."""
    return O._seeds(text) if text else []


@torch.no_grad()
def fit_data(
    policy, pre, env, seeds: list[int], steps: int, noise: float, target: str
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per seed: (latents (T, S * D_v), target (T, k)) of the expert with noise on its actions
    (`noise` action standard deviations per dimension); the target is one of `TARGETS`."""
    from lerobot_feelworld.sim.expert import Expert

    std = policy.action_std.double().numpy()
    out = []
    for seed in seeds:
        rng = np.random.default_rng(seed + 7)
        obs, _ = env.reset(seed=seed)
        expert = Expert(env.sim, None, np.random.default_rng(seed))
        xs, ys = [], []
        for _ in range(steps):
            batch = {k: v for k, v in O.env_batch(obs, pre).items() if not k.startswith("observation.goal_")}
            enc = policy.world.encode(batch)
            xs.append(enc.visual[0].float().flatten().numpy())
            if target == "state":
                ys.append(enc.state[0].float().reshape(-1).numpy())
            else:
                s = O.privileged(env.sim)
                parts = {"privileged": s, "kinematic": np.concatenate([s[:4], s[7:]]), "tool": s[:4]}
                ys.append(parts[target])
            action = np.asarray(expert.act(), dtype=np.float64) + noise * std * rng.standard_normal(std.shape)
            obs, _, terminated, _, _ = env.step(action)
            if terminated:
                break
        out.append((np.stack(xs), np.stack(ys)))
    return out


def fit_readout(data, ridges=(1e-3, 1e-2, 1e-1, 1.0)) -> tuple[dict, dict]:
    """Ridge from latents to the target, its penalty chosen by the mean R^2 on the last seed (over
    the target's dimensions that vary there); refitted on all. The read-out is in the target's own
    units. Returns the map {x_mean, W} and the fit's report."""

    def fit(x, y, lam):
        mx, my = x.mean(0), y.mean(0)
        xc = x - mx
        w = np.linalg.solve(xc.T @ xc + lam * len(x) * np.eye(x.shape[1]), xc.T @ (y - my))
        return mx, my, w

    def r2(x, y, params):
        mx, my, w = params
        resid = y - ((x - mx) @ w + my)
        return 1.0 - resid.var(0) / np.maximum(y.var(0), 1e-12)

    def score(r):
        varies = data[-1][1].std(0) > 1e-3 * np.concatenate([d[1] for d in data]).std(0).max()
        return float(np.mean(r[varies]))

    x_tr = np.concatenate([d[0] for d in data[:-1]])
    y_tr = np.concatenate([d[1] for d in data[:-1]])
    x_te, y_te = data[-1]
    scores = {lam: r2(x_te, y_te, fit(x_tr, y_tr, lam)) for lam in ridges}
    best = max(scores, key=lambda lam: score(scores[lam]))
    x_all, y_all = np.concatenate([d[0] for d in data]), np.concatenate([d[1] for d in data])
    mx, _, w = fit(x_all, y_all, best)
    readout = {"x_mean": torch.from_numpy(mx).float(), "W": torch.from_numpy(w).float()}
    report = {
        "frames": int(len(x_all)),
        "latent_dim": int(x_all.shape[1]),
        "ridge": best,
        "held_out_r2_per_state_dim": [round(float(v), 3) for v in scores[best]],
        "held_out_r2_mean_by_ridge": {str(k): round(score(v), 3) for k, v in scores.items()},
        "target_std_per_dim": [round(float(v), 3) for v in y_all.std(0)],
    }
    return readout, report


@contextlib.contextmanager
def readout_metric(readout: dict):
    """D_v of Eq. 15 on the read-out (..., 1, state_dim) of the visual latents (..., S, D_v), for
    the model's cost and the twin's true cost alike."""

    def project(v: torch.Tensor) -> torch.Tensor:
        flat = v.float().flatten(-2) - readout["x_mean"]
        return (flat @ readout["W"]).unsqueeze(-2)

    def wrap(cost):
        def projected(self, pred, rows, goal, settings):
            pred = dataclasses.replace(pred, visual=project(pred.visual))
            goal = dataclasses.replace(goal, visual=project(goal.visual[None])[0])
            return cost(self, pred, rows, goal, settings)

        return projected

    saved = WorldModel.cost, O.LatentTwinOracle.cost
    WorldModel.cost, O.LatentTwinOracle.cost = wrap(saved[0]), wrap(saved[1])
    try:
        yield
    finally:
        WorldModel.cost, O.LatentTwinOracle.cost = saved


def episode(policy, pre, post, env, seed: int, length: int) -> dict:
    """One closed-loop episode of the policy's own planner (its model) on the twin, toward the
    env's goal schedule from the expert on `seed`, as `lerobot-eval` runs it."""
    obs, _ = env.reset(seed=seed)
    policy.reset()
    t0, outcome, steps, first_contact = time.perf_counter(), "running", 0, None
    for step in range(length):
        action = post(policy.select_action(O.env_batch(obs, pre))).reshape(-1).double().numpy()
        obs, _, terminated, _, info = env.step(action)
        steps, outcome = step + 1, info["outcome"]
        if first_contact is None and env.sim.contact():
            first_contact = steps
        if terminated:
            break
    return {
        "seed": seed, "outcome": outcome, "steps": steps, "first_contact": first_contact,
        "seconds": round(time.perf_counter() - t0, 1),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy-path", required=True)
    ap.add_argument("--task", default="chip")
    ap.add_argument("--fit-seeds", default="400100:400110")
    ap.add_argument("--fit-steps", type=int, default=50)
    ap.add_argument(
        "--fit-noise", type=float, default=0.3, help="action noise, in action standard deviations"
    )
    ap.add_argument("--target", choices=TARGETS, default="kinematic")
    ap.add_argument("--seeds", default="400000:400002", help="ranking-probe seeds ('' to skip)")
    ap.add_argument("--steps", default="5,15,25,30")
    ap.add_argument("--candidates", type=int, default=56)
    ap.add_argument("--top-k", type=int, default=8)
    ap.add_argument("--goal-ahead", type=int, default=3)
    ap.add_argument(
        "--episodes", default="", help="closed-loop seeds of the learned planner, read-out metric"
    )
    ap.add_argument("--latent-episodes", default="", help="the same seeds' baseline: the latent L1 metric")
    ap.add_argument(
        "--oracle-episodes", default="", help="seeds with the twin as the dynamics, read-out metric"
    )
    ap.add_argument("--episode-length", type=int, default=50)
    ap.add_argument("--image-size", type=int, default=96, help="the twin's camera size (the data's)")
    ap.add_argument("--out", required=True)
    args, extra = ap.parse_known_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", force=True)
    logging.getLogger("lerobot_feelworld.sim.safety").setLevel(logging.WARNING)
    from lerobot.configs.policies import PreTrainedConfig

    cfg0 = PreTrainedConfig.from_pretrained(args.policy_path)
    setup = O.latent_setup(args.policy_path, args.task, args.image_size, policy_overrides(extra, cfg0))
    policy, pre, post, env = setup.policy, setup.pre, setup.post, setup.env
    report: dict = {"policy_path": args.policy_path, "task": args.task, "extra": extra}
    t0 = time.perf_counter()
    readout, report["fit"] = fit_readout(
        fit_data(policy, pre, env, seeds_of(args.fit_seeds), args.fit_steps, args.fit_noise, args.target)
    )
    report["fit"]["seconds"] = round(time.perf_counter() - t0, 1)
    logger.info("fit: %s", report["fit"])

    if args.seeds:
        cams = [F.camera_of(k) for k in policy.camera_keys]
        hw = (args.image_size, args.image_size)
        side = int(round(np.sqrt(next(iter(policy.world.tactile_points.values()), 256))))
        probe = dict(
            task=args.task, seeds=seeds_of(args.seeds), steps_at=[int(s) for s in args.steps.split(",")],
            n=args.candidates, k=args.top_k, image_hw=hw, cameras=cams, taxels=(side, side),
            goal_ahead=args.goal_ahead,
        )  # fmt: skip
        report["ranking_latent_l1"] = R.run(policy, pre, **probe)["overall"]
        with readout_metric(readout):
            report["ranking_readout"] = R.run(policy, pre, **probe)["overall"]
        for name in ("ranking_latent_l1", "ranking_readout"):
            logger.info("%s: %s", name, {k: v and round(v["mean"], 3) for k, v in report[name].items()})

    def run_episodes(key: str, seeds: list[int], fn) -> None:
        report[key] = []
        for seed in seeds:
            report[key].append(fn(seed))
            logger.info("%s: %s", key, report[key][-1])
            with open(args.out, "w") as f:
                json.dump(report, f, indent=1)

    with readout_metric(readout):
        run_episodes(
            "episodes_readout", seeds_of(args.episodes),
            lambda s: episode(policy, pre, post, env, s, args.episode_length),
        )  # fmt: skip
        run_episodes(
            "oracle_episodes_readout", seeds_of(args.oracle_episodes),
            lambda s: {k: v for k, v in O.run_latent_episode(policy, pre, post, env, s, args.episode_length).items()
                       if k != "actions"},
        )  # fmt: skip
    run_episodes(
        "episodes_latent_l1", seeds_of(args.latent_episodes),
        lambda s: episode(policy, pre, post, env, s, args.episode_length),
    )  # fmt: skip
    with open(args.out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
