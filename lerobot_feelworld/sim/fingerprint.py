"""A physics fingerprint of the twin: fixed scripted episodes, a few numbers each.

The twin must behave the same on every MuJoCo the dependency range admits. The fingerprint of
each case (task, perturbation, seed, control steps) is the object's final position, the peak
grip force, the outcome and the numbers of ticks with contact and with slip. The test suite
compares it with `tests/artifacts/twin_fingerprint.json`; a MuJoCo release that changes the
twin's behaviour turns that test red. Regenerate (and say why in the commit) with

    python -m lerobot_feelworld.sim.fingerprint --write tests/artifacts/twin_fingerprint.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

# (task, perturbation, seed, control steps): every physical effect of the hidden properties
# appears in one of them (a caught slip, a chip breaking, soft contact, a jam).
CASES: tuple[tuple[str, str | None, int, int], ...] = (
    ("chip", "slip_recover", 11, 60),
    ("chip", "strong", 12, 40),
    ("fruit", None, 13, 45),
    ("usb", "misaligned", 14, 50),
)
# How far a run may stray and still be the same physics (floating-point noise of another
# build, not another behaviour).
TOLERANCE = {"position_m": 5e-4, "peak_force_rel": 0.03, "ticks": 2}


def case_name(task: str, perturbation: str | None, seed: int, steps: int) -> str:
    return f"{task}/{perturbation or 'none'}/seed{seed}/steps{steps}"


def run_case(sim, perturbation: str | None, seed: int, steps: int) -> dict:
    from .expert import Expert

    sim.reset(seed)
    expert = Expert(sim, perturbation, np.random.default_rng(seed))
    counts = {"contact_ticks": 0, "slip_ticks": 0}

    def on_tick(s, cmd):
        counts["contact_ticks"] += int(s.contact())
        counts["slip_ticks"] += int(s.slip())

    for _ in range(steps):
        sim.step(expert.act(), on_tick)
    events = sim.task.events
    peak = events.get("peak_grip_n", events.get("peak_socket_n", 0.0))
    return {
        "outcome": sim.outcome(),
        "object_position_m": [round(float(x), 6) for x in sim.task.object_pos(sim.data)],
        "peak_force_n": round(float(peak), 4),
        **counts,
    }


def fingerprint(cases=CASES) -> dict[str, dict]:
    from .core import TwinSim

    out, sims = {}, {}
    try:
        for task, perturbation, seed, steps in cases:
            if task not in sims:
                sims[task] = TwinSim(task, taxels=(8, 8))
            out[case_name(task, perturbation, seed, steps)] = run_case(sims[task], perturbation, seed, steps)
    finally:
        for s in sims.values():
            s.close()
    return out


def differences(expected: dict, seen: dict) -> list[str]:
    """What in `seen` strays from `expected` beyond `TOLERANCE` (empty when the same)."""
    out = []
    for name, e in expected.items():
        s = seen.get(name)
        if s is None:
            out.append(f"{name}: not run")
            continue
        if s["outcome"] != e["outcome"]:
            out.append(f"{name}: outcome {s['outcome']} instead of {e['outcome']}")
        d = float(np.abs(np.subtract(s["object_position_m"], e["object_position_m"])).max())
        if d > TOLERANCE["position_m"]:
            out.append(f"{name}: object ends {1000 * d:.2f} mm from where it did")
        ref = max(abs(e["peak_force_n"]), 1e-6)
        if abs(s["peak_force_n"] - e["peak_force_n"]) / ref > TOLERANCE["peak_force_rel"]:
            out.append(f"{name}: peak force {s['peak_force_n']} N instead of {e['peak_force_n']} N")
        for key in ("contact_ticks", "slip_ticks"):
            if abs(s[key] - e[key]) > TOLERANCE["ticks"]:
                out.append(f"{name}: {key} {s[key]} instead of {e[key]}")
    return out


def main(argv: list[str] | None = None) -> None:
    import mujoco

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", type=Path, help="write the fingerprint (JSON) here")
    args = ap.parse_args(argv)
    fp = {"mujoco": mujoco.__version__, "cases": fingerprint()}
    text = json.dumps(fp, indent=1, sort_keys=True)
    if args.write:
        args.write.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
