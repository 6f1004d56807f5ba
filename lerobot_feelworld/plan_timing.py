"""What the last replan cost, for the robot's planner-deadline hint.

Under `lerobot-rollout` the policy and the robot are built apart and meet only in the control
loop, so the robot cannot see the planner's settings. The policy records each replan here
(`record`); the robot, when its first timed action misses the deadline, reads the last record
(`last`) to say which sample count would fit (`fitting_samples`). A diagnostic channel only:
nothing here changes what either of them does, and the deadline is never lifted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# The share of the deadline a replan may take by the estimate (the rest is left for the
# pre-processor, the robot's own step and timing noise).
FIT_MARGIN = 0.8
# Presets from the slowest to the fastest on a CPU (`benchmarks/bench_plan.py`'s sweep).
CPU_PRESET_ORDER = ("base", "small", "tiny", "realtime_cpu")


@dataclass(frozen=True)
class PlanTiming:
    seconds: float  # wall time of one replan (predict_action_chunk)
    samples: int  # cem_samples
    iterations: int  # cem_iterations
    elites: int  # cem_elites: a plan needs more samples than this
    preset: str
    device: str


_LAST: PlanTiming | None = None


def record(timing: PlanTiming) -> None:
    global _LAST
    _LAST = timing


def last() -> PlanTiming | None:
    return _LAST


def clear() -> None:
    global _LAST
    _LAST = None


def fitting_samples(timing: PlanTiming, late_s: float, deadline_s: float) -> int:
    """The cem_samples a replan would need to take `FIT_MARGIN` of the deadline, taking the
    observation-to-action time `late_s` as proportional to the samples (the CEM dominates it;
    a fixed cost makes this an upper bound). 0 when no count above cem_elites fits."""
    n = math.floor(timing.samples * FIT_MARGIN * deadline_s / late_s)
    return n if n > timing.elites else 0


def advice(late_s: float, deadline_s: float) -> str:
    """The concrete settings that would fit, from the last recorded replan ('' when none)."""
    t = last()
    if t is None:
        return ""
    n = fitting_samples(t, late_s, deadline_s)
    head = (
        f" The last replan took {t.seconds:.3f} s with --policy.preset={t.preset} "
        f"--policy.cem_samples={t.samples} --policy.cem_iterations={t.iterations} on {t.device}."
    )
    if n:
        return head + f" Estimated to fit: --policy.cem_samples={n} (same preset and iterations)."
    faster = CPU_PRESET_ORDER[CPU_PRESET_ORDER.index(t.preset) + 1 :] if t.preset in CPU_PRESET_ORDER else ()
    none = f" No sample count above cem_elites={t.elites} fits with this preset on {t.device}:"
    if t.device == "cpu" and faster:
        return (
            head
            + none
            + (f" try --policy.preset={faster[-1]} (measure it with benchmarks/bench_plan.py), or a GPU.")
        )
    if t.device == "cpu":
        return head + none + " fewer --policy.cem_iterations, or a GPU."
    return head + none + " fewer --policy.cem_iterations or a smaller --policy.preset."
