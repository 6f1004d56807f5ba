"""Planning goals from a dataset frame or from files.

When no goal episode is given, the goal comes from the first successful episode of a dataset
that records outcomes, else from episode 0. Outcomes are read from the dataset's per-episode
records, `meta/feelworld_episodes.jsonl` (one JSON object per line, `episode_index` and
`outcome` among its keys), which `feelworld-convert` writes for recordings that carry their
outcome (the twin's demos) and `feelworld-record` for what it records.
"""

from __future__ import annotations

import functools
import json
import logging
from collections import Counter
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

from lerobot_feelworld import features as F
from lerobot_feelworld import folded
from lerobot_feelworld.observation_guard import check_finite
from lerobot_feelworld.world import Goal

logger = logging.getLogger(__name__)


# Per-episode records of a dataset, beside LeRobot's own meta files (written by dataset_tools).
EPISODES_FILE = "meta/feelworld_episodes.jsonl"
SUCCESS = "success"
PLAY = "play"  # the kind of `feelworld-sim-demos --play-share` episodes: exploration, never a goal
EXPLORE = "explore"  # `feelworld-sim-demos --explore-share` episodes: the planner's candidates, never a goal


def episode_records(root: str | Path) -> list[dict]:
    """The records of `<root>/meta/feelworld_episodes.jsonl` in file order; [] without the file.

    A record without `episode_index` (files written before it was recorded) is the episode of
    its line number.
    """
    path = Path(root) / EPISODES_FILE
    if not path.is_file():
        return []
    records = []
    for n, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as e:
            raise ValueError(
                f"{path}: line {n + 1}: expected a JSON object, found {line[:60]!r} ({e})"
            ) from None
        if not isinstance(rec, dict):
            raise ValueError(f"{path}: line {n + 1}: expected a JSON object, found a {type(rec).__name__}")
        records.append({"episode_index": len(records), **rec})
    return records


class GoalChoice(NamedTuple):
    episode: int
    reason: str
    warn: bool = False  # outcomes are known and none is a success: the goal shows a failure


def choose_goal_episode(records: list[dict], num_episodes: int) -> GoalChoice:
    """The episode to take the goal from when none is given (pure): the first successful one
    when the records say outcomes, episode 0 otherwise.

    Records that do not describe the dataset's `num_episodes` episodes one by one (a dataset
    edited after it was written) are not trusted: episode 0, with a warning.
    """
    if not records:
        return GoalChoice(0, f"the dataset records no outcomes (no {EPISODES_FILE})")
    indices = sorted(int(r["episode_index"]) for r in records)
    if indices != list(range(num_episodes)):
        return GoalChoice(
            0,
            f"its {EPISODES_FILE} does not hold one record per episode ({len(records)} records, indices "
            f"{indices[0]}..{indices[-1]}; the dataset has {num_episodes} episodes): its outcomes are not used",
            warn=True,
        )
    outcomes = {int(r["episode_index"]): r.get("outcome") for r in records}
    if all(o is None for o in outcomes.values()):
        return GoalChoice(0, f"the dataset records no outcomes ({EPISODES_FILE} has none)")
    play = {int(r["episode_index"]) for r in records if r.get("perturbation") in (PLAY, EXPLORE)}
    wins = [i for i in sorted(outcomes) if outcomes[i] == SUCCESS and i not in play]  # a demonstration's
    if not wins:
        seen = ", ".join(f"{o} {n}" for o, n in sorted(Counter(map(str, outcomes.values())).items()))
        return GoalChoice(
            0, f"no episode succeeded (outcomes: {seen}); pass --policy.goal_episode to choose one", warn=True
        )
    first = wins[0]
    before = Counter(str(outcomes[i]) for i in range(first))
    after = f", after {first} that did not: " + ", ".join(f"{o} {n}" for o, n in sorted(before.items()))
    return GoalChoice(first, f"the first successful episode in {EPISODES_FILE}" + (after if first else ""))


# The flags that set a goal, as error messages name them.
GOAL_FLAGS = (
    "--policy.goal_dataset_root=DIR (and/or --policy.goal_dataset_repo_id=ID; with --policy.goal_episode=N, "
    "--policy.goal_frame=F, --policy.goal_schedule=...) or --policy.goal_image_dir=DIR"
)
TRAIN_CONFIG_FILE = "train_config.json"  # what lerobot-train writes into pretrained_model/


class GoalSource(NamedTuple):
    """Where a policy's goal episode comes from: a LeRobot dataset (`repo_id` and/or local
    `root`) and, for messages, why it is that one."""

    repo_id: str | None
    root: str | None
    origin: str  # "--policy.goal_dataset_root" or "the training dataset of <checkpoint>"
    default: bool  # chosen from the checkpoint's training dataset, not given by a flag


def train_config_paths(pretrained_path: str | Path) -> list[Path]:
    """Where a checkpoint's `train_config.json` may be: inside `pretrained_model/` (where
    lerobot-train's `save_checkpoint` writes it) or beside it."""
    p = Path(pretrained_path)
    return [p / TRAIN_CONFIG_FILE, p.parent / TRAIN_CONFIG_FILE]


def training_dataset(pretrained_path: str | Path) -> GoalSource:
    """The dataset a `lerobot-train` checkpoint was trained on, from its `train_config.json`
    (`dataset.repo_id`, `dataset.root`). A missing file or dataset entry is refused naming the
    paths tried and the goal flags."""
    tried = train_config_paths(pretrained_path)
    found = next((t for t in tried if t.is_file()), None)
    if found is None:
        raise FileNotFoundError(
            f"FeelWorld has no planning goal: the checkpoint {pretrained_path} has no {TRAIN_CONFIG_FILE} "
            f"(tried {', '.join(str(t) for t in tried)}) to say its training dataset; set {GOAL_FLAGS}"
        )
    try:
        dataset = json.loads(found.read_text()).get("dataset") or {}
    except (json.JSONDecodeError, AttributeError) as e:
        raise ValueError(
            f"{found}: expected LeRobot's training config (a JSON object), cannot read it ({e})"
        ) from None
    repo_id, root = dataset.get("repo_id"), dataset.get("root")
    if not isinstance(repo_id, str) and not root:
        raise ValueError(
            f"{found}: its 'dataset' names no repo_id or root (a multi-dataset or streamed run?); set {GOAL_FLAGS}"
        )
    return GoalSource(
        repo_id if isinstance(repo_id, str) else None,
        str(root) if root else None,
        f"the training dataset of the checkpoint ({found})",
        default=True,
    )


def goal_source(repo_id: str | None, root: str | None, pretrained_path: str | Path | None) -> GoalSource:
    """The goal dataset a policy uses: the one its goal flags name, else its checkpoint's
    training dataset (`training_dataset`). Without either, a `RuntimeError` naming the flags."""
    if repo_id is not None or root is not None:
        return GoalSource(repo_id, root, "--policy.goal_dataset_root / --policy.goal_dataset_repo_id", False)
    if pretrained_path is None:
        raise RuntimeError(
            "FeelWorld has no planning goal: call policy.set_goal(observation), or set "
            f"{GOAL_FLAGS} (without goal_episode the first successful episode, or episode 0, is chosen); "
            "a checkpoint loaded with --policy.path takes its training dataset's goal by default"
        )
    return training_dataset(pretrained_path)


def _goal_meta(source: GoalSource):
    """The LeRobot metadata of the goal dataset; a dataset that cannot be opened (moved, not on
    this machine, offline) is refused naming the path tried and the goal flags."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.utils.constants import HF_LEROBOT_HOME

    name = source.repo_id or Path(source.root).name
    where = Path(source.root) if source.root else HF_LEROBOT_HOME / name
    info = where / "meta" / "info.json"
    if source.root is not None and not info.is_file():
        raise FileNotFoundError(
            f"goal dataset not found: {info.resolve()} does not exist ({source.origin}); "
            f"copy the dataset there or set {GOAL_FLAGS}"
        )
    try:
        return LeRobotDatasetMetadata(name, root=source.root)
    except Exception as e:  # the Hub client's errors when offline or the id is unknown
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise FileNotFoundError(
            f"goal dataset {name} cannot be opened (tried {info}; {source.origin}): {first}; set {GOAL_FLAGS}"
        ) from e


def episode_task(meta, episode: int) -> str | None:
    """The task an episode of a LeRobot dataset records (its first one), None if none."""
    if not 0 <= episode < meta.total_episodes:
        raise IndexError(
            f"goal_episode {episode} is not an episode of the goal dataset ({meta.total_episodes} episodes)"
        )
    tasks = meta.episodes[episode].get("tasks") if meta.episodes is not None else None
    return str(tasks[0]) if tasks else None


@functools.cache
def twin_task_names() -> dict[str, str]:
    """The twin's task descriptions (what `imeta_y1_sim` gives as the observation's task and
    what its demonstrations record) -> the `--env.task` names."""
    from lerobot_feelworld.sim.tasks import TASKS

    return {cls().description: name for name, cls in TASKS.items()}


def check_goal_task(goal_task: str | None, env_tasks, where: str) -> None:
    """Refuse a goal episode of another task than the twin's (`env_tasks`: the observation's
    `task`, a string or one per env). Outside the twin (the robot's task is free text) a
    different task is only warned about."""
    if goal_task is None or env_tasks is None:
        return
    env_tasks = [env_tasks] if isinstance(env_tasks, str) else list(env_tasks)
    names = twin_task_names()
    for task in {t for t in env_tasks if t and t != goal_task}:
        if task in names:
            shown = f"'{names[goal_task]}'" if goal_task in names else f"{goal_task!r}"
            raise ValueError(
                f"the planning goal is {where}, an episode of task {shown}, but --env.task={names[task]}: "
                f"give a goal of that task ({GOAL_FLAGS}) or run --env.task with the goal's task"
            )
        logger.warning("Planning goal: %s records task %r, this run's task is %r", where, goal_task, task)


def _goal_episode(
    repo_id: str | None,
    root: str | Path | None,
    episode: int | None,
    env_task=None,
    source: GoalSource | None = None,
):
    """The goal episode of a LeRobot dataset, opened: (dataset, episode, why it was chosen).
    `episode=None` chooses it (`choose_goal_episode`), warning when the choice shows a failure.
    With `env_task` (the observation's task), a goal of another twin task is refused
    (`check_goal_task`)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    source = source or GoalSource(repo_id, None if root is None else str(root), "the goal dataset", False)
    meta = _goal_meta(source)
    name = source.repo_id or Path(source.root).name
    if episode is None:
        choice = choose_goal_episode(episode_records(meta.root), meta.total_episodes)
        episode, why = choice.episode, choice.reason
        if choice.warn:
            logger.warning(
                "Planning goal from episode %d of %s: %s", episode, source.root or source.repo_id, why
            )
    else:
        why = "given by goal_episode"
    check_goal_task(
        episode_task(meta, episode), env_task, f"episode {episode} of {source.root or source.repo_id}"
    )
    return (
        LeRobotDataset(name, root=source.root, episodes=[episode], video_backend=_video_backend()),
        episode,
        why,
    )


def _video_backend() -> str:
    from lerobot_feelworld.video import video_backend

    return video_backend()


GOAL_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _goal_entry_from_files(folder: Path, camera_keys: list[str], sensors: list[str]) -> dict[str, Tensor]:
    """One entry of `goal_observations_from_files`: the paths it needs, each refused by name when
    missing, read by `goal_from_files`."""
    images = {}
    for key in camera_keys:
        cam = F.camera_of(key)
        found = [folder / f"{cam}{ext}" for ext in GOAL_IMAGE_SUFFIXES if (folder / f"{cam}{ext}").is_file()]
        if not found:
            raise FileNotFoundError(
                f"goal_image_dir: {folder} has no image of camera '{cam}' (expected {cam}.png or .jpg, an RGB image)"
            )
        images[cam] = found[0]
    clouds = {s: folder / f"{s}.npy" for s in sensors}
    for sensor, path in clouds.items():
        if not path.is_file():
            raise FileNotFoundError(
                f"goal_image_dir: {path} is missing: a tactile policy's goal needs sensor '{sensor}''s cloud "
                "(N, 3) in mm, saved with numpy.save"
            )
    return goal_from_files(images, clouds)


def goal_observations_from_files(
    root: str | Path, camera_keys: list[str], sensors: list[str]
) -> list[dict[str, Tensor]]:
    """Goal observations from a folder (`FeelWorldConfig.goal_image_dir`): one entry from
    `<camera>.png` files (and `<sensor>.npy` clouds) in the folder itself, or one per numbered
    sub-folder `0/`, `1/`, ... in numeric order (a schedule). Images are RGB at any size (the
    encoder resizes them), as the cameras see the goal."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"goal_image_dir: {root} is not a folder")
    entries = sorted(
        (p for p in root.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name)
    )
    folders = entries or [root]
    return [_goal_entry_from_files(folder, camera_keys, sensors) for folder in folders]


def goal_from_dataset(
    *,
    repo_id: str | None,
    root: str | Path | None,
    episode: int | None,
    frame: int,
    keys: list[str],
    env_task=None,
    source: GoalSource | None = None,
) -> dict[str, Tensor]:
    """Observation `keys` of frame `frame` (negative counts from the end, -1 = last frame) of
    episode `episode` of a LeRobot dataset (local `root`, or `repo_id` from the Hub cache).

    `episode=None` chooses it (`choose_goal_episode`): the first successful episode when the
    dataset records outcomes, else episode 0; the log says which and why. `env_task` and
    `source` as `_goal_episode` takes them.
    """
    ds, episode, why = _goal_episode(repo_id, root, episode, env_task, source)
    if source is not None:
        root, repo_id = source.root, source.repo_id
    n = ds.num_frames
    if not -n <= frame < n:
        raise IndexError(f"goal frame {frame} is outside episode {episode} of {root or repo_id} ({n} frames)")
    item = folded.unfold_item(ds[frame % n], folded.dataset_layout(ds.meta.features))
    missing = [k for k in keys if k not in item]
    if missing:
        raise KeyError(f"goal dataset {root or repo_id} has no {missing} (has {sorted(item)})")
    logger.info(
        "Planning goal: episode %d frame %d of %s (%s)%s",
        episode,
        frame % n,
        root or repo_id,
        why,
        _how(source),
    )
    return {k: item[k] for k in keys}


def goal_from_files(images: dict[str, str | Path], tactile: dict[str, str | Path]) -> dict[str, Tensor]:
    """Goal observation from image files (camera -> path) and point clouds (sensor -> .npy of
    shape (N, 3) in mm)."""
    from PIL import Image

    obs: dict[str, Tensor] = {}
    for cam, path in images.items():
        arr = np.asarray(Image.open(path).convert("RGB"), dtype=np.float32) / 255.0
        obs[F.image_key(cam)] = torch.from_numpy(arr).permute(2, 0, 1).contiguous()
    for sensor, path in tactile.items():
        pts = np.load(path)
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.isfinite(pts).all():
            raise ValueError(f"{path}: expected a finite (N, 3) point cloud, found shape {pts.shape}")
        obs[F.tactile_key(sensor)] = torch.from_numpy(pts.astype(np.float32))
    return obs


def _how(source: GoalSource | None) -> str:
    """The end of the goal's log line where the goal was chosen by default: whence, and how to
    change it."""
    if source is None or not source.default:
        return ""
    return f"; chosen by default from {source.origin}; to change it, set {GOAL_FLAGS}"


# Goal schedules: which frames of a demonstration become the planner's successive goals.
SCHEDULES = ("final", "phases", "every:K")
PRE_CONTACT_FRAMES = 2  # the "pre-grasp" phase goal: this many frames before the first contact
GRIPPER_INDEX = 6  # the (first) arm's gripper opening in the state (features.py's layout)


def parse_schedule(spec: str) -> tuple[str, int]:
    """ "final" -> ("final", 0); "phases" -> ("phases", 0); "every:K" -> ("every", K >= 1)."""
    if spec in ("final", "phases"):
        return spec, 0
    kind, _, k = spec.partition(":")
    if kind == "every" and k.isdigit() and int(k) >= 1:
        return "every", int(k)
    raise ValueError(f"goal_schedule must be one of {SCHEDULES} (K >= 1 frames), got {spec!r}")


DEFAULT_BUDGET = 4  # control steps per entry of a `final` or `phases` schedule


def resolve_budget(budget: int, spec: str) -> int:
    """`goal_budget` with 0 resolved: the spacing K of an `every:K` schedule (an entry stays
    current no longer than the expert took to get from the one before), else `DEFAULT_BUDGET`."""
    if budget < 0:
        raise ValueError(f"goal_budget must be >= 0 (0 = the schedule's spacing), got {budget}")
    if budget:
        return budget
    kind, k = parse_schedule(spec)
    return k if kind == "every" else DEFAULT_BUDGET


def schedule_frames(spec: str, n_frames: int, contact=None, gripper=None) -> list[int]:
    """The frames of an episode of `n_frames` that a schedule takes as goals, in order (pure).

    `final`: the last frame. `every:K`: frames K, 2K, ... and the last. `phases`: the frames
    where the episode's phases change, as its contact flags (n_frames,) and gripper opening
    (n_frames,) mark them: pre-grasp (`PRE_CONTACT_FRAMES` before the first contact), the first
    contact, the grasp closed (the first frame from contact on where the gripper stops closing)
    and the last frame (lifted); without contact flags, or no contact, just the last frame."""
    kind, k = parse_schedule(spec)
    last = n_frames - 1
    if n_frames < 1:
        raise ValueError("a goal schedule needs an episode with at least one frame")
    if kind == "final":
        return [last]
    if kind == "every":
        return sorted({*range(k, last, k), last})
    if contact is None or not np.asarray(contact).any():
        return [last]
    contact = np.asarray(contact).reshape(-1) > 0.5
    first = int(np.argmax(contact))
    frames = [max(first - PRE_CONTACT_FRAMES, 0), first]
    if gripper is not None:
        g = np.asarray(gripper, dtype=float).reshape(-1)
        closing = np.diff(g) < -1e-6  # frame t -> t+1 closes
        closed = next((t for t in range(first, last) if not closing[t]), last)
        frames.append(closed)
    frames.append(last)
    return sorted(set(frames))


def goal_schedule_from_dataset(
    *,
    repo_id: str | None,
    root: str | Path | None,
    episode: int | None,
    schedule: str,
    keys: list[str],
    env_task=None,
    source: GoalSource | None = None,
) -> list[dict[str, Tensor]]:
    """The observations `keys` of the frames `schedule_frames` picks from an episode of a LeRobot
    dataset (`episode=None`: chosen as `goal_from_dataset` does)."""
    ds, episode, why = _goal_episode(repo_id, root, episode, env_task, source)
    if source is not None:
        root, repo_id = source.root, source.repo_id
    layout = folded.dataset_layout(ds.meta.features)  # a stock-recorded dataset: split its state
    table = ds.hf_dataset.with_format("numpy")
    columns = {k: table[k] for k in (F.CONTACT_KEY, F.STATE_KEY) if k in ds.meta.features}
    columns = folded.unfold_item({k: np.asarray(v) for k, v in columns.items()}, layout)
    contact = columns.get(F.CONTACT_KEY)
    gripper = columns[F.STATE_KEY][:, GRIPPER_INDEX] if F.STATE_KEY in columns else None
    frames = schedule_frames(schedule, ds.num_frames, contact, gripper)
    out = []
    for frame in frames:
        item = folded.unfold_item(ds[frame], layout)
        missing = [k for k in keys if k not in item]
        if missing:
            raise KeyError(f"goal dataset {root or repo_id} has no {missing} (has {sorted(item)})")
        out.append({k: item[k] for k in keys})
    logger.info(
        "Planning goals (%s): frames %s of episode %d of %s (%s)%s",
        schedule,
        frames,
        episode,
        root or repo_id,
        why,
        _how(source),
    )
    return out


class GoalStore(nn.Module):
    """The planning goals kept with the checkpoint: a schedule of up to `capacity` goal latents
    (buffers) and how many are set, and the progress along it in the current episode.

    The planner plans toward the current entry; `advance` moves to the next one when the
    observed visual latent is within `reach` (mean absolute distance) of the entry or the entry's
    `budget` of control steps is spent, whichever comes first; the last entry holds. A single
    goal (`set`) is a schedule of one."""

    def __init__(
        self, visual_shape: tuple[int, int], sensors: list[str], tactile_dim: int, capacity: int = 1
    ):
        super().__init__()
        self.sensors = list(sensors)
        self.register_buffer("visual", torch.zeros(capacity, *visual_shape))
        self.register_buffer("tactile", torch.zeros(capacity, len(self.sensors), tactile_dim))
        self.register_buffer("count", torch.zeros((), dtype=torch.long))
        self.restart()

    @property
    def is_set(self) -> bool:
        return int(self.count) > 0

    def __len__(self) -> int:
        return int(self.count)

    def set(self, goal: Goal) -> None:
        """One goal (the `final` schedule)."""
        self.set_schedule([goal])

    def set_schedule(self, goals: list[Goal]) -> None:
        if not 1 <= len(goals) <= self.visual.shape[0]:
            raise ValueError(
                f"a goal schedule holds 1 to {self.visual.shape[0]} entries (goal_capacity), got {len(goals)}"
            )
        for i, goal in enumerate(goals):
            self.visual[i].copy_(goal.visual.reshape(self.visual.shape[1:]))
            if self.sensors:
                self.tactile[i].copy_(goal.tactile.reshape(self.tactile.shape[1:]))
        self.count.fill_(len(goals))
        self.restart()

    def restart(self) -> None:
        """Back to the first entry (a new episode)."""
        self.index, self.steps = 0, 0

    def get(self, index: int | None = None) -> Goal:
        i = self.index if index is None else index
        return Goal(visual=self.visual[i], tactile=self.tactile[i] if self.sensors else None)

    def advance(self, observed_visual: Tensor, steps: int, budget: int, reach: float) -> int:
        """After `steps` more control steps toward the current entry, and with the observed
        visual latent (B, S, D), move on if the budget is spent or the entry is reached.
        Returns the entry to plan toward.

        A spent budget carries its overshoot into the next entry (steps - budget), so that with
        replans every n steps the schedule keeps the pace of one entry per `budget` steps (with
        a budget of 3 and replans every 2 steps, entries last 4, 2, 4, 2, ... steps, not 4, 4);
        a reached entry starts the next one afresh."""
        self.steps += steps
        if self.index + 1 < len(self):
            distance = float((observed_visual - self.visual[self.index]).abs().mean())
            if distance < reach:
                self.index, self.steps = self.index + 1, 0
            elif self.steps >= budget:
                self.index, self.steps = self.index + 1, self.steps - budget
        return self.index

    def observation(self, observation: dict, camera_keys: list[str]) -> dict[str, Tensor]:
        """The goal's keys of `observation` (images and point clouds or their latents; no batch
        axis or a batch of one) as a batch of one on this store's device."""
        # Only the keys a goal needs: LeRobot's pre-processor also returns `action: None`,
        # `next.*` entries and other observations, which the goal does not use.
        wanted = [*camera_keys, F.VISUAL_LATENT_KEY]
        wanted += [k for s in self.sensors for k in (F.tactile_key(s), F.tactile_latent_key(s))]
        obs = {
            k: (v if isinstance(v, Tensor) else torch.as_tensor(v)).to(self.visual.device)
            for k, v in observation.items()
            if k in wanted and v is not None
        }
        for key, value in obs.items():
            check_finite(key, value)
        for key in camera_keys:
            if key in obs and obs[key].ndim == 3:
                obs[key] = obs[key].unsqueeze(0)
        for sensor in self.sensors:
            key = F.tactile_key(sensor)
            if key in obs and (obs[key].ndim == 1 or (obs[key].ndim == 2 and obs[key].shape[-1] == 3)):
                obs[key] = obs[key].unsqueeze(0)  # one cloud, (N, 3) or flat (3N,)
        return obs
