"""Scripted experts of the twin's tasks, reading the simulation state (poses, forces).

An expert acts at the control rate (6 fps): `act(sim)` returns the next 7-D action (absolute
joint targets + gripper opening in mm). It moves the tool point along straight segments at
most `SPEED` per step, solving inverse kinematics from the joint command it last sent, and
closes the gripper on the measured grip force (MuJoCo contact forces on the pads) until it
reaches the task's target. A `perturbation` makes it a failed attempt of a known kind:
`weak` / `strong` grip, `off_centre` grasp, `misaligned` insertion; or, for the lift tasks, a
caught slip (`slip_recover`): while carrying the object the grip eases close to what holds it
(from the privileged mass and friction), a jerk of the lift makes the object slide along the
pads, the grip tightens again, and the lift goes on to success.
"""

from __future__ import annotations

import numpy as np

from .core import TOOL_DOWN, TwinSim
from .model import FINGER_KP

SPEED = 0.012  # m of tool travel per control step (72 mm/s)
SLIP_RECOVER = "slip_recover"
# Perturbations that make an attempt fail, per task.
FAILURES = {
    "chip": ("weak", "strong", "off_centre"),
    "fruit": ("weak", "strong", "off_centre"),
    "usb": ("misaligned",),
}
# Every perturbation a task knows: its failures and, for the lift tasks, the caught slip.
PERTURBATIONS = {
    "chip": FAILURES["chip"] + (SLIP_RECOVER,),
    "fruit": FAILURES["fruit"] + (SLIP_RECOVER,),
    "usb": FAILURES["usb"],
}
# Caught slip (see `Expert._caught_slip`): at each of these heights above its start (m).
LOOSEN_HEIGHTS_M = (0.010, 0.040)
# The eased grip, in units of the force that holds the object at rest.
LOOSE_GRIP_FACTOR = {"chip": 1.1, "fruit": 1.3}
LOOSEN_MAX_STEPS = 6
JERK_M = {"chip": 0.035, "fruit": 0.020}  # the tool's jerk upwards in one control step (m)
GRIP_TARGET_N = {"chip": 3.0, "fruit": 4.0}
WEAK_GRIP_N = {"chip": 0.12, "fruit": 0.25}
STRONG_GRIP_N = 16.0


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


class Expert:
    def __init__(
        self,
        sim: TwinSim,
        perturbation: str | None = None,
        rng: np.random.Generator | None = None,
        grip_n: float | None = None,
    ):
        """`grip_n` replaces the task's (or the perturbation's) grip force target (N)."""
        task = sim.task.name
        if perturbation is not None and perturbation not in PERTURBATIONS[task]:
            raise ValueError(
                f"perturbation {perturbation!r} does not apply to task {task!r}; "
                f"known: {', '.join(PERTURBATIONS[task])}"
            )
        self.sim = sim
        self.perturbation = perturbation
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.phase = "approach"
        self.q_cmd = sim.command[:6].copy()
        self.opening = float(sim.command[6])
        self.pos = sim.tcp()[0]
        self.rot = TOOL_DOWN
        self.hold_steps = 0
        self.grip_n = grip_n
        self.loosened = 0  # caught slips so far
        self.slip_stage: str | None = None  # loosen, jerk, tighten (slip_recover)
        self.loose_steps = 0

    # ------------------------------------------------------------------ helpers
    def _move_towards(self, target: np.ndarray, speed: float = SPEED) -> bool:
        d = target - self.pos
        n = float(np.linalg.norm(d))
        self.pos = target.copy() if n <= speed else self.pos + d / n * speed
        self.q_cmd = self.sim.ik(self.pos, self.rot, q0=self.q_cmd)
        return n <= speed

    def _action(self) -> np.ndarray:
        return np.concatenate([self.q_cmd, [self.opening]])

    def _close_on_force(self, target_n: float) -> bool:
        """P-control of the opening on the measured grip force; True once within 15 %."""
        f = self.sim.task.grip_force(self.sim.model, self.sim.data)
        if f < 0.1:
            self.opening = max(self.opening - 4.0, 0.0)
            return False
        # The grip force is about FINGER_KP x the squeeze per finger (m) beyond the contact.
        d_mm = 2000.0 * (target_n - f) / FINGER_KP
        self.opening = float(np.clip(self.opening - 0.7 * d_mm, 0.0, 80.0))
        return abs(f - target_n) < 0.15 * target_n

    # ------------------------------------------------------------------ policy
    def act(self) -> np.ndarray:
        name = self.sim.task.name
        return self._act_usb() if name == "usb" else self._act_grasp_lift(name)

    def _act_grasp_lift(self, name: str) -> np.ndarray:
        sim, task = self.sim, self.sim.task
        if self.phase == "approach":
            obj = task.object_pos(sim.data)
            if name == "chip":
                yaw = task.object_yaw(sim.data)
                yaw = (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4  # square plate: the nearest face pair
                self.rot = _rz(yaw) @ TOOL_DOWN
                width_mm = 2000 * task.CHIP_HALF[1]
            else:
                width_mm = 2000 * task.hidden["radius_m"]
            offset = np.zeros(3)
            if self.perturbation == "off_centre":
                offset[0] = self.rng.choice([-1, 1]) * (0.013 if name == "chip" else 0.016)
            self.grasp = obj + offset
            self.opening = min(width_mm + 25.0, 80.0)
            if self._move_towards(self.grasp + np.array([0, 0, 0.07])):
                self.phase = "descend"
        elif self.phase == "descend":
            if self._move_towards(self.grasp, speed=0.008):
                self.phase = "close"
        elif self.phase == "close":
            if self._close_on_force(self._grip_target(name)):
                self.hold_steps += 1
                if self.hold_steps >= 2:
                    self.phase = "lift"
        elif self.phase in ("lift", "hold"):
            if self.perturbation == SLIP_RECOVER and self._caught_slip(name):
                return self._action()  # the grip changed; the arm holds this step
            if self.phase == "lift" and self._move_towards(self.grasp + np.array([0, 0, 0.09]), speed=0.008):
                self.phase = "hold"
        return self._action()

    def _grip_target(self, name: str) -> float:
        if self.grip_n is not None:
            return self.grip_n
        if self.perturbation == "weak":
            return WEAK_GRIP_N[name]
        if self.perturbation == "strong":
            return STRONG_GRIP_N
        return GRIP_TARGET_N[name]

    def _caught_slip(self, name: str) -> bool:
        """The `slip_recover` schedule; True when it set this step's action.

        At each height of `LOOSEN_HEIGHTS_M` the arm stops, the grip eases (proportional steps
        on the measured force) to `LOOSE_GRIP_FACTOR` times what holds the object by friction,
        then the tool jerks up by `JERK_M` in one step: the object's inertia needs more grip
        than that, so it slides down along the pads while the tool accelerates, and stops
        sliding when the tool does. Then the grip tightens back to the opening that held (at
        once if the pads feel slip while the grip eases)."""
        sim, task = self.sim, self.sim.task
        if self.slip_stage is None:
            if self.loosened >= len(LOOSEN_HEIGHTS_M):
                return False
            height = float(task.object_pos(sim.data)[2] - task.start_z)
            if height < LOOSEN_HEIGHTS_M[self.loosened]:
                return False
            self.held_opening = self.opening
            self.slip_stage, self.loose_steps = "loosen", 0
        if self.slip_stage == "loosen" and sim.slip():
            self.slip_stage = "tighten"  # it slides already while the grip eases: catch it now
        if self.slip_stage == "loosen":
            mass = float(sum(sim.model.body_mass[b] for b in task.bodies))
            holding_n = mass * 9.81 / (2.0 * task.hidden["friction"])  # per pad, by friction
            self.loose_steps += 1
            if (
                self._close_on_force(LOOSE_GRIP_FACTOR[name] * holding_n)
                or self.loose_steps >= LOOSEN_MAX_STEPS
            ):
                self.slip_stage = "jerk"
            return True
        if self.slip_stage == "jerk":
            self._move_towards(self.pos + np.array([0.0, 0.0, JERK_M[name]]), speed=JERK_M[name])
            self.slip_stage = "tighten"
            return True
        self.opening = self.held_opening  # tighten: the grip that held before
        self.slip_stage = None
        self.loosened += 1
        return True

    def _act_usb(self) -> np.ndarray:
        sim, task = self.sim, self.sim.task
        tip = task.tip(sim.data)
        goal_xy = task.socket_xy(sim.data)
        if self.perturbation == "misaligned":
            if not hasattr(self, "_mis"):
                self._mis = np.array([self.rng.choice([-1, 1]) * 0.0025, 0.0])
            goal_xy = goal_xy + self._mis
        # Where the commanded tool point must go so that the tip reaches `tip_goal`.
        tip_from_tcp = tip - sim.tcp()[0]
        if self.phase == "approach":
            tip_goal = np.array([*goal_xy, task.SOCKET_TOP + 0.02])
            if self._move_towards(tip_goal - tip_from_tcp):
                self.phase = "align"
        elif self.phase == "align":
            tip_goal = np.array([*goal_xy, task.SOCKET_TOP + 0.003])
            err = tip_goal - tip
            if self._move_towards(self.pos + err, speed=0.006) and np.linalg.norm(err[:2]) < 1.5e-4:
                self.phase = "insert"
        elif self.phase == "insert":
            err_xy = goal_xy - tip[:2]
            target = self.pos + np.array([0.5 * err_xy[0], 0.5 * err_xy[1], -0.002])
            self._move_towards(target, speed=0.003)
            if tip[2] < task.SOCKET_TOP - task.SOCKET_DEPTH + 0.0015:
                self.phase = "hold"
        return self._action()
