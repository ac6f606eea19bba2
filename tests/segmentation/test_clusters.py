"""Cluster fits against hand-made rotations and an independent weighted Kabsch solver (scipy)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from workbench.segmentation.clusters import build_clusters, fit_goals, proper_rotations, single_cluster
from workbench.segmentation.remesh import sphere_mesh


def test_single_cluster_recovers_known_rotation_and_translation():
    rng = np.random.default_rng(1)
    x0 = rng.normal(size=(40, 3)) * [3.0, 2.0, 1.0]
    r = Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix()
    t = np.array([1.0, -2.0, 0.5])
    y = x0 @ r.T + t
    goals, rots, trans = fit_goals(single_cluster(40), y, x0)
    assert np.allclose(rots[0], r, atol=1e-12)
    assert np.allclose(trans[0], t, atol=1e-12)
    assert np.allclose(goals, y, atol=1e-12)


def test_rotation_is_proper_for_a_mirrored_target():
    rng = np.random.default_rng(2)
    x0 = rng.normal(size=(30, 3))
    y = x0 * np.array([-1.0, 1.0, 1.0])  # a reflection: the best proper rotation has det +1
    _, rots, _ = fit_goals(single_cluster(30), y, x0)
    assert np.isclose(np.linalg.det(rots[0]), 1.0)
    a = np.diag([-1.0, 2.0, 3.0])[None]
    assert np.isclose(np.linalg.det(proper_rotations(a)[0]), 1.0)


def test_weighted_fit_matches_scipy_kabsch():
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=(25, 3))
    y = x0 + 0.2 * rng.normal(size=(25, 3))
    w = rng.uniform(0.5, 5.0, 25)
    goals, rots, trans = fit_goals(single_cluster(25), y, x0, w)
    cx = (w[:, None] * x0).sum(0) / w.sum()
    cy = (w[:, None] * y).sum(0) / w.sum()
    rot, _ = Rotation.align_vectors(y - cy, x0 - cx, weights=w)
    assert np.allclose(rots[0], rot.as_matrix(), atol=1e-10)
    assert np.allclose(goals, (x0 - cx) @ rot.as_matrix().T + cy, atol=1e-10)


def test_overlapping_clusters_reproduce_a_global_rigid_motion():
    v, f = sphere_mesh(400)
    v = v * 10.0
    cl = build_clusters(v, f, 30, 3.0)
    assert cl.n_clusters == 30
    assert np.all(cl.counts >= 1)
    assert cl.membership.sum() > 400  # clusters overlap
    r = Rotation.from_rotvec([0.0, 0.4, 0.1]).as_matrix()
    y = v @ r.T + [2.0, 0.0, -1.0]
    goals, rots, _ = fit_goals(cl, y, v)
    assert np.allclose(goals, y, atol=1e-9)
    assert np.allclose(rots, r[None], atol=1e-9)


def test_similarity_fit_recovers_scale():
    rng = np.random.default_rng(4)
    x0 = rng.normal(size=(30, 3))
    r = Rotation.from_rotvec([0.1, 0.2, -0.3]).as_matrix()
    y = 1.3 * x0 @ r.T + [0.5, 0.0, 2.0]
    goals, lin, _ = fit_goals(single_cluster(30), y, x0, scaling=True)
    assert np.allclose(lin[0], 1.3 * r, atol=1e-10)
    assert np.allclose(goals, y, atol=1e-10)
