"""End to end: `feelworld-closed-loop` at its smallest sizes (recipe `smoke`: 4 demonstrations,
2 training steps, 2 closed-loop episodes of 4 steps per planner) runs every stock command, writes
the report, and a rerun reuses every finished stage. Tiny random-initialised encoders: the
numbers carry no meaning; the test checks the wiring."""

import json
import os
import sys
from pathlib import Path

import pytest

from helpers import run_logged

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[2]
STAGES = (
    "raw",
    "dataset",
    "visual",
    "tactile",
    "latents",
    "train_full",
    "train_no_gate",
    "train_no_hierarchical",
    "train_visual_only",
    "ranking",
    "offline",
    "eval_contact_aware",
    "eval_naive",
    "eval_visual_only",
    "eval_contact_aware_demo",
    "eval_oracle",
    "eval_expert",
    "eval_random",
)


def test_closed_loop_smoke_recipe_writes_the_report_and_resumes(tmp_path):
    out = tmp_path / "run"
    env = {"PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-m", "lerobot_feelworld.eval.closed_loop", "--task", "chip", "--out", str(out),
           "--recipe", "smoke", "--eval-seed", "777000"]  # fmt: skip
    run_logged(cmd, tmp_path / "first.log", env, timeout=1500)
    for stage in STAGES:
        assert (out / stage / "stage.json").is_file(), stage
    rep = json.loads((out / "report.json").read_text())
    assert list(rep["planners"]) == [
        "contact_aware", "naive", "visual_only", "contact_aware_demo", "oracle", "expert", "random"
    ]  # fmt: skip
    for name, res in rep["planners"].items():
        assert res["n"] == 2, name
        assert [e["seed"] for e in res["episodes"]] == [777000, 777001]  # --eval-seed reached lerobot-eval
        assert sum(res["outcomes"].values()) == 2
        # 4 control steps (the smoke recipe's episode_length) at most per episode.
        assert all(1 <= e["steps"] <= 4 for e in res["episodes"])
    for name in ("contact_aware", "naive", "visual_only", "contact_aware_demo"):
        # The plan trace reached the file: 2 replans (n_action_steps 2) per 4-step episode.
        pc = rep["planners"][name]["trace"]["per_cycle"]
        assert [c["step"] for c in pc] == [0, 2]
    assert not rep["seeds"]["overlap"]
    md = (out / "report.md").read_text()
    assert "## Table III" in md and "## Failure modes by kind" in md
    # The smoke recipe pretrains the visual encoder (2 steps): every model row names it, and its
    # encoder reached the latent cache and the checkpoints.
    assert "pretrained in-domain on this run's training frames (feelworld-pretrain-visual, vjepa, 2 steps)" in md
    assert "no pretrained features" not in md.split("## Failure modes by kind")[0]
    ck_cfg = json.loads((out / "train_full" / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert ck_cfg["vision_encoder"] == str(out / "visual")
    play = [e for e in json.loads((out / "raw" / "sim_demos.json").read_text())["episodes"] if e["perturbation"] == "play"]
    assert len(play) == 1  # play_share 0.25 of 4 demonstrations
    assert "Table I" in md  # feelworld-eval's tables are included
    # The quality gates, with the ranking stage's Spearman for the full model.
    offline = json.loads((out / "offline" / "report.json").read_text())["checkpoints"]
    ranking = json.loads((out / "ranking" / "report.json").read_text())
    assert ranking["states"] == 1 and [r["seed"] for r in ranking["per_state"]] == [777000]
    rho = offline["full"]["gates"]["ranking_spearman"]["spearman"]
    assert rho == ranking["overall"]["spearman"]["mean"]
    assert offline["visual_only"]["gates"]["ranking_spearman"]["pass"] is None
    assert "## Quality gates before a closed loop" in md
    # The tactile decoder belongs to the checkpoints' tactile encoder (same file): Chamfer is computed.
    assert "belongs to tactile encoder" not in (out / "offline" / "report.md").read_text()
    assert (out / "report.png").stat().st_size > 10_000
    # The full model's goal and CEM settings reached lerobot-eval's policy config.
    argv = json.loads((out / "eval_contact_aware" / "stage.json").read_text())["argv"]
    assert "--policy.cem_samples=8" in argv and "--policy.planner_cost=contact_aware" in argv
    # A rerun reuses every stage and rewrites the report.
    (out / "report.md").unlink()
    log = run_logged(cmd, tmp_path / "second.log", env, timeout=300)
    assert log.count("done, reused") == len(STAGES)
    assert (out / "report.md").is_file()
    # Other settings in the same folder are refused rather than mixed with finished stages.
    with pytest.raises(AssertionError, match="use a new --out"):
        run_logged([*cmd, "--train-steps", "3"], tmp_path / "third.log", env, timeout=300)
