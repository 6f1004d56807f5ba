"""The twin's full physics state: a snapshot to restore (planning through the twin), and the
env's privileged channel that carries it to a weightless policy (`twin_oracle`).

`TwinSnapshot` holds everything a control step of the twin reads or changes. The channel packs a
snapshot with the episode's seed and task into float32 values that LeRobot's observation path
(`preprocess_observation`, which casts every extra key to float32) passes unchanged: each float64
travels as four 16-bit words, each exact in float32, so the restored state is bit for bit the
env's.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

SIG = mujoco.mjtState.mjSTATE_INTEGRATION
CHANNEL_VERSION = 1
_HEADER = 8  # version, seed, task index, state size, eq_data size, geom_rgba size, events, ticks


@dataclass
class TwinSnapshot:
    """Everything a control step of the twin reads or changes: the integration state (qpos, qvel,
    controls, warm start, active welds), the model fields tasks change at run time (weld poses,
    colours), the task's latched events, the held command and the tick count."""

    state: np.ndarray
    eq_data: np.ndarray
    geom_rgba: np.ndarray
    events: dict
    command: np.ndarray
    time_ticks: int

    @classmethod
    def take(cls, sim) -> TwinSnapshot:
        state = np.empty(mujoco.mj_stateSize(sim.model, SIG))
        mujoco.mj_getState(sim.model, sim.data, state, SIG)
        return cls(
            state=state,
            eq_data=sim.model.eq_data.copy(),
            geom_rgba=sim.model.geom_rgba.copy(),
            events=copy.deepcopy(sim.task.events),
            command=sim.command.copy(),
            time_ticks=sim.time_ticks,
        )

    def restore(self, sim) -> None:
        mujoco.mj_setState(sim.model, sim.data, self.state, SIG)
        sim.model.eq_data[:] = self.eq_data
        sim.model.geom_rgba[:] = self.geom_rgba
        sim.task.events = copy.deepcopy(self.events)
        sim.command = self.command.copy()
        sim.time_ticks = self.time_ticks
        sim._readings = None
        mujoco.mj_forward(sim.model, sim.data)


def _task_index(sim) -> int:
    from .tasks import TASKS

    names = sorted(TASKS)
    return next(i for i, n in enumerate(names) if type(sim.task) is TASKS[n])


def channel_size(sim) -> int:
    """float32 values of the channel of this twin (fixed per task and model)."""
    n = _HEADER + mujoco.mj_stateSize(sim.model, SIG) + sim.model.eq_data.size
    n += sim.model.geom_rgba.size + len(sim.task.events) + 7
    return 4 * n


def encode_channel(sim, seed: int) -> np.ndarray:
    """The twin's snapshot, `seed` and task as float32 words (`channel_size(sim)`,)."""
    snap = TwinSnapshot.take(sim)
    events = [float(snap.events[k]) for k in sorted(snap.events)]
    head = [CHANNEL_VERSION, seed, _task_index(sim), snap.state.size, snap.eq_data.size,
            snap.geom_rgba.size, len(events), snap.time_ticks]  # fmt: skip
    values = np.concatenate(
        [head, snap.state, snap.eq_data.ravel(), snap.geom_rgba.ravel(), events, snap.command]
    ).astype(np.float64)
    return values.view(np.uint16).astype(np.float32)


def decode_channel(words, sim) -> tuple[int, TwinSnapshot]:
    """(seed, snapshot) from a channel of the same task's twin `sim` (whose events give the keys).
    A channel of another task or model, or damaged words, raise ValueError naming what differs.
    Reset `sim` on the seed before restoring the snapshot: the hidden properties the task draws
    at reset (masses, friction, break forces) are model fields, not part of the snapshot."""
    w = np.asarray(words, dtype=np.float64).reshape(-1)
    if w.size % 4 or not np.all((w >= 0) & (w <= 65535) & (w == np.round(w))):
        raise ValueError(
            "twin_state channel: expected 16-bit words (whole numbers in [0, 65535]), got other values"
        )
    v = w.astype(np.uint16).view(np.float64)
    version, seed, task, n_state, n_eq, n_rgba, n_events, ticks = (int(x) for x in v[:_HEADER])
    want = (CHANNEL_VERSION, _task_index(sim), mujoco.mj_stateSize(sim.model, SIG), sim.model.eq_data.size,
            sim.model.geom_rgba.size, len(sim.task.events))  # fmt: skip
    got = (version, task, n_state, n_eq, n_rgba, n_events)
    if got != want:
        names = ("version", "task index", "state size", "eq_data size", "geom_rgba size", "events")
        diff = ", ".join(
            f"{n} {g} (this twin: {t})" for n, g, t in zip(names, got, want, strict=True) if g != t
        )
        raise ValueError(f"twin_state channel is of another twin: {diff}")
    i = _HEADER
    state = v[i : i + n_state].copy()
    i += n_state
    eq = v[i : i + n_eq].reshape(sim.model.eq_data.shape).copy()
    i += n_eq
    rgba = v[i : i + n_rgba].reshape(sim.model.geom_rgba.shape).astype(sim.model.geom_rgba.dtype)
    i += n_rgba
    keys = sorted(sim.task.events)
    kinds = {k: type(sim.task.events[k]) for k in keys}
    events = {k: kinds[k](x) for k, x in zip(keys, v[i : i + n_events], strict=True)}
    i += n_events
    command = v[i : i + 7].copy()
    return seed, TwinSnapshot(state, eq, rgba, events, command, ticks)
