"""The twin's three tasks, after the paper's: chip, fruit, usb.

Each task gives its objects (MJCF), draws its hidden properties and initial poses from the
episode's generator, watches the contact forces every physics step (so that a force peak
between two recorded frames still breaks the chip), and reads success and failure from the
simulation state. Hidden properties are what the cameras cannot see: the chip's breaking
force, the fruit's stiffness and bruising force, friction, and where the plug sits in the grasp.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

SUCCESS = "success"
BROKEN = "broken"
BRUISED = "bruised"
DROPPED = "dropped"
JAMMED = "jammed"
MISSED = "missed"  # neither success nor a failure (yet): not lifted / not inserted
OUTCOMES = (SUCCESS, BROKEN, BRUISED, DROPPED, JAMMED, MISSED)

LIFT_HEIGHT = 0.03  # m above the start that counts as lifted


def contact_force_between(model: mujoco.MjModel, data: mujoco.MjData, geoms_a, geoms_b) -> np.ndarray:
    """Total contact force (world, N) that geoms `geoms_b` exert on geoms `geoms_a`."""
    f6 = np.zeros(6)
    total = np.zeros(3)
    for i in range(data.ncon):
        c = data.contact[i]
        if c.geom1 in geoms_a and c.geom2 in geoms_b:
            sign = -1.0  # the force in the contact frame acts on geom2
        elif c.geom2 in geoms_a and c.geom1 in geoms_b:
            sign = 1.0
        else:
            continue
        mujoco.mj_contactForce(model, data, i, f6)
        total += sign * (c.frame.reshape(3, 3).T @ f6[:3])
    return total


def pad_normal_forces(model, data, pads, obj_geoms) -> list[float]:
    """Normal force (N) of the object on each pad: the squeeze."""
    out = []
    for pad in pads:
        f = contact_force_between(model, data, {pad}, obj_geoms)
        out.append(float(np.linalg.norm(f)))
    return out


@dataclass
class Task:
    """Base class; a task keeps its episode's hidden properties and latched events."""

    name: str = ""
    description: str = ""
    hidden: dict = field(default_factory=dict)
    events: dict = field(default_factory=dict)

    def objects_xml(self) -> str:
        raise NotImplementedError

    def bind(self, model: mujoco.MjModel) -> None:
        self.pads = {model.geom("left_pad").id, model.geom("right_pad").id}
        self.pad_ids = [model.geom("left_pad").id, model.geom("right_pad").id]

    def reset(self, model, data, rng: np.random.Generator, sim) -> None:
        raise NotImplementedError

    def monitor(self, model, data) -> None:
        """Called every few physics steps: latch failures caused by force peaks."""

    def outcome(self, model, data) -> str:
        raise NotImplementedError

    def held(self, model, data) -> bool:
        """Both pads press on the object."""
        return min(pad_normal_forces(model, data, self.pad_ids, self.obj_geoms)) > 0.2

    def grip_force(self, model, data) -> float:
        return float(np.mean(pad_normal_forces(model, data, self.pad_ids, self.obj_geoms)))


class LiftTask(Task):
    """A grasp-and-lift task (chip, fruit): the object, `self.geom` of `self.body`, is damaged
    (`DAMAGE`, shown by `DAMAGED_RGBA`) once the grip force exceeds its hidden
    `hidden[DAMAGE_FORCE]`; success is lifted by `LIFT_HEIGHT` and held."""

    DAMAGE: str  # the outcome a too-firm grip causes
    DAMAGE_FORCE: str  # its key in `hidden` (N)
    DAMAGED_RGBA: tuple[float, float, float, float]

    def monitor(self, model, data):
        f = self.grip_force(model, data)
        self.events["peak_grip_n"] = max(self.events["peak_grip_n"], f)
        if not self.events[self.DAMAGE] and f > self.hidden[self.DAMAGE_FORCE]:
            self.events[self.DAMAGE] = True
            model.geom_rgba[self.geom] = self.DAMAGED_RGBA  # damage shows
        if data.xpos[self.body][2] > self.start_z + LIFT_HEIGHT:
            self.events["lifted"] = True
        self.events["grasped"] |= f > 0.2

    def object_pos(self, data) -> np.ndarray:
        return data.xpos[self.body].copy()

    def knocked_off(self, data) -> bool:
        """Lost before the grasp (a task with a support says when)."""
        return False

    def outcome(self, model, data):
        if self.events[self.DAMAGE]:
            return self.DAMAGE
        if data.xpos[self.body][2] > self.start_z + LIFT_HEIGHT and self.held(model, data):
            return SUCCESS
        if self.knocked_off(data):
            return DROPPED
        if self.events["grasped"] and not self.held(model, data):
            return DROPPED  # slipped out of the grasp
        return MISSED


class ChipTask(LiftTask):
    """Grasp and lift a thin fragile plate from a pedestal; it breaks above its breaking force."""

    def __init__(self):
        super().__init__("chip", "Grasp the fragile chip gently and lift it without breaking it")

    DAMAGE = BROKEN
    DAMAGE_FORCE = "break_force_n"
    DAMAGED_RGBA = (0.5, 0.25, 0.1, 1)  # a broken chip shows it
    CHIP_HALF = (0.020, 0.020, 0.002)  # m
    PEDESTAL_HALF = (0.006, 0.006, 0.015)

    def objects_xml(self) -> str:
        cx, cy, cz = self.CHIP_HALF
        px, py, pz = self.PEDESTAL_HALF
        return f"""
    <body name="pedestal" pos="0.35 0 0">
      <geom name="pedestal" type="box" size="{px} {py} {pz}" pos="0 0 {pz}" rgba="0.3 0.3 0.35 1"/>
    </body>
    <body name="chip" pos="0.35 0 {2 * pz + cz}">
      <freejoint name="chip"/>
      <geom name="chip" type="box" size="{cx} {cy} {cz}" mass="0.03" rgba="0.95 0.85 0.4 1" condim="4"/>
    </body>"""

    def bind(self, model):
        super().bind(model)
        self.obj_geoms = {model.geom("chip").id}
        self.geom = self.chip_geom = model.geom("chip").id
        self.body = self.chip_body = model.body("chip").id
        self.pedestal_body = model.body("pedestal").id
        self.qadr = model.jnt_qposadr[model.joint("chip").id]

    def reset(self, model, data, rng, sim):
        x, y = 0.35 + rng.uniform(-0.03, 0.03), rng.uniform(-0.04, 0.04)
        yaw = rng.uniform(-0.3, 0.3)
        self.hidden = {
            "break_force_n": float(rng.uniform(6.0, 10.0)),
            "friction": float(rng.uniform(0.5, 1.0)),
        }
        model.body_pos[self.pedestal_body][:2] = (x, y)
        model.geom_friction[self.chip_geom][0] = self.hidden["friction"]
        model.geom_rgba[self.chip_geom] = (0.95, 0.85, 0.4, 1)
        z = 2 * self.PEDESTAL_HALF[2] + self.CHIP_HALF[2]
        data.qpos[self.qadr : self.qadr + 7] = (x, y, z, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2))
        self.start_z = z
        self.events = {BROKEN: False, "lifted": False, "grasped": False, "peak_grip_n": 0.0}

    def knocked_off(self, data) -> bool:
        return bool(data.xpos[self.chip_body][2] < self.start_z - 0.01)  # off the pedestal


class FruitTask(LiftTask):
    """Grasp and lift a compliant round fruit without bruising it (MuJoCo soft contact)."""

    def __init__(self):
        super().__init__("fruit", "Pick up the soft fruit and lift it without bruising it")

    DAMAGE = BRUISED
    DAMAGE_FORCE = "bruise_force_n"
    DAMAGED_RGBA = (0.4, 0.2, 0.1, 1)

    def objects_xml(self) -> str:
        return """
    <body name="fruit" pos="0.35 0 0.028">
      <freejoint name="fruit"/>
      <geom name="fruit" type="sphere" size="0.028" mass="0.1" rgba="0.85 0.2 0.15 1" condim="6"
            friction="0.8 0.02 0.002" solmix="100" solimp="0.8 0.95 0.008" solref="0.02 1"/>
    </body>"""

    def bind(self, model):
        super().bind(model)
        self.obj_geoms = {model.geom("fruit").id}
        self.geom = model.geom("fruit").id
        self.body = model.body("fruit").id
        self.qadr = model.jnt_qposadr[model.joint("fruit").id]

    def reset(self, model, data, rng, sim):
        r = float(rng.uniform(0.024, 0.030))
        self.hidden = {
            "radius_m": r,
            # Contact time constant of MuJoCo's soft contact: larger is softer.
            "stiffness_timeconst_s": float(rng.uniform(0.01, 0.03)),
            "bruise_force_n": float(rng.uniform(6.0, 10.0)),
            "friction": float(rng.uniform(0.6, 1.0)),
        }
        model.geom_size[self.geom][0] = r
        model.geom_rbound[self.geom] = r
        model.geom_solref[self.geom] = (self.hidden["stiffness_timeconst_s"], 1.0)
        model.geom_friction[self.geom][0] = self.hidden["friction"]
        model.geom_rgba[self.geom] = (0.85, 0.2, 0.15, 1)
        x, y = 0.35 + rng.uniform(-0.03, 0.03), rng.uniform(-0.04, 0.04)
        data.qpos[self.qadr : self.qadr + 7] = (x, y, r, 1, 0, 0, 0)
        self.start_z = r
        self.events = {BRUISED: False, "lifted": False, "grasped": False, "peak_grip_n": 0.0}


class UsbTask(Task):
    """Insert the plug held in the gripper into the socket (0.2 mm clearance per side)."""

    def __init__(self):
        super().__init__("usb", "Insert the USB plug into the socket")

    PLUG_HALF = (0.006, 0.00225, 0.007)  # the metal part that enters the socket
    HOUSING_HALF = (0.008, 0.004, 0.012)  # the part held by the gripper
    CLEARANCE = 0.0002  # m per side
    SOCKET_DEPTH = 0.012
    SOCKET_TOP = 0.040  # m above the table
    INSERTED_DEPTH = 0.008  # plug tip this far below the socket top counts as inserted

    def objects_xml(self) -> str:
        px, py, pz = self.PLUG_HALF
        hx, hy, hz = self.HOUSING_HALF
        cx, cy = px + self.CLEARANCE, py + self.CLEARANCE
        wall = 0.006
        top, depth = self.SOCKET_TOP, self.SOCKET_DEPTH
        zc = top - depth / 2
        walls = [
            ("sock_xp", cx + wall / 2, 0, wall / 2, cy + wall),
            ("sock_xn", -(cx + wall / 2), 0, wall / 2, cy + wall),
            ("sock_yp", 0, cy + wall / 2, cx, wall / 2),
            ("sock_yn", 0, -(cy + wall / 2), cx, wall / 2),
        ]
        geoms = "\n".join(
            f'<geom name="{n}" type="box" size="{sx} {sy} {depth / 2}" pos="{x} {y} {zc}" rgba="0.25 0.25 0.3 1"/>'
            for n, x, y, sx, sy in walls
        )
        return f"""
    <body name="socket" pos="0.38 0.05 0">
      <geom name="sock_base" type="box" size="0.02 0.02 {(top - depth) / 2}" pos="0 0 {(top - depth) / 2}" rgba="0.3 0.3 0.35 1"/>
      {geoms}
    </body>
    <body name="plug" pos="0.3 -0.1 0.2">
      <freejoint name="plug"/>
      <geom name="plug_tip" type="box" size="{px} {py} {pz}" pos="0 0 {-pz}" mass="0.004" rgba="0.75 0.75 0.8 1"/>
      <geom name="plug_housing" type="box" size="{hx} {hy} {hz}" pos="0 0 {hz}" mass="0.008" rgba="0.1 0.1 0.1 1" condim="4"/>
      <site name="plug_tip" pos="0 0 {-2 * pz}" size="0.001"/>
    </body>"""

    def bind(self, model):
        super().bind(model)
        self.obj_geoms = {model.geom("plug_housing").id}
        self.plug_geoms = {model.geom("plug_tip").id, model.geom("plug_housing").id}
        self.socket_geoms = {
            model.geom(n).id for n in ("sock_xp", "sock_xn", "sock_yp", "sock_yn", "sock_base")
        }
        self.housing_geom = model.geom("plug_housing").id
        self.plug_body = model.body("plug").id
        self.socket_body = model.body("socket").id
        self.tip_site = model.site("plug_tip").id
        self.qadr = model.jnt_qposadr[model.joint("plug").id]

    def reset(self, model, data, rng, sim):
        self.hidden = {
            # Where the plug sits in the grasp, relative to the tool point (m): the cameras do
            # not see it well, the pads do.
            "grasp_offset_x_m": float(rng.uniform(-0.002, 0.002)),
            "grasp_offset_z_m": float(rng.uniform(-0.002, 0.002)),
            "jam_force_n": float(rng.uniform(3.0, 5.0)),
            "friction": float(rng.uniform(0.3, 0.6)),
        }
        sx, sy = 0.38 + rng.uniform(-0.03, 0.03), 0.05 + rng.uniform(-0.03, 0.03)
        model.body_pos[self.socket_body][:2] = (sx, sy)
        for g in self.socket_geoms:
            model.geom_friction[g][0] = self.hidden["friction"]
        # Start: the gripper holds the plug above and beside the socket.
        start = np.array([0.30 + rng.uniform(-0.02, 0.02), -0.06 + rng.uniform(-0.02, 0.02), 0.16])
        hz = self.HOUSING_HALF[2]
        sim.place_gripper(start, opening_mm=2000 * self.HOUSING_HALF[1], grip_force_n=4.0)
        plug = start + np.array([self.hidden["grasp_offset_x_m"], 0.0, self.hidden["grasp_offset_z_m"] - hz])
        data.qpos[self.qadr : self.qadr + 7] = (*plug, 1, 0, 0, 0)
        self.events = {JAMMED: False, "peak_socket_n": 0.0, "peak_lateral_n": 0.0}

    def socket_force(self, model, data) -> np.ndarray:
        return contact_force_between(model, data, self.plug_geoms, self.socket_geoms)

    def monitor(self, model, data):
        f = self.socket_force(model, data)
        lateral = float(np.hypot(f[0], f[1]))
        total = float(np.linalg.norm(f))
        if self.inserted(data):
            return  # pressing on the socket floor is not a jam
        self.events["peak_socket_n"] = max(self.events["peak_socket_n"], total)
        self.events["peak_lateral_n"] = max(self.events["peak_lateral_n"], lateral)
        if not self.events[JAMMED] and total > self.hidden["jam_force_n"]:
            self.events[JAMMED] = True

    def socket_xy(self, data) -> np.ndarray:
        return data.xpos[self.socket_body][:2].copy()

    def tip(self, data) -> np.ndarray:
        return data.site_xpos[self.tip_site].copy()

    def object_pos(self, data):
        return self.tip(data)

    def inserted(self, data) -> bool:
        tip = self.tip(data)
        off = np.abs(tip[:2] - self.socket_xy(data))
        inside = off[0] < self.PLUG_HALF[0] + 0.001 and off[1] < self.PLUG_HALF[1] + 0.001
        return bool(inside and tip[2] < self.SOCKET_TOP - self.INSERTED_DEPTH)

    def outcome(self, model, data):
        if self.inserted(data):
            return SUCCESS
        if self.events[JAMMED]:
            return JAMMED
        if data.xpos[self.plug_body][2] < 0.02:
            return DROPPED
        return MISSED


TASKS: dict[str, type[Task]] = {"chip": ChipTask, "fruit": FruitTask, "usb": UsbTask}


def make_task(name: str) -> Task:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(sorted(TASKS))}")
    return TASKS[name]()
