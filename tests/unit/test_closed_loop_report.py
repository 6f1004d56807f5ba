"""The closed-loop report: Wilson intervals against hand values, outcome counting from the env's
per-step log, and the whole report on a synthetic run folder whose eval_info.json has the layout
stock `lerobot-eval` writes (per_task / per_group / overall, read from a real run)."""

import json
from pathlib import Path

import pytest

from lerobot_feelworld.eval import closed_loop_report as R


def test_wilson_interval_matches_hand_values():
    # 8 / 10: p = 0.8, z = 1.96: centre (0.8 + 1.92 / 10) / 1.384 = 0.7167, half 0.2266.
    lo, hi = R.wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    # 0 / 20: [0, z^2 / (n + z^2)] = [0, 3.8415 / 23.8415].
    lo, hi = R.wilson_interval(0, 20)
    assert lo == 0.0 and hi == pytest.approx(3.8415 / 23.8415, abs=1e-4)
    lo, hi = R.wilson_interval(20, 20)
    assert hi == 1.0 and lo == pytest.approx(20 / 23.8415, abs=1e-4)
    # 33 / 40 (the paper's 82.5 %).
    lo, hi = R.wilson_interval(33, 40)
    assert lo == pytest.approx(0.6805, abs=1e-4) and hi == pytest.approx(0.9125, abs=1e-4)
    with pytest.raises(ValueError):
        R.wilson_interval(3, 2)


def _lines(seed, outcomes, terminated_last=False, contact=None):
    out = []
    for i, o in enumerate(outcomes, 1):
        out.append(
            {
                "seed": seed,
                "step": i,
                "outcome": o,
                "terminated": terminated_last and i == len(outcomes),
                "contact": bool(contact[i - 1]) if contact else False,
                "slip": False,
                "grip_force_n": 0.0,
            }
        )
    return out


def test_episode_outcome_kinds():
    assert R.episode_outcome(_lines(1, ["missed", "missed", "broken"], terminated_last=True)) == "broken"
    assert R.episode_outcome(_lines(1, ["missed", "success"], terminated_last=True)) == "success"
    assert R.episode_outcome(_lines(1, ["missed", "dropped", "dropped"])) == "dropped"
    # A drop that recovered to "missed" is not a drop at the end: a timeout.
    assert R.episode_outcome(_lines(1, ["dropped", "missed"])) == "timeout"
    assert R.episode_outcome(_lines(1, ["missed"] * 50)) == "timeout"
    with pytest.raises(ValueError, match="non-terminal"):
        R.episode_outcome(_lines(1, ["missed", "dropped"], terminated_last=True))


def test_split_episodes_drops_autoreset_and_unknown_seeds():
    # batch_size 2: seed 11 terminates at step 2; the vector env then resets it unseeded (seed 999)
    # while seed 10 runs on.
    a = _lines(10, ["missed"] * 4)
    b = _lines(11, ["missed", "success"], terminated_last=True)
    c = _lines(999, ["missed", "missed"])
    # A step of seed 11 after its terminal step (an env stepped on without a reset) is dropped too.
    after = {**b[1], "step": 3, "outcome": "dropped", "terminated": False}
    log = [a[0], b[0], a[1], b[1], a[2], c[0], after, a[3], c[1]]
    per = R.split_episodes(log, [10, 11])
    assert [x["step"] for x in per[10]] == [1, 2, 3, 4]
    assert [x["step"] for x in per[11]] == [1, 2]
    assert R.count_outcomes([R.episode_outcome(per[s]) for s in (10, 11)]) == {
        "success": 1,
        "broken": 0,
        "bruised": 0,
        "dropped": 0,
        "jammed": 0,
        "timeout": 1,
    }


def _eval_info(successes: list[bool]) -> dict:
    """The layout stock lerobot-eval 0.6.1 writes (seen in a real imeta_y1_sim run)."""
    n = len(successes)
    videos = [f"videos/imeta_y1_sim_0/eval_episode_{i}.mp4" for i in range(min(n, 10))]
    group = {
        "avg_sum_reward": sum(successes) / n,
        "avg_max_reward": sum(successes) / n,
        "pc_success": 100.0 * sum(successes) / n,
        "n_episodes": n,
        "video_paths": videos,
        "predicted_video_paths": [],
    }
    return {
        "per_task": [
            {
                "task_group": "imeta_y1_sim",
                "task_id": 0,
                "metrics": {
                    "sum_rewards": [float(s) for s in successes],
                    "max_rewards": [float(s) for s in successes],
                    "successes": successes,
                    "video_paths": videos,
                    "predicted_video_paths": [],
                },
            }
        ],
        "per_group": {"imeta_y1_sim": group},
        "overall": {**group, "eval_s": 10.0, "eval_ep_s": 10.0 / n},
    }


def _write_planner(run: Path, name: str, outcomes: list[str], seed0: int, trace: bool):
    d = run / f"eval_{name}"
    d.mkdir(parents=True)
    lines = []
    for i, o in enumerate(outcomes):
        if o in R.TERMINAL:
            lines += _lines(seed0 + i, ["missed", "missed", o], terminated_last=True, contact=[0, 1, 1])
        else:
            end = "dropped" if o == "dropped" else "missed"
            lines += _lines(seed0 + i, ["missed"] * 5 + [end], contact=[0, 0, 1, 1, 0, 0])
    (d / "episodes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    (d / "eval_info.json").write_text(json.dumps(_eval_info([o == "success" for o in outcomes])))
    if trace:
        rows = []
        for ep in range(len(outcomes)):
            for c in range(3):
                rows.append(
                    {
                        "episode": ep,
                        "replan": c,
                        "step": 2 * c,
                        "row": 0,
                        "cost": 3.0 - c + ep,
                        "visual_cost": 2.0,
                        "tactile_cost": 0.5 * c,
                        "slip_cost": 0.0,
                        "gated_steps": c,
                        "contact_prob": [0.2, 0.7] if c else [0.1, 0.2],
                        "gate": [0, 1] if c else [0, 0],
                        "observed_contact": 0.0,
                    }
                )
        (d / "plan_trace.jsonl").write_text("".join(json.dumps(x) + "\n" for x in rows))


def _run_folder(tmp_path: Path, ca: list[str], rnd: list[str], seed0: int = 500) -> Path:
    run = tmp_path / "run"
    run.mkdir()
    (run / "recipe.json").write_text(
        json.dumps(
            {
                "task": "chip",
                "eval_seed": seed0,
                "eval_episodes": len(ca),
                "episode_length": 50,
                "image_size": 48,
                "preset": "tiny",
                "cem_samples": 8,
                "cem_iterations": 1,
                "cem_elites": 2,
                "cem_horizon": 2,
                "train_steps": 2,
                "demo_episodes": 2,
                "demo_steps": 24,
            }
        )
    )
    (run / "raw").mkdir()
    (run / "raw" / "sim_demos.json").write_text(
        json.dumps({"episodes": [{"episode": 0, "sim_seed": 123456}, {"episode": 1, "sim_seed": 654321}]})
    )
    for abl in ("full", "visual_only"):
        ck = run / f"train_{abl}" / "checkpoints" / "last" / "pretrained_model"
        ck.mkdir(parents=True)
        (ck / "config.json").write_text(
            json.dumps(
                {
                    "preset": "tiny",
                    "vision_encoder": None,
                    "tactile_encoder": "/x/tactile_encoder.safetensors",
                }
            )
        )
        (run / f"train_{abl}" / "stage.json").write_text(json.dumps({"wall_s": 12.0}))
    _write_planner(run, "contact_aware", ca, seed0, trace=True)
    _write_planner(run, "random", rnd, seed0, trace=False)
    return run


@pytest.mark.e2e
def test_report_counts_outcomes_and_says_blocked_when_random_is_as_good(tmp_path):
    ca = ["success", "broken", "timeout", "dropped"]
    rnd = ["success", "timeout", "timeout", "jammed"]
    run = _run_folder(tmp_path, ca, rnd)
    rep = R.write_report(run)
    P = rep["planners"]
    assert P["contact_aware"]["outcomes"] == {
        "success": 1,
        "broken": 1,
        "bruised": 0,
        "dropped": 1,
        "jammed": 0,
        "timeout": 1,
    }
    assert P["random"]["outcomes"]["jammed"] == 1 and P["random"]["outcomes"]["timeout"] == 2
    assert P["contact_aware"]["ci95"] == pytest.approx(list(R.wilson_interval(1, 4)))
    md = (run / "report.md").read_text()
    assert "**Blocked" in md
    assert "| contact-aware (ours), full model | 25.0% (1/4) |" in md
    assert "82.5%" in md  # the paper's chip number beside ours
    assert "no pretrained features" in md
    # Fig. 6: per-cycle medians of the trace (costs 3 - c + ep over episodes 0..3 -> median 4.5 - c).
    pc = P["contact_aware"]["trace"]["per_cycle"]
    assert [c["cost"][1] for c in pc] == pytest.approx([4.5, 3.5, 2.5])
    assert [c["gate_activation"][1] for c in pc] == pytest.approx([0.0, 0.5, 0.5])
    assert (run / "report.png").stat().st_size > 0
    saved = json.loads((run / "report.json").read_text())
    assert saved["planners"]["random"]["successes"] == 1
    assert saved["timings_s"]["train_full"] == 12.0


@pytest.mark.e2e
def test_report_not_blocked_when_contact_aware_clearly_beats_random(tmp_path):
    run = _run_folder(tmp_path, ["success"] * 12, ["timeout"] * 12)
    rep = R.write_report(run)
    assert not any("Blocked" in v for v in rep["verdict"])
    assert any("beats random" in v for v in rep["verdict"])


@pytest.mark.e2e
def test_higher_but_overlapping_success_is_still_blocked(tmp_path):
    # 3/4 against 1/4: higher, but the Wilson intervals overlap: not shown to beat random.
    run = _run_folder(tmp_path, ["success"] * 3 + ["timeout"], ["success"] + ["timeout"] * 3)
    rep = R.write_report(run)
    assert any(v.startswith("**Blocked") for v in rep["verdict"])


def test_report_refuses_success_that_disagrees_with_the_env_log(tmp_path):
    run = _run_folder(tmp_path, ["success", "timeout"], ["timeout", "timeout"])
    info = _eval_info([False, False])
    (run / "eval_contact_aware" / "eval_info.json").write_text(json.dumps(info))
    with pytest.raises(R.ReportInputError, match="success=False"):
        R.build_report(run)


def test_report_refuses_evaluation_seeds_used_by_demonstrations(tmp_path):
    run = _run_folder(tmp_path, ["timeout"] * 2, ["timeout"] * 2, seed0=123456)
    with pytest.raises(R.ReportInputError, match="not held out"):
        R.build_report(run)


def test_report_cli_names_the_missing_file_in_one_line(tmp_path):
    run = _run_folder(tmp_path, ["timeout"], ["timeout"])
    (run / "eval_random" / "episodes.jsonl").unlink()
    with pytest.raises(SystemExit, match=r"episodes\.jsonl is missing"):
        R.main([str(run)])


def test_verdict_says_when_the_gate_was_always_on_and_plans_matched_naive(tmp_path):
    run = _run_folder(tmp_path, ["timeout"] * 2, ["timeout"] * 2)
    trace = run / "eval_contact_aware" / "plan_trace.jsonl"
    lines = [json.loads(x) for x in trace.read_text().splitlines()]
    for x in lines:
        x["gate"], x["contact_prob"] = [1, 1], [0.9, 0.8]
    trace.write_text("".join(json.dumps(x) + "\n" for x in lines))
    rep = R.build_report(run)
    assert any("at every imagined step" in v and "the naive cost" in v for v in rep["verdict"])
    assert not any("same costs and outcomes" in v for v in rep["verdict"])  # no naive run here
    _write_planner(run, "naive", ["timeout"] * 2, 500, trace=True)
    (run / "eval_naive" / "plan_trace.jsonl").write_text(trace.read_text())
    rep = R.build_report(run)
    assert any("same costs and outcomes" in v for v in rep["verdict"])
    # A gate that switches gives neither statement.
    for i, x in enumerate(lines):
        x["gate"] = [i % 2, 0]
    trace.write_text("".join(json.dumps(x) + "\n" for x in lines))
    (run / "eval_naive" / "plan_trace.jsonl").write_text(
        "".join(json.dumps({**x, "cost": x["cost"] + 1}) + "\n" for x in lines)
    )
    rep = R.build_report(run)
    assert not any("every imagined step" in v or "same costs" in v for v in rep["verdict"])


@pytest.mark.e2e
def test_figure_draws_a_planner_at_ten_of_ten(tmp_path):
    # Wilson's upper bound for 10 / 10 rounds to 0.9999999999999999, below the rate itself.
    assert R.wilson_interval(10, 10)[1] < 1.0
    run = _run_folder(tmp_path, ["success"] * 10, ["timeout"] * 10)
    R.write_report(run)
    assert (run / "report.png").stat().st_size > 0


@pytest.mark.e2e
def test_in_domain_visual_encoder_and_the_new_rows_are_named_in_the_report(tmp_path):
    run = _run_folder(tmp_path, ["timeout"] * 2, ["timeout"] * 2)
    enc = run / "visual"
    enc.mkdir()
    (enc / "feelworld_pretraining.json").write_text(
        json.dumps({"tool": "feelworld-pretrain-visual", "objective": "vjepa", "steps": 17, "image_size": 48})
    )
    ck = run / "train_full" / "checkpoints" / "last" / "pretrained_model" / "config.json"
    ck.write_text(json.dumps({**json.loads(ck.read_text()), "vision_encoder": str(enc)}))
    _write_planner(run, "oracle_latent", ["success", "timeout"], 500, trace=False)
    _write_planner(run, "contact_aware_demo", ["timeout", "timeout"], 500, trace=True)
    rep = R.write_report(run)
    assert list(rep["planners"]) == ["contact_aware", "contact_aware_demo", "oracle_latent", "random"]
    assert rep["planners"]["oracle_latent"]["encoders"]["vision_in_domain"]["steps"] == 17
    md = (run / "report.md").read_text()
    full_row = next(x for x in md.splitlines() if x.startswith("| contact-aware (ours), full model |"))
    assert "pretrained in-domain" in full_row and "vjepa, 17 steps" in full_row
    assert "no pretrained features" not in full_row
    assert any("full model's own latent cost" in v and "50% (1/2)" in v for v in rep["verdict"])
    assert "goal schedule from a training demonstration" in md
