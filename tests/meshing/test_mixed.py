"""Mixed-element meshing of closed surfaces: validity, conformity, surface fit, volume."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from workbench.errors import InputError
from workbench.geometry import boundary_faces, triangulate_faces
from workbench.meshing.mixed import mesh_surface
from workbench.meshing.quality import (
    corner_jacobians,
    element_volumes,
    format_quality_table,
    jacobian_ratio,
    tet_aspect_ratio,
)


@pytest.fixture(scope="module")
def ellipsoid():
    s = trimesh.creation.icosphere(4, radius=1.0)
    s.vertices *= [30.0, 22.0, 20.0]  # tongue-sized semi-axes, mm
    return s


@pytest.fixture(scope="module")
def ellipsoid_mesh(ellipsoid):
    return mesh_surface(ellipsoid.vertices, ellipsoid.faces, 5.0)


def test_reference_elements_have_unit_quality():
    cube = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    assert np.allclose(corner_jacobians(cube, np.arange(8)[None], "hex8"), 1.0)
    sheared = cube.copy()
    sheared[4:, 0] += 1.0  # shear: corner Jacobians stay 1 (volume-preserving), JR = 1
    assert np.allclose(jacobian_ratio(sheared, np.arange(8)[None], "hex8"), 1.0)
    pushed = cube.copy()
    pushed[6] = [0.9, 0.9, 0.9]  # one corner pushed in
    # by hand: the corner at node 6 has det((.1,-.9,.1), (-.9,.1,.1), (.1,.1,-.9)) = 0.70, its three
    # neighbours' corners 0.9, the other four 1 -> JR = 0.7
    jr = jacobian_ratio(pushed, np.arange(8)[None], "hex8")[0]
    assert np.isclose(jr, 0.70)
    assert np.allclose(np.sort(corner_jacobians(pushed, np.arange(8)[None], "hex8")[0]), [0.7, 0.9, 0.9, 0.9, 1, 1, 1, 1])
    regular = np.array([[1, 1, 1], [-1, 1, -1], [1, -1, -1], [-1, -1, 1]], float)
    assert np.isclose(tet_aspect_ratio(regular, np.array([[0, 1, 2, 3]]))[0], 1.0, atol=1e-3)


def test_optimisation_brings_a_tetrahedron_back_to_regular():
    """One free apex over a fixed equilateral base: the optimum of 1 / AR is the regular tetrahedron's apex
    (AR = 1), on the side the apex started on; a node held on a plane by its projection stays on it."""
    from workbench.meshing.mixed import MeshTopology

    base = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, np.sqrt(3) / 2, 0.0]])
    apex = np.array([0.5, np.sqrt(3) / 6, np.sqrt(2.0 / 3.0)])
    x = np.vstack([base, apex + [0.3, -0.2, 0.25]])
    tets = np.array([[0, 1, 2, 3]])
    topo = MeshTopology(4, {"tet4": tets})
    assert tet_aspect_ratio(x, tets)[0] > 1.1
    fixed = np.array([True, True, True, False])
    y = topo.optimise(x, fixed, np.zeros(4, dtype=bool), lambda p: p, iterations=40, step=0.2)
    assert np.array_equal(y[:3], base)
    assert np.linalg.norm(y[3] - apex) < 0.01
    assert tet_aspect_ratio(y, tets)[0] < 1.001
    # the same apex held on the plane z = 0.5 by its projection: it stays there, over the base's centroid
    on_plane = np.array([False, False, False, True])
    x[3, 2] = 0.5
    z = topo.optimise(x, fixed, on_plane, lambda p: p * [1, 1, 0] + [0, 0, 0.5], iterations=40, step=0.2)
    assert np.allclose(z[3], [0.5, np.sqrt(3) / 6, 0.5], atol=0.01)


def test_optimisation_improves_the_quality_table(ellipsoid):
    """The final optimisation lowers the tetrahedra's mean AR and raises the pyramids' and wedges' mean
    JR, inverts nothing and keeps the boundary on the surface; with ``keep_hexes`` the regular
    hexahedra stay as they were."""
    plain = mesh_surface(ellipsoid.vertices, ellipsoid.faces, 5.0, optimise_iterations=0)
    best = mesh_surface(ellipsoid.vertices, ellipsoid.faces, 5.0)
    kept = mesh_surface(ellipsoid.vertices, ellipsoid.faces, 5.0, keep_hexes=True)
    rows = [{r.cell_type: r for r in m.quality} for m in (plain, best, kept)]
    assert rows[1]["tet4"].mean < rows[0]["tet4"].mean - 0.1
    for t in ("pyr5", "wedge6"):
        assert rows[1][t].mean > rows[0][t].mean, t
    assert rows[2]["hex8"].mean == pytest.approx(rows[0]["hex8"].mean, abs=1e-12)
    for m in (best, kept):
        assert m.stats["inverted"] == 0
        once, _ = boundary_faces(m.mesh.cells)
        nodes = np.unique(once[once >= 0])
        d = np.abs(trimesh.proximity.signed_distance(ellipsoid, m.mesh.nodes[nodes]))
        assert np.median(d) < 1e-6


def test_mesh_is_valid_and_uses_all_four_types(ellipsoid_mesh):
    m = ellipsoid_mesh.mesh
    counts = m.counts()
    assert all(counts[t] > 0 for t in ("hex8", "wedge6", "pyr5", "tet4")), counts
    for t, conn in m.cells.items():
        assert corner_jacobians(m.nodes, conn, t).min() > 0, t
    table = format_quality_table(ellipsoid_mesh.quality)
    assert "hexahedra" in table and "tetrahedra" in table


def test_mesh_is_conforming_and_its_boundary_lies_on_the_surface(ellipsoid, ellipsoid_mesh):
    m = ellipsoid_mesh.mesh
    once, over = boundary_faces(m.cells)
    assert over == 0
    nodes = np.unique(once[once >= 0])
    # the faces used once are exactly the outer boundary: a closed surface whose nodes sit on the ellipsoid
    d = np.abs(trimesh.proximity.signed_distance(ellipsoid, m.nodes[nodes]))
    assert np.median(d) < 1e-6
    assert np.mean(d) < 0.3  # mm, at 5 mm elements
    surf = trimesh.Trimesh(m.nodes, triangulate_faces(once), process=True)
    assert surf.is_watertight
    # outward: the enclosed volume is positive and that of the elements (to the split of the boundary's
    # slightly warped quads along one diagonal)
    assert surf.is_winding_consistent
    assert surf.volume == pytest.approx(element_volumes(m).sum(), rel=1e-3)


def test_volume_matches_the_surface(ellipsoid, ellipsoid_mesh):
    vol = element_volumes(ellipsoid_mesh.mesh).sum()
    analytic = 4.0 / 3.0 * np.pi * 30 * 22 * 20
    assert abs(vol - analytic) / analytic < 0.03
    assert abs(vol - ellipsoid.volume) / ellipsoid.volume < 0.03


def test_box_with_sharp_edges_is_meshed_validly():
    box = trimesh.creation.box(extents=[20.0, 15.0, 10.0])
    res = mesh_surface(box.vertices, box.faces, 2.5)
    vol = element_volumes(res.mesh).sum()
    assert abs(vol - 3000.0) / 3000.0 < 0.05  # sharp edges are rounded by the closest-point projection
    assert res.stats["inverted"] == 0
    assert res.stats["mean_surface_gap"] < 0.25
    hex_jr = jacobian_ratio(res.mesh.nodes, res.mesh.cells["hex8"], "hex8")
    assert hex_jr.min() > 0.3


def test_finer_elements_fit_better(ellipsoid):
    coarse = mesh_surface(ellipsoid.vertices, ellipsoid.faces, 6.0)
    fine = mesh_surface(ellipsoid.vertices, ellipsoid.faces, 3.0)
    assert fine.mesh.n_elements > 3 * coarse.mesh.n_elements
    ev = [abs(element_volumes(r.mesh).sum() - ellipsoid.volume) for r in (coarse, fine)]
    assert ev[1] < ev[0]


def test_deterministic(ellipsoid):
    a = mesh_surface(ellipsoid.vertices, ellipsoid.faces, 6.0)
    b = mesh_surface(ellipsoid.vertices, ellipsoid.faces, 6.0)
    assert np.array_equal(a.mesh.nodes, b.mesh.nodes)


@pytest.mark.parametrize("size", [0.0, -1.0, float("nan"), 1000.0])
def test_bad_element_size(ellipsoid, size):
    with pytest.raises(InputError, match="element size"):
        mesh_surface(ellipsoid.vertices, ellipsoid.faces, size)


def test_plugin_is_registered():
    from workbench.registry import registry

    mesher = registry().get("fe_meshers", "mixed")
    s = trimesh.creation.icosphere(3, radius=12.0)
    m = mesher.mesh(s.vertices, s.faces, 4.0)
    assert m.n_elements > 0
