"""Node optimisation of mixed meshes (workbench.meshing.optimise): validity, quality gain, surface nodes kept
on an analytic sphere."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from workbench.geometry import boundary_faces
from workbench.meshing.mixed import MeshTopology, mesh_surface
from workbench.meshing.optimise import frame, optimise_nodes
from workbench.meshing.quality import jacobian_ratio, quality_table, scaled_jacobians

R = 14.0  # sphere radius, mm


def _sphere_locate(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    return R * n, n


@pytest.fixture(scope="module")
def distorted():
    """A small mixed mesh of a sphere (all four types), its boundary nodes exactly on the analytic sphere
    (those that can get there with every element valid; the others stay fixed), its inner nodes randomly
    displaced (every element still valid). Returns mesh, topology, positions, on-sphere nodes, fixed nodes."""
    s = trimesh.creation.icosphere(4, radius=R)
    res = mesh_surface(s.vertices, s.faces, 5.0, wedge_min_jr=0.0, optimise_iterations=4)
    mesh = res.mesh
    faces, _ = boundary_faces(mesh.cells)
    surf = np.zeros(mesh.n_nodes, dtype=bool)
    surf[faces[faces >= 0]] = True
    topo = MeshTopology(mesh.n_nodes, mesh.cells)
    target = mesh.nodes.copy()
    target[surf] = _sphere_locate(target[surf])[0]
    x = topo.move_valid(mesh.nodes, target, surf, min_quality=0.05)
    on = surf & (np.abs(np.linalg.norm(x, axis=1) - R) < 1e-9)
    fixed = surf & ~on
    assert np.all(topo.shape_quality(x) > 0)
    rng = np.random.default_rng(3)
    inner = np.flatnonzero(~surf)  # the boundary nodes are not displaced
    noisy = x.copy()
    noisy[inner] += rng.normal(scale=1.5, size=(len(inner), 3))
    # each inner node goes as far toward its random position as leaves its elements valid
    x = topo.move_valid(x, noisy, ~surf, min_quality=0.05)
    assert np.all(topo.shape_quality(x) > 0)
    return mesh, topo, x, on, fixed


def _jr_stats(x, cells):
    jr = np.concatenate([jacobian_ratio(x, c, t) for t, c in cells.items() if t != "tet4"])
    return float(jr.min()), float(jr.mean())


def test_distorted_mesh_has_every_type(distorted):
    mesh, _, _, on, fixed = distorted
    assert all(len(mesh.cells.get(t, [])) > 0 for t in ("tet4", "pyr5", "wedge6", "hex8"))
    assert on.sum() > 50 and (~on & ~fixed).sum() > 10


def test_optimisation_keeps_every_element_valid_and_raises_the_jacobian_ratio(distorted):
    mesh, topo, x0, surf, fixed = distorted
    x = optimise_nodes(topo, x0, fixed, surf, _sphere_locate, 8, 0.5)
    assert np.all(topo.shape_quality(x) > 0)
    for t, c in mesh.cells.items():
        assert np.all(scaled_jacobians(x, c, t) > 0), t
    assert sum(r.inverted for r in quality_table(mesh.with_nodes(x))) == 0
    min0, mean0 = _jr_stats(x0, mesh.cells)
    min1, mean1 = _jr_stats(x, mesh.cells)
    assert min1 > min0
    assert mean1 > mean0 + 0.02
    # the worst scaled Jacobian of the mesh does not get worse either
    assert topo.quality(x).min() >= topo.quality(x0).min() - 1e-12


def test_surface_nodes_stay_on_the_sphere_and_fixed_nodes_stay(distorted):
    mesh, topo, x0, surf, fixed = distorted
    fixed = fixed.copy()
    fixed[np.flatnonzero(~surf & ~fixed)[::3]] = True
    x = optimise_nodes(topo, x0, fixed, surf, _sphere_locate, 6, 0.5)
    assert np.allclose(np.linalg.norm(x[surf], axis=1), R, atol=1e-9)
    assert np.array_equal(x[fixed], x0[fixed])
    assert np.abs(x[surf] - x0[surf]).max() > 0  # the surface nodes did slide along the sphere


def test_balanced_weights_favour_the_few_types(distorted):
    """With the balanced weights, wedges and pyramids (the minority next to many tetrahedra) gain at least
    as much as with every element weighed alike."""
    mesh, topo, x0, surf, free = distorted
    xb = optimise_nodes(topo, x0, free, surf, _sphere_locate, 8, 0.5, type_weights="balanced")
    xu = optimise_nodes(topo, x0, free, surf, _sphere_locate, 8, 0.5, type_weights=None)
    few = {t: c for t, c in mesh.cells.items() if t in ("pyr5", "wedge6")}
    assert _jr_stats(xb, few)[1] >= _jr_stats(xu, few)[1] - 1e-3


def test_frame_is_orthonormal_and_mirror_invariant():
    for k in range(5):
        d = frame(k)
        assert np.allclose(d[:3] @ d[:3].T, np.eye(3))
        mirrored = d * [-1.0, 1.0, 1.0]
        # every mirrored direction is one of the frame's
        assert np.all(np.min(np.linalg.norm(mirrored[:, None] - d[None], axis=2), axis=1) < 1e-12)


def test_default_mesh_meets_the_wedge_threshold_and_is_valid():
    s = trimesh.creation.icosphere(4, radius=1.0)
    s.vertices *= [30.0, 22.0, 20.0]
    res = mesh_surface(s.vertices, s.faces, 5.0)
    rows = {r.cell_type: r for r in res.quality}
    assert sum(r.inverted for r in res.quality) == 0
    assert rows["wedge6"].count > 0 and rows["pyr5"].count > 0
    assert rows["wedge6"].mean >= 0.8 and rows["pyr5"].mean >= 0.8
    assert res.stats["mean_surface_gap"] < 0.5
