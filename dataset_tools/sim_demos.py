"""feelworld-sim-demos: scripted demonstrations on the MuJoCo twin, as raw Imeta-Y1 recordings.

Each episode is one `episode_<i>.hdf5` in exactly the layout `feelworld-convert` reads: the
official recorder's datasets at 30 Hz (state, velocity, effort, action, one JPEG per frame per
camera, encoded as the recorder does: the RGB array passed straight to `cv2.imencode`) plus the
tactile extension (point clouds, contact and slip per finger), with every path from
`imeta_layout`. Each file also carries what happened:

    attrs["outcome"]        "success", or the failure: broken, bruised, dropped, jammed, missed
    attrs["perturbation"]   "none", a failed attempt (weak, strong, off_centre, misaligned),
                            slip_recover (a caught slip: the grasp slides and holds, success),
                            play or explore (see below)
    attrs["play_events"]    play episodes only: JSON list of {"step", "kind"} (control steps)
    attrs["explore_events"] explore episodes only: JSON list of {"step", "kind", "steps", "sigma"}
    attrs["sim_seed"]       the twin's seed of the episode (same seed, same episode)
    attrs["sim_hidden"]     JSON of the hidden properties drawn from it (forces in N, m, s)
    attrs["feelworld_origin"]  "twin" (the converter and the dataset card tell it from real data)

Play episodes (`--play-share`, default 0: none, and every other episode exactly as without
the option) are exploration data for the world model: the expert's motion with smooth
correlated noise on the tool target, its yaw and the gripper, random pauses, retreats (back off
and re-approach), gripper closures on air at random heights above the object, regrasps (open
and close again) and, on usb, a grip that eases and tightens back (`lerobot_feelworld.sim.play`).
Their commands stay inside the arm's limits and one control step's bound; their outcome is
recorded as any other's (a play episode may succeed or fail). The play episodes are
round(play_share x episodes), chosen from `--seed`; `--failure-share` and `--slip-share` then
apply to the others.

Explore episodes (`--explore-share`, default 0) hold the planner's own distribution: from the
expert's states the arm executes bursts of tool-space steps drawn as the planner's first CEM
iteration draws its candidates (the same `ToolSpace` sampler: displacements, gripper changes,
holds), returns to where the expert left off and lets it go on: it recovers or fails
(`lerobot_feelworld.sim.explore`; perturbation `explore`, never chosen as a goal). They are
round(explore_share x episodes) of the episodes that are not play, chosen from `--seed` by a
generator of their own; the summary reports the share of frames at which contact changes.

Sample i of every stream is at i / 30 s: the observation before tick i and the command sent at
tick i (the control step's target, bounded per tick by the safety module).

    feelworld-sim-demos --task chip --episodes 20 --out raw/chip --seed 0 [--steps 96]
        [--failure-share 0.3] [--slip-share 0.5] [--play-share 0.0] [--explore-share 0.0]
        [--height 224 --width 224]
        [--cameras cam_high,cam_right_wrist]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import cv2
import h5py
import numpy as np

from lerobot_feelworld.features import IMETA_CAMERAS
from lerobot_feelworld.sim.model import TWIN_CAMERAS, TWIN_IMAGE_HEIGHT, TWIN_IMAGE_WIDTH

from . import imeta_layout as L

logger = logging.getLogger(__name__)

ATTR_OUTCOME = "outcome"
ATTR_PERTURBATION = "perturbation"
ATTR_SIM_SEED = "sim_seed"
ATTR_SIM_HIDDEN = "sim_hidden"
ATTR_PLAY_EVENTS = "play_events"
ATTR_EXPLORE_EVENTS = "explore_events"
# Generator stream of the play (beside the twin's seed): "play" in ASCII.
PLAY_STREAM = 0x706C6179
# ... and of the exploration: "expl".
EXPLORE_STREAM = 0x6578706C
TICKS_PER_STEP = 5


@dataclass(frozen=True)
class DemoConfig:
    task: str = "chip"
    steps: int = 96  # control steps at 6 fps per episode (96 -> 480 raw frames, 16 s)
    failure_share: float = 0.3
    # Of the episodes that are not failed attempts, the share with a caught slip (lift tasks).
    slip_share: float = 0.5
    # Share of all episodes that are play (`lerobot_feelworld.sim.play`); failure_share and
    # slip_share apply to the others.
    play_share: float = 0.0
    # Share of all episodes that are exploration (`lerobot_feelworld.sim.explore`), chosen among
    # those that are not play; failure_share and slip_share apply to the others.
    explore_share: float = 0.0
    height: int = TWIN_IMAGE_HEIGHT
    width: int = TWIN_IMAGE_WIDTH
    cameras: tuple[str, ...] = TWIN_CAMERAS
    taxels: tuple[int, int] = (16, 16)
    jpeg_quality: int = 90
    seed: int = 0

    def __post_init__(self):
        if self.steps < 2:
            raise ValueError(f"steps must be >= 2 control steps, got {self.steps}")
        if not 0.0 <= self.failure_share <= 1.0:
            raise ValueError(f"failure_share must be in [0, 1], got {self.failure_share}")
        if not 0.0 <= self.slip_share <= 1.0:
            raise ValueError(f"slip_share must be in [0, 1], got {self.slip_share}")
        if not 0.0 <= self.play_share <= 1.0:
            raise ValueError(f"play_share must be in [0, 1], got {self.play_share}")
        if not 0.0 <= self.explore_share <= 1.0:
            raise ValueError(f"explore_share must be in [0, 1], got {self.explore_share}")
        if self.play_share + self.explore_share > 1.0:
            raise ValueError(
                f"play_share + explore_share must be at most 1, got {self.play_share} + {self.explore_share}"
            )
        bad = [c for c in self.cameras if c not in IMETA_CAMERAS]
        if bad or not self.cameras:
            raise ValueError(f"cameras must be among {', '.join(IMETA_CAMERAS)}, got {list(self.cameras)}")


def episode_seed(seed: int, index: int) -> int:
    """The twin's seed of episode `index` of a run with `seed` (distinct across runs)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def perturbations(
    task: str,
    episodes: int,
    share: float,
    seed: int,
    slip_share: float = 0.0,
    play_share: float = 0.0,
    explore_share: float = 0.0,
) -> list[str | None]:
    """Which episodes are play and which perturbed attempts: round(play_share x episodes) play
    episodes (`"play"`), chosen from `seed` by a generator of their own; of the other m,
    round(share x m) failed attempts, chosen and given a kind from `seed`; then, for the lift
    tasks, round(slip_share x the rest) caught slips (`slip_recover`), also chosen from `seed`.
    With play_share 0 this is the choice made before play existed, for every seed. Exploration
    episodes (`"explore"`), round(explore_share x episodes), are chosen among those that are not
    play by a generator of their own, before the failed attempts; explore_share 0 changes nothing."""
    from lerobot_feelworld.sim.expert import FAILURES, PERTURBATIONS, SLIP_RECOVER
    from lerobot_feelworld.sim.explore import EXPLORE
    from lerobot_feelworld.sim.play import PLAY

    n_play = int(round(play_share * episodes))
    play = set(np.random.default_rng([seed, 8]).permutation(episodes)[:n_play].tolist()) if n_play else set()
    n_explore = int(round(explore_share * episodes))
    free = [i for i in range(episodes) if i not in play]
    if n_explore > len(free):
        raise ValueError(f"{n_explore} explore episodes do not fit beside {len(play)} play of {episodes}")
    picked = np.random.default_rng([seed, 9]).permutation(len(free))[:n_explore].tolist()
    explore = {free[j] for j in picked}
    others = [i for i in free if i not in explore]
    rng = np.random.default_rng([seed, 7])
    n = int(round(share * len(others)))
    order = [others[j] for j in rng.permutation(len(others)).tolist()]
    chosen = set(order[:n])
    kinds = FAILURES[task]
    out: list[str | None] = [
        PLAY if i in play else EXPLORE if i in explore else None for i in range(episodes)
    ]
    for i in range(episodes):  # kinds drawn in episode order, as before play existed
        if i in chosen:
            out[i] = str(kinds[rng.integers(len(kinds))])
    if SLIP_RECOVER in PERTURBATIONS[task]:
        rest = order[n:]
        for i in rest[: int(round(slip_share * len(rest)))]:
            out[i] = SLIP_RECOVER
    return out


def record_episode(sim, cfg: DemoConfig, perturbation: str | None, sim_seed: int) -> dict:
    """Run the expert (or, for `"play"`, the play on it) for `cfg.steps` control steps; the raw
    streams at 30 Hz and the outcome."""
    from lerobot_feelworld.sim.expert import Expert
    from lerobot_feelworld.sim.explore import EXPLORE, ExploreExpert
    from lerobot_feelworld.sim.play import PLAY, PlayExpert, object_width_mm

    sim.reset(sim_seed)
    if perturbation == PLAY:
        expert = PlayExpert(sim, np.random.default_rng([sim_seed, PLAY_STREAM]))
    elif perturbation == EXPLORE:
        expert = ExploreExpert(sim, np.random.default_rng([sim_seed, EXPLORE_STREAM]))
    else:
        expert = Expert(sim, perturbation, np.random.default_rng(sim_seed))
    T = cfg.steps * TICKS_PER_STEP
    state = np.zeros((T, 7), np.float32)
    velocity = np.zeros((T, 7), np.float32)
    effort = np.zeros((T, 7), np.float32)
    action = np.zeros((T, 7), np.float32)
    jpegs = {cam: [] for cam in cfg.cameras}
    points = {s: np.zeros((T, cfg.taxels[0] * cfg.taxels[1], 3), np.float32) for s in sim.sensors}
    contact = {s: np.zeros(T, np.uint8) for s in sim.sensors}
    slip = {s: np.zeros(T, np.uint8) for s in sim.sensors}
    t = 0
    for _ in range(cfg.steps):
        for cmd in sim.control_ticks(expert.act()):
            state[t] = sim.state()
            velocity[t] = sim.velocity()
            effort[t, 6] = sim.task.grip_force(sim.model, sim.data)  # N, grip force
            for cam in cfg.cameras:
                rgb = sim.render(cam)
                # As the official recorder: the RGB array goes straight to imencode (which
                # assumes BGR), so cv2.imdecode gives RGB back.
                ok, buf = cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
                if not ok:
                    raise RuntimeError(f"JPEG encoding failed for camera {cam} at frame {t}")
                jpegs[cam].append(buf.reshape(-1))
            for s, r in sim.tactile().items():
                points[s][t] = r.points
                contact[s][t] = r.contact
                slip[s][t] = r.slip
            action[t] = cmd
            sim.tick(cmd)
            t += 1
    return {
        "state": state,
        "velocity": velocity,
        "effort": effort,
        "action": action,
        "jpegs": jpegs,
        "points": points,
        "contact": contact,
        "slip": slip,
        "outcome": sim.outcome(),
        "hidden": dict(sim.task.hidden),
        "description": sim.task.description,
        "object_width_mm": object_width_mm(sim.task),
        "play_events": getattr(expert, "events", None) if perturbation == PLAY else None,
        "explore_events": getattr(expert, "events", None) if perturbation == EXPLORE else None,
    }


def write_episode(path: Path, ep: dict, perturbation: str | None, sim_seed: int) -> None:
    """Write one episode atomically (a `.partial` file renamed when complete)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".hdf5.partial")
    with h5py.File(tmp, "w") as f:
        f.attrs[L.ATTR_TASK] = ep["description"]
        f.attrs[L.ATTR_ORIGIN] = "twin"  # not a real robot: the dataset card says so
        f.attrs[L.ATTR_TACTILE_VERSION] = L.TACTILE_VERSION
        f.attrs[ATTR_OUTCOME] = ep["outcome"]
        f.attrs[ATTR_PERTURBATION] = perturbation or "none"
        f.attrs[ATTR_SIM_SEED] = sim_seed
        f.attrs[ATTR_SIM_HIDDEN] = json.dumps(ep["hidden"], sort_keys=True)
        if ep.get("play_events") is not None:
            f.attrs[ATTR_PLAY_EVENTS] = json.dumps(ep["play_events"])
        if ep.get("explore_events") is not None:
            f.attrs[ATTR_EXPLORE_EVENTS] = json.dumps(ep["explore_events"])
        f.create_dataset(L.STATE, data=ep["state"])
        f.create_dataset(L.VELOCITY, data=ep["velocity"])
        f.create_dataset(L.EFFORT, data=ep["effort"])
        f.create_dataset(L.ACTION, data=ep["action"])
        vlen = h5py.vlen_dtype(np.uint8)
        for cam, frames in ep["jpegs"].items():
            ds = f.create_dataset(L.image_path(cam), (len(frames),), dtype=vlen)
            for i, buf in enumerate(frames):
                ds[i] = buf
        for s in ep["points"]:
            f.create_dataset(L.tactile_path(s, L.POINTS), data=ep["points"][s])
            f.create_dataset(L.tactile_path(s, L.CONTACT), data=ep["contact"][s])
            f.create_dataset(L.tactile_path(s, L.SLIP), data=ep["slip"][s])
    tmp.replace(path)


def generate(out: Path, episodes: int, cfg: DemoConfig, progress: bool = True) -> list[dict]:
    """Write `episodes` demonstrations into `out`; returns one summary per episode."""
    from tqdm import tqdm

    from lerobot_feelworld.sim.core import TwinSim
    from lerobot_feelworld.sim.model import RenderSize
    from lerobot_feelworld.sim.play import closed_in_free_space

    sim = TwinSim(cfg.task, image_size=RenderSize(cfg.height, cfg.width), taxels=cfg.taxels)
    kinds = perturbations(
        cfg.task, episodes, cfg.failure_share, cfg.seed, cfg.slip_share, cfg.play_share, cfg.explore_share
    )
    summaries = []
    try:
        for i in tqdm(range(episodes), desc=f"sim demos ({cfg.task})", disable=not progress):
            seed = episode_seed(cfg.seed, i)
            t0 = time.perf_counter()
            ep = record_episode(sim, cfg, kinds[i], seed)
            write_episode(out / f"episode_{i}.hdf5", ep, kinds[i], seed)
            frames = len(ep["state"])
            any_contact = np.any(np.stack(list(ep["contact"].values())), axis=0)
            any_slip = np.any(np.stack(list(ep["slip"].values())), axis=0)
            free = closed_in_free_space(ep["state"][:, 6], any_contact, ep["object_width_mm"])
            summaries.append(
                {
                    "episode": i,
                    "sim_seed": seed,
                    "perturbation": kinds[i] or "none",
                    "outcome": ep["outcome"],
                    "frames": frames,
                    "contact_frames": int(any_contact.sum()),
                    "slip_frames": int(any_slip.sum()),
                    # At the converter's 6 fps: contact at each frame's first tick, slip if any
                    # tick of its window slipped (dataset_tools.resample).
                    "frames_6fps": frames // TICKS_PER_STEP,
                    "contact_frames_6fps": int(any_contact[::TICKS_PER_STEP].sum()),
                    "slip_frames_6fps": int(any_slip.reshape(-1, TICKS_PER_STEP).any(axis=1).sum()),
                    # The gripper closed on air (`sim.play.closed_in_free_space`), at 6 fps.
                    "free_closed_frames_6fps": int(free[::TICKS_PER_STEP].sum()),
                    # 6 fps frames whose contact differs from the frame before (onsets, releases).
                    "contact_changes_6fps": contact_changes(any_contact[::TICKS_PER_STEP]),
                    "seconds": time.perf_counter() - t0,
                }
            )
    finally:
        sim.close()
    return summaries


def contact_changes(contact: np.ndarray) -> int:
    """Frames (after the first) whose contact differs from the frame before."""
    c = np.asarray(contact, dtype=bool)
    return int(np.count_nonzero(c[1:] != c[:-1]))


def _size(text: str) -> tuple[int, int]:
    try:
        a, b = text.lower().split("x")
        return int(a), int(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ROWSxCOLS, e.g. 16x16, got {text!r}") from None


def main(argv: list[str] | None = None) -> None:
    from lerobot_feelworld.sim.tasks import TASKS

    ap = argparse.ArgumentParser(prog="feelworld-sim-demos", description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", required=True, help=f"one of {', '.join(sorted(TASKS))}")
    ap.add_argument("--episodes", type=int, required=True)
    ap.add_argument("--out", type=Path, required=True, help="folder of episode_<i>.hdf5 files")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--steps", type=int, default=96, help="control steps at 6 fps per episode (x5 raw frames)"
    )
    ap.add_argument("--failure-share", type=float, default=0.3, help="share of perturbed (failed) attempts")
    ap.add_argument(
        "--slip-share",
        type=float,
        default=0.5,
        help="share of the other episodes with a caught slip (chip, fruit): the grasp slides and holds",
    )
    ap.add_argument(
        "--play-share",
        type=float,
        default=0.0,
        help="share of play episodes (exploration data: the expert with noise, pauses, retreats, "
        "closures on air, regrasps; perturbation 'play'); failure and slip shares apply to the others",
    )
    ap.add_argument(
        "--explore-share",
        type=float,
        default=0.0,
        help="share of explore episodes (the planner's own distribution: bursts of tool-space steps drawn "
        "as its CEM draws candidates, from the expert's states; perturbation 'explore'), among those not play",
    )
    ap.add_argument("--height", type=int, default=TWIN_IMAGE_HEIGHT)
    ap.add_argument("--width", type=int, default=TWIN_IMAGE_WIDTH)
    ap.add_argument("--cameras", default=",".join(TWIN_CAMERAS), help="comma-separated")
    ap.add_argument("--taxels", type=_size, default=(16, 16), help="taxel grid per pad, ROWSxCOLS")
    ap.add_argument("--jpeg-quality", type=int, default=90)
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        if args.task not in TASKS:
            raise ValueError(f"unknown task {args.task!r}; known tasks: {', '.join(sorted(TASKS))}")
        if args.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
        cfg = DemoConfig(
            task=args.task,
            steps=args.steps,
            failure_share=args.failure_share,
            slip_share=args.slip_share,
            play_share=args.play_share,
            explore_share=args.explore_share,
            height=args.height,
            width=args.width,
            cameras=tuple(c.strip() for c in args.cameras.split(",") if c.strip()),
            taxels=args.taxels,
            jpeg_quality=args.jpeg_quality,
            seed=args.seed,
        )
        existing = sorted(args.out.glob(L.EPISODE_GLOB)) if args.out.exists() else []
        if existing:
            raise ValueError(
                f"{args.out} already holds {len(existing)} episode files; choose an empty folder"
            )
    except ValueError as e:
        print(f"feelworld-sim-demos: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    summaries = generate(args.out, args.episodes, cfg, progress=not args.no_progress)
    frames = sum(s["frames"] for s in summaries)
    outcomes = dict(Counter(s["outcome"] for s in summaries))
    contact = sum(s["contact_frames"] for s in summaries) / max(frames, 1)
    slip = sum(s["slip_frames"] for s in summaries) / max(frames, 1)
    (args.out / "sim_demos.json").write_text(
        json.dumps(
            {"config": vars(args) | {"out": str(args.out)}, "episodes": summaries}, indent=1, default=str
        )
    )
    print(
        f"{len(summaries)} episodes, {frames} frames at 30 Hz -> {args.out}; outcomes {outcomes}; "
        f"contact frames {100 * contact:.1f}%, slip frames {100 * slip:.2f}%"
    )
    print(summary_table(summaries))


def summary_table(summaries: list[dict]) -> str:
    """Per perturbation (play and explore included): episodes, outcomes, contact and slip shares
    of the 6 fps frames, the share with the gripper closed on air (`sim.play.
    closed_in_free_space`) and the share at which contact changes (onsets and releases)."""
    rows = [
        "perturbation | episodes | outcomes | contact (6 fps) | slip (6 fps) | closed, no contact (6 fps) "
        "| contact changes (6 fps)"
    ]
    groups: dict[str, list[dict]] = {}
    for s in summaries:
        groups.setdefault(s["perturbation"], []).append(s)
    for name, group in [*sorted(groups.items()), ("all", summaries)]:
        n = sum(s["frames_6fps"] for s in group)
        outcomes = Counter(s["outcome"] for s in group)
        contact = sum(s["contact_frames_6fps"] for s in group) / max(n, 1)
        slip = sum(s["slip_frames_6fps"] for s in group) / max(n, 1)
        free = sum(s.get("free_closed_frames_6fps", 0) for s in group) / max(n, 1)
        changes = sum(s.get("contact_changes_6fps", 0) for s in group) / max(n, 1)
        shown = ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items()))
        rows.append(
            f"{name} | {len(group)} | {shown} | {100 * contact:.1f}% | {100 * slip:.2f}% | {100 * free:.1f}% "
            f"| {100 * changes:.1f}%"
        )
    return "\n".join(rows)


if __name__ == "__main__":
    main()
