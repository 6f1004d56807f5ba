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

`DMMaps` and `point_cloud` take maps in the pad's orientation (rows along x, the long axis, in mm).
The SDK reports them as camera images, (H, W) with W the long side (240 x 320: 20 px per mm on
the 16 x 12 mm pad, the public calibration) and 2-D fields as (dx along W, dy along H), the
OpenCV flow order its `put_arrows_on_image` draws: `pad_maps` turns an SDK frame into `DMMaps`
(image x = pad x, image y = pad y; the camera looks out through the gel along +z, so the frame
stays right-handed). Slip: the public SDK has no slip getter, so slip is the in-contact speed of
the gel's in-plane deformation between two frames above `SLIP_SPEED_MM_S`, the twin's threshold
on the contact patch's tangential speed (`sim/tactile.py`).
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
# Slip threshold on the in-contact deformation speed (mm/s); equal to the twin's
# `sim.tactile.SLIP_SPEED_MM_S` (not imported: that module loads MuJoCo).
SLIP_SPEED_MM_S = 3.0
# Units of the SDK's in-plane maps and contact area: "mm" (deformation / shear in mm, area in
# mm^2, as the public scripts label them) or "px" (map pixels and a pixel count).
MAP_UNITS = ("mm", "px")


@dataclass
class DMMaps:
    """One frame of a DM sensor in the pad's orientation (rows along x; units: mm, mm^2)."""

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


def pad_maps(
    depth,
    deformation=None,
    contact_area=None,
    *,
    pad_size_mm: tuple[float, float] = DEFAULT_PAD_SIZE_MM,
    units: str = "mm",
    slip: bool = False,
) -> DMMaps:
    """One SDK frame (image orientation, see the module doc) -> `DMMaps` in the pad orientation.

    `depth` (H, W) mm with W >= H (the long side along the image's x); `deformation` (H, W, 2)
    as (dx, dy) in `units`; `contact_area` in mm^2 or, with units "px", in pixels.
    """
    if units not in MAP_UNITS:
        raise ValueError(f"DM map units must be one of {MAP_UNITS}, got {units!r}")
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"DM depth map: expected shape (H, W), found {d.shape}")
    h, w = d.shape
    if h > w:
        raise ValueError(
            f"DM depth map: expected the long side along the image's x (H <= W, e.g. 240 x 320), found {d.shape}"
        )
    # Pixels per mm along the pad's x (image W) and y (image H): 320 / 16 = 240 / 12 = 20 seen.
    px_x, px_y = w / pad_size_mm[0], h / pad_size_mm[1]
    out_def = None
    if deformation is not None:
        f = np.asarray(deformation, dtype=np.float64)
        if f.shape != (h, w, 2):
            raise ValueError(f"DM deformation map: expected shape ({h}, {w}, 2), found {f.shape}")
        dx, dy = f[..., 0], f[..., 1]
        if units == "px":
            dx, dy = dx / px_x, dy / px_y
        out_def = np.stack([dx.T, dy.T], axis=-1)  # (W, H, 2): rows along the pad's x
    area = None
    if contact_area is not None:
        area = float(contact_area) / (px_x * px_y) if units == "px" else float(contact_area)
    return DMMaps(depth_mm=d.T, deformation_mm=out_def, contact_area_mm2=area, slip=bool(slip))


def deformation_speed_mm_s(
    previous_mm: np.ndarray | None, deformation_mm: np.ndarray | None, depth_mm: np.ndarray, dt_s: float
) -> float:
    """Mean in-contact speed (mm/s) of the gel's in-plane deformation between two frames (same
    orientation and shape); 0 without a previous frame, without contact or without deformation."""
    if previous_mm is None or deformation_mm is None or dt_s <= 0:
        return 0.0
    mask = np.asarray(depth_mm) > CONTACT_DEPTH_MM
    if not mask.any():
        return 0.0
    step = np.linalg.norm(np.asarray(deformation_mm) - np.asarray(previous_mm), axis=-1)
    return float(step[mask].mean() / dt_s)
