"""Report of a closed-loop benchmark run (`feelworld-closed-loop`): report.md, report.json, report.png.

Reads, from the run's folder:

    eval_<planner>/eval_info.json      stock lerobot-eval output: per_task[i].metrics.successes, one per episode
    eval_<planner>/episodes.jsonl      the env's per-step log (`--env.episode_log`): seed, step, outcome, contact
    eval_<planner>/plan_trace.jsonl    the policy's per-replan trace (`--policy.plan_trace_path`), model planners
    train_<ablation>/.../config.json   which encoders each checkpoint carries
    offline/report.md, report.json     feelworld-eval on the held-out demonstrations (Tables I, II, IV)
    raw/sim_demos.json                 the demonstrations' twin seeds (checked against the evaluation seeds)
    <stage>/stage.json                 each stage's command and wall time

Success rates carry Wilson 95 % intervals. Failure modes by kind come from the env's outcome at
the episode's end: the terminal outcome (success, broken, bruised, jammed) where the episode
terminated, else `dropped` if the object was dropped, else `timeout` (no terminal outcome within
the episode's control steps).

    python -m lerobot_feelworld.eval.closed_loop_report RUN_FOLDER
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

# Table III of the paper: success over 40 real-robot trials per task, 50 control steps each.
PAPER_TABLE_III = {
    "contact_aware": {"chip": 0.825, "fruit": 0.875, "usb": 0.750},
    "naive": {"chip": 0.475, "fruit": 0.750, "usb": 0.500},
    "visual_only": {"chip": 0.400, "fruit": 0.700, "usb": 0.375},
}
PLANNER_LABELS = {
    "contact_aware": "contact-aware (ours), full model",
    "naive": "naive visuo-tactile, full model",
    "visual_only": "visual only (V-JEPA 2), visual_only ablation",
    "contact_aware_demo": "contact-aware, full model, goal schedule from a training demonstration (another seed)",
    "oracle": "twin as the world model (twin_oracle, state cost): the protocol's ceiling",
    "oracle_latent": "twin as the world model, the full model's latents, visual-only cost (twin_oracle, cost latent, the protocol's Eq. 15 mode): the latents' ceiling",
    "expert": "scripted expert (privileged state)",
    "random": "uniformly random actions",
}
PLANNER_ORDER = tuple(PLANNER_LABELS)
MODEL_PLANNERS = ("contact_aware", "naive", "visual_only")
TERMINAL = ("success", "broken", "bruised", "jammed")
FAILURE_KINDS = ("broken", "bruised", "dropped", "jammed", "timeout")
CHECKPOINT_OF = {
    "contact_aware": "full",
    "naive": "full",
    "visual_only": "visual_only",
    "contact_aware_demo": "full",
    "oracle_latent": "full",
}


class ReportInputError(ValueError):
    """A run folder's file is missing or not in the expected layout."""


# Statistics
def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for the default z)."""
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n={n}], got {successes}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def episode_outcome(lines: list[dict]) -> str:
    """The kind of one episode's end from its per-step log lines (in step order)."""
    if not lines:
        raise ValueError("an episode with no logged step")
    for line in lines:
        if line["terminated"]:
            if line["outcome"] not in TERMINAL:
                raise ValueError(
                    f"step {line['step']} terminated with non-terminal outcome {line['outcome']!r}"
                )
            return line["outcome"]
    return "dropped" if lines[-1]["outcome"] == "dropped" else "timeout"


def split_episodes(lines: list[dict], seeds: list[int]) -> dict[int, list[dict]]:
    """Per-step log lines of each evaluated seed, up to its first terminal step.

    With `--eval.batch_size` > 1, LeRobot steps every env until the last one is done and a
    finished env restarts with an unseeded reset: lines of seeds not evaluated, and lines after
    an episode's end, are dropped here."""
    wanted = set(seeds)
    out: dict[int, list[dict]] = {s: [] for s in seeds}
    closed: set[int] = set()
    for line in lines:
        s = line["seed"]
        if s not in wanted or s in closed:
            continue
        if line["step"] == 1 and out[s]:
            closed.add(s)  # the same seed again: a second run appended to the log; keep the first
            continue
        out[s].append(line)
        if line["terminated"]:
            closed.add(s)
    return out


def count_outcomes(outcomes: list[str]) -> dict[str, int]:
    counts = {k: 0 for k in ("success", *FAILURE_KINDS)}
    for o in outcomes:
        if o not in counts:
            raise ValueError(f"unknown episode outcome {o!r}; expected one of {sorted(counts)}")
        counts[o] += 1
    return counts


def quartiles(values: list[float]) -> tuple[float, float, float]:
    q = np.percentile(np.asarray(values, float), [25, 50, 75])
    return float(q[0]), float(q[1]), float(q[2])


# Reading a run
def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise ReportInputError(f"{path} is missing")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ReportInputError(f"{path} is not valid JSON: {e}") from None


def _read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        raise ReportInputError(f"{path} is missing")
    out = []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise ReportInputError(f"{path}, line {i}: not valid JSON ({e})") from None
    return out


def eval_successes(info: dict, path: Path) -> list[bool]:
    """Per-episode success from lerobot-eval's eval_info.json (its `per_task` list, in order)."""
    try:
        return [bool(s) for task in info["per_task"] for s in task["metrics"]["successes"]]
    except (KeyError, TypeError) as e:
        raise ReportInputError(
            f"{path}: expected lerobot-eval's layout per_task[i].metrics.successes, missing {e}"
        ) from None


def read_planner(folder: Path, eval_seed: int) -> dict[str, Any]:
    """Outcomes and traces of one planner's lerobot-eval run."""
    info_path = folder / "eval_info.json"
    successes = eval_successes(_read_json(info_path), info_path)
    n = len(successes)
    seeds = [eval_seed + i for i in range(n)]
    per_seed = split_episodes(_read_jsonl(folder / "episodes.jsonl"), seeds)
    episodes = []
    for i, s in enumerate(seeds):
        lines = per_seed[s]
        if not lines:
            raise ReportInputError(f"{folder / 'episodes.jsonl'} has no step of evaluation seed {s}")
        outcome = episode_outcome(lines)
        if (outcome == "success") != successes[i]:
            raise ReportInputError(
                f"{folder}: episode {i} (seed {s}) ends {outcome!r} in episodes.jsonl but lerobot-eval "
                f"recorded success={successes[i]}"
            )
        episodes.append(
            {
                "index": i,
                "seed": s,
                "outcome": outcome,
                "steps": len(lines),
                "contact": [int(x["contact"]) for x in lines],
                "grip_force_n": [x["grip_force_n"] for x in lines],
            }
        )
    k = sum(successes)
    lo, hi = wilson_interval(k, n)
    out: dict[str, Any] = {
        "n": n,
        "successes": k,
        "success_rate": k / n,
        "ci95": [lo, hi],
        "outcomes": count_outcomes([e["outcome"] for e in episodes]),
        "episodes": episodes,
    }
    trace_path = folder / "plan_trace.jsonl"
    if trace_path.is_file():
        out["trace"] = read_trace(_read_jsonl(trace_path), n)
    return out


def read_trace(lines: list[dict], n_episodes: int) -> dict[str, Any]:
    """Fig. 6 from the per-replan trace: per replanning cycle, the median and IQR over episodes
    of the total and tactile cost of the executed plan and of the gate's activation (share of
    the horizon gated); per episode, the predicted gate of the step about to be executed."""
    by_ep: dict[int, list[dict]] = {}
    for line in lines:
        if line.get("row", 0) != 0:
            raise ReportInputError(
                "plan traces of batched evaluation (row > 0) are not supported; use batch_size=1"
            )
        by_ep.setdefault(line["episode"], []).append(line)
    if len(by_ep) != n_episodes:
        raise ReportInputError(f"the plan trace holds {len(by_ep)} episodes, lerobot-eval ran {n_episodes}")
    cycles = max(len(v) for v in by_ep.values())
    per_cycle = []
    for c in range(cycles):
        rows = [v[c] for v in by_ep.values() if len(v) > c]
        activation = [float(np.mean(r["gate"])) if r["gate"] else 0.0 for r in rows]
        per_cycle.append(
            {
                "cycle": c,
                "step": rows[0]["step"],
                "episodes": len(rows),
                "cost": quartiles([r["cost"] for r in rows]),
                "tactile_cost": quartiles([r["tactile_cost"] for r in rows]),
                "gate_activation": quartiles(activation),
                "contact_prob": quartiles(
                    [float(np.mean(r["contact_prob"])) if r["contact_prob"] else 0.0 for r in rows]
                ),
            }
        )
    timelines = {
        ep: {
            "step": [r["step"] for r in v],
            "gate_first": [r["gate"][0] if r["gate"] else 0 for r in v],
            "contact_prob_first": [r["contact_prob"][0] if r["contact_prob"] else None for r in v],
            "observed_contact": [r["observed_contact"] for r in v],
        }
        for ep, v in sorted(by_ep.items())
    }
    return {"per_cycle": per_cycle, "timelines": timelines}


def checkpoint_encoders(run: Path, ablation: str) -> dict[str, Any]:
    """Which encoders a checkpoint carries, from its config.json."""
    path = run / f"train_{ablation}" / "checkpoints" / "last" / "pretrained_model" / "config.json"
    cfg = _read_json(path)
    from lerobot_feelworld.presets import PRESETS

    vision = cfg.get("vision_encoder") or PRESETS[cfg["preset"]]["vision_encoder"]
    tactile = cfg.get("tactile_encoder")
    from lerobot_feelworld.world_model.encoders import PRETRAINING_RECORD

    record = Path(vision) / PRETRAINING_RECORD if vision else None
    in_domain = _read_json(record) if record is not None and record.is_file() else None
    return {
        "ablation": ablation,
        "preset": cfg["preset"],
        "vision_encoder": vision,
        "vision_pretrained": vision is not None,
        # feelworld-pretrain-visual's record: self-supervised on this run's own frames.
        "vision_in_domain": None
        if in_domain is None
        else {k: in_domain.get(k) for k in ("objective", "steps", "image_size")},
        "tactile_encoder": tactile if ablation != "visual_only" else None,
        "tactile_pretrained": tactile is not None and ablation != "visual_only",
    }


def encoder_note(enc: dict[str, Any] | None) -> str:
    if enc is None:
        return "no encoders (no model)"
    dom = enc.get("vision_in_domain")
    if dom is not None:
        v = (
            f"V-JEPA 2 architecture ({enc['preset']} preset), pretrained in-domain on this run's training frames "
            f"(feelworld-pretrain-visual, {dom['objective']}, {dom['steps']} steps)"
        )
    elif enc["vision_pretrained"]:
        v = f"V-JEPA 2 `{enc['vision_encoder']}`"
    else:
        v = f"V-JEPA 2 random-initialised ({enc['preset']} preset): **no pretrained features**"
    if enc["ablation"] == "visual_only":
        t = "no tactile input"
    elif enc["tactile_pretrained"]:
        t = "tactile: autoencoder pretrained here on the twin's demonstration clouds (FG-CLTP is not public)"
    else:
        t = "tactile random-initialised: **no pretrained features**"
    return f"{v}; {t}"


STAGE_ORDER = ("raw", "dataset", "visual", "tactile", "latents", "train_", "ranking", "offline", "eval_")


def stage_timings(run: Path) -> dict[str, float]:
    """Wall time of each finished stage (its stage.json), in pipeline order."""

    def rank(name: str) -> tuple[int, int, str]:
        for i, prefix in enumerate(STAGE_ORDER):
            if name == prefix or (prefix.endswith("_") and name.startswith(prefix)):
                sub = name[len(prefix) :]
                known = (
                    PLANNER_ORDER
                    if prefix == "eval_"
                    else ("full", "no_gate", "no_hierarchical", "visual_only")
                )
                return i, known.index(sub) if sub in known else len(known), name
        return len(STAGE_ORDER), 0, name

    out = {}
    for marker in sorted(run.glob("*/stage.json"), key=lambda m: rank(m.parent.name)):
        out[marker.parent.name] = json.loads(marker.read_text())["wall_s"]
    return out


def verdict(planners: dict[str, dict]) -> list[str]:
    """Plain statements of what the run measured (the issue's honesty rules)."""
    out = []
    ca, rnd = planners.get("contact_aware"), planners.get("random")
    if ca is not None and rnd is not None:
        if ca["ci95"][0] > rnd["ci95"][1]:
            out.append(
                f"Contact-aware planning ({100 * ca['success_rate']:.0f}%) beats random actions "
                f"({100 * rnd['success_rate']:.0f}%) with non-overlapping 95% intervals."
            )
        else:
            out.append(
                f"**Blocked: the full model's contact-aware planner ({100 * ca['success_rate']:.0f}%, "
                f"95% CI {100 * ca['ci95'][0]:.0f}-{100 * ca['ci95'][1]:.0f}%) does not beat uniformly random "
                f"actions ({100 * rnd['success_rate']:.0f}%, {100 * rnd['ci95'][0]:.0f}-{100 * rnd['ci95'][1]:.0f}%) "
                "in this run. The benchmark has not yet measured the method; the Table III ordering below "
                "is not evidence for or against the paper's claim.**"
            )
    present = [p for p in MODEL_PLANNERS if p in planners]
    if len(present) >= 2:
        ranked = sorted(present, key=lambda p: -planners[p]["success_rate"])
        text = f"{ranked[0]} {100 * planners[ranked[0]]['success_rate']:.0f}%"
        for a, b in zip(ranked, ranked[1:], strict=False):
            rel = "=" if planners[a]["success_rate"] == planners[b]["success_rate"] else ">"
            text += f" {rel} {b} {100 * planners[b]['success_rate']:.0f}%"
        paper = ranked == [p for p in MODEL_PLANNERS if p in present]
        ties = any(
            planners[a]["success_rate"] == planners[b]["success_rate"]
            for a, b in zip(ranked, ranked[1:], strict=False)
        )
        out.append(
            f"Measured ordering of the model planners: {text}"
            + (" (ties present)" if ties else "")
            + (
                "; the paper's ordering is contact_aware > naive > visual_only"
                + (", matched." if paper and not ties else ", not matched.")
            )
        )
    overlapping = [
        f"{a} / {b}"
        for i, a in enumerate(present)
        for b in present[i + 1 :]
        if planners[a]["ci95"][0] <= planners[b]["ci95"][1]
        and planners[b]["ci95"][0] <= planners[a]["ci95"][1]
    ]
    if overlapping:
        n = max(planners[p]["n"] for p in present)
        out.append(
            f"The 95% intervals overlap for {', '.join(overlapping)}: at {n} episodes per planner this run does "
            "not resolve the ordering of those planners."
        )
    out += gate_findings(planners)
    orc = planners.get("oracle")
    if orc is not None:
        out.append(
            f"With the twin itself as the world model (twin_oracle, privileged state cost, the same goal "
            f"schedule) the planner succeeds in {100 * orc['success_rate']:.0f}%: the ceiling of this protocol."
        )
    orl = planners.get("oracle_latent")
    if orl is not None:
        out.append(
            f"With the twin as the world model and the full model's own latent cost (its frozen encoders, its "
            f"Eq. 15, the true contact as the gate) the planner succeeds in {100 * orl['success_rate']:.0f}% "
            f"({orl['successes']}/{orl['n']}): the most a perfect model on these latents could reach."
        )
    ex = planners.get("expert")
    if ex is not None:
        out.append(
            f"The scripted expert (privileged state) succeeds in {100 * ex['success_rate']:.0f}% of the same "
            "episodes: the upper reference."
        )
    return out


def offline_gates(offline: dict[str, Any] | None) -> dict[str, dict]:
    """The quality gates of the `offline` stage (`feelworld-eval --gates`) by checkpoint."""
    if offline is None:
        return {}
    return {n: c["gates"] for n, c in offline["json"].get("checkpoints", {}).items() if "gates" in c}


def quality_gate_findings(gated: dict[str, dict]) -> list[str]:
    """One statement per gated checkpoint: its verdict and the gates it failed or left unmeasured."""
    out = []
    names = {
        "latent_vs_copy_last": "latent L1 vs copy-last",
        "contact_change_f1": "contact change F1 vs copy-last-contact",
        "ranking_spearman": "ranking Spearman",
        "action_sensitivity": "action sensitivity",
    }
    for n, g in gated.items():
        failed = [label for k, label in names.items() if k in g and g[k]["pass"] is False]
        unmeasured = [label for k, label in names.items() if k in g and g[k]["pass"] is None]
        text = f"Quality gates of the {n} model before the closed loop: {g['verdict']}"
        if failed:
            text += f"; failed: {', '.join(failed)}"
        if unmeasured:
            text += f"; not measured: {', '.join(unmeasured)}"
        out.append(text + " (each beside its baseline in the section below).")
    return out


def gate_findings(planners: dict[str, dict]) -> list[str]:
    """Whether the contact gate made the contact-aware planner differ from the naive one."""
    ca, nv = planners.get("contact_aware"), planners.get("naive")
    if ca is None or "trace" not in ca:
        return []
    out = []
    cycles = ca["trace"]["per_cycle"]
    always = all(c["gate_activation"][0] == 1.0 for c in cycles)
    never = all(c["gate_activation"][2] == 0.0 for c in cycles)
    if always or never:
        out.append(
            f"The contact head predicted {'contact' if always else 'no contact'} at every imagined step of every "
            f"replan (gate activation {'1' if always else '0'} throughout): the contact-aware cost was "
            f"{'the naive' if always else 'the visual-only'} cost in this run."
        )
    if nv is not None and "trace" in nv:
        a = [c["cost"][1] for c in cycles]
        b = [c["cost"][1] for c in nv["trace"]["per_cycle"]]
        if len(a) == len(b) and np.allclose(a, b, rtol=1e-6, atol=1e-9) and ca["outcomes"] == nv["outcomes"]:
            out.append(
                "Contact-aware and naive planning produced the same costs and outcomes, cycle by cycle."
            )
    return out


def build_report(run: Path) -> dict[str, Any]:
    run = Path(run)
    recipe = _read_json(run / "recipe.json")
    eval_seed = int(recipe["eval_seed"])
    planners: dict[str, dict] = {}
    for p in PLANNER_ORDER:
        folder = run / f"eval_{p}"
        if folder.is_dir():
            planners[p] = read_planner(folder, eval_seed)
    if not planners:
        raise ReportInputError(f"{run} holds no eval_<planner> folder (expected {', '.join(PLANNER_ORDER)})")
    encoders = {}
    for ablation in sorted({CHECKPOINT_OF[p] for p in planners if p in CHECKPOINT_OF}):
        encoders[ablation] = checkpoint_encoders(run, ablation)
    for p, res in planners.items():
        res["encoders"] = encoders.get(CHECKPOINT_OF.get(p, ""))
    demo_seeds = {int(e["sim_seed"]) for e in _read_json(run / "raw" / "sim_demos.json")["episodes"]}
    eval_seeds = {e["seed"] for res in planners.values() for e in res["episodes"]}
    overlap = sorted(demo_seeds & eval_seeds)
    if overlap:
        raise ReportInputError(
            f"evaluation seeds {overlap} are also demonstration seeds: the evaluation is not held out"
        )
    offline = None
    if (run / "offline" / "report.json").is_file():
        offline = {
            "md": (run / "offline" / "report.md").read_text(),
            "json": _read_json(run / "offline" / "report.json"),
        }
    return {
        "task": recipe["task"],
        "recipe": recipe,
        "planners": planners,
        "verdict": verdict(planners) + quality_gate_findings(offline_gates(offline)),
        "seeds": {
            "evaluation": sorted(eval_seeds),
            "demonstrations": sorted(demo_seeds),
            "overlap": overlap,
        },
        "timings_s": stage_timings(run),
        "offline": offline,
    }


# Writing
def _pct(x: float) -> str:
    return f"{100 * x:.1f}%"


GATES_HEADING = "## Quality gates before a closed loop"


def _gates_lines(rep: dict[str, Any]) -> list[str]:
    """The offline stage's quality gates, each beside its baseline (`eval.report.gates_section`)."""
    from lerobot_feelworld.eval.report import gates_section

    gated = offline_gates(rep.get("offline"))
    if not gated:
        return []
    lines = gates_section(gated)
    lines[0] = GATES_HEADING + " (feelworld-eval --gates on the held-out demonstrations)"
    return lines


def _without_gates(lines: list[str]) -> list[str]:
    """A feelworld-eval report.md without its quality-gates section (to the next `## ` heading)."""
    out, skipping = [], False
    for ln in lines:
        if ln.startswith("## "):
            skipping = ln.startswith(GATES_HEADING)
        if not skipping:
            out.append(ln)
    return out


def markdown(rep: dict[str, Any]) -> str:
    task, r, P = rep["task"], rep["recipe"], rep["planners"]
    lines = [
        f"# Closed-loop benchmark in the twin: {task}",
        "",
        f"`lerobot-eval --env.type=imeta_y1_sim --env.task={task}`, {r['eval_episodes']} episodes per planner on "
        f"the fixed seeds {r['eval_seed']}..{r['eval_seed'] + r['eval_episodes'] - 1}, {r['episode_length']} control "
        f"steps (6 fps) per episode, {r['image_size']}x{r['image_size']} px. Preset `{r['preset']}`, CEM "
        f"N={r['cem_samples']} / I={r['cem_iterations']} / K={r['cem_elites']} / H={r['cem_horizon']}, "
        f"{r['train_steps']} training steps on {r['demo_episodes']} scripted demonstrations of {r['demo_steps']} steps. "
        "The demonstrations' twin seeds do not meet the evaluation seeds (checked). Nothing was tuned on the "
        "evaluation seeds. Planning goal: "
        + (
            "each episode's own task subgoal, the scripted expert's final observation on that seed "
            "(`--env.goal_from_expert`; privileged state is used to make the goal image only)."
            if r.get("goal", "demo") == "expert"
            else "the last frame of one successful training demonstration (another scene than the episode's)."
        ),
        "",
        "## Verdict",
        "",
        *(f"- {v}" for v in rep["verdict"]),
        "",
        *_gates_lines(rep),
        "## Table III: success rate (Wilson 95% CI) beside the paper",
        "",
        "Encoders of every row are given in the last column; the paper's numbers are 40 real-robot trials with "
        "V-JEPA 2 ViT-L and FG-CLTP.",
        "",
        f"| planner | success ({task}, twin) | 95% CI | n | paper {task} | paper chip / fruit / USB | encoders |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for p, res in P.items():
        paper = PAPER_TABLE_III.get(p)
        lines.append(
            f"| {PLANNER_LABELS[p]} | {_pct(res['success_rate'])} ({res['successes']}/{res['n']}) | "
            f"{_pct(res['ci95'][0])} - {_pct(res['ci95'][1])} | {res['n']} | "
            f"{_pct(paper[task]) if paper else '-'} | "
            f"{' / '.join(_pct(paper[t]) for t in ('chip', 'fruit', 'usb')) if paper else '-'} | "
            f"{encoder_note(res['encoders'])} |"
        )
    lines += [
        "",
        "## Failure modes by kind",
        "",
        "From the env's outcome at the episode's end; timeout = no terminal outcome within "
        f"{r['episode_length']} steps (object neither lifted nor broken / bruised / jammed / dropped).",
        "",
        "| planner | success | " + " | ".join(FAILURE_KINDS) + " | encoders |",
        "| --- | --- | " + " | ".join("---" for _ in FAILURE_KINDS) + " | --- |",
    ]
    for p, res in P.items():
        o = res["outcomes"]
        lines.append(
            f"| {p} | {o['success']} | "
            + " | ".join(str(o[k]) for k in FAILURE_KINDS)
            + f" | {encoder_note(res['encoders'])} |"
        )
    traced = [p for p in MODEL_PLANNERS if p in P and "trace" in P[p]]
    if traced:
        lines += [
            "",
            "## Fig. 6: cost and gate per replanning cycle",
            "",
            "Median [IQR] over episodes of the executed plan's total and tactile cost (Eq. 15 as the planner counts "
            "it), and of the gate's activation (share of the horizon with c_hat >= threshold, from the model's "
            "contact head; the naive / visual-only costs do not use it). Plotted in report.png.",
            "",
        ]
        for p in traced:
            lines += [
                f"### {p} ({encoder_note(P[p]['encoders'])})",
                "",
                "| cycle | step | episodes | total cost | tactile cost | gate activation |",
                "| --- | --- | --- | --- | --- | --- |",
            ]
            for c in P[p]["trace"]["per_cycle"]:
                q = {k: c[k] for k in ("cost", "tactile_cost", "gate_activation")}
                lines.append(
                    f"| {c['cycle']} | {c['step']} | {c['episodes']} | "
                    + " | ".join(f"{v[1]:.3f} [{v[0]:.3f}, {v[2]:.3f}]" for v in q.values())
                    + " |"
                )
            lines.append("")
    lines += ["## Stage wall times", "", "| stage | wall (s) |", "| --- | --- |"]
    lines += [f"| {k} | {v:.0f} |" for k, v in rep["timings_s"].items()]
    lines.append(
        f"| sum of the stages (with --jobs 2, two ran at a time) | {sum(rep['timings_s'].values()):.0f} |"
    )
    if rep["offline"] is not None:
        enc = next((res["encoders"] for res in P.values() if res.get("encoders")), None)
        body = _without_gates(rep["offline"]["md"].splitlines())  # shown near the top
        body = [("#" + ln if ln.startswith("#") else ln) for ln in body]
        lines += [
            "",
            "## Tables I, II, IV on held-out demonstrations (feelworld-eval)",
            "",
            f"Encoders of every checkpoint below: {encoder_note(enc)} (visual_only: no tactile input).",
            "",
            *body,
        ]
    return "\n".join(lines) + "\n"


def figure(rep: dict[str, Any], path: Path, n_timelines: int = 3) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    P = rep["planners"]
    fig, ax = plt.subplots(2, 3, figsize=(16, 8))
    names = list(P)
    rates = [P[p]["success_rate"] for p in names]
    # Clipped at 0: at 10 / 10 the Wilson upper bound can round to just below the rate.
    err = np.clip(
        np.array(
            [[P[p]["success_rate"] - P[p]["ci95"][0], P[p]["ci95"][1] - P[p]["success_rate"]] for p in names]
        ).T,
        0.0,
        None,
    )
    ax[0, 0].bar(names, rates, yerr=err, capsize=4, color="tab:blue", label="twin")
    paper = [PAPER_TABLE_III.get(p, {}).get(rep["task"], np.nan) for p in names]
    ax[0, 0].scatter(names, paper, color="tab:red", zorder=3, label="paper (real robot)")
    ax[0, 0].set(title=f"Table III, {rep['task']}: success (Wilson 95% CI)", ylim=(0, 1))
    ax[0, 0].legend()
    ax[0, 0].tick_params(axis="x", rotation=20)
    bottom = np.zeros(len(names))
    for kind in ("success", *FAILURE_KINDS):
        v = np.array([P[p]["outcomes"][kind] for p in names], float)
        ax[0, 1].bar(names, v, bottom=bottom, label=kind)
        bottom += v
    ax[0, 1].set(title="outcomes by kind", ylabel="episodes")
    ax[0, 1].legend(fontsize=7)
    ax[0, 1].tick_params(axis="x", rotation=20)
    traced = [p for p in MODEL_PLANNERS if p in P and "trace" in P[p]]
    for col, (key, title) in enumerate(
        [
            ("cost", "total cost per replan"),
            ("tactile_cost", "tactile cost per replan"),
            ("gate_activation", "gate activation"),
        ]
    ):
        a = ax[1, col]
        for p in traced:
            pc = P[p]["trace"]["per_cycle"]
            steps = [c["step"] for c in pc]
            med = [c[key][1] for c in pc]
            a.plot(steps, med, label=p)
            a.fill_between(steps, [c[key][0] for c in pc], [c[key][2] for c in pc], alpha=0.2)
        a.set(title=f"Fig. 6: {title} (median, IQR)", xlabel="control step")
        if traced:
            a.legend(fontsize=7)
    a = ax[0, 2]
    if "contact_aware" in traced:
        tl = P["contact_aware"]["trace"]["timelines"]
        for i, (ep, t) in enumerate(list(tl.items())[:n_timelines]):
            e = P["contact_aware"]["episodes"][int(ep)]
            off = 1.5 * i
            a.step(
                range(1, len(e["contact"]) + 1), np.array(e["contact"]) + off, where="post", color="tab:gray"
            )
            a.step(t["step"], np.array(t["gate_first"]) * 0.8 + off, where="post", color="tab:orange")
            a.text(0, off + 1.15, f"ep {ep} (seed {e['seed']}): {e['outcome']}", fontsize=7)
        a.set(
            title="contact_aware: contact (grey), gate (orange)",
            xlabel="control step",
            yticks=[],
        )
    else:
        a.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _json_ready(x):
    if isinstance(x, dict):
        return {str(k): _json_ready(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_ready(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def write_report(run: Path) -> dict[str, Any]:
    run = Path(run)
    rep = build_report(run)
    offline = rep.pop("offline")
    md = markdown({**rep, "offline": offline})
    rep["offline"] = None if offline is None else offline["json"]
    (run / "report.json").write_text(json.dumps(_json_ready(rep), indent=1))
    (run / "report.md").write_text(md)
    figure(rep, run / "report.png")
    logger.info("Wrote %s, %s, %s", run / "report.md", run / "report.json", run / "report.png")
    return rep


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    p = argparse.ArgumentParser(prog="feelworld-closed-loop-report", description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="output folder of feelworld-closed-loop")
    args = p.parse_args(argv)
    try:
        write_report(args.run)
    except ReportInputError as e:
        raise SystemExit(f"feelworld-closed-loop-report: {e}") from None


if __name__ == "__main__":
    main()
