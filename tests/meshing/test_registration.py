"""FE registration (alignment, B-spline lattices, repair) against known transforms and targets."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from workbench.fem.mesh import Mesh
from workbench.meshing.ffd import INJECTIVE_BOUND, Lattice
from workbench.meshing.mixed import mesh_surface
from workbench.meshing.quality import corner_jacobians, jacobian_ratio
from workbench.meshing.registration import register_mesh, repair_mesh, similarity_from_landmarks


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_similarity_from_landmarks_recovers_a_known_transform():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(10, 3)) * 20
    r = _rotation([1, 2, 3], 0.7)
    dst = 1.3 * src @ r.T + [4.0, -2.0, 7.0]
    t = similarity_from_landmarks(src, dst)
    assert np.allclose(t[:3, :3], 1.3 * r, atol=1e-10)
    assert np.allclose(t[:3, 3], [4.0, -2.0, 7.0], atol=1e-9)


def test_bspline_weights_partition_unity_and_reproduce_translation():
    lat = Lattice.covering(np.zeros(3), np.full(3, 10.0), 2.5)
    pts = np.random.default_rng(2).uniform(0, 10, size=(200, 3))
    w = lat.weights(pts)
    assert np.allclose(np.asarray(w.sum(axis=1)).ravel(), 1.0)
    c = np.tile([1.0, -2.0, 0.5], (lat.n_control, 1))
    assert np.allclose(w @ c, [1.0, -2.0, 0.5])
    # derivative weights: a linear control field x -> 0.1 x gives gradient 0.1 along x
    cp = lat.origin + lat.spacing * np.stack(np.meshgrid(*[np.arange(n) for n in lat.shape], indexing="ij"), -1).reshape(-1, 3)
    lin = np.zeros_like(cp)
    lin[:, 0] = 0.1 * cp[:, 0]
    assert np.allclose(lat.weights(pts, 0) @ lin[:, 0], 0.1)


def test_clamped_lattice_is_injective():
    lat = Lattice.covering(np.zeros(3), np.full(3, 20.0), 5.0)
    rng = np.random.default_rng(3)
    c = rng.uniform(-1, 1, size=(lat.n_control, 3)) * INJECTIVE_BOUND * lat.spacing * 0.999
    pts = rng.uniform(0, 20, size=(3000, 3))
    assert lat.jacobian_determinants(pts, c).min() > 0
    # beyond the bound folding can occur: the bound is what keeps it safe
    c_big = rng.uniform(-1, 1, size=(lat.n_control, 3)) * 2.0 * lat.spacing
    assert lat.jacobian_determinants(pts, c_big).min() < 0


def test_repair_restores_positive_jacobians_with_bounded_motion():
    grid = np.stack(np.meshgrid(np.arange(3.0), np.arange(3.0), np.arange(2.0), indexing="ij"), -1).reshape(-1, 3)

    def nid(i, j, k):
        return (i * 3 + j) * 2 + k

    hexes = []
    for i in range(2):
        for j in range(2):
            hexes.append([nid(i, j, 0), nid(i + 1, j, 0), nid(i + 1, j + 1, 0), nid(i, j + 1, 0),
                          nid(i, j, 1), nid(i + 1, j, 1), nid(i + 1, j + 1, 1), nid(i, j + 1, 1)])
    mesh = Mesh(grid, {"hex8": np.array(hexes)})
    bad = grid.copy()
    bad[nid(1, 1, 1)] += [1.08, 1.08, 0.0]  # pushes the centre top node past the corner element's diagonal
    broken = mesh.with_nodes(bad)
    assert corner_jacobians(broken.nodes, broken.cells["hex8"], "hex8").min() < 0
    fixed = np.zeros(len(grid), dtype=bool)
    fixed[[nid(i, j, k) for i in (0, 2) for j in (0, 2) for k in (0, 1)]] = True
    repaired, steps = repair_mesh(broken, fixed=fixed, max_step=0.1, max_steps=50)
    assert steps <= 50
    assert corner_jacobians(repaired.nodes, repaired.cells["hex8"], "hex8").min() > 0
    assert jacobian_ratio(repaired.nodes, repaired.cells["hex8"], "hex8").min() >= 1 / 30
    motion = np.linalg.norm(repaired.nodes - broken.nodes, axis=1)
    assert motion.max() <= 0.1 * steps + 1e-9
    assert np.all(motion[fixed] == 0)


@pytest.fixture(scope="module")
def generic():
    s = trimesh.creation.icosphere(4, radius=1.0)
    s.vertices *= [30.0, 22.0, 20.0]
    return mesh_surface(s.vertices, s.faces, 5.0).mesh


def test_registration_to_a_deformed_rotated_target(generic):
    t = trimesh.creation.icosphere(4, radius=1.0)
    v = t.vertices * [26.0, 25.0, 18.0]
    v[:, 2] += 4.0 * np.exp(-((v[:, 0] - 10.0) ** 2) / 200.0)  # a bump on the top
    v = v @ _rotation([0, 0, 1], 0.3).T + [5.0, -3.0, 2.0]
    res = register_mesh(generic, v, t.faces, iterations=4)
    assert res.surface_distance_mean < 1.0  # mm (issue target), here about 0.2 mm
    for tp, conn in res.mesh.cells.items():
        assert corner_jacobians(res.mesh.nodes, conn, tp).min() > 0, tp
    assert res.repair_steps <= 50
    # the alignment found the rotation about z (principal axes nearest the identity + ICP)
    r = res.similarity[:3, :3] / np.cbrt(np.linalg.det(res.similarity[:3, :3]))
    assert abs(np.arctan2(r[1, 0], r[0, 0]) - 0.3) < 0.15


def test_registration_with_landmarks_uses_them(generic):
    t = trimesh.creation.icosphere(4, radius=1.0)
    r = _rotation([0, 0, 1], 2.5)  # beyond what principal axes near the identity would pick
    v = (t.vertices * [30.0, 22.0, 20.0]) @ r.T
    src_lm = np.array([[30.0, 0, 0], [0, 22.0, 0], [0, 0, 20.0], [-30.0, 0, 0]])
    res = register_mesh(generic, v, t.faces, landmarks=(src_lm, src_lm @ r.T), spacings=(20.0,), iterations=2)
    assert np.allclose(res.similarity[:3, :3], r, atol=1e-2)  # landmarks, then ICP on the faceted mesh
    assert res.surface_distance_mean < 0.5
