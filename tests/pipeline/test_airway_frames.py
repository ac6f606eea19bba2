"""The cine airway's geometry (:mod:`workbench.pipeline.airway_frames`) on tubes whose areas and lengths
are known: a straight cylinder, a quarter-torus bend, and the partial volume of a thick-slice image of a
cylinder."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.pipeline import airway_frames as af


def _grid(lo: tuple[float, float, float], shape: tuple[int, int, int], h: float) -> np.ndarray:
    aff = np.diag([h, h, h, 1.0])
    aff[:3, 3] = lo
    return aff


def _world(aff: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    ijk = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1).astype(float)
    return ijk @ aff[:3, :3].T + aff[:3, 3]


def test_section_planes_span_the_line_with_the_insets():
    line = np.column_stack([np.zeros(11), np.zeros(11), np.linspace(0.0, 50.0, 11)])
    s, p, t = af.section_planes(line, 5, inset_mm=2.0)
    np.testing.assert_allclose(s, [2.0, 13.5, 25.0, 36.5, 48.0])
    np.testing.assert_allclose(p[:, 2], s)
    np.testing.assert_allclose(t, np.tile([0.0, 0.0, 1.0], (5, 1)), atol=1e-12)


def test_cylinder_areas_and_centroids():
    # a cylinder of radius 6 mm along z, its axis at (x, y) = (1, -2) mm; the line is off the axis by 2 mm
    h, shape = 0.5, (40, 40, 100)
    aff = _grid((-9.0, -12.0, 0.0), shape, h)
    w = _world(aff, shape)
    mask = (w[..., 0] - 1.0) ** 2 + (w[..., 1] + 2.0) ** 2 <= 36.0
    line = np.column_stack([np.full(20, 3.0), np.full(20, -2.0), np.linspace(5.0, 45.0, 20)])
    s, p, t = af.section_planes(line, 6)
    areas, cents = af.plane_sections(mask, aff, line, s, p, t)
    np.testing.assert_allclose(areas, np.pi * 36.0, rtol=0.03)
    np.testing.assert_allclose(cents[:, :2], np.tile([1.0, -2.0], (6, 1)), atol=0.1)
    # and the refined line lies on the axis away from its (kept, off-axis) ends; the unrefined is 2 mm off
    ref = af.refine_centre_line(mask, aff, line, iterations=2)
    middle = ref[40:80]
    np.testing.assert_allclose(middle[:, 0], 1.0, atol=0.15)


def _bend(h: float = 0.75) -> tuple[np.ndarray, np.ndarray, float, float]:
    """A quarter torus (bend radius R = 20 mm about the x axis through (0, 0, 0), tube radius r = 7 mm) in
    the y-z plane with straight legs of 20 mm: mask (I, J, K), affine, R, r."""
    big, r = 20.0, 7.0
    lo = (-10.0, -12.0, -25.0)
    shape = (int(20 / h) + 1, int(57 / h) + 1, int(57 / h) + 1)
    aff = _grid(lo, shape, h)
    w = _world(aff, shape)
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    # axis: from (y, z) = (20, -20) up to (20, 0), a quarter circle about the origin to (0, 20), then to (-?)
    # leg 1 along z at y = R, z in [-20, 0]; arc in the quadrant y >= 0, z >= 0; leg 2 along y at z = R
    d_leg1 = np.where(z <= 0, np.hypot(x, y - big), np.inf)
    d_leg1 = np.where(z >= -20.0, d_leg1, np.inf)
    rho = np.hypot(y, z)
    d_arc = np.where((y >= 0) & (z >= 0), np.hypot(x, rho - big), np.inf)
    d_leg2 = np.where((y <= 0) & (y >= -20.0 + 10.0), np.hypot(x, z - big), np.inf)
    mask = np.minimum(np.minimum(d_leg1, d_arc), d_leg2) <= r
    return mask, aff, big, r


def test_bend_refined_line_is_the_tube_axis_and_areas_are_the_disc():
    mask, aff, big, r = _bend()
    # a start line hugging the inner wall of the bend (what a geodesic does): bend radius R - r + 1
    inner = big - r + 1.0
    a = np.linspace(0.0, np.pi / 2, 30)
    leg1 = np.column_stack([np.zeros(10), np.full(10, inner), np.linspace(-18.0, 0.0, 10)])
    arc = np.column_stack([np.zeros(30), inner * np.cos(a), inner * np.sin(a)])
    leg2 = np.column_stack([np.zeros(10), np.linspace(0.0, -8.0, 10), np.full(10, inner)])
    line = np.vstack([leg1, arc[1:], leg2[1:]])
    ref = af.refine_centre_line(mask, aff, line, iterations=4, sigma_mm=3.0)
    # on the arc, the refined line is at the tube's axis radius R (within a voxel), not the inner wall
    rho = np.hypot(ref[:, 1], ref[:, 2])
    on_arc = (ref[:, 1] > 3.0) & (ref[:, 2] > 3.0)
    assert on_arc.sum() > 10
    assert np.median(np.abs(rho[on_arc] - big)) < 0.75
    s, p, t = af.section_planes(ref, 24)
    areas, _ = af.plane_sections(mask, aff, ref, s, p, t)
    # (the stations near the ends lie where the start line's kept, off-axis ends bend it)
    mid = slice(5, -5)
    np.testing.assert_allclose(areas[mid], np.pi * r**2, rtol=0.06)


def test_slab_keeps_a_plane_off_the_other_leg_of_a_u_bend():
    # two parallel cylinders 16 mm apart (radius 5 mm); a plane normal to the first at its end reaches the
    # second within the plane radius, but the second is nearer to another stretch of the line
    h, shape = 0.5, (30, 70, 80)
    aff = _grid((-7.5, -10.0, 0.0), shape, h)
    w = _world(aff, shape)
    c1 = np.hypot(w[..., 0], w[..., 1]) <= 5.0
    c2 = np.hypot(w[..., 0], w[..., 1] - 16.0) <= 5.0
    join = (np.hypot(w[..., 0], w[..., 2] - 36.0) <= 5.0) & (w[..., 1] >= 0) & (w[..., 1] <= 16.0)
    mask = (c1 | c2 | join) & (w[..., 2] <= 36.0 + 5.0)
    a = np.linspace(0.0, np.pi, 20)
    line = np.vstack([np.column_stack([np.zeros(20), np.zeros(20), np.linspace(2.0, 36.0, 20)]),
                      np.column_stack([np.zeros(20), 8.0 - 8.0 * np.cos(a), 36.0 + 0.01 * np.sin(a)])[1:],
                      np.column_stack([np.zeros(20), np.full(20, 16.0), np.linspace(36.0, 2.0, 20)])[1:]])
    s, p, t = af.section_planes(line, 30)
    areas, _ = af.plane_sections(mask, aff, line, s, p, t)
    legs = (p[:, 2] < 28.0)
    np.testing.assert_allclose(areas[legs], np.pi * 25.0, rtol=0.05)


def test_partial_volume_area_of_a_thick_slice_cylinder():
    # a cylinder of radius 8 mm along y imaged with 6 mm slices along x (box average) and 1.875 mm in-plane
    # (block means), tissue 0.6 around: the air fraction summed over the blur's reach gives pi r^2
    from workbench.imaging.volume import Volume

    fine, r = 0.375, 8.0
    shape = (96, 160, 96)
    aff = _grid((-18.0, -30.0, -18.0), shape, fine)
    w = _world(aff, shape)
    air = np.hypot(w[..., 0] + 0.7, w[..., 2] - 0.4) <= r
    img = np.where(air, 0.0, 0.6).astype(np.float32)
    # 6 mm slabs along x (16 fine voxels) and 1.875 mm in-plane (5 fine voxels)
    ax = img.reshape(6, 16, 160, 96).mean(axis=1)
    stack = ax.reshape(6, 32, 5, 96).mean(axis=2)
    stack = stack[:, :, : 95].reshape(6, 32, 19, 5).mean(axis=3)
    saff = np.diag([6.0, 1.875, 1.875, 1.0])
    saff[:3, 3] = np.array([-18.0, -30.0, -18.0]) + np.array([3.0, 0.9375, 0.9375]) - fine / 2
    vol_stack = Volume(stack.astype(np.float32), saff, {})
    gaff = _grid((-18.0, -30.0, -18.0), (38, 64, 38), 0.9375)
    vol = af.resample_to(vol_stack, gaff, (38, 64, 38))
    thr = 0.1
    mask = np.asarray(vol.data) < thr
    voxel = np.array([6.0, 1.875, 1.875])
    line = np.column_stack([np.full(10, -0.7), np.linspace(-20.0, 20.0, 10), np.full(10, 0.4)])
    s, p, t = af.section_planes(line, 5)

    def areas_with(reach_voxels: float) -> np.ndarray:
        support = reach_voxels * voxel
        reach = af.partial_volume_reach(mask, gaff, support)
        frac = af.air_fraction(vol, mask, support)
        return af.plane_sections(mask, gaff, line, s, p, t, fraction=frac, reach=reach)[0]

    # the whole blur from the thresholded core (1.5 voxels beyond the wall, the core up to 1.5 inside it)
    np.testing.assert_allclose(areas_with(3.0), np.pi * r**2, rtol=0.04)
    # the default reach (1.5 voxels from the core) leaves out the far tail of the 6 mm slices: 5-10 % low
    low = areas_with(af.PV_REACH) / (np.pi * r**2)
    assert np.all((low > 0.90) & (low < 0.96))
    # the thresholded core alone misses most of the thick slices' partial volume
    core, _ = af.plane_sections(mask, gaff, line, s, p, t)
    assert np.all(core < 0.85 * np.pi * r**2)


def test_partial_volume_reach_is_an_ellipsoid():
    aff = _grid((0.0, 0.0, 0.0), (41, 41, 41), 0.5)
    m = np.zeros((41, 41, 41), dtype=bool)
    m[20, 20, 20] = True
    reach = af.partial_volume_reach(m, aff, np.array([6.0, 2.0, 2.0]))
    # semi-axes 6, 2, 2 mm: 12 voxels along x, 4 along y and z either side
    assert reach[8, 20, 20] and not reach[7, 20, 20]
    assert reach[20, 16, 20] and not reach[20, 15, 20]
    assert reach.sum() == pytest.approx(4 / 3 * np.pi * 6 * 2 * 2 / 0.125, rel=0.1)
