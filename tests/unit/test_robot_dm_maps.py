"""DM dense maps -> the data contract's (N, 3) cloud, contact and slip, on synthetic maps of known
geometry: a spherical indenter on the sensor's 240 x 320 and 288 x 384 grids."""

import numpy as np
import pytest

from lerobot_feelworld.robots.imeta_y1.dm_maps import DMMaps, point_cloud, sample_indices, tactile_frame

PAD = (16.0, 12.0)


def sphere_depth(h, w, centre_mm, radius_mm, depth_mm):
    """Indentation of a sphere of `radius_mm` pressed `depth_mm` into the gel at `centre_mm`."""
    x = (np.arange(h) + 0.5) / h * PAD[0] - PAD[0] / 2
    y = (np.arange(w) + 0.5) / w * PAD[1] - PAD[1] / 2
    gx, gy = np.meshgrid(x, y, indexing="ij")
    r2 = (gx - centre_mm[0]) ** 2 + (gy - centre_mm[1]) ** 2
    cap = depth_mm - (radius_mm - np.sqrt(np.maximum(radius_mm**2 - r2, 0.0)))
    return np.where(r2 < radius_mm**2, np.maximum(cap, 0.0), 0.0)


def analytic(x, y, centre, radius, depth):
    r2 = (x - centre[0]) ** 2 + (y - centre[1]) ** 2
    cap = depth - (radius - np.sqrt(np.maximum(radius**2 - r2, 0.0)))
    return np.where(r2 < radius**2, np.maximum(cap, 0.0), 0.0)


@pytest.mark.parametrize("hw", [(240, 320), (288, 384)])
@pytest.mark.parametrize("grid", [(16, 16), (8, 12)])
def test_sphere_indent_becomes_its_surface(hw, grid):
    centre, radius, depth = (2.0, -1.0), 5.0, 1.2
    pts = point_cloud(sphere_depth(*hw, centre, radius, depth), grid=grid, pad_size_mm=PAD)
    assert pts.shape == (grid[0] * grid[1], 3) and pts.dtype == np.float32
    # x, y: the cell centres of the sampled grid, row-major over (x, y), origin at the pad centre.
    xs = pts[:, 0].reshape(grid)
    ys = pts[:, 1].reshape(grid)
    np.testing.assert_allclose(xs[:, 0], (np.arange(grid[0]) + 0.5) / grid[0] * 16 - 8, atol=16 / hw[0])
    np.testing.assert_allclose(ys[0], (np.arange(grid[1]) + 0.5) / grid[1] * 12 - 6, atol=12 / hw[1])
    assert np.all(xs[:, 0] == xs[:, -1]) and np.all(ys[0] == ys[-1])
    # z: minus the sphere's indentation at each point's (x, y), i.e. the indenter's surface.
    np.testing.assert_allclose(-pts[:, 2], analytic(pts[:, 0], pts[:, 1], centre, radius, depth), atol=1e-5)
    deepest = pts[np.argmin(pts[:, 2])]
    half_cell = np.hypot(16 / grid[0], 12 / grid[1]) / 2
    assert np.hypot(deepest[0] - centre[0], deepest[1] - centre[1]) <= half_cell + 1e-3


def test_deformation_shifts_points_in_plane():
    h, w = 240, 320
    deformation = np.zeros((h, w, 2))
    deformation[..., 0] = 0.3
    deformation[..., 1] = -0.2
    flat = point_cloud(np.zeros((h, w)), grid=(4, 4))
    moved = point_cloud(np.zeros((h, w)), deformation, grid=(4, 4))
    np.testing.assert_allclose(moved[:, :2] - flat[:, :2], np.tile([0.3, -0.2], (16, 1)), atol=1e-6)
    np.testing.assert_array_equal(moved[:, 2], 0.0)


def test_sample_indices_are_cell_centres():
    np.testing.assert_array_equal(sample_indices(240, 4), [30, 90, 150, 210])
    with pytest.raises(ValueError, match="cannot sample"):
        sample_indices(10, 11)


def test_contact_and_slip():
    depth = sphere_depth(240, 320, (0, 0), 5.0, 1.0)
    assert tactile_frame(DMMaps(depth, contact_area_mm2=20.0, slip=True)).slip
    assert not tactile_frame(DMMaps(depth, contact_area_mm2=0.5, slip=True)).contact
    assert not tactile_frame(DMMaps(np.zeros((240, 320)), slip=True)).slip  # slip needs contact
    assert tactile_frame(DMMaps(depth)).contact  # without an area: from the depth


def test_bad_maps_are_refused_naming_the_map():
    with pytest.raises(ValueError, match="depth map: expected shape"):
        point_cloud(np.zeros((240, 320, 1)))
    with pytest.raises(ValueError, match="deformation map"):
        point_cloud(np.zeros((240, 320)), np.zeros((240, 320)))
    bad = np.zeros((240, 320))
    bad[3, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        point_cloud(bad)
