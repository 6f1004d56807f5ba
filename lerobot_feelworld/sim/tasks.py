"""The twin's three tasks, after the paper's: chip, fruit, usb.

Each task gives its objects (MJCF), draws its hidden properties and initial poses from the
episode's generator, watches the contact forces every few physics steps (so that a force peak
between two recorded frames still breaks the chip), and reads success and failure from the
simulation state. Hidden properties are what the cameras cannot see, and each acts on the
physics (not only on the label):

- friction: the objects' geoms have a higher contact `priority` than the pads (and the USB
  socket than the plug), so MuJoCo uses the object's sampled friction in the grasp instead of
  the larger of the two (a pad of friction 1 would otherwise make every object's friction moot);
- the chip's breaking force: the chip is four welded quarter plates; above the breaking force
  the welds release and the quarters, which do not collide with each other, fall out of the
  squeeze (the pads lose contact, the cameras see the pieces);
- the USB socket's jam force: above it, the plug is stuck where it is (a weld to the socket is
  switched on), so the gripper pushing on feels the socket's resistance through the pads;
- where the plug sits in the grasp: the housing is smaller than the pads, so the offset moves
  the contact patch on the pads;
- the fruit's stiffness (MuJoCo's soft contact time constant) and bruising force.

`reset(..., overrides=...)` replaces drawn hidden values (tests: same actions, two values).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from .tactile import CONTACT_FORCE_N

SUCCESS = "success"
BROKEN = "broken"
BRUISED = "bruised"
DROPPED = "dropped"
JAMMED = "jammed"
MISSED = "missed"  # neither success nor a failure (yet): not lifted / not inserted
OUTCOMES = (SUCCESS, BROKEN, BRUISED, DROPPED, JAMMED, MISSED)

LIFT_HEIGHT = 0.03  # m above the start that counts as lifted
# Object geoms win the contact parameters against the pads (priority 0); the socket wins
# against the plug.
OBJECT_PRIORITY = 1
SOCKET_PRIORITY = 2
# Contact softness of the pads against an object (the mix of the pad's and a rigid geom's that
# MuJoCo used before the objects took priority: the same indentation depths on the pads).
PAD_CONTACT_SOLREF = "0.007 1"
PAD_CONTACT_SOLIMP = "0.775 0.97 0.002"


def _geom_mask(ngeom: int, geoms) -> np.ndarray:
    key = (ngeom, frozenset(int(g) for g in geoms))
    mask = _MASKS.get(key)
    if mask is None:
        mask = np.zeros(ngeom, bool)
        mask[list(key[1])] = True
        mask.flags.writeable = False
        _MASKS[key] = mask
    return mask


_MASKS: dict[tuple[int, frozenset], np.ndarray] = {}  # geom-set masks (the monitor asks 150 times a second)


def contact_force_between(model: mujoco.MjModel, data: mujoco.MjData, geoms_a, geoms_b) -> np.ndarray:
    """Total contact force (world, N) that geoms `geoms_b` exert on geoms `geoms_a`."""
    total = np.zeros(3)
    n = data.ncon
    if n == 0:
        return total
    # Select the contacts between the two sets without a Python loop over all of them.
    contact = data.contact
    g1, g2 = contact.geom1[:n], contact.geom2[:n]
    in_a, in_b = _geom_mask(model.ngeom, geoms_a), _geom_mask(model.ngeom, geoms_b)
    on_b = in_a[g1] & in_b[g2]  # the force in the contact frame acts on geom2
    on_a = in_a[g2] & in_b[g1]
    picked = np.flatnonzero(on_b | on_a)
    if picked.size == 0:
        return total
    frames = contact.frame[picked].reshape(-1, 3, 3)
    local = np.zeros((picked.size, 6))
    for j, i in enumerate(picked.tolist()):
        mujoco.mj_contactForce(model, data, i, local[j])
    signs = np.where(on_b[picked], -1.0, 1.0)
    # frame rows are the contact axes in world coordinates: world force = frame^T f
    return np.einsum("kji,kj,k->i", frames, local[:, :3], signs)


def pad_normal_forces(model, data, pads, obj_geoms) -> list[float]:
    """Normal force (N) of the object on each pad: the squeeze."""
    return [float(np.linalg.norm(contact_force_between(model, data, (pad,), obj_geoms))) for pad in pads]


def relative_pose(data: mujoco.MjData, body1: int, body2: int) -> tuple[np.ndarray, np.ndarray]:
    """Position and quaternion of `body2` in `body1`'s frame (MuJoCo's weld `relpose`)."""
    r1 = data.xmat[body1].reshape(3, 3)
    pos = r1.T @ (data.xpos[body2] - data.xpos[body1])
    q1_inv = np.zeros(4)
    mujoco.mju_negQuat(q1_inv, data.xquat[body1])
    quat = np.zeros(4)
    mujoco.mju_mulQuat(quat, q1_inv, data.xquat[body2])
    return pos, quat


@dataclass
class Task:
    """Base class; a task keeps its episode's hidden properties and latched events."""

    name: str = ""
    description: str = ""
    hidden: dict = field(default_factory=dict)
    events: dict = field(default_factory=dict)

    def objects_xml(self) -> str:
        raise NotImplementedError

    def equality_xml(self) -> str:
        """The task's equality constraints (MJCF `<equality>` children), if any."""
        return ""

    def bind(self, model: mujoco.MjModel) -> None:
        self.pads = {model.geom("left_pad").id, model.geom("right_pad").id}
        self.pad_ids = [model.geom("left_pad").id, model.geom("right_pad").id]

    def reset(self, model, data, rng: np.random.Generator, sim, overrides: dict | None = None) -> None:
        raise NotImplementedError

    @staticmethod
    def _with_overrides(drawn: dict, overrides: dict | None) -> dict:
        """The drawn hidden properties with `overrides` in place (unknown names refused)."""
        overrides = overrides or {}
        unknown = sorted(set(overrides) - set(drawn))
        if unknown:
            raise ValueError(f"unknown hidden properties {unknown}; this task has {sorted(drawn)}")
        return {**drawn, **{k: float(v) for k, v in overrides.items()}}

    def monitor(self, model, data) -> None:
        """Called every few physics steps: latch failures caused by force peaks."""

    def outcome(self, model, data) -> str:
        raise NotImplementedError

    def touched_by_both(self, model, data) -> bool:
        """Both pads touch the object above the tactile noise floor."""
        return min(pad_normal_forces(model, data, self.pad_ids, self.obj_geoms)) > CONTACT_FORCE_N

    def grip_force(self, model, data) -> float:
        return float(np.mean(pad_normal_forces(model, data, self.pad_ids, self.obj_geoms)))


class LiftTask(Task):
    """A grasp-and-lift task (chip, fruit): the object (bodies `self.bodies`, geoms
    `self.geoms`) is damaged (`DAMAGE`, shown by `DAMAGED_RGBA`) once the grip force exceeds
    its hidden `hidden[DAMAGE_FORCE]`; success is every body lifted by `LIFT_HEIGHT` and held
    (both pads touching it: nothing else carries it up there).

    Grasped is latched when both pads touch the object at once; dropped means grasped and then
    neither pad touches it (one pad letting go for a moment is not a drop), or knocked off."""

    DAMAGE: str  # the outcome a too-firm grip causes
    DAMAGE_FORCE: str  # its key in `hidden` (N)
    DAMAGED_RGBA: tuple[float, float, float, float]

    def on_damage(self, model, data) -> None:
        """What the damage does to the physics (beyond showing)."""

    def monitor(self, model, data):
        forces = pad_normal_forces(model, data, self.pad_ids, self.obj_geoms)
        f = float(np.mean(forces))
        self.events["peak_grip_n"] = max(self.events["peak_grip_n"], f)
        if not self.events[self.DAMAGE] and f > self.hidden[self.DAMAGE_FORCE]:
            self.events[self.DAMAGE] = True
            for g in self.geoms:
                model.geom_rgba[g] = self.DAMAGED_RGBA  # damage shows
            self.on_damage(model, data)
        if self.lifted(data):
            self.events["lifted"] = True
        self.events["grasped"] |= min(forces) > CONTACT_FORCE_N  # both pads touch it

    def object_pos(self, data) -> np.ndarray:
        return data.xpos[self.bodies].mean(axis=0)

    def lifted(self, data) -> bool:
        return bool(data.xpos[self.bodies, 2].min() > self.start_z + LIFT_HEIGHT)

    def knocked_off(self, data) -> bool:
        """Lost before the grasp (a task with a support says when)."""
        return False

    def outcome(self, model, data):
        if self.events[self.DAMAGE]:
            return self.DAMAGE
        forces = pad_normal_forces(model, data, self.pad_ids, self.obj_geoms)
        if self.lifted(data) and min(forces) > CONTACT_FORCE_N:  # held by both pads
            return SUCCESS
        if self.knocked_off(data):
            return DROPPED
        if self.events["grasped"] and max(forces) <= CONTACT_FORCE_N:
            return DROPPED  # slipped out of the grasp: neither pad touches it
        return MISSED


class ChipTask(LiftTask):
    """Grasp and lift a thin fragile plate from a pedestal. The plate is four quarter plates
    welded together; above its breaking force the welds release and the pieces fall apart."""

    def __init__(self):
        super().__init__("chip", "Grasp the fragile chip gently and lift it without breaking it")

    DAMAGE = BROKEN
    DAMAGE_FORCE = "break_force_n"
    DAMAGED_RGBA = (0.5, 0.25, 0.1, 1)  # a broken chip shows it
    CHIP_HALF = (0.020, 0.020, 0.002)  # m, the whole plate
    CHIP_MASS = 0.03  # kg
    QUARTERS = ((1, 1), (-1, 1), (-1, -1), (1, -1))  # signs of the quarters' centres (x, y)
    PEDESTAL_HALF = (0.006, 0.006, 0.015)
    # The welds are stiff: under a 10 N squeeze the plate gives by well under 0.1 mm.
    WELD_SOLREF = "0.004 1"
    WELD_SOLIMP = "0.99 0.999 0.001"

    def objects_xml(self) -> str:
        cx, cy, cz = self.CHIP_HALF
        px, py, pz = self.PEDESTAL_HALF
        z = 2 * pz + cz
        # contype 2 / conaffinity 1: a quarter collides with the pads, the pedestal and the
        # table (contype 1), never with another quarter.
        quarters = "\n".join(
            f"""    <body name="chip_{k}" pos="{0.35 + sx * cx / 2} {sy * cy / 2} {z}">
      <freejoint name="chip_{k}"/>
      <geom name="chip_{k}" type="box" size="{cx / 2} {cy / 2} {cz}" mass="{self.CHIP_MASS / 4}" rgba="0.95 0.85 0.4 1"
            condim="4" contype="2" conaffinity="1" priority="{OBJECT_PRIORITY}" solref="{PAD_CONTACT_SOLREF}" solimp="{PAD_CONTACT_SOLIMP}"/>
    </body>"""
            for k, (sx, sy) in enumerate(self.QUARTERS)
        )
        return f"""
    <body name="pedestal" pos="0.35 0 0">
      <geom name="pedestal" type="box" size="{px} {py} {pz}" pos="0 0 {pz}" rgba="0.3 0.3 0.35 1"/>
    </body>
{quarters}"""

    def equality_xml(self) -> str:
        return "\n".join(
            f'<weld name="chip_weld_{k}" body1="chip_0" body2="chip_{k}" solref="{self.WELD_SOLREF}" '
            f'solimp="{self.WELD_SOLIMP}"/>'
            for k in range(1, len(self.QUARTERS))
        )

    def bind(self, model):
        super().bind(model)
        n = len(self.QUARTERS)
        self.geoms = [model.geom(f"chip_{k}").id for k in range(n)]
        self.obj_geoms = set(self.geoms)
        self.bodies = [model.body(f"chip_{k}").id for k in range(n)]
        self.welds = [model.equality(f"chip_weld_{k}").id for k in range(1, n)]
        self.pedestal_body = model.body("pedestal").id
        self.qadr = [model.jnt_qposadr[model.joint(f"chip_{k}").id] for k in range(n)]

    def reset(self, model, data, rng, sim, overrides=None):
        x, y = 0.35 + rng.uniform(-0.03, 0.03), rng.uniform(-0.04, 0.04)
        yaw = rng.uniform(-0.3, 0.3)
        self.hidden = self._with_overrides(
            {"break_force_n": float(rng.uniform(6.0, 10.0)), "friction": float(rng.uniform(0.3, 1.0))},
            overrides,
        )
        model.body_pos[self.pedestal_body][:2] = (x, y)
        for g in self.geoms:
            model.geom_friction[g][0] = self.hidden["friction"]
            model.geom_rgba[g] = (0.95, 0.85, 0.4, 1)
        data.eq_active[self.welds] = 1
        z = 2 * self.PEDESTAL_HALF[2] + self.CHIP_HALF[2]
        c, s = np.cos(yaw), np.sin(yaw)
        quat = (np.cos(yaw / 2), 0, 0, np.sin(yaw / 2))
        for adr, (sx, sy) in zip(self.qadr, self.QUARTERS, strict=True):
            dx, dy = sx * self.CHIP_HALF[0] / 2, sy * self.CHIP_HALF[1] / 2
            data.qpos[adr : adr + 7] = (x + c * dx - s * dy, y + s * dx + c * dy, z, *quat)
        self.start_z = z
        self.events = {BROKEN: False, "lifted": False, "grasped": False, "peak_grip_n": 0.0}

    def on_damage(self, model, data):
        data.eq_active[self.welds] = 0  # the plate breaks into its quarters

    def object_yaw(self, data) -> float:
        q = data.xquat[self.bodies[0]]
        return float(2 * np.arctan2(q[3], q[0]))

    def knocked_off(self, data) -> bool:
        return bool(data.xpos[self.bodies, 2].mean() < self.start_z - 0.01)  # off the pedestal


class FruitTask(LiftTask):
    """Grasp and lift a compliant round fruit without bruising it (MuJoCo soft contact)."""

    def __init__(self):
        super().__init__("fruit", "Pick up the soft fruit and lift it without bruising it")

    DAMAGE = BRUISED
    DAMAGE_FORCE = "bruise_force_n"
    DAMAGED_RGBA = (0.4, 0.2, 0.1, 1)

    def objects_xml(self) -> str:
        # Its priority makes the fruit's own softness (the hidden stiffness) and friction the
        # contact's, on the pads and on the table.
        return f"""
    <body name="fruit" pos="0.35 0 0.028">
      <freejoint name="fruit"/>
      <geom name="fruit" type="sphere" size="0.028" mass="0.1" rgba="0.85 0.2 0.15 1" condim="6"
            friction="0.8 0.02 0.002" priority="{OBJECT_PRIORITY}" solimp="0.8 0.95 0.008" solref="0.02 1"/>
    </body>"""

    def bind(self, model):
        super().bind(model)
        self.geom = model.geom("fruit").id
        self.geoms = [self.geom]
        self.obj_geoms = {self.geom}
        self.body = model.body("fruit").id
        self.bodies = [self.body]
        self.qadr = model.jnt_qposadr[model.joint("fruit").id]

    def reset(self, model, data, rng, sim, overrides=None):
        drawn = {
            "radius_m": float(rng.uniform(0.024, 0.030)),
            # Contact time constant of MuJoCo's soft contact: larger is softer.
            "stiffness_timeconst_s": float(rng.uniform(0.01, 0.03)),
            "bruise_force_n": float(rng.uniform(6.0, 10.0)),
            "friction": float(rng.uniform(0.6, 1.0)),
        }
        self.hidden = self._with_overrides(drawn, overrides)
        r = self.hidden["radius_m"]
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
    """Insert the plug held in the gripper into the socket (0.2 mm clearance per side).

    The plug's housing (10 mm across, narrower than the 12 mm pads, with its top edge on the
    pads) is gripped near its top, so where it sits in the grasp moves the contact patch. Pressing the plug on the socket above
    the socket's hidden jam force sticks it there (a weld to the socket switches on)."""

    def __init__(self):
        super().__init__("usb", "Insert the USB plug into the socket")

    PLUG_HALF = (0.0042, 0.0013, 0.006)  # the metal part that enters the socket
    HOUSING_HALF = (0.005, 0.0035, 0.007)  # the part held by the gripper: across, squeezed, along the tool
    CLEARANCE = 0.0002  # m per side
    SOCKET_DEPTH = 0.012
    SOCKET_TOP = 0.040  # m above the table
    INSERTED_DEPTH = 0.008  # plug tip this far below the socket top counts as inserted
    # The housing's centre sits this far along the tool axis from the tool point (the pads'
    # centre): its top edge lies on the pads (1 mm above their centre), its bottom below the
    # finger tips, which then stay above the socket at full insertion.
    HOUSING_CENTRE_FROM_TCP = -0.006
    JAM_SOLREF = "0.004 1"
    JAM_SOLIMP = "0.99 0.999 0.001"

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
            f'<geom name="{n}" type="box" size="{sx} {sy} {depth / 2}" pos="{x} {y} {zc}" rgba="0.25 0.25 0.3 1" '
            f'priority="{SOCKET_PRIORITY}"/>'
            for n, x, y, sx, sy in walls
        )
        return f"""
    <body name="socket" pos="0.38 0.05 0">
      <geom name="sock_base" type="box" size="0.02 0.02 {(top - depth) / 2}" pos="0 0 {(top - depth) / 2}" rgba="0.3 0.3 0.35 1" priority="{SOCKET_PRIORITY}"/>
      {geoms}
    </body>
    <body name="plug" pos="0.3 -0.1 0.2">
      <freejoint name="plug"/>
      <geom name="plug_tip" type="box" size="{px} {py} {pz}" pos="0 0 {-pz}" mass="0.004" rgba="0.75 0.75 0.8 1"/>
      <geom name="plug_housing" type="box" size="{hx} {hy} {hz}" pos="0 0 {hz}" mass="0.008" rgba="0.1 0.1 0.1 1" condim="4"
            priority="{OBJECT_PRIORITY}" solref="{PAD_CONTACT_SOLREF}" solimp="{PAD_CONTACT_SOLIMP}"/>
      <site name="plug_tip" pos="0 0 {-2 * pz}" size="0.001"/>
    </body>"""

    def equality_xml(self) -> str:
        return (
            f'<weld name="plug_jam" body1="socket" body2="plug" active="false" solref="{self.JAM_SOLREF}" '
            f'solimp="{self.JAM_SOLIMP}"/>'
        )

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
        self.jam_weld = model.equality("plug_jam").id
        self.tip_site = model.site("plug_tip").id
        self.qadr = model.jnt_qposadr[model.joint("plug").id]

    def reset(self, model, data, rng, sim, overrides=None):
        drawn = {
            # Where the plug sits in the grasp, relative to the tool point (m): the cameras do
            # not see it well, the pads do.
            "grasp_offset_x_m": float(rng.uniform(-0.002, 0.002)),
            "grasp_offset_z_m": float(rng.uniform(-0.002, 0.002)),
            "jam_force_n": float(rng.uniform(3.0, 5.0)),
            "friction": float(rng.uniform(0.3, 0.6)),
        }
        self.hidden = self._with_overrides(drawn, overrides)
        sx, sy = 0.38 + rng.uniform(-0.03, 0.03), 0.05 + rng.uniform(-0.03, 0.03)
        model.body_pos[self.socket_body][:2] = (sx, sy)
        for g in self.socket_geoms:
            model.geom_friction[g][0] = self.hidden["friction"]
        data.eq_active[self.jam_weld] = 0
        # Start: the gripper holds the plug above and beside the socket.
        start = np.array([0.30 + rng.uniform(-0.02, 0.02), -0.06 + rng.uniform(-0.02, 0.02), 0.16])
        hz = self.HOUSING_HALF[2]
        sim.place_gripper(start, opening_mm=2000 * self.HOUSING_HALF[1], grip_force_n=4.0)
        dz = self.hidden["grasp_offset_z_m"] + self.HOUSING_CENTRE_FROM_TCP - hz
        plug = start + np.array([self.hidden["grasp_offset_x_m"], 0.0, dz])
        data.qpos[self.qadr : self.qadr + 7] = (*plug, 1, 0, 0, 0)
        self.events = {JAMMED: False, "peak_socket_n": 0.0, "peak_lateral_n": 0.0}

    def socket_force(self, model, data) -> np.ndarray:
        return contact_force_between(model, data, self.plug_geoms, self.socket_geoms)

    def monitor(self, model, data):
        if self.inserted(data):
            return  # pressing on the socket floor is not a jam
        f = self.socket_force(model, data)
        lateral = float(np.hypot(f[0], f[1]))
        total = float(np.linalg.norm(f))
        self.events["peak_socket_n"] = max(self.events["peak_socket_n"], total)
        self.events["peak_lateral_n"] = max(self.events["peak_lateral_n"], lateral)
        if not self.events[JAMMED] and total > self.hidden["jam_force_n"]:
            self.events[JAMMED] = True
            # The plug sticks where it is: weld it to the socket at its present pose.
            pos, quat = relative_pose(data, self.socket_body, self.plug_body)
            model.eq_data[self.jam_weld, 0:3] = 0.0  # anchor at the plug's origin
            model.eq_data[self.jam_weld, 3:6] = pos
            model.eq_data[self.jam_weld, 6:10] = quat
            data.eq_active[self.jam_weld] = 1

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
