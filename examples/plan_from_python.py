"""Use a trained FeelWorld checkpoint from Python: set a goal, then act in receding horizon.

    python examples/plan_from_python.py CHECKPOINT DATASET_ROOT [--repo-id ID] [--episode 0]

CHECKPOINT is a `.../checkpoints/last/pretrained_model` folder written by `lerobot-train`
(for instance by `scripts/demo.sh`). The goal is the last frame of the episode; the script
replays the episode's observations into `select_action` and prints the actions it plans
(the policy replans every `n_action_steps` calls).
"""

import argparse

import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_pre_post_processors

from lerobot_feelworld import features as F
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy
from lerobot_feelworld.video import video_backend


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint")
    ap.add_argument("dataset_root")
    ap.add_argument("--repo-id", default="local/feelworld_demo")
    ap.add_argument("--episode", type=int, default=0)
    ap.add_argument("--steps", type=int, default=6)
    args = ap.parse_args()

    policy = FeelWorldPolicy.from_pretrained(args.checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=args.checkpoint)
    ds = LeRobotDataset(
        args.repo_id, root=args.dataset_root, episodes=[args.episode], video_backend=video_backend()
    )

    goal = ds[ds.num_frames - 1]
    policy.set_goal({k: goal[k] for k in policy.goal_keys})  # encoded once, kept by save_pretrained

    policy.reset()
    for t in range(min(args.steps, ds.num_frames)):
        item = ds[t]
        obs = {k: v for k, v in item.items() if k.startswith(F.OBS_PREFIX) and isinstance(v, torch.Tensor)}
        action = post(policy.select_action(pre(obs)))  # (1, 7) in the dataset's units
        plan = policy.last_plan
        print(
            f"t={t}: action {[round(x, 3) for x in action[0].tolist()]}  (plan cost {plan.best_cost.item():.3f})"
        )


if __name__ == "__main__":
    main()
