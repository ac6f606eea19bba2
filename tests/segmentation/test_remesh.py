"""Remeshing to a vertex count and validation of surfaces."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from workbench.errors import InputError
from workbench.segmentation.geometry import mesh_volume
from workbench.segmentation.remesh import check_closed_surface, remesh, sphere_mesh


def test_remesh_ellipsoid_to_exact_count_watertight_on_surface():
    v, f = sphere_mesh(5000)
    axes = np.array([30.0, 20.0, 15.0])
    v = v * axes + [5.0, -3.0, 2.0]
    out_v, out_f = remesh(v, f, 2502)
    assert out_v.shape == (2502, 3)
    assert out_f.shape == (2 * 2502 - 4, 3)
    check_closed_surface(out_v, out_f)  # raises if not watertight/oriented
    assert trimesh.Trimesh(out_v, out_f, process=False).is_watertight
    # vertices lie on the ellipsoid (up to the input's own faceting)
    rho = np.linalg.norm((out_v - [5.0, -3.0, 2.0]) / axes, axis=1)
    assert np.all(np.abs(rho - 1) < 0.01)
    assert abs(mesh_volume(out_v, out_f) / (4 / 3 * np.pi * axes.prod()) - 1) < 0.01
    # edge lengths are fairly even
    e = np.linalg.norm(out_v[out_f[:, 0]] - out_v[out_f[:, 1]], axis=1)
    assert e.max() / e.mean() < 3.0


def test_non_watertight_surface_is_refused():
    v, f = sphere_mesh(100)
    with pytest.raises(InputError, match="watertight"):
        check_closed_surface(v, f[:-1])


def test_inward_surface_is_reoriented():
    v, f = sphere_mesh(100)
    _, f2 = check_closed_surface(v, f[:, ::-1])
    assert mesh_volume(v, f2) > 0


def test_torus_cannot_be_remeshed_radially():
    t = trimesh.creation.torus(20.0, 5.0)
    with pytest.raises(InputError, match="star-shaped"):
        remesh(np.asarray(t.vertices), np.asarray(t.faces), 500)


def test_folded_triangles_are_untangled_on_the_surface():
    """Where the radial projection grazes a surface that is not quite star-shaped, a few remeshed
    triangles fold. Folds made by hand (two neighbouring vertices swapped, at three places of an
    ellipsoid's remeshed surface) are untangled: no face folded, the vertices back on the ellipsoid."""
    from workbench.segmentation import remesh as R
    from workbench.segmentation.geometry import SurfaceLocator

    v, f = sphere_mesh(5000)
    axes = np.array([30.0, 20.0, 15.0])
    v = v * axes
    x, sf = remesh(v, f, 1002)
    loc = SurfaceLocator(v, f)
    lap = R._umbrella(1002, sf)
    assert not R._folded(x, sf, v, f, loc).any()
    tangled = x.copy()
    for a in (10, 400, 800):
        b = sf[np.nonzero((sf == a).any(axis=1))[0][0]]
        b = int(b[b != a][0])
        tangled[[a, b]] = tangled[[b, a]]
    assert R._folded(tangled, sf, v, f, loc).sum() >= 6
    out, bad = R._repair_folds(tangled, sf, lap, v, f, loc)
    assert not bad.any()
    rho = np.linalg.norm(out / axes, axis=1)
    assert np.all(np.abs(rho - 1) < 0.01)
    # only the neighbourhoods of the folds moved
    moved = np.linalg.norm(out - x, axis=1) > 1e-9
    assert moved.sum() < 0.2 * x.shape[0]


