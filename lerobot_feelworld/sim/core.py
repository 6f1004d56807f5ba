"""The simulation core of the Imeta-Y1 twin: physics, the 30 Hz tick, state, tactile, cameras.

One `TwinSim` holds one task's model. Time: the physics runs at 600 Hz (`timestep`); a tick
is 1/30 s (the raw recordings' rate, 20 physics steps); a control step is 1/6 s (the model's
and the planner's rate, `ticks_per_step` = 5 ticks). Every command goes through the safety
module (`safety.py`) first. The state and the action use the data contract's layout: joints
1-6 in rad, then the gripper opening (gap between the pad faces) in mm.
"""

from __future__ import annotations

import logging

import mujoco
import numpy as np

from lerobot_feelworld.features import DEFAULT_TACTILE_SENSORS, IMETA_CAMERAS

from .model import FINGER_KP, GRIPPER_STROKE_M, RenderSize, build_mjcf
from .safety import ActionSafety, SafetyLimits
from .tactile import PadReading, TactilePad
from .tasks import Task, make_task

logger = logging.getLogger(__name__)

PHYSICS_HZ = 600
TICK_HZ = 30
N_ARM = 6
PAD_HALF_MM = (8.0, 6.0)  # taxel grid extent on the pad (x along the tool axis, y across)
# A gripper pointing down, fingers closing along the world y axis (tool x = world y).
TOOL_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]).T
# Joint angles with the tool point at READY_TCP, pointing down (solved once by `ik`); IK to other
# start poses walks there from here.
READY_Q = np.array([0.0, -1.818, 1.422, -1.159, 0.0, -1.571])
READY_TCP = np.array([0.30, 0.0, 0.18])


class TwinSim:
    def __init__(
        self,
        task: str | Task,
        *,
        image_size: RenderSize | None = None,
        taxels: tuple[int, int] = (16, 16),
        limits: SafetyLimits | None = None,
    ):
        image_size = RenderSize() if image_size is None else image_size
        limits = SafetyLimits() if limits is None else limits
        self._mj = mujoco
        self.task = make_task(task) if isinstance(task, str) else task
        self.image_size = image_size
        self.model = mujoco.MjModel.from_xml_string(
            build_mjcf(self.task.objects_xml(), image_size, equality_xml=self.task.equality_xml())
        )
        self.data = mujoco.MjData(self.model)
        self._ik_data = mujoco.MjData(self.model)
        self.substeps = PHYSICS_HZ // TICK_HZ
        self.safety = ActionSafety(limits)
        m = self.model
        self.arm_qadr = np.array([m.jnt_qposadr[m.joint(f"joint_{i + 1}").id] for i in range(N_ARM)])
        self.arm_dof = np.array([m.jnt_dofadr[m.joint(f"joint_{i + 1}").id] for i in range(N_ARM)])
        self.finger_qadr = np.array([m.jnt_qposadr[m.joint(f"{s}_finger").id] for s in ("left", "right")])
        self.tcp_site = m.site("tcp").id
        self.sensors = DEFAULT_TACTILE_SENSORS  # ("left_finger", "right_finger")
        self.pads = {
            name: TactilePad(m, side, taxels, PAD_HALF_MM)
            for name, side in zip(self.sensors, ("left", "right"), strict=True)
        }
        self.task.bind(m)
        self._renderer = None
        self.command = np.zeros(7)
        self.reset(0)

    # ---------------------------------------------------------------- episode
    def reset(self, seed: int, hidden: dict | None = None) -> None:
        """Deterministic start for `seed`: hidden properties, object poses, arm at its ready pose.

        `hidden` replaces some of the drawn hidden properties (by name), all else as drawn."""
        mj = self._mj
        rng = np.random.default_rng(seed)
        mj.mj_resetData(self.model, self.data)
        self.place_gripper(READY_TCP, opening_mm=70.0)
        self.task.reset(self.model, self.data, rng, self, overrides=hidden)
        mj.mj_forward(self.model, self.data)
        self.time_ticks = 0
        self._readings: dict[str, PadReading] | None = None
        # Let the objects settle under the held command (not recorded).
        for _ in range(6):
            self._tick(self.command)
        self.time_ticks = 0

    def place_gripper(self, tcp_pos: np.ndarray, opening_mm: float, grip_force_n: float = 0.0) -> None:
        """Set the arm (by IK) and the fingers directly, and hold them there (reset only)."""
        self._ik_data.qpos[self.arm_qadr] = READY_Q
        mujoco.mj_kinematics(self.model, self._ik_data)
        start = self._ik_data.site_xpos[self.tcp_site].copy()
        q = READY_Q.copy()
        for u in np.linspace(0.1, 1.0, 10):
            q = self.ik(start + u * (tcp_pos - start), q0=q)
        self._ik_data.qpos[self.arm_qadr] = q
        mujoco.mj_kinematics(self.model, self._ik_data)
        reached = self._ik_data.site_xpos[self.tcp_site]
        if np.linalg.norm(reached - tcp_pos) > 1e-3:
            raise RuntimeError(
                f"twin: no arm pose reaches the tool point {tcp_pos.tolist()} (got {reached.tolist()})"
            )
        self.data.qpos[self.arm_qadr] = q
        self.data.qpos[self.finger_qadr] = opening_mm / 2000.0
        held = opening_mm - 2000.0 * grip_force_n / FINGER_KP
        self.command = np.concatenate([q, [max(held, 0.0)]])
        self.data.qvel[:] = 0
        self._apply(self.command)
        self._mj.mj_forward(self.model, self.data)

    # ---------------------------------------------------------------- kinematics
    def tcp(self, data=None) -> tuple[np.ndarray, np.ndarray]:
        d = self.data if data is None else data
        return d.site_xpos[self.tcp_site].copy(), d.site_xmat[self.tcp_site].reshape(3, 3).copy()

    def ik(self, pos: np.ndarray, rot: np.ndarray = TOOL_DOWN, q0: np.ndarray | None = None, iters: int = 60):
        """Joint angles putting the tool point at `pos` with orientation `rot`: the pure
        kinematics module's damped least squares (`lerobot_feelworld.kinematics.ik`, the vendor
        URDF's chain, no MuJoCo world), within this twin's joint limits, from `q0` (default: the
        measured joints). The planner's tool space and the real arm use the same code."""
        import torch

        from lerobot_feelworld import kinematics

        q = np.array(self.data.qpos[self.arm_qadr] if q0 is None else q0, dtype=np.float64)
        out = kinematics.ik(
            torch.as_tensor(np.asarray(pos, dtype=np.float64)),
            torch.as_tensor(np.asarray(rot, dtype=np.float64)),
            torch.as_tensor(q),
            iters=iters,
            low=tuple(self.safety.limits.low[:N_ARM]),
            high=tuple(self.safety.limits.high[:N_ARM]),
        )
        return out.numpy()

    # ---------------------------------------------------------------- stepping
    def _apply(self, cmd: np.ndarray) -> None:
        self.data.ctrl[:N_ARM] = cmd[:N_ARM]
        half = np.clip(cmd[N_ARM] / 2000.0, 0.0, GRIPPER_STROKE_M / 2)
        self.data.ctrl[N_ARM : N_ARM + 2] = half

    def _tick(self, cmd: np.ndarray) -> None:
        self._apply(cmd)
        for i in range(self.substeps):
            self._mj.mj_step(self.model, self.data)
            if i % 4 == 3:
                self.task.monitor(self.model, self.data)
        self._readings = None
        self.time_ticks += 1

    def tick(self, cmd: np.ndarray) -> None:
        """One 30 Hz tick under command `cmd` (already through the safety module)."""
        self.command = np.asarray(cmd, dtype=np.float64).copy()
        self._tick(self.command)

    def control_ticks(self, action) -> np.ndarray:
        """The per-tick commands (5, 7) of one control step toward `action` (checked, clipped, bounded)."""
        return self.safety.ticks(self.command, action)

    def step(self, action, on_tick=None) -> None:
        """One control step (1/6 s): five ticks toward `action`. `on_tick(sim, cmd)` runs after each."""
        for cmd in self.control_ticks(action):
            self.tick(cmd)
            if on_tick is not None:
                on_tick(self, cmd)

    # ---------------------------------------------------------------- reading
    def state(self) -> np.ndarray:
        q = self.data.qpos[self.arm_qadr]
        opening_mm = 1000.0 * float(self.data.qpos[self.finger_qadr].sum())
        return np.concatenate([q, [opening_mm]]).astype(np.float32)

    def velocity(self) -> np.ndarray:
        m = self.model
        fingers = [m.jnt_dofadr[m.joint(f"{s}_finger").id] for s in ("left", "right")]
        v = self.data.qvel[self.arm_dof]
        return np.concatenate([v, [1000.0 * float(self.data.qvel[fingers].sum())]]).astype(np.float32)

    def tactile(self) -> dict[str, PadReading]:
        if self._readings is None:
            self._readings = {name: pad.read(self.data) for name, pad in self.pads.items()}
        return self._readings

    def contact(self) -> bool:
        return any(r.contact for r in self.tactile().values())

    def slip(self) -> bool:
        return any(r.slip for r in self.tactile().values())

    def outcome(self) -> str:
        return self.task.outcome(self.model, self.data)

    def render(self, camera: str) -> np.ndarray:
        """RGB uint8 (H, W, 3) of `camera` (one of IMETA_CAMERAS)."""
        if camera not in IMETA_CAMERAS:
            raise ValueError(f"unknown camera {camera!r}; the twin has {', '.join(IMETA_CAMERAS)}")
        if self._renderer is None:
            self._renderer = self._mj.Renderer(self.model, self.image_size.height, self.image_size.width)
        self._renderer.update_scene(self.data, camera=camera)
        return self._renderer.render()

    def close(self) -> None:
        # MuJoCo's renderer must be closed explicitly: its finaliser errors at interpreter exit.
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
