"""DM (Daimon) tactile maps -> the data contract's point cloud (N, 3), contact and slip.

The DM sensor reports dense per-frame maps on its camera grid (240 x 320 and 288 x 384 seen):
depth (indentation into the gel), 2-D deformation (in-plane displacement of the gel surface),
shear, a distributed 3-D force, a contact area and a slip flag. The data contract stores one
fixed-size cloud per sensor (CARD.md, "Tactile point clouds"), in the pad frame, in mm:

- x along the grid's rows (the pad's long axis), y along its columns, origin at the pad centre;
- z along the pad normal, out of the gel: an undeformed pad is z = 0, indentation is negative;
- points row-major over (x, y), the same order as the twin's taxel grid (`sim/tactile.py`).

The dense grid is sampled down to a fixed `grid` = (rows, cols) of cell centres, N = rows * cols,
so that a frame has a constant size and travels through LeRobot's recording path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The pad's sensing area (mm, along rows x along columns); the twin's pads are 16 x 12 mm.
DEFAULT_PAD_SIZE_MM = (16.0, 12.0)
# Contact when the reported contact area exceeds this (mm^2), or, without an area, when the
# deepest indentation exceeds CONTACT_DEPTH_MM.
CONTACT_AREA_MM2 = 1.0
CONTACT_DEPTH_MM = 0.05


@dataclass
class DMMaps:
    """One frame of a DM sensor, as its SDK reports it (units: mm, mm^2)."""

    depth_mm: np.ndarray  # (H, W) indentation depth, >= 0 into the gel
    deformation_mm: np.ndarray | None = None  # (H, W, 2) in-plane displacement (along rows, cols)
    contact_area_mm2: float | None = None
    slip: bool = False


@dataclass
class TactileFrame:
    points: np.ndarray  # (N, 3) float32, mm, pad frame
    contact: bool
    slip: bool


def sample_indices(size: int, n: int) -> np.ndarray:
    """Indices of the centres of `n` equal cells along an axis of `size` samples."""
    if not 1 <= n <= size:
        raise ValueError(f"cannot sample {n} points along a grid axis of {size} (need 1 <= n <= {size})")
    return np.floor((np.arange(n) + 0.5) * size / n).astype(np.int64)


def point_cloud(
    depth_mm: np.ndarray,
    deformation_mm: np.ndarray | None = None,
    *,
    grid: tuple[int, int] = (16, 16),
    pad_size_mm: tuple[float, float] = DEFAULT_PAD_SIZE_MM,
) -> np.ndarray:
    """Dense DM maps -> (rows * cols, 3) float32 cloud in the pad frame (mm), see the module doc."""
    depth = np.asarray(depth_mm, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"DM depth map: expected shape (H, W), found {depth.shape}")
    h, w = depth.shape
    if deformation_mm is not None:
        deformation = np.asarray(deformation_mm, dtype=np.float64)
        if deformation.shape != (h, w, 2):
            raise ValueError(f"DM deformation map: expected shape ({h}, {w}, 2), found {deformation.shape}")
    else:
        deformation = None
    for name, m in (("depth", depth), ("deformation", deformation)):
        if m is not None and not np.all(np.isfinite(m)):
            raise ValueError(f"DM {name} map holds NaN or inf values")
    rows, cols = (int(g) for g in grid)
    ri, ci = sample_indices(h, rows), sample_indices(w, cols)
    # Physical position of each dense sample's centre, origin at the pad centre.
    x = (ri + 0.5) / h * pad_size_mm[0] - pad_size_mm[0] / 2
    y = (ci + 0.5) / w * pad_size_mm[1] - pad_size_mm[1] / 2
    gx, gy = np.meshgrid(x, y, indexing="ij")
    pts = np.stack([gx, gy, -depth[np.ix_(ri, ci)]], axis=-1)
    if deformation is not None:
        pts[..., :2] += deformation[np.ix_(ri, ci)]
    return pts.reshape(-1, 3).astype(np.float32)


def tactile_frame(
    maps: DMMaps,
    *,
    grid: tuple[int, int] = (16, 16),
    pad_size_mm: tuple[float, float] = DEFAULT_PAD_SIZE_MM,
) -> TactileFrame:
    """The data contract's tactile values of one DM frame: cloud, contact and slip."""
    points = point_cloud(maps.depth_mm, maps.deformation_mm, grid=grid, pad_size_mm=pad_size_mm)
    if maps.contact_area_mm2 is not None:
        contact = float(maps.contact_area_mm2) > CONTACT_AREA_MM2
    else:
        contact = float(np.max(maps.depth_mm)) > CONTACT_DEPTH_MM
    # The SDK's slip detector only means something in contact.
    return TactileFrame(points=points, contact=bool(contact), slip=bool(contact and maps.slip))
