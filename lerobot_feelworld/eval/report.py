"""The Markdown side of a `feelworld-eval` report: the paper's tables, side by side."""

from __future__ import annotations

from typing import Any

from lerobot_feelworld.eval.evaluate import TRANSITION_WINDOW


def _f(x: Any, digits: int = 3, pct: bool = False) -> str:
    if x is None:
        return "-"
    if isinstance(x, dict):
        return _f(x.get("mean"), digits)
    return f"{100 * x:.1f}" if pct else f"{x:.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "| " + " | ".join("---" for _ in header) + " |",
        *("| " + " | ".join(r) + " |" for r in rows),
    ]


def _gate(ok: bool | None) -> str:
    return {True: "pass", False: "FAIL", None: "not measured"}[ok]


def _x(x: float | None) -> str:
    return "-" if x is None else ("inf" if x == float("inf") else f"{x:.2f}x")


def gate_rows(g: dict[str, Any]) -> list[list[str]]:
    """One checkpoint's gates as rows: gate, the model's figure, its baseline, the bar, the result."""
    lat, con = g["latent_vs_copy_last"], g["contact_change_f1"]
    rank, sens = g["ranking_spearman"], g["action_sensitivity"]
    h = lat["gate_horizon"]
    hs = [k for k in (str(1), str(h)) if k in lat["horizons"]]
    lat_note = (
        f"worse than copying at +{', +'.join(map(str, lat['failed_at']))}"
        if lat["failed_at"]
        else (
            f"not measured at +{', +'.join(map(str, lat['not_measured_at']))}"
            if lat["not_measured_at"]
            else ""
        )
    )
    rows = [
        [
            f"latent L1 below copy-last at +1..+{h}",
            " / ".join(f"+{k}: {_f(lat['horizons'][k]['model'])}" for k in hs) or "-",
            "copy-last " + (" / ".join(f"+{k}: {_f(lat['horizons'][k]['copy_last'])}" for k in hs) or "-"),
            "below at every horizon",
            f"{_gate(lat['pass'])} {lat_note}".strip(),
        ],
        [
            "contact change F1 above copy-last-contact's",
            f"change F1 {_f(con['change_f1'], pct=True)} %, F1 {_f(con['f1'], pct=True)} %",
            f"copy-last change F1 {_f(con['change_copy_last_f1'], pct=True)} %, F1 {_f(con['copy_last_f1'], pct=True)} %",
            "change F1 above, F1 not below",
            f"{_gate(con['pass'])} {con.get('why', '')}".strip(),
        ],
    ]
    goal = rank.get("goal") or {}
    aim = goal.get("schedule") if not goal.get("goal_ahead") else f"goal {goal['goal_ahead']} ahead"
    hw = rank.get("image_hw")
    rows.append(
        [
            "ranking Spearman (model vs true cost)",
            f"{_f(rank['spearman'])} (last CEM iteration {_f(rank.get('spearman_last_iteration'))})",
            "0 (chance)",
            f">= {rank['threshold']}"
            + (f", toward {aim}" if aim else "")
            + (f", {hw[0]}x{hw[1]} px" if hw else ""),
            f"{_gate(rank['pass'])} {rank.get('why', '')}".strip(),
        ]
    )
    err = sens.get("latent_l1") or {}
    rows.append(
        [
            f"action sensitivity (L1 over {sens.get('horizon') or '-'} steps; spread over candidates)",
            f"held {_f(err.get('hold'))}, shuffled {_f(err.get('shuffled'))}, mean action {_f(err.get('mean_action'))}"
            f" -> {_x(sens['error_ratio'])}; spread ratio {_f(sens['spread_ratio'])}",
            f"true actions {_f(err.get('true'))} (1x); twin's spread (1)",
            f">= {sens['error_threshold']}x and >= {sens['spread_threshold']}",
            f"{_gate(sens['pass'])} {sens.get('why', '')}".strip(),
        ]
    )
    return rows


GATES_NOTE = (
    "Copy-last: the last context frame's latent taken as the prediction at every horizon. Contact: the one-step "
    "F1 of predicted contact changes (c_hat_t != c_t-1) against the true ones (c_t != c_t-1), beside "
    "copy-last-contact's (c_t = c_t-1: it predicts no change, so 0 wherever contact changes); the plain F1 must "
    "not fall below copy-last's either. Ranking: `feelworld-ranking-probe`'s mean Spearman between the model's "
    "cost and the twin's true latent cost over candidates from every iteration of the policy's CEM, toward the "
    "planner's goals, the twin rendered at the training frames' size. Action sensitivity: the model's latent L1 "
    "over the rollout when fed the last command held or another window's actions, over its L1 under the true "
    "actions (the smaller of the two ratios is gated; the mean action is shown), and the spread of its "
    "predicted latents across the probe's candidates over the twin's. Every value is in report.json (`gates`)."
)


def gates_section(gated: dict[str, dict], level: str = "##") -> list[str]:
    """The quality gates of `evaluate.quality_gates`, each beside its baseline: a summary row per
    checkpoint, then each checkpoint's figures."""
    summary = [
        [
            n,
            *(
                _gate(g[k]["pass"])
                for k in (
                    "latent_vs_copy_last",
                    "contact_change_f1",
                    "ranking_spearman",
                    "action_sensitivity",
                )
            ),
            g["verdict"],
        ]
        for n, g in gated.items()
    ]
    lines = [
        f"{level} Quality gates before a closed loop",
        "",
        *_table(
            ["model", "latent vs copy-last", "contact change F1", "ranking", "action sensitivity", "verdict"],
            summary,
        ),
        "",
    ]
    for n, g in gated.items():
        lines += [
            f"{level}# {n}",
            "",
            *_table(["gate", "model", "baseline", "bar", "result"], gate_rows(g)),
            "",
        ]
    return [*lines, GATES_NOTE, ""]


def markdown(report: dict[str, Any]) -> str:
    ck = report["checkpoints"]
    ok = {n: c for n, c in ck.items() if "result" in c}
    lines = [
        "# FeelWorld evaluation",
        "",
        f"Dataset `{report['dataset']}`, episodes {report['episodes']} "
        f"({report['frames']} frames at {report['fps']} fps). Predictions start from ground-truth "
        "context windows of each checkpoint's `n_context` frames; "
        f"Tables I and II are at horizon {report['settings']['table_horizon_used']} "
        "(the paper's 10-step setting when the episodes allow it).",
        "",
        "## Checkpoints",
        "",
        *_table(
            ["name", "path", "ablation", "tactile encoder", "status"],
            [
                [
                    n,
                    f"`{c['path']}`",
                    c.get("ablation", "-"),
                    c.get("tactile_encoder") or "random-initialised",
                    "evaluated" if "result" in c else f"not evaluated: {c['error']}",
                ]
                for n, c in ck.items()
            ],
        ),
        "",
    ]
    h = report["settings"]["table_horizon_used"]
    lines += [f"## Table I: prediction quality at horizon {h}", ""]
    cols = [
        ("pixel_psnr", "PSNR"),
        ("pixel_ssim", "SSIM"),
        ("lpips", "LPIPS"),
        ("fid", "FID"),
        ("fvd", "FVD"),
        ("chamfer_mm", "Chamfer (mm)"),
        ("latent_l1", "latent L1"),
        ("latent_psnr", "latent PSNR"),
        ("latent_ssim", "latent SSIM"),
        ("tactile_latent_l1", "tactile latent L1"),
    ]
    rows = []
    for n, c in ok.items():
        t = c["result"]["table1"]
        r = c["result"]
        rows.append(
            [n]
            + [_f(t.get(k)) for k, _ in cols]
            + [_f(r.get("contact", {}).get("f1"), pct=True), _f(r.get("slip", {}).get("f1"), pct=True)]
        )
    lines += _table(["model", *(label for _, label in cols), "Contact F1 (%)", "Slip F1 (%)"], rows)
    lines += [""]

    lines += [
        "## Table II: visual prediction around contact transitions",
        "",
        f"Contact transition: frames within {report['settings']['transition_window']} frames "
        f"(|t - event| <= {report['settings']['transition_window']}; default {TRANSITION_WINDOW}) of a true "
        "contact onset or offset. Free space: no contact and not a transition; in contact: contact and not a "
        "transition. Onset error: one-step-ahead predicted contact against the labels.",
        "",
    ]
    rows = []
    for n, c in ok.items():
        t2 = c["result"].get("table2")
        if t2 is None:
            rows.append([n, "-", "-", "-", "-", "-", c["result"]["skipped"].get("phases", "")])
            continue
        for ph, label in (
            ("free_space", "free space"),
            ("transition", "contact transition"),
            ("in_contact", "in contact"),
        ):
            p = t2[ph]
            rows.append(
                [
                    n,
                    label,
                    _f(p.get("lpips")),
                    _f(p.get("latent_l1")),
                    _f(p.get("pixel_psnr")),
                    _f(p.get("contact_onset_error_frames"), 2) if ph == "transition" else "-",
                    str(p["predictions"]),
                ]
            )
    lines += _table(
        ["model", "phase", "LPIPS", "latent L1", "PSNR", "onset error (frames)", "predictions"], rows
    )
    lines += [""]

    lines += ["## Table IV: contact and slip state prediction (one step ahead, all frames)", ""]
    rows = []
    for n, c in ok.items():
        r = c["result"]
        for state in ("contact", "slip"):
            m = r.get(state)
            if m is None:
                rows.append([n, state, "-", "-", "-", "-", "-", "-", r["skipped"].get(state, "")])
                continue
            rows.append(
                [
                    n,
                    state,
                    _f(m["accuracy"], pct=True),
                    _f(m["f1"], pct=True),
                    _f(m["precision"], pct=True),
                    _f(m["recall"], pct=True),
                    _f(m["onset_error_frames"], 2),
                    _f(m.get("offset_error_frames"), 2) if "offset_error_frames" in m else "-",
                    f"{m['positives']} / {m['n']} positive",
                ]
            )
    lines += _table(
        ["model", "state", "Acc. (%)", "F1 (%)", "Prec. (%)", "Rec. (%)", "onset", "offset", "note"], rows
    )
    lines += [
        "",
        "Onset / offset error: for each true 0->1 (1->0) change, frames to the nearest predicted change of the "
        "same kind in its episode; episodes with none predicted count as missed (see report.json).",
        "",
    ]
    rows = [
        [
            n,
            _f(m.get("f1"), pct=True),
            _f(m.get("copy_last_f1"), pct=True),
            _f(m.get("change_f1"), pct=True),
            _f(m.get("change_copy_last_f1"), pct=True),
            _f(m.get("onset_f1"), pct=True),
            _f(m.get("release_f1"), pct=True),
            str(m.get("changes", "-")),
        ]
        for n, c in ok.items()
        if (m := c["result"].get("contact")) is not None and "copy_last_f1" in m
    ]
    if rows:
        lines += [
            "### Contact beside copying the last contact",
            "",
            *_table(
                [
                    "model",
                    "F1 (%)",
                    "copy-last F1 (%)",
                    "change F1 (%)",
                    "copy-last change F1 (%)",
                    "onset F1 (%)",
                    "release F1 (%)",
                    "true changes",
                ],
                rows,
            ),  # fmt: skip
            "",
            "Copy-last-contact predicts c_t = c_t-1 (the last context frame's contact). Change F1: predicted "
            "changes from c_t-1 (c_hat_t != c_t-1) against true ones (c_t != c_t-1), at the exact frame; onset: "
            "0 -> 1 only, release: 1 -> 0 only. Copying predicts no change, so its change F1 is 0.",
            "",
        ]

    rows = [
        [
            n,
            str(a["horizon"]),
            str(a["windows"]),
            *(_f(a["latent_l1"][k]) for k in ("true", "hold", "shuffled", "mean_action")),
            _x(a["ratio"]),
        ]
        for n, c in ok.items()
        if (a := c["result"].get("action_sensitivity")) is not None
    ]
    if rows:
        lines += [
            "## Action sensitivity: latent L1 under other actions",
            "",
            *_table(
                [
                    "model",
                    "steps",
                    "windows",
                    "true actions",
                    "last command held",
                    "shuffled",
                    "mean action",
                    "min(held, shuffled) / true",
                ],
                rows,
            ),  # fmt: skip
            "",
            "Open-loop rollouts from the same context windows fed the true actions, the last executed command "
            "held, the actions of another window (half the evaluated windows away) and the dataset's mean action; "
            "visual latent L1 averaged over the steps. A model that ignores its actions has the same error under "
            "all of them (1.00x).",
            "",
        ]

    gated = {n: c["gates"] for n, c in ok.items() if "gates" in c}
    if gated:
        lines += gates_section(gated)

    lines += ["## Fig. 4: metrics against the rollout horizon", ""]
    hs = report["settings"]["horizons"]
    keys = sorted(
        {k for c in ok.values() for hh in c["result"]["horizons"].values() for k in hh if k != "windows"}
    )
    for key in keys:
        rows = [[n] + [_f(c["result"]["horizons"][str(hh)].get(key)) for hh in hs] for n, c in ok.items()]
        lines += [f"**{key}**", "", *_table(["model", *(f"+{hh}" for hh in hs)], rows), ""]

    lines += ["## Fig. 5 d: gated contribution of touch to vision per camera view", ""]
    rows = []
    for n, c in ok.items():
        g = c["result"].get("gate_contribution")
        if g is None:
            rows.append([n, "-", "-", "-", "-", c["result"]["skipped"].get("gate_contribution", "")])
            continue
        for cam, v in g.items():
            rows.append(
                [n, cam, _f(v["mean"]), _f(v.get("mean_free_space")), _f(v.get("mean_in_contact")), ""]
            )
    lines += _table(["model", "camera", "mean", "free space (g=0)", "in contact (g=1)", "note"], rows)
    lines += [
        "",
        "Mean over a view's tokens of ||g_t * CrossAttn(z_o, z_tau, z_tau)||, averaged over blocks, for the "
        "frame fed at the predicted step.",
        "",
        "## Skipped metrics",
        "",
    ]
    for reason in report["skipped"]:
        lines.append(f"- {reason}")
    for n, c in ok.items():
        for what, reason in c["result"]["skipped"].items():
            lines.append(f"- {n}: {what}: {reason}")
    lines += ["", "## Figures", ""]
    lines += [f"- `{f}`" for f in report["figures"]]
    return "\n".join(lines) + "\n"
