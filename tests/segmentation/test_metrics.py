"""Metrics against analytic values for spheres."""

from __future__ import annotations

import numpy as np
from scipy.integrate import quad

from workbench.imaging.volume import Volume
from workbench.segmentation import metrics as M
from workbench.segmentation.remesh import sphere_mesh


def _grid(spacing: float = 0.4, half: float = 16.0) -> Volume:
    n = int(round(2 * half / spacing)) + 1
    affine = np.diag([spacing, spacing, spacing, 1.0])
    affine[:3, 3] = -half
    return Volume(np.zeros((n, n, n), dtype=np.uint8), affine)


def test_rasterized_sphere_volume_and_dice_of_offset_spheres():
    like = _grid()
    v, f = sphere_mesh(4002)
    R, d = 10.0, 4.0
    a = M.rasterize(v * R, f, like)
    b = M.rasterize(v * R + [d, 0, 0], f, like)
    vox = float(np.prod(like.spacing))
    assert abs(a.data.sum() * vox / (4 / 3 * np.pi * R**3) - 1) < 0.01
    analytic = (2 * R - d) ** 2 * (4 * R + d) / (16 * R**3)  # lens volume / sphere volume
    assert abs(M.dice(a, b) - analytic) < 0.01
    assert M.dice(a, a) == 1.0


def test_mhd_of_concentric_spheres_is_radius_difference():
    v, f = sphere_mesh(2562)
    assert abs(M.mhd(v * 10.0, v * 12.0, f, f) - 2.0) < 0.02
    assert abs(M.mean_surface_distance(v * 10.0, v * 12.0, f, f) - 2.0) < 0.02
    assert abs(M.hd95(v * 10.0, v * 12.0, f, f) - 2.0) < 0.02


def test_mhd_of_offset_spheres_matches_integral():
    R, d = 10.0, 3.0
    # mean over a uniform sphere of the distance to a sphere of the same radius offset by d
    expected = quad(lambda u: abs(np.sqrt(R * R + d * d - 2 * R * d * u) - R) / 2.0, -1.0, 1.0)[0]
    v, f = sphere_mesh(6000)
    got = M.mhd(v * R, v * R + [0, 0, d], f, f)
    assert abs(got - expected) < 0.02 * expected
    # vertex-set version (the thesis' definition) is larger or equal
    assert M.mhd(v * R, v * R + [0, 0, d]) >= got - 1e-9
