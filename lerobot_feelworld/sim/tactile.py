"""Tactile finger pads of the twin, read from MuJoCo's contacts on the pad geoms.

Per pad and per frame (units and frames as the DM sensor features in CARD.md):

- `points` float32 (N, 3) in mm, in the pad frame (site `<side>_pad`): x, y on the pad (centre =
  origin), z along the pad normal, out of the gel. The undeformed grid is `grid` (z = 0). Each
  MuJoCo contact i on the pad, at pad coordinates p_i with penetration d_i and force F_i,
  indents the taxels around it: taxel j sinks by d_i * w_ij with w_ij = exp(-r_ij^2 / (2 s_i^2)),
  s_i = max(SPREAD_MM, sqrt(R_i d_i)) where R_i is the radius of the other geom (a sphere's
  contact patch grows as sqrt(R d), Hertz), and is sheared along the pad by
  SHEAR_MM_PER_N x the tangential force on the pad, times the same weight. Several contacts of
  one pair (a face contact, reported by MuJoCo as the corners of the overlap) also fill the box
  they span with their mean depth. Depths are the larger of the fields, shears add.
- `contact`: total normal force on the pad above CONTACT_FORCE_N, the sensor's noise floor (not
  a grasp threshold: contact shows from the first touch on).
- `slip`: at any normal force above the same noise floor, the force-weighted tangential speed of
  the contact points relative to the pad (from the bodies' Jacobians at the contact points)
  above SLIP_SPEED_MM_S: the contact patch moving along the gel.

Nothing here integrates physics: penetration, forces and velocities are MuJoCo's.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

CONTACT_FORCE_N = 0.05  # noise floor of the pad's total normal force (N): contact, and slip, above it
SLIP_SPEED_MM_S = 3.0  # slip threshold on the tangential speed of the contact patch along the pad (mm/s)
SPREAD_MM = 1.5  # smallest radius of a contact's indentation footprint (mm)
SHEAR_MM_PER_N = 0.15  # tangential displacement of the gel per newton of shear (mm/N)
SHEAR_MAX_MM = 1.5  # the gel's shear saturates here (mm)


@dataclass
class PadReading:
    points: np.ndarray  # (N, 3) float32, mm, pad frame
    contact: bool
    slip: bool
    normal_force: float  # N, total over the pad
    tangential_force: float  # N, magnitude of the total tangential force on the pad
    slip_speed: float  # mm/s, force-weighted tangential speed of the contacts


class TactilePad:
    def __init__(self, model: mujoco.MjModel, side: str, grid: tuple[int, int], half_mm: tuple[float, float]):
        self.model = model
        self.geom = model.geom(f"{side}_pad").id
        self.body = model.geom_bodyid[self.geom]
        self.site = model.site(f"{side}_pad").id
        nx, ny = grid
        # Taxel centres on the pad, row-major over (x, y).
        xs = (np.arange(nx) + 0.5) / nx * 2 * half_mm[0] - half_mm[0]
        ys = (np.arange(ny) + 0.5) / ny * 2 * half_mm[1] - half_mm[1]
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        self.grid = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1).astype(np.float32)
        self._jp = np.zeros((3, model.nv))
        self._jp2 = np.zeros((3, model.nv))
        self._f = np.zeros(6)

    def _point_velocity(
        self, data: mujoco.MjData, body: int, point: np.ndarray, out: np.ndarray
    ) -> np.ndarray:
        mujoco.mj_jac(self.model, data, out, None, point, body)
        return out @ data.qvel

    def read(self, data: mujoco.MjData) -> PadReading:
        m = self.model
        R = data.site_xmat[self.site].reshape(3, 3)  # pad frame -> world
        origin = data.site_xpos[self.site]
        per_geom: dict[int, list[tuple[np.ndarray, float, np.ndarray, float]]] = {}
        fn_total = 0.0
        ft_total = np.zeros(2)
        speed_weighted = 0.0
        for i in range(data.ncon):
            c = data.contact[i]
            if c.geom1 == self.geom:
                other, sign = c.geom2, -1.0  # MuJoCo's force acts on geom2; the pad is geom1
            elif c.geom2 == self.geom:
                other, sign = c.geom1, 1.0
            else:
                continue
            mujoco.mj_contactForce(m, data, i, self._f)
            frame = c.frame.reshape(3, 3)  # rows: normal, tangent 1, tangent 2 (world)
            f_world = sign * (self._f[0] * frame[0] + self._f[1] * frame[1] + self._f[2] * frame[2])
            f_pad = R.T @ f_world
            fn = abs(float(f_pad[2]))
            ft = f_pad[:2]
            p_pad = R.T @ (c.pos - origin) * 1000.0  # mm
            depth = max(-float(c.dist), 0.0) * 1000.0  # mm
            v_rel = self._point_velocity(data, m.geom_bodyid[other], c.pos, self._jp) - self._point_velocity(
                data, self.body, c.pos, self._jp2
            )
            v_pad = R.T @ v_rel
            speed = float(np.hypot(v_pad[0], v_pad[1])) * 1000.0  # mm/s along the pad
            fn_total += fn
            ft_total += ft
            speed_weighted += fn * speed
            radius_mm = (
                m.geom_size[other, 0] * 1000.0 if m.geom_type[other] == mujoco.mjtGeom.mjGEOM_SPHERE else 0.0
            )
            per_geom.setdefault(int(other), []).append((p_pad, depth, ft, radius_mm))
        points = self.grid.copy()
        if per_geom:
            xy = points[:, :2].astype(np.float64)
            depth_field = np.zeros(len(points))
            shear = np.zeros((len(points), 2))
            for contacts in per_geom.values():
                for p, d, ft, radius in contacts:
                    s = max(SPREAD_MM, np.sqrt(radius * d)) if radius > 0 else SPREAD_MM
                    w = np.exp(-np.sum((xy - p[:2]) ** 2, axis=1) / (2 * s * s))
                    depth_field = np.maximum(depth_field, d * w)
                    shear += w[:, None] * (ft * SHEAR_MM_PER_N)[None, :]
                if len(contacts) >= 2:
                    ps = np.array([c[0][:2] for c in contacts])
                    lo, hi = ps.min(axis=0), ps.max(axis=0)
                    inside = np.all((xy >= lo) & (xy <= hi), axis=1)
                    depth_field[inside] = np.maximum(depth_field[inside], np.mean([c[1] for c in contacts]))
            norm = np.linalg.norm(shear, axis=1, keepdims=True)
            shear = np.where(norm > SHEAR_MAX_MM, shear / np.maximum(norm, 1e-9) * SHEAR_MAX_MM, shear)
            points[:, :2] += shear.astype(np.float32)
            points[:, 2] -= depth_field.astype(np.float32)
        contact = fn_total > CONTACT_FORCE_N
        slip_speed = speed_weighted / fn_total if fn_total > 0 else 0.0
        return PadReading(
            points=points,
            contact=bool(contact),
            slip=bool(contact and slip_speed > SLIP_SPEED_MM_S),
            normal_force=fn_total,
            tangential_force=float(np.linalg.norm(ft_total)),
            slip_speed=slip_speed,
        )
