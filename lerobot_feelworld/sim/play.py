"""Play on the twin: the scripted expert's motion made varied, for world-model training data.

A world model that has only seen the scripted expert cannot rank a planner's off-expert
candidates (issue 22, "exploration data"; DINO-WM trains on varied, not only expert, actions).
`PlayExpert` runs the nominal `Expert` underneath and departs from it in structured ways:

- noise: smooth, correlated offsets (an Ornstein-Uhlenbeck process per axis, time constant
  `noise_tau_s`) on the tool target (m), the tool's yaw (rad) and the gripper opening (mm),
  halved near the object; each episode draws its own intensity. On usb, once the expert aligns
  the plug over the socket, only the height and the grip keep their noise: the expert's
  alignment needs the tip within 0.15 mm (its feedback cannot follow a moving offset);
- pauses: the arm holds its command for a few control steps;
- retreats (before the grasp): the tool backs off upwards and sideways, waits, and comes back
  to where the expert is; the expert then re-approaches;
- free closures (before the grasp, at whatever height the tool is): the gripper closes to a
  random opening, narrower than the object, holds, and opens again;
- regrasps (lift tasks, right after the expert's grasp): the gripper opens, the tool may back
  off a little and return, and the expert closes again on the measured force;
- loosening (usb, where the plug is held from the start): the grip eases for a few steps and
  tightens back.

Every command stays inside the twin's command limits and within one control step's bound of the
command held (`SafetyLimits.max_step_delta`), so the safety module never has to clip or bound a
play command; a non-finite command (never seen) is replaced by the held one. Given the twin's
seed and the play generator's seed, a play episode is deterministic. `events` lists what was
done, at which control step.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from .core import TwinSim
from .expert import SPEED, Expert, _rz

logger = logging.getLogger(__name__)

PLAY = "play"  # the `perturbation` of a play episode in the raw files and the dataset
CONTROL_DT_S = 1.0 / 6.0
# Events of a play episode, in the order they are considered at each control step.
EVENT_KINDS = ("pause", "retreat", "free_close", "regrasp", "loosen")
# An opening (measured) this much narrower than the object, without contact, is a closure on
# air: a held object stops the fingers at its surface, less the pads' indentation (and the
# fruit's give), which stays well under this.
FREE_CLOSE_MARGIN_MM = 8.0


def object_width_mm(task) -> float:
    """What the gripper spans when it holds the task's object (mm): the chip's side, the fruit's
    diameter (drawn per episode), the plug housing's thickness."""
    if task.name == "chip":
        return 2000.0 * task.CHIP_HALF[1]
    if task.name == "fruit":
        return 2000.0 * task.hidden["radius_m"]
    return 2000.0 * task.HOUSING_HALF[1]


def closed_in_free_space(opening_mm: np.ndarray, contact: np.ndarray, width_mm: float) -> np.ndarray:
    """Per frame: the gripper is narrower than the object by more than `FREE_CLOSE_MARGIN_MM`
    and the pads touch nothing: it closed on air. The unperturbed expert only closes on the
    object (its failed attempts can, once the object is lost)."""
    return (np.asarray(opening_mm) < width_mm - FREE_CLOSE_MARGIN_MM) & ~np.asarray(contact, bool)


@dataclass(frozen=True)
class PlayConfig:
    # Noise: standard deviations of the stationary OU processes, before the episode's intensity.
    tool_sigma_m: tuple[float, float, float] = (0.004, 0.004, 0.002)
    yaw_sigma_rad: float = 0.08  # lift tasks; usb uses a quarter of it (0.2 mm of clearance)
    opening_sigma_mm: float = 1.5  # about 0.75 N of grip force at FINGER_KP = 1000 N/m
    noise_tau_s: float = 1.0
    noise_clip_sigmas: float = 2.0  # offsets are clipped to this many standard deviations
    # Noise gain near the object: while the pads touch something, while the expert closes and
    # during a regrasp (larger offsets there push the chip off its pedestal).
    contact_noise_scale: float = 0.5
    intensity: tuple[float, float] = (0.5, 1.5)  # each episode's noise gain, drawn uniformly
    # Pauses, any phase: probability per control step, hold length in steps (inclusive).
    pause_p: float = 0.04
    pause_steps: tuple[int, int] = (1, 6)
    # Retreats, before the grasp: probability per step, at most this many per episode.
    retreat_p: float = 0.05
    retreat_max: int = 2
    retreat_up_m: tuple[float, float] = (0.03, 0.07)
    retreat_side_m: float = 0.03  # each of x, y drawn in +-this
    retreat_dwell_steps: tuple[int, int] = (0, 2)
    # Free closures, before the grasp: probability per step, at most this many per episode;
    # the opening closes to this fraction of the object's width, held for a few steps.
    free_close_p: float = 0.08
    free_close_max: int = 2
    free_close_fraction: tuple[float, float] = (0.0, 0.7)
    free_close_steps: tuple[int, int] = (2, 6)
    # Regrasps, on the first step of each lift: probability, at most this many per episode.
    regrasp_p: float = 0.4
    regrasp_max: int = 2
    regrasp_open_mm: tuple[float, float] = (10.0, 25.0)  # opened by this much
    regrasp_backoff_m: tuple[float, float] = (0.0, 0.02)  # the tool backs off upwards by this
    regrasp_dwell_steps: tuple[int, int] = (1, 3)
    # Loosening (usb): probability per step, opening eased by this much (mm) for a few steps.
    loosen_p: float = 0.03
    loosen_max: int = 2
    loosen_mm: tuple[float, float] = (1.0, 5.0)
    loosen_steps: tuple[int, int] = (1, 4)

    def __post_init__(self):
        for name in ("pause_p", "retreat_p", "free_close_p", "regrasp_p", "loosen_p", "contact_noise_scale"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"PlayConfig.{name} must be in [0, 1], got {v}")
        if self.noise_tau_s <= 0:
            raise ValueError(f"PlayConfig.noise_tau_s must be positive, got {self.noise_tau_s}")


class PlayExpert:
    """The expert with play (see the module docstring); `act()` as `Expert.act()`."""

    def __init__(self, sim: TwinSim, rng: np.random.Generator, config: PlayConfig | None = None):
        self.sim = sim
        self.rng = rng
        self.cfg = PlayConfig() if config is None else config
        self.expert = Expert(sim, None, np.random.default_rng(int(rng.integers(2**63))))
        self.task = sim.task.name
        limits = sim.safety.limits
        self._low, self._high = np.asarray(limits.low), np.asarray(limits.high)
        self._delta = None if limits.max_step_delta is None else np.asarray(limits.max_step_delta)
        # Where the play sends the tool (before noise) and the gripper, as the expert's fields.
        self.pos = self.expert.pos.copy()
        self.rot = self.expert.rot
        self.opening = self.expert.opening
        self.q = sim.command[:6].copy()
        # Noise: OU states (tool xyz, yaw, opening) in units of their standard deviation.
        c = self.cfg
        yaw = c.yaw_sigma_rad * (0.25 if self.task == "usb" else 1.0)
        self._sigma = np.array([*c.tool_sigma_m, yaw, c.opening_sigma_mm]) * rng.uniform(*c.intensity)
        self._ou = np.zeros(5)
        self._decay = float(np.exp(-CONTROL_DT_S / c.noise_tau_s))
        self._event: Iterator[None] | None = None
        self._event_kind: str | None = None
        self._counts = dict.fromkeys(EVENT_KINDS, 0)
        self._lift_seen = False
        self.step_index = 0
        self.events: list[dict] = []  # {"step": control step, "kind": one of EVENT_KINDS}

    # ------------------------------------------------------------------ policy
    def act(self) -> np.ndarray:
        self._advance_noise()
        if self._event is None:
            self._event = self._start_event()
        if self._event is not None:
            try:
                next(self._event)
            except StopIteration:
                self._event = self._event_kind = None
        if self._event is None:
            self.expert.act()
            self.pos, self.rot, self.opening = self.expert.pos.copy(), self.expert.rot, self.expert.opening
        self.step_index += 1
        return self._command()

    def _command(self) -> np.ndarray:
        """The play's target plus noise, inside the limits and one step's bound of the held command."""
        held = np.asarray(self.sim.command, dtype=np.float64)
        noise = self._noise_gain() * self._sigma * self._ou
        q = self.sim.ik(self.pos + noise[:3], _rz(noise[3]) @ self.rot, q0=self.q)
        a = np.clip(np.concatenate([q, [self.opening + noise[4]]]), self._low, self._high)
        if self._delta is not None:
            a = held + np.clip(a - held, -self._delta, self._delta)
        if not np.all(np.isfinite(a)):
            logger.warning("play: non-finite command %s at step %d; holding", a.tolist(), self.step_index)
            a = held.copy()
        self.q = a[:6].copy()
        return a

    def _noise_gain(self) -> np.ndarray:
        """Per noise channel (tool x y z, yaw, opening): see the module docstring."""
        gain = np.ones(5)
        phase = self.expert.phase
        if self.task == "usb" and phase in ("align", "insert", "hold"):
            gain[[0, 1, 3]] = 0.0
        if self.sim.contact() or phase == "close" or self._event_kind == "regrasp":
            gain *= self.cfg.contact_noise_scale
        return gain

    def _advance_noise(self) -> None:
        d = self._decay
        self._ou = d * self._ou + np.sqrt(1.0 - d * d) * self.rng.standard_normal(5)
        k = self.cfg.noise_clip_sigmas
        self._ou = np.clip(self._ou, -k, k)

    # ------------------------------------------------------------------ events
    def _start_event(self) -> Iterator[None] | None:
        """Maybe begin an event at this step (draws from the generator in a fixed order)."""
        c, phase = self.cfg, self.expert.phase
        if self.rng.random() < c.pause_p:
            return self._begin("pause", self._pause())
        if self.task == "usb":
            if phase in ("approach", "align") and self._draw("retreat", c.retreat_p, c.retreat_max):
                return self._begin("retreat", self._retreat(0.5))
            if self._draw("loosen", c.loosen_p, c.loosen_max):
                return self._begin("loosen", self._loosen())
            return None
        if phase in ("approach", "descend"):
            if self._draw("free_close", c.free_close_p, c.free_close_max):
                return self._begin("free_close", self._free_close())
            if self._draw("retreat", c.retreat_p, c.retreat_max):
                return self._begin("retreat", self._retreat(1.0))
        if phase == "lift" and not self._lift_seen:
            self._lift_seen = True  # the first step of this lift: the grasp has just closed
            if self._draw("regrasp", c.regrasp_p, c.regrasp_max):
                return self._begin("regrasp", self._regrasp())
        return None

    def _draw(self, kind: str, p: float, most: int) -> bool:
        return self._counts[kind] < most and self.rng.random() < p

    def _begin(self, kind: str, event: Iterator[None]) -> Iterator[None]:
        self._counts[kind] += 1
        self._event_kind = kind
        self.events.append({"step": self.step_index, "kind": kind})
        return event

    def _toward(self, target: np.ndarray, speed: float = SPEED) -> bool:
        d = target - self.pos
        n = float(np.linalg.norm(d))
        self.pos = target.copy() if n <= speed else self.pos + d / n * speed
        return n <= speed

    def _steps(self, bounds: tuple[int, int]) -> int:
        return int(self.rng.integers(bounds[0], bounds[1] + 1))

    def _pause(self) -> Iterator[None]:
        for _ in range(self._steps(self.cfg.pause_steps)):
            yield

    def _retreat(self, scale: float) -> Iterator[None]:
        c = self.cfg
        side = self.rng.uniform(-c.retreat_side_m, c.retreat_side_m, 2)
        away = self.pos + scale * np.array([*side, self.rng.uniform(*c.retreat_up_m)])
        dwell = self._steps(c.retreat_dwell_steps)
        while not self._toward(away):
            yield
        for _ in range(dwell):
            yield
        while not self._toward(self.expert.pos):  # back where the expert left off
            yield

    def _free_close(self) -> Iterator[None]:
        c = self.cfg
        target = self.rng.uniform(*c.free_close_fraction) * object_width_mm(self.sim.task)
        hold = self._steps(c.free_close_steps)
        while self.opening > target:  # closes at the per-step bound (the arm holds)
            self.opening = max(self.opening - self._gripper_rate(), target)
            yield
        for _ in range(hold):
            yield
        while self.opening < self.expert.opening:  # opens again to the expert's opening
            self.opening = min(self.opening + self._gripper_rate(), self.expert.opening)
            yield

    def _regrasp(self) -> Iterator[None]:
        c, e = self.cfg, self.expert
        opened = min(self.opening + self.rng.uniform(*c.regrasp_open_mm), self._high[6])
        up = self.rng.uniform(*c.regrasp_backoff_m)
        dwell = self._steps(c.regrasp_dwell_steps)
        while self.opening < opened:
            self.opening = min(self.opening + self._gripper_rate(), opened)
            yield
        above = e.pos + np.array([0.0, 0.0, up])
        while not self._toward(above):
            yield
        for _ in range(dwell):
            yield
        while not self._toward(e.pos):
            yield
        # The expert closes again from here on the measured force, then lifts.
        e.phase, e.hold_steps, e.opening = "close", 0, self.opening
        self._lift_seen = False

    def _loosen(self) -> Iterator[None]:
        c = self.cfg
        base = self.opening
        self.opening = base + self.rng.uniform(*c.loosen_mm)
        for _ in range(self._steps(c.loosen_steps)):
            yield
        self.opening = base

    def _gripper_rate(self) -> float:
        return float(self._delta[6]) if self._delta is not None else 16.0
