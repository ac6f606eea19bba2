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
