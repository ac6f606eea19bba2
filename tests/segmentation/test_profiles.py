"""Profiles and the NCC shift search on hand-built edges."""

from __future__ import annotations

import numpy as np

from workbench.imaging.volume import Volume
from workbench.segmentation import profiles as pr


def _edge_volume(edge_x: float, spacing: float = 1.0) -> Volume:
    shape = (60, 12, 12)
    affine = np.diag([spacing, spacing, spacing, 1.0])
    affine[:3, 3] = [-30 * spacing, -6 * spacing, -6 * spacing]
    x = (np.arange(shape[0]) * spacing + affine[0, 3])[:, None, None]
    data = np.broadcast_to(1.0 / (1.0 + np.exp(-(x - edge_x) / 0.8)), shape).astype(np.float32)
    return Volume(np.ascontiguousarray(data), affine)


def test_ncc_search_finds_a_shifted_edge():
    src = pr.feature_volume(_edge_volume(0.0), "gradient_magnitude", 1.0)
    for true_shift in (-4, -1, 0, 2, 3):
        tgt = pr.feature_volume(_edge_volume(float(true_shift)), "gradient_magnitude", 1.0)
        pts = np.array([[0.0, 0.0, 0.0], [0.0, 1.5, -2.0]])
        nrm = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
        L, s, h = 15, 5, 1.0
        ref, _ = pr.sample_profiles(src, pts, nrm, pr.profile_offsets(L, h))
        cur, valid = pr.sample_profiles(tgt, pts, nrm, pr.profile_offsets(L, h, pad=s))
        scores = pr.ncc_scores(ref, pr.windows(cur, L))
        best, ok = pr.best_shifts(scores, pr.windows(valid, L).all(axis=2), 0.0)
        assert ok.all()
        assert np.all(best - s == true_shift), (true_shift, best - s)


def test_best_shifts_threshold_ties_and_invalid_windows():
    """Hand-made scores of 4 vertices over shifts -2..2: the best valid, finite score wins, ties go to the
    smaller shift, and a vertex whose best score is below min_similarity gets no force."""
    nan = np.nan
    scores = np.array([[0.1, 0.7, 0.2, 0.3, 0.0],     # best 0.7 at shift -1
                       [0.6, 0.1, 0.2, 0.6, 0.1],     # tie 0.6 at -2 and +1: the smaller shift, +1
                       [0.9, nan, 0.4, 0.1, 0.95],    # 0.95 at +2 lies in an invalid window: 0.9 at -2
                       [nan, nan, nan, nan, nan]])    # nothing to compare
    valid = np.ones((4, 5), dtype=bool)
    valid[2, 4] = False
    best, ok = pr.best_shifts(scores, valid, 0.2)
    assert list(best[:3] - 2) == [-1, 1, -2] and list(ok) == [True, True, True, False]
    _, ok = pr.best_shifts(scores, valid, 0.65)  # the protocol's NCC threshold
    assert list(ok) == [True, False, True, False]
    _, ok = pr.best_shifts(scores, valid, 0.91)
    assert not ok.any()


def test_builtin_ncc_equals_pearson_correlation():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(4, 9))
    wins = rng.normal(size=(4, 3, 9))
    got = pr.ncc_scores(ref, wins)
    for i in range(4):
        for k in range(3):
            assert np.isclose(got[i, k], np.corrcoef(ref[i], wins[i, k])[0, 1])
    flat = pr.ncc_scores(np.ones((1, 9)), wins[:1])
    assert np.all(np.isnan(flat))


def test_compiled_sampling_matches_volume_sampling():
    rng = np.random.default_rng(1)
    data = rng.normal(size=(10, 11, 12)).astype(np.float32)
    affine = np.array([[0.9, 0.1, 0, -3], [0, 1.1, 0, -4], [0.05, 0, 0.8, -2], [0, 0, 0, 1.0]])
    vol = Volume(data, affine)
    pts = vol.voxel_to_world(rng.uniform(1, 8, size=(20, 3)))
    nrm = rng.normal(size=(20, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    off = pr.profile_offsets(7, 0.7, pad=2)
    for kind in ("intensity", "gradient_magnitude", "directional"):
        f = pr.feature_volume(vol, kind, 0.0)
        a, va = pr.sample_profiles(f, pts, nrm, off)
        b, vb = pr.sample_profiles_reference(f, pts, nrm, off)
        assert np.array_equal(va, vb)
        assert np.allclose(a[va], b[vb], atol=1e-9)
    # an independent point: plain Volume.sample on the intensity
    f = pr.feature_volume(vol, "intensity", 0.0)
    a, va = pr.sample_profiles(f, pts, nrm, off)
    xyz = pts[:, None, :] + off[None, :, None] * nrm[:, None, :]
    ref = vol.sample(xyz)
    assert np.allclose(a[va], ref[va], atol=1e-6)


def test_sphere_normals_point_outward():
    from workbench.segmentation.remesh import sphere_mesh

    v, f = sphere_mesh(200)
    n = pr.vertex_normals(v * 5, f, pr.vertex_face_matrix(200, f))
    assert np.all(np.einsum("ij,ij->i", n, v) > 0.98)
