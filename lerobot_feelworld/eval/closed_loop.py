"""`feelworld-closed-loop`: the closed-loop benchmark in the twin (Table III, Fig. 6), one stage per
stock command, all into one output folder.

    feelworld-closed-loop --task chip --out runs/chip            # the CPU recipe (defaults)
    feelworld-closed-loop --task chip --out runs/chip --recipe gpu   # the paper-size recipe

Stages (each one stock command; its output folder is written as `<name>.tmp` and renamed when the
command succeeds, so a rerun skips every finished stage and redoes an interrupted one):

    raw              feelworld-sim-demos: scripted demonstrations (30 % perturbed, failed attempts) and
                     `play_share` play episodes (exploration data: the expert with noise, pauses,
                     retreats, closures on air, regrasps)
    dataset          feelworld-convert: LeRobot dataset at 6 fps
    visual           feelworld-pretrain-visual on the training episodes' frames (`visual_steps` > 0;
                     skipped at 0, where the preset's encoder is used as it is)
    tactile          feelworld-pretrain-tactile: tactile autoencoder on the training episodes' clouds
    latents          feelworld-cache-latents: frozen-encoder latents (with the pretrained tactile encoder,
                     and the pretrained visual encoder when there is one)
    train_<ablation> lerobot-train --policy.type=feelworld for full, no_gate, no_hierarchical, visual_only,
                     on the latent cache, same training episodes and seed
    ranking          feelworld-ranking-probe on the full model: its cost against the twin's true latent
                     cost over CEM candidates, at states of the first `probe_seeds` evaluation seeds
                     (a measurement, nothing is tuned on it)
    offline          feelworld-eval on the held-out demonstrations: Tables I, II, IV, Fig. 4, and the
                     quality gates (`--gates`, the ranking stage's report for the full model)
    eval_<planner>   lerobot-eval --env.type=imeta_y1_sim, fixed seeds, 50 control steps, for
                     contact_aware and naive on the full model, visual_only on the visual_only
                     ablation, the twin as the world model (twin_oracle, the protocol's ceiling), the
                     scripted expert (twin_expert) and random actions (random_actions);
                     `oracle_latent` is the twin as the world model with the full model's latent
                     cost (its encoders, the protocol's Eq. 15 mode, visual-only: the latents'
                     ceiling; contact-aware with the true contact as the gate lifted 0/2 where
                     visual-only lifted 9/10), on the first `oracle_latent_episodes` seeds;
                     the goal of each episode is the scripted expert's run on its seed
                     (`--goal expert`, the default) or one training demonstration (`--goal demo`);
                     `contact_aware_demo` is the contact-aware planner with its goal schedule taken
                     from a training demonstration whatever `--goal` says (the setting of a user with
                     recorded demonstrations: another seed, another scene)
    report           report.md / report.json / report.png (`closed_loop_report`)

Evaluation seeds start at `--eval-seed` (consecutive, one per episode); the demonstrations use
the twin seeds `feelworld-sim-demos` derives from `--demo-seed`, and the report checks that the
two sets do not meet. Nothing here is tuned on the evaluation seeds.

Tiny and small presets use random-initialised visual encoders (no pretrained features); the
report says so in every table.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from lerobot_feelworld.cli_common import parse_bool
from lerobot_feelworld.presets import PRESETS

logger = logging.getLogger(__name__)

CAMERAS = ("cam_high", "cam_right_wrist")
ABLATIONS = ("full", "no_gate", "no_hierarchical", "visual_only")
# Table III's planners: name -> (checkpoint ablation, planner cost); the references have no model.
PLANNERS = {
    "contact_aware": ("full", "contact_aware"),
    "naive": ("full", "naive"),
    "visual_only": ("visual_only", "visual_only"),
    "expert": (None, None),
    "oracle": (None, None),
    "oracle_latent": ("full", "visual_only"),  # the protocol's latent cost (Protocol.planner_cost)
    "random": (None, None),
    "contact_aware_demo": ("full", "contact_aware"),
}
# Planners that run unless `--planners` names them: the latent-cost oracle renders and encodes
# every candidate (4-8 min per episode at 96 px on a 2-core CPU).
DEFAULT_PLANNERS = [p for p in PLANNERS if p != "oracle_latent"]
# Training cost of each ablation's checkpoint config (no_hierarchical has no contact head).
TRAIN_COST = {
    "full": "contact_aware",
    "no_gate": "contact_aware",
    "no_hierarchical": "naive",
    "visual_only": "visual_only",
}
# Recipe fields whose default is not what runs made before the field existed did: the value that
# stands in for the missing field when such a run resumes.
BEFORE_FIELD = {"predict_residual": False}
DONE = "stage.json"  # the marker of a finished stage, inside its folder
STARTED = "stage.started"  # an in-place stage under way (removed when it finishes)
STAGE_TIMEOUT_S = 6 * 3600


@dataclass
class Recipe:
    """Sizes of one run. `cpu` fitted the shared 2-core machine in about an hour for one task with
    `--jobs 2` (the realtime_cpu preset, then width 32; at width 64 a replan at N 400 takes about
    twice as long); `gpu` is the paper's size (base preset:
    V-JEPA 2 ViT-L, 40 episodes per planner)."""

    preset: str = "realtime_cpu"
    demo_episodes: int = 24
    demo_steps: int = 60  # control steps per demonstration (6 fps)
    # Share of the demonstrations that are play episodes (`feelworld-sim-demos --play-share`).
    play_share: float = 0.0
    # Share that are explore episodes (`feelworld-sim-demos --explore-share`: the planner's own
    # candidates executed from the expert's states).
    explore_share: float = 0.0
    # Self-supervised pretraining steps of the visual encoder on the training episodes' frames
    # (`feelworld-pretrain-visual`); 0 keeps the preset's encoder (random-initialised below `base`).
    visual_steps: int = 0
    visual_objective: str = "vjepa"
    # Tokens per side of each view's pooled visual grid (`--policy.visual_pool_grid`, the latent
    # cache's `--visual-pool-grid`, the visual pretraining's `--pool-grid`); 0 = the preset's.
    visual_pool_grid: int = 0
    # Residual heads (`--policy.predict_residual`): the model predicts each latent's change, an
    # untrained model copies the last frame. On the CPU recipe's chip data (400 steps, seeds
    # 400000-400001) it lifted the ranking probe's Spearman from -0.02 to 0.22.
    predict_residual: bool = True
    image_size: int = 96
    val_fraction: float = 0.17  # held-out demonstrations (last episodes), for feelworld-eval
    tactile_steps: int = 200
    train_steps: int = 400
    batch_size: int = 8
    n_context: int = 9
    # R = H: the rollout loss covers as many steps as the planner imagines (cem_horizon 6).
    rollout_steps: int = 6
    # `--policy.action_conditioning` ("add": c_t on the input tokens; "adaln": AdaLN-zero in every
    # block) and `--policy.lambda_idm` (the inverse-dynamics loss; 0 = off) of every training.
    action_conditioning: str = "add"
    lambda_idm: float = 0.0
    eval_episodes: int = 20
    episode_length: int = 50  # control steps per closed-loop episode, as in the paper
    cem_samples: int = 400  # the paper's planner: N 400, K 8, I 8, H 6
    cem_iterations: int = 8
    cem_elites: int = 8
    cem_horizon: int = 6
    # The planning goal: "expert" = each evaluated episode's own task subgoal, the scripted
    # expert's final observation on that seed (`--env.goal_from_expert`); "demo" = the last frame
    # of the first successful training demonstration, the same for every episode.
    goal: str = "expert"
    # The goal schedule (`--policy.goal_schedule`, and `--env.goal_schedule` for the expert's
    # goals): "every:3" with a budget of 4 steps per entry is the protocol with which the twin as
    # the world model grasps (`feelworld-oracle`: chip 10/10, fruit 9/10); "final" is the single
    # final goal, a myopic trap for a grasp.
    goal_schedule: str = "every:3"
    goal_budget: int = 0  # 0 = the schedule spacing (goals.resolve_budget)
    # The ranking probe (`ranking` stage): seeds (the first evaluation seeds), control steps of
    # each probed episode, CEM-like candidates per state and the top-K of the overlap.
    probe_seeds: int = 2
    probe_steps: str = "5,15,25,30"
    probe_candidates: int = 56
    probe_top_k: int = 8
    # The twin_oracle planner (the twin as the world model, `eval.oracle`): its own CEM size, the
    # protocol `feelworld-oracle` measured (N 48, I 4, H 4; one imagined step costs 3-6 ms of
    # physics, so the learned planners' N 400 / I 8 / H 6 would take about 30 min per episode).
    oracle_samples: int = 48
    oracle_iterations: int = 4
    oracle_horizon: int = 4
    oracle_latent_episodes: int = 10  # seeds of `oracle_latent` (the first evaluation seeds)
    demo_seed: int = 0
    train_seed: int = 1000
    eval_seed: int = 500_000
    device: str = "cpu"


RECIPES = {
    "cpu": Recipe(),
    # The paper's setting, for a GPU; the commands are the same, only the sizes change.
    "gpu": Recipe(
        preset="base",
        demo_episodes=200,
        demo_steps=96,
        image_size=224,
        val_fraction=0.1,
        tactile_steps=4000,
        train_steps=30000,
        batch_size=32,
        eval_episodes=40,
        cem_samples=400,
        cem_iterations=8,
        cem_elites=8,
        device="cuda",
    ),
    # The smallest sizes that still run every stage (tests).
    "smoke": Recipe(
        preset="tiny",
        demo_episodes=4,
        demo_steps=36,  # the expert lifts the chip after about 32 steps: a goal frame needs a success
        image_size=48,
        val_fraction=0.25,
        tactile_steps=5,
        train_steps=2,
        batch_size=4,
        n_context=3,
        rollout_steps=1,
        eval_episodes=2,
        episode_length=4,
        cem_samples=8,
        cem_iterations=1,
        cem_elites=2,
        cem_horizon=2,
        probe_seeds=1,
        probe_steps="2",
        probe_candidates=6,
        probe_top_k=2,
        oracle_samples=6,
        oracle_iterations=1,
        oracle_horizon=2,
        oracle_latent_episodes=1,
        play_share=0.25,
        visual_steps=2,
    ),
}


def held_out(episodes: int, val_fraction: float) -> tuple[list[int], list[int]]:
    """Training and held-out demonstrations: the same split `feelworld-pretrain-tactile` makes."""
    from lerobot_feelworld.eval.data import split_episodes

    return split_episodes(list(range(episodes)), val_fraction)


class Pipeline:
    def __init__(
        self,
        task: str,
        out: Path,
        recipe: Recipe,
        planners: list[str],
        env: dict | None = None,
        jobs: int = 1,
    ):
        self.task, self.out, self.r, self.planners, self.jobs = task, out, recipe, planners, max(1, jobs)
        self.repo = f"local/feelworld_closed_loop_{task}"
        self.env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", **(env or {})}
        if self.jobs > 1:
            # Independent stages run side by side, one thread each (the tiny models gain little
            # from a second intra-op thread, two processes use two cores).
            self.env.update({"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})
        self.train_eps, self.val_eps = held_out(recipe.demo_episodes, recipe.val_fraction)
        self.timings: dict[str, float] = {}

    # Paths
    def path(self, stage: str) -> Path:
        return self.out / stage

    def ckpt(self, ablation: str) -> Path:
        return self.path(f"train_{ablation}") / "checkpoints" / "last" / "pretrained_model"

    @property
    def vision_encoder(self) -> Path | None:
        """The pretrained visual encoder of the `visual` stage, or None (the preset's own)."""
        return self.path("visual") if self.r.visual_steps > 0 else None

    @property
    def tactile_encoder(self) -> Path:
        return self.path("tactile") / "tactile_encoder.safetensors"

    # Running
    def done(self, stage: str) -> bool:
        return (self.path(stage) / DONE).is_file()

    def stage(self, stage: str, build, in_place: bool = False) -> None:
        """Run `build(tmp) -> argv` into `<stage>.tmp` unless the stage is done; rename on success.

        `in_place` stages write into `<stage>` itself (their outputs record their own path, as the
        tactile decoder records its encoder's file); a `STARTED` file marks them as this tool's."""
        final = self.path(stage)
        if self.done(stage):
            logger.info("stage %s: done, reused (%s)", stage, final)
            return
        ours = in_place and (final / STARTED).is_file()
        if final.exists() and not ours:
            raise RuntimeError(
                f"{final} exists without its marker {DONE}: not written by this tool, or by an older run; "
                "move it away to rerun the stage"
            )
        tmp = final if in_place else self.path(f"{stage}.tmp")
        if tmp.exists():
            shutil.rmtree(tmp)  # an interrupted attempt of this tool's own stage, redone from scratch
        if in_place:
            tmp.mkdir(parents=True)
            (tmp / STARTED).write_text(stage)
        argv = build(tmp)
        # Commands that want to create their output folder themselves get its parent.
        tmp.parent.mkdir(parents=True, exist_ok=True)
        log = self.out / "logs" / f"{stage}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        logger.info("stage %s: %s", stage, " ".join(str(a) for a in argv))
        t0 = time.time()
        with open(log, "w") as f:
            proc = subprocess.run(
                [str(a) for a in argv],
                stdout=f,
                stderr=subprocess.STDOUT,
                env=self.env,
                cwd=self.out,
                timeout=STAGE_TIMEOUT_S,
            )
        wall = time.time() - t0
        if proc.returncode != 0:
            tail = log.read_text(errors="replace").splitlines()[-15:]
            raise RuntimeError(
                f"stage {stage} failed (exit {proc.returncode}) after {wall:.0f} s; log {log}:\n"
                + "\n".join(tail)
            )
        tmp.mkdir(parents=True, exist_ok=True)
        (tmp / DONE).write_text(
            json.dumps({"stage": stage, "argv": [str(a) for a in argv], "wall_s": round(wall, 1)}, indent=1)
        )
        if in_place:
            (tmp / STARTED).unlink()
        else:
            tmp.rename(final)
        self.timings[stage] = wall
        logger.info("stage %s: finished in %.0f s", stage, wall)

    # The stages
    def run(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        recipe = {"task": self.task, **asdict(self.r)}
        path = self.out / "recipe.json"
        if path.is_file():
            before = json.loads(path.read_text())
            # A field added after the run was made counts as the behaviour the run had then: its
            # default, or its `BEFORE_FIELD` value (old runs resume; a changed one is refused).
            defaults = {**asdict(Recipe()), **BEFORE_FIELD}
            changed = sorted(k for k in recipe if before.get(k, defaults.get(k)) != recipe[k])
            if changed:
                raise RuntimeError(
                    f"{self.out} holds a run with other settings ({', '.join(f'{k}: {before.get(k)} -> {recipe[k]}' for k in changed)}); "
                    "finished stages would not match: use a new --out"
                )
        path.write_text(json.dumps(recipe, indent=1))
        r, py = self.r, sys.executable
        cams = ",".join(CAMERAS)
        self.stage(
            "raw",
            lambda tmp: [py, "-m", "dataset_tools.sim_demos", "--task", self.task,
                         "--episodes", r.demo_episodes, "--steps", r.demo_steps, "--failure-share", 0.3,
                         "--play-share", r.play_share, "--explore-share", r.explore_share,
                         "--seed", r.demo_seed, "--height", r.image_size, "--width", r.image_size,
                         "--cameras", cams, "--out", tmp, "--no-progress"],
        )  # fmt: skip
        self.stage(
            "dataset",
            lambda tmp: [py, "-m", "dataset_tools.convert", "--raw-dir", self.path("raw"), "--repo-id", self.repo,
                         "--root", tmp, "--vcodec", "h264", "--no-progress"],
        )  # fmt: skip
        if r.visual_steps > 0:
            self.stage("visual", self.visual_argv)
        # The pretrained tactile encoder must have the preset's sizes.
        tdim, thidden = (PRESETS[r.preset][k] for k in ("tactile_dim", "tactile_hidden"))
        self.stage(
            "tactile",
            lambda tmp: [py, "-m", "lerobot_feelworld.eval.pretrain_tactile", "--dataset-root", self.path("dataset"),
                         "--repo-id", self.repo, "--out", tmp, "--latent-dim", tdim, "--hidden", thidden,
                         "--steps", r.tactile_steps, "--val-fraction", r.val_fraction, "--seed", r.demo_seed,
                         "--device", r.device],
            in_place=True,  # the decoder records its encoder's path: write where it stays
        )  # fmt: skip
        self.stage(
            "latents",
            lambda tmp: [py, "-m", "dataset_tools.cache_latents", "--repo-id", self.repo,
                         "--root", self.path("dataset"), "--out-root", tmp, "--out-repo-id", self.repo + "_latents",
                         "--preset", r.preset, "--tactile-encoder", self.tactile_encoder, "--cameras", cams,
                         "--device", r.device, "--no-progress",
                         *(["--vision-encoder", self.vision_encoder] if self.vision_encoder else []),
                         *(["--visual-pool-grid", r.visual_pool_grid] if r.visual_pool_grid else [])],
        )  # fmt: skip
        self.stages([(f"train_{a}", lambda tmp, a=a: self.train_argv(a, tmp)) for a in ABLATIONS])
        # The slow model planners first, so that the quick references fill the lanes at the end.
        evals = [(f"eval_{p}", lambda tmp, p=p: self.eval_argv(p, tmp)) for p in self.planners]
        self.stage("ranking", self.ranking_argv)
        self.stages([("offline", self.offline_argv), *evals])
        self.report()

    def stages(self, todo: list[tuple[str, Any]]) -> None:
        """Independent stages, `jobs` at a time (in order when jobs = 1); the first failure is raised
        after the running ones finish."""
        if self.jobs == 1:
            for name, build in todo:
                self.stage(name, build)
            return
        with ThreadPoolExecutor(max_workers=self.jobs) as pool:
            futures = [pool.submit(self.stage, name, build) for name, build in todo]
            errors = [f.exception() for f in futures]
        for e in errors:
            if e is not None:
                raise e

    def visual_argv(self, tmp: Path) -> list:
        r = self.r
        return [
            sys.executable, "-m", "lerobot_feelworld.eval.pretrain_visual", "--dataset-root", self.path("dataset"),
            "--repo-id", self.repo, "--out", tmp, "--episodes", ",".join(str(e) for e in self.train_eps),
            # At the preset's encoder input size (no --image-size): the size the policy encodes at.
            "--cameras", ",".join(CAMERAS), "--preset", r.preset,
            "--objective", r.visual_objective, "--steps", r.visual_steps, "--seed", r.demo_seed, "--device", r.device,
            *(["--pool-grid", r.visual_pool_grid] if r.visual_pool_grid else []),
        ]  # fmt: skip

    def train_argv(self, ablation: str, tmp: Path) -> list:
        r = self.r
        root, repo = self.path("latents"), self.repo + "_latents"
        argv = [
            sys.executable, "-m", "lerobot.scripts.lerobot_train",
            "--policy.type=feelworld", f"--policy.preset={r.preset}",
            f"--policy.cameras={json.dumps(list(CAMERAS))}", f"--policy.ablation={ablation}",
            f"--policy.planner_cost={TRAIN_COST[ablation]}", f"--policy.n_context={r.n_context}",
            f"--policy.rollout_steps={r.rollout_steps}", f"--policy.device={r.device}",
            "--policy.push_to_hub=false",
            f"--dataset.repo_id={repo}", f"--dataset.root={root}",
            f"--dataset.episodes={json.dumps(self.train_eps)}",
            f"--output_dir={tmp}", f"--steps={r.train_steps}", f"--save_freq={r.train_steps}",
            f"--batch_size={r.batch_size}", "--num_workers=0", f"--log_freq={max(1, r.train_steps // 10)}",
            f"--seed={r.train_seed}", "--wandb.enable=false",
        ]  # fmt: skip
        if ablation != "visual_only":
            argv.append(f"--policy.tactile_encoder={self.tactile_encoder}")
        if self.vision_encoder is not None:
            argv.append(f"--policy.vision_encoder={self.vision_encoder}")
        if r.visual_pool_grid:
            argv.append(f"--policy.visual_pool_grid={r.visual_pool_grid}")
        argv.append(f"--policy.predict_residual={str(r.predict_residual).lower()}")
        argv += [f"--policy.action_conditioning={r.action_conditioning}", f"--policy.lambda_idm={r.lambda_idm}"]
        return argv

    def ranking_argv(self, tmp: Path) -> list:
        r = self.r
        return [
            sys.executable, "-m", "lerobot_feelworld.eval.ranking", "--policy-path", self.ckpt("full"),
            "--task", self.task, "--seeds", f"{r.eval_seed}:{r.eval_seed + r.probe_seeds}",
            "--steps", r.probe_steps, "--candidates", r.probe_candidates, "--top-k", r.probe_top_k,
            "--goal-schedule", r.goal_schedule, "--out", tmp / "report.json",
        ]  # fmt: skip

    def offline_argv(self, tmp: Path) -> list:
        return [
            sys.executable, "-m", "lerobot_feelworld.eval.cli",
            "--policy-path", *(self.ckpt(a) for a in ABLATIONS), "--names", *ABLATIONS,
            "--dataset-root", self.path("dataset"), "--repo-id", self.repo, "--out", tmp,
            "--episodes", *self.val_eps, "--horizons", 1, max(2, self.r.rollout_steps),
            "--table-horizon", max(2, self.r.rollout_steps),
            "--tactile-decoder", self.path("tactile") / "tactile_decoder.safetensors", "--device", self.r.device,
            "--gates", "--ranking-report", f"full={self.path('ranking') / 'report.json'}",
        ]  # fmt: skip

    def goal_episode(self) -> int:
        """The first successful training demonstration (not a play episode): the planning goal."""
        summary = json.loads((self.path("raw") / "sim_demos.json").read_text())["episodes"]
        for s in summary:
            if s["outcome"] == "success" and s["episode"] in self.train_eps and s.get("perturbation") not in ("play", "explore"):
                return int(s["episode"])
        raise RuntimeError(f"no successful training demonstration in {self.path('raw')} to take a goal from")

    def n_episodes(self, planner: str) -> int:
        r = self.r
        return min(r.oracle_latent_episodes, r.eval_episodes) if planner == "oracle_latent" else r.eval_episodes

    def eval_argv(self, planner: str, tmp: Path) -> list:
        r = self.r
        ablation, cost = PLANNERS[planner]
        argv = [
            sys.executable, "-m", "lerobot.scripts.lerobot_eval",
            "--env.type=imeta_y1_sim", f"--env.task={self.task}",
            f"--env.image_height={r.image_size}", f"--env.image_width={r.image_size}",
            f"--env.episode_length={r.episode_length}", f"--env.episode_log={tmp / 'episodes.jsonl'}",
            f"--eval.n_episodes={self.n_episodes(planner)}", "--eval.batch_size=1",
            f"--seed={r.eval_seed}", f"--output_dir={tmp}", f"--policy.device={r.device}",
        ]  # fmt: skip
        if planner == "expert":
            return [*argv, "--policy.type=twin_expert", "--env.expert_action=true"]
        if planner == "random":
            return [*argv, "--policy.type=random_actions", f"--policy.seed={r.eval_seed}"]
        if planner in ("oracle", "oracle_latent"):
            argv = [
                *argv, "--policy.type=twin_oracle", "--env.twin_state=true", f"--policy.task={self.task}",
                f"--policy.cem_samples={r.oracle_samples}", f"--policy.cem_iterations={r.oracle_iterations}",
                f"--policy.cem_horizon={r.oracle_horizon}", f"--policy.cem_elites={min(r.cem_elites, r.oracle_samples)}",
                f"--policy.goal_schedule={r.goal_schedule}", f"--policy.goal_budget={r.goal_budget}",
            ]  # fmt: skip
            if planner == "oracle":
                return argv
            return [
                *argv, "--policy.cost=latent", f"--policy.checkpoint={self.ckpt(ablation)}",
                f"--policy.image_size={r.image_size}",
            ]  # fmt: skip
        if r.goal == "expert" and planner != "contact_aware_demo":
            goal = ["--env.goal_from_expert=true"]  # no dataset goal: a missing env goal fails loudly
            if r.goal_schedule != "final":
                goal.append(f"--env.goal_schedule={r.goal_schedule}")
        else:
            goal = [
                f"--policy.goal_dataset_root={self.path('dataset')}", f"--policy.goal_dataset_repo_id={self.repo}",
                f"--policy.goal_episode={self.goal_episode()}", "--policy.goal_frame=-1",
            ]  # fmt: skip
        return [
            *argv, *goal,
            f"--policy.path={self.ckpt(ablation)}", f"--policy.planner_cost={cost}",
            f"--policy.cem_samples={r.cem_samples}", f"--policy.cem_iterations={r.cem_iterations}",
            f"--policy.cem_elites={r.cem_elites}", f"--policy.cem_horizon={r.cem_horizon}",
            f"--policy.goal_schedule={r.goal_schedule}", f"--policy.goal_budget={r.goal_budget}",
            f"--policy.plan_trace_path={tmp / 'plan_trace.jsonl'}",
        ]  # fmt: skip

    def report(self) -> None:
        from lerobot_feelworld.eval import closed_loop_report as R

        t0 = time.time()
        R.write_report(self.out)
        self.timings["report"] = time.time() - t0


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="feelworld-closed-loop", description=__doc__.split("\n\n")[0])
    p.add_argument("--task", required=True, help="chip, fruit or usb")
    p.add_argument("--out", type=Path, required=True, help="output folder of the run (rerun to resume)")
    p.add_argument("--recipe", choices=sorted(RECIPES), default="cpu", help="size recipe (default: cpu)")
    p.add_argument(
        "--planners", nargs="+", default=list(DEFAULT_PLANNERS), choices=list(PLANNERS),
        help=f"default: {' '.join(DEFAULT_PLANNERS)}",
    )
    p.add_argument(
        "--jobs", type=int, default=1, help="independent stages (trainings, evaluations) run at once"
    )
    policy_fields = policy_knobs()
    for f in fields(Recipe):
        # One name per knob: a recipe value that is a policy setting takes the policy config's
        # name (`--policy.cem_samples=64`, as lerobot-train / lerobot-eval take it); the runner's
        # own sizes keep theirs (`--train-steps 400`).
        flag = f"--policy.{f.name}" if f.name in policy_fields else f"--{f.name.replace('_', '-')}"
        kind = type(getattr(Recipe(), f.name))
        p.add_argument(flag, dest=f.name, type=_flag_bool if kind is bool else kind, default=None,
                       help=f"override the recipe's {f.name}")  # fmt: skip
    return p.parse_args(argv)


def _flag_bool(text: str) -> bool:
    try:
        return parse_bool(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def policy_knobs() -> set[str]:
    """Recipe fields that are `FeelWorldConfig` fields (the policy's settings)."""
    from lerobot_feelworld.configuration_feelworld import FeelWorldConfig

    return {f.name for f in fields(FeelWorldConfig)} & {f.name for f in fields(Recipe)}


def recipe_from_args(args: argparse.Namespace) -> Recipe:
    base = RECIPES[args.recipe]
    overrides = {f.name: getattr(args, f.name) for f in fields(Recipe) if getattr(args, f.name) is not None}
    return Recipe(**{**asdict(base), **overrides})


def main(argv: list[str] | None = None) -> None:
    from lerobot_feelworld.sim.tasks import TASKS

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    args = parse_args(argv)
    if args.task not in TASKS:
        raise SystemExit(
            f"feelworld-closed-loop: unknown task {args.task!r}; known: {', '.join(sorted(TASKS))}"
        )
    recipe = recipe_from_args(args)
    if recipe.goal not in ("expert", "demo"):
        raise SystemExit(f"feelworld-closed-loop: --goal must be expert or demo, got {recipe.goal!r}")
    from lerobot_feelworld.eval.pretrain_visual import OBJECTIVES

    if recipe.visual_objective not in OBJECTIVES:
        # Checked here, before the raw and dataset stages run, not when the visual stage starts.
        raise SystemExit(
            f"feelworld-closed-loop: --visual-objective must be one of {', '.join(OBJECTIVES)}, "
            f"got {recipe.visual_objective!r}"
        )
    pipe = Pipeline(args.task, args.out.resolve(), recipe, args.planners, jobs=args.jobs)
    try:
        pipe.run()
    except RuntimeError as e:
        raise SystemExit(f"feelworld-closed-loop: {e}") from None
    logger.info("Report: %s", args.out / "report.md")


if __name__ == "__main__":
    main()
