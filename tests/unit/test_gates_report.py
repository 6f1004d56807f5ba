"""The gates beside their baselines in `feelworld-eval`'s report.md and in the closed-loop report."""

from __future__ import annotations

import json

import pytest

from lerobot_feelworld.eval import evaluate as E
from lerobot_feelworld.eval import report as REP


def _gates(change_f1=0.5, hold=0.2):
    hs = range(1, E.GATE_HORIZON + 1)
    result = {
        "horizons": {str(h): {"latent_l1": 0.1, "copy_latent_l1": 0.25} for h in hs},
        "contact": {"f1": 0.97, "copy_last_f1": 0.96, "change_f1": change_f1, "change_copy_last_f1": 0.0},
        "action_sensitivity": {
            "horizon": 6,
            "latent_l1": {"true": 0.1, "hold": hold, "shuffled": 0.3, "mean_action": 0.5},
            "ratio": min(hold, 0.3) / 0.1,
        },
    }
    ranking = {
        "overall": {
            "spearman": {"mean": 0.62},
            "spearman_last_iteration": {"mean": 0.41},
            "spread_ratio": {"mean": 0.8},
        },
        "iterations": "all",
        "image_hw": [96, 96],
        "image_hw_source": "the checkpoint's observation.images.cam_high",
        "goal": {"schedule": "every:3", "budget": 3, "goal_ahead": None},
    }
    return E.quality_gates(result, ranking)


def test_each_gate_is_shown_beside_its_baseline():
    g = _gates()
    assert g["verdict"] == "pass"
    md = "\n".join(REP.gates_section({"full": g}))
    assert "| full | pass | pass | pass | pass | pass |" in md
    rows = {ln.split(" | ")[0].lstrip("| "): ln for ln in md.splitlines() if ln.startswith("| ")}
    assert "+1: 0.100 / +6: 0.100" in rows["latent L1 below copy-last at +1..+6"]
    assert "copy-last +1: 0.250 / +6: 0.250" in rows["latent L1 below copy-last at +1..+6"]
    contact = rows["contact change F1 above copy-last-contact's"]
    assert "change F1 50.0 %, F1 97.0 %" in contact and "copy-last change F1 0.0 %, F1 96.0 %" in contact
    rank = rows["ranking Spearman (model vs true cost)"]
    assert "0.620 (last CEM iteration 0.410)" in rank and "toward every:3" in rank and "96x96 px" in rank
    sens = next(v for k, v in rows.items() if k.startswith("action sensitivity"))
    assert "held 0.200, shuffled 0.300" in sens and "-> 2.00x" in sens and "spread ratio 0.800" in sens
    assert "true actions 0.100 (1x)" in sens and ">= 1.5x and >= 0.5" in sens
    # A copying contact head and a model that ignores its actions read as such.
    bad = _gates(change_f1=0.0, hold=0.1)
    md = "\n".join(REP.gates_section({"copying": bad}))
    assert "| copying | pass | FAIL | pass | FAIL | fail |" in md and "-> 1.00x" in md


@pytest.mark.e2e  # about a second: the report draws its figure
def test_the_closed_loop_report_puts_the_gates_first_and_names_the_failures(tmp_path):
    from test_closed_loop_report import _run_folder

    from lerobot_feelworld.eval import closed_loop_report as CL

    run = _run_folder(tmp_path, ["success"] * 4, ["timeout"] * 4)
    (run / "offline").mkdir()
    bad = _gates(change_f1=0.0)
    (run / "offline" / "report.json").write_text(json.dumps({"checkpoints": {"full": {"gates": bad}}}))
    body = "# FeelWorld evaluation\n\n## Table I\n\nrow\n\n## Quality gates before a closed loop\n\nOLD\n\n## Fig. 4\n"
    (run / "offline" / "report.md").write_text(body)
    rep = CL.write_report(run)
    line = next(v for v in rep["verdict"] if v.startswith("Quality gates of the full model"))
    assert "fail; failed: contact change F1 vs copy-last-contact" in line
    md = (run / "report.md").read_text()
    top = md.index("## Quality gates before a closed loop (feelworld-eval --gates")
    assert top < md.index("## Table III") and "copy-last change F1 0.0 %" in md[top:]
    # The offline report follows, without its own copy of the gates.
    assert "OLD" not in md and "### Table I" in md and "### Fig. 4" in md
