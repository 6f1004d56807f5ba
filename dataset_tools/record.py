"""`feelworld-record`: record demonstrations or policy rollouts on the `imeta_y1` robot in the
data contract's layout, with outcome and planner fields, through the shared `WriterSession`.

Same flags as the stock commands (`--robot.*`, `--teleop.*`, `--policy.path`, `--dataset.*`):

    feelworld-record --robot.type=imeta_y1 --robot.backend=sim --robot.task=chip \
        --teleop.type=imeta_y1_scripted --dataset.repo_id=local/chip_demos --dataset.root=demos \
        --dataset.num_episodes=10 --dataset.fps=6 --dataset.episode_time_s=8 --dataset.single_task="..."
    feelworld-record --robot.type=imeta_y1 --robot.backend=sim --policy.path=CKPT \
        --dataset.repo_id=local/rollout_chip --dataset.root=rollouts ...

What stock `lerobot-record` / `lerobot-rollout` cannot store, and this writes:

- `observation.tactile.<sensor>` flat (3N,) (or (N, 3) with `--tactile_storage=points`), bit for bit;
- `observation.contact`, `observation.slip`, `observation.state` (7,), `action` (7,);
- `next.success` bool (1,): the twin's outcome at that frame is success (False on the sdk backend,
  which does not know it); `robot.held` float32 (1,): 1.0 where the robot held instead of acting
  (planner deadline missed);
- with a policy: `planner.cost`, `planner.tactile_cost`, `planner.slip_cost`, `planner.gate`
  float32 (1,) from the policy's last CEM result (`last_plan.history[-1]`: the best candidate's
  total cost, tactile and slip terms, and the contact gate of its first step), and
  `planner.replanned` (1.0 on the frames where a new plan was made).

Episodes are `episode_time_s * fps` control steps. On the sim backend the clock is the twin's
(one step per action, no waiting) and the scene is reset (seed `robot.seed + k`) before episode
k; on the sdk backend each step is paced at `--dataset.fps` on the wall clock, and the arm holds
for `--dataset.reset_time_s` between episodes while a person resets the scene. The per-episode
record (outcome, seed, deadline misses) is kept in the writer's journal and, with its
`episode_index`, in `<root>/meta/feelworld_episodes.jsonl` (rewritten from the journal at every
commit, the format `feelworld-convert` writes too).
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lerobot.configs import parser
from lerobot.configs.dataset import DatasetRecordConfig
from lerobot.configs.policies import PreTrainedConfig
from lerobot.robots import RobotConfig
from lerobot.teleoperators import TeleoperatorConfig

from lerobot_feelworld import features as F

logger = logging.getLogger(__name__)

TOOL = "feelworld-record"
SUCCESS_KEY = "next.success"
HELD_KEY = "robot.held"
PLANNER_KEYS = {
    "planner.cost": "best_cost",
    "planner.tactile_cost": "tactile",
    "planner.slip_cost": "slip",
    "planner.gate": "gate",
}
REPLANNED_KEY = "planner.replanned"


def record_features(robot, *, use_videos: bool, tactile_storage: str, with_policy: bool) -> dict:
    c = robot.config
    cams = {cam: robot.observation_features[cam][:2] for cam in c.camera_names}
    feats = F.build_features(
        cams,
        dict.fromkeys(c.tactile_sensors, c.n_points),
        use_videos=use_videos,
        tactile_storage=tactile_storage,
    )
    feats[SUCCESS_KEY] = {"dtype": "bool", "shape": (1,), "names": None}
    feats[HELD_KEY] = {"dtype": "float32", "shape": (1,), "names": None}
    if with_policy:
        for key in (*PLANNER_KEYS, REPLANNED_KEY):
            feats[key] = {"dtype": "float32", "shape": (1,), "names": None}
    return feats


def contract_observation(robot, obs: dict, tactile_storage: str = "points") -> dict[str, np.ndarray]:
    """The robot's observation dict in the data contract's keys (numpy, unbatched)."""
    from lerobot_feelworld.robots.imeta_y1.imeta_y1 import CONTACT_NAME, SLIP_NAME, tactile_names

    c = robot.config
    out = {F.image_key(cam): np.asarray(obs[cam]) for cam in c.camera_names}
    out[F.STATE_KEY] = np.array([obs[k] for k in F.JOINT_NAMES], dtype=np.float32)
    for s in c.tactile_sensors:
        pts = np.array([obs[k] for k in tactile_names(s, c.n_points)], dtype=np.float32).reshape(
            c.n_points, 3
        )
        out[F.tactile_key(s)] = pts.reshape(-1) if tactile_storage == "flat" else pts
    out[F.CONTACT_KEY] = np.array([obs[CONTACT_NAME]], dtype=np.float32)
    out[F.SLIP_KEY] = np.array([obs[SLIP_NAME]], dtype=np.float32)
    return out


def policy_batch(contract: dict[str, np.ndarray], n_points: int) -> dict:
    """Contract observation -> the policy's unbatched tensors (images float CHW in [0, 1])."""
    import torch

    batch = {}
    for k, v in contract.items():
        t = torch.from_numpy(np.ascontiguousarray(v))
        if k.startswith(F.IMAGE_PREFIX):
            t = t.permute(2, 0, 1).float() / 255.0
        elif F.is_tactile_key(k):
            t = F.as_points(t, n_points)
        batch[k] = t
    return batch


def planner_fields(plan, replanned: bool) -> dict[str, np.ndarray]:
    """The best candidate's cost terms and first-step gate from a CEM result (batch item 0)."""
    last = plan.history[-1] if plan is not None and plan.history else {}
    out = {}
    for key, name in PLANNER_KEYS.items():
        v = last.get(name)
        out[key] = np.array([np.nan if v is None else float(v.detach().reshape(-1)[0])], np.float32)
    out[REPLANNED_KEY] = np.array([float(replanned)], np.float32)
    return out


@dataclass
class Policy:
    """A loaded feelworld policy with its processors: observation -> action dict + planner fields."""

    policy: object
    pre: object
    post: object
    n_points: int

    def reset(self) -> None:
        self.policy.reset()
        self.pre.reset()
        self.post.reset()

    def act(self, contract: dict) -> tuple[dict, dict]:
        import torch

        before = self.policy.last_plan
        with torch.no_grad():
            batch = self.pre(policy_batch(contract, self.n_points))
            action = self.post(self.policy.select_action(batch))
        vec = action.reshape(-1).cpu().numpy().astype(np.float64)
        plan = self.policy.last_plan
        return dict(zip(F.JOINT_NAMES, vec.tolist(), strict=True)), planner_fields(plan, plan is not before)


def bound_mismatch(policy, robot_bound) -> str | None:
    """Why the robot would clip what `policy` plans (its per-step bound, in the dataset's units,
    is missing or above the robot's `robot_bound` somewhere), or None when it never would."""
    planned = policy.max_delta
    planned = None if planned is None else (planned * policy.action_std).tolist()
    if planned is not None and len(planned) == len(robot_bound):
        if all(p <= r * (1 + 1e-6) for p, r in zip(planned, robot_bound, strict=True)):
            return None
    return (
        f"the policy's per-step bound {None if planned is None else [round(p, 4) for p in planned]} is not "
        f"within the robot's --robot.max_step_delta {list(robot_bound)}: the robot bounds what the planner "
        "did not, so what is executed may differ from what was planned (set --policy.action_max_delta)"
    )


def load_policy(policy_cfg, n_points: int) -> Policy:
    from lerobot.policies import get_policy_class, make_pre_post_processors

    policy = get_policy_class(policy_cfg.type).from_pretrained(policy_cfg.pretrained_path, config=policy_cfg)
    policy.eval()
    pre, post = make_pre_post_processors(
        policy_cfg=policy_cfg,
        pretrained_path=policy_cfg.pretrained_path,
        preprocessor_overrides={"device_processor": {"device": policy_cfg.device}},
    )
    return Policy(policy, pre, post, n_points)


def episode_frames(robot, source, *, steps: int, task: str, tactile_storage: str, paced_fps: float | None):
    """Run one episode on `robot`, yielding the dataset frames; `source` is a teleop or a Policy.

    The episode's outcome lands in `robot.last_outcome` when the episode ends.
    """
    sim = getattr(robot.backend, "sim", None)
    robot.last_outcome = None
    for _ in range(steps):
        t0 = time.perf_counter()
        obs = robot.get_observation()
        contract = contract_observation(robot, obs, tactile_storage)
        extra = {}
        if isinstance(source, Policy):
            action, extra = source.act(contract)
        else:
            action = source.get_action()
        # The stored action (float32) is exactly the one sent: a recorded episode replays bit for bit.
        stored = np.array([action[k] for k in F.JOINT_NAMES], dtype=np.float32)
        action = dict(zip(F.JOINT_NAMES, stored.tolist(), strict=True))
        missed = robot.n_missed
        robot.send_action(action)
        outcome = sim.outcome() if sim is not None else None
        robot.last_outcome = outcome
        frame = {
            **contract,
            F.ACTION_KEY: stored,
            SUCCESS_KEY: np.array([outcome == "success"]),
            HELD_KEY: np.array([float(robot.n_missed > missed)], np.float32),
            **extra,
            "task": task,
        }
        yield frame
        if paced_fps:
            time.sleep(max(0.0, 1.0 / paced_fps - (time.perf_counter() - t0)))


def record(cfg) -> list[dict]:
    """Record `cfg.dataset.num_episodes` episodes; returns this run's episode records."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.robots.utils import make_robot_from_config
    from lerobot.teleoperators.utils import make_teleoperator_from_config

    from lerobot_feelworld.video import video_backend

    from .journal import WriterSession

    ds = cfg.dataset
    if (cfg.teleop is None) == (cfg.policy is None):
        raise ValueError("feelworld-record needs exactly one of --teleop.type=... and --policy.path=...")
    if cfg.policy is not None and not ds.repo_id.split("/")[-1].startswith("rollout_"):
        raise ValueError(f"--dataset.repo_id={ds.repo_id}: policy rollouts go to a repo named rollout_<name>")
    if cfg.tactile_storage not in F.TACTILE_STORAGES:
        raise ValueError(
            f"--tactile_storage must be one of {F.TACTILE_STORAGES}, got {cfg.tactile_storage!r}"
        )
    steps = int(round(ds.episode_time_s * ds.fps))
    if steps < 2:
        raise ValueError(f"--dataset.episode_time_s x --dataset.fps gives {steps} steps; need >= 2")
    robot = make_robot_from_config(cfg.robot)
    features = record_features(
        robot, use_videos=ds.video, tactile_storage=cfg.tactile_storage, with_policy=cfg.policy is not None
    )
    root = Path(ds.root)
    writer_kw = dict(video_backend=video_backend(), rgb_encoder=ds.rgb_encoder)
    settings = {
        "robot": cfg.robot.type,
        "backend": cfg.robot.backend,
        "fps": ds.fps,
        "storage": cfg.tactile_storage,
    }
    session = WriterSession(
        root,
        tool=TOOL,
        settings=settings,
        create=lambda feats: LeRobotDataset.create(
            ds.repo_id, ds.fps, feats, root=root, robot_type=robot.name, use_videos=ds.video, **writer_kw
        ),
        resume=lambda: LeRobotDataset.resume(ds.repo_id, root=root, **writer_kw),
        commit_every=cfg.commit_every,
        overwrite=cfg.overwrite,
        episode_records=dict,  # meta/feelworld_episodes.jsonl: the whole record
    )
    source = load_policy(cfg.policy, robot.config.n_points) if cfg.policy is not None else None
    if source is not None and (why := bound_mismatch(source.policy, robot.config.max_step_delta)):
        logger.warning(why)
    teleop = make_teleoperator_from_config(cfg.teleop) if cfg.teleop is not None else None
    records = []
    from tqdm import tqdm

    with session:
        first = session.next_index
        if teleop is not None:
            teleop.connect()
            source = teleop
        robot.connect()
        try:
            for k in tqdm(range(first, first + ds.num_episodes), desc=TOOL, disable=not cfg.progress):
                if cfg.robot.backend != "sim" and k > first and ds.reset_time_s > 0:
                    # A person resets the real scene; the arm holds its last command meanwhile.
                    logger.info("reset the scene: %.0f s before episode %d", ds.reset_time_s, k)
                    time.sleep(ds.reset_time_s)
                robot.reset_scene(seed=robot.config.seed + k)
                if isinstance(source, Policy):
                    source.reset()
                missed0 = robot.n_missed
                # The whole episode first: its record (outcome, misses) is complete when written.
                frames = list(
                    episode_frames(
                        robot,
                        source,
                        steps=steps,
                        task=ds.single_task,
                        tactile_storage=cfg.tactile_storage,
                        paced_fps=None if cfg.robot.backend == "sim" else ds.fps,
                    )
                )
                rec = {
                    "name": f"episode_{k:06d}",
                    "frames": steps,
                    "seed": robot.config.seed + k,
                    "outcome": robot.last_outcome,
                    "success": robot.last_outcome == "success",
                    "deadline_misses": robot.n_missed - missed0,
                    "origin": "twin" if cfg.robot.backend == "sim" else "real",
                }
                # Label counts, as the converter records them (the card reads them); recorded at
                # the dataset's rate, so the raw and the written labels are the same.
                labels = {
                    "frames": steps,
                    "contact_frames": int(sum(f[F.CONTACT_KEY][0] > 0 for f in frames)),
                    "slip_frames": int(sum(f[F.SLIP_KEY][0] > 0 for f in frames)),
                }
                rec["labels_raw"] = rec["labels_out"] = labels
                session.add_episode(frames, rec, features=features)
                records.append(rec)
                logger.info("episode %d: %s", k, rec)
        finally:
            robot.disconnect()  # the arm holds (see the robot's safety rules)
            if teleop is not None:
                teleop.disconnect()
    if ds.push_to_hub:
        push_recorded(root, ds.repo_id, private=bool(ds.private), tags=ds.tags)
    return records


def push_recorded(root: Path, repo_id: str, *, private: bool = False, tags: list[str] | None = None) -> None:
    """Upload with LeRobot's `push_to_hub`: data, videos and meta (episode records included), not
    the writer's journal; the card's tags say tactile / simulation as the converter's do."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_feelworld.video import video_backend

    from .hub import UPLOAD_PATTERNS, card_tags, origins

    dataset = LeRobotDataset(repo_id, root=root, video_backend=video_backend())
    origin = origins(root)
    where = "the MuJoCo twin of the Imeta-Y1" if origin.get("twin") else "an Imeta-Y1 arm"
    dataset.push_to_hub(
        tags=[*card_tags(dataset.meta.features, origin), *(tags or [])],
        private=private,
        allow_patterns=UPLOAD_PATTERNS,
        dataset_description=(
            f"Episodes recorded on {where} with DM tactile sensors by `feelworld-record` (lerobot-feelworld) "
            f"at {dataset.fps} fps, in the FeelWorld data contract (tactile point clouds of N points in mm), "
            "with per-frame `next.success` and, for policy rollouts, the planner's cost, tactile cost and "
            "gate. Per-episode records (seed, outcome, deadline misses): `meta/feelworld_episodes.jsonl`."
        ),
    )


@dataclass
class FeelWorldRecordConfig:
    robot: RobotConfig
    dataset: DatasetRecordConfig = field(default_factory=DatasetRecordConfig)
    teleop: TeleoperatorConfig | None = None
    policy: PreTrainedConfig | None = None
    # Tactile storage: "flat" (3N,), which lerobot-edit-dataset can edit, or "points" (N, 3); see
    # features.TACTILE_STORAGES.
    tactile_storage: str = F.DEFAULT_TACTILE_STORAGE
    commit_every: int = 1  # episodes per crash-safe commit of the writer session
    overwrite: bool = False
    progress: bool = True

    def __post_init__(self):
        path = parser.get_path_arg("policy")
        if path:
            overrides = parser.get_cli_overrides("policy") or []
            self.policy = PreTrainedConfig.from_pretrained(path, cli_overrides=overrides)
            self.policy.pretrained_path = path

    @classmethod
    def __get_path_fields__(cls) -> list[str]:
        return ["policy"]


def main(argv: list[str] | None = None) -> int:
    import draccus
    from lerobot.utils.import_utils import register_third_party_plugins

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    register_third_party_plugins()
    import lerobot_policy_feelworld  # noqa: F401  (the robot, when the plugin is on the path only)

    argv = sys.argv[1:] if argv is None else argv
    sys.argv = [sys.argv[0], *argv]  # LeRobot's path-argument helpers read sys.argv
    try:
        cfg = draccus.parse(
            config_class=FeelWorldRecordConfig, args=parser.filter_path_args(["policy"], argv)
        )
        records = record(cfg)
    except (ValueError, FileExistsError, FileNotFoundError, ImportError, RuntimeError) as e:
        print(f"{TOOL}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{TOOL}: interrupted; the arm holds, committed episodes are kept", file=sys.stderr)
        return 130
    ok = sum(bool(r["success"]) for r in records)
    print(f"{TOOL}: {len(records)} episode(s) written to {cfg.dataset.root} ({ok} successful)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
