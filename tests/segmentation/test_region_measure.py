"""The "region" similarity measure: an appearance model of the tongue's interior (inward and strong
outward moves) with the NCC profile match deciding the other outward moves."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.segmentation import EngineParams, SegmentationModel, SourceModel
from workbench.segmentation import metrics as M
from workbench.segmentation import profiles as pr
from workbench.segmentation.remesh import sphere_mesh
from workbench.segmentation.synthetic import blob_pair, blob_subject

SMALL = dict(clusters=40, radius_mm=4.0, profile_length=20, search_range=3, similarity="region")


def _sphere_model(radius_mm: float, **kw):
    """A bright ball of radius 10 mm (intensity 1, no noise, sharp edge) and a sphere mesh of ``radius_mm``."""
    subject = blob_subject(shape=(48, 48, 48), semi_axes=(10.0, 10.0, 10.0), noise=0.0, neighbour=False)
    v, f = sphere_mesh(642)
    src = SourceModel(subject.image, v * 10.0, f)
    model = SegmentationModel(src, subject.image, EngineParams(**{**SMALL, "blur_sigma_mm": 0.0, **kw}))
    model._x = v * radius_mm  # the current surface, concentric with the ball
    return model


@pytest.mark.parametrize("radius, expected", [(12.0, -2.0), (8.0, +2.0)])
def test_region_shift_finds_the_edge_of_a_ball(radius, expected):
    # hand-computed: the ball's edge lies radius - 10 mm from the surface along every normal, so
    # every vertex's best shift is -2 mm (surface outside the ball) or +2 mm (inside)
    model = _sphere_model(radius)
    disp, ok, scores = model.external_targets()
    nrm = pr.vertex_normals(model._x, model._faces, model._incidence)
    shift = np.einsum("ij,ij->i", disp, nrm)
    assert ok.mean() > 0.95
    assert np.median(shift[ok]) == pytest.approx(expected, abs=1.0)
    assert np.abs(shift[ok] - expected).max() <= 1.0 + 1e-9
    assert scores.shape == (model.vertices.shape[0], 7)


def _layered_model(radius_mm: float, **kw):
    """A ball of radius 10 mm whose outer 4 mm (r > 6 mm) are darker (0.6) than its core (1), with a sphere
    mesh of ``radius_mm``: the interior level depends on how deep under the surface it is sampled."""
    from workbench.imaging.volume import Volume

    subject = blob_subject(shape=(48, 48, 48), semi_axes=(10.0, 10.0, 10.0), noise=0.0, neighbour=False)
    img = subject.image
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in img.shape], indexing="ij"), axis=-1).reshape(-1, 3)
    centre = img.voxel_to_world(((np.array(img.shape) - 1) / 2.0)[None])[0]
    r = np.linalg.norm(img.voxel_to_world(ijk.astype(np.float64)) - centre, axis=1).reshape(img.shape)
    data = np.where(r <= 6.0, 1.0, np.where(r <= 10.0, 0.6, 0.0)).astype(np.float32)
    target = Volume(data, img.affine.copy(), dict(img.metadata))
    v, f = sphere_mesh(642)
    src = SourceModel(target, v * 10.0 + centre, f)
    model = SegmentationModel(src, target, EngineParams(**{**SMALL, **kw}))
    model._x = v * radius_mm + centre
    return model


@pytest.mark.parametrize("depths", [None, (1.0, 3.0), (4.0, 7.0)])
def test_region_scores_match_a_direct_loop(depths):
    kw = {} if depths is None else {"region_interior_from_mm": depths[0], "region_interior_to_mm": depths[1]}
    model = _layered_model(9.0, blur_sigma_mm=1.0, **kw)
    lo, hi = depths or (2.0, 8.0)  # the default: 2-8 mm under the surface
    x = model._x
    nrm = pr.vertex_normals(x, model._faces, model._incidence)
    h, s = 1.0, 3
    got = model._region_scores(x, nrm, h, s)
    # the same score written out sample by sample
    feat = pr.feature_volume(model.target, "intensity", 1.0)
    inside_pts = (x[:, None, :] - np.arange(lo, hi + 0.01, 1.0)[None, :, None] * nrm[:, None, :]).reshape(-1, 3)
    vals, okk = pr.sample_profiles(feat, inside_pts, np.zeros_like(inside_pts), np.zeros(1))
    mu = np.median(vals[okk[:, 0], 0])
    sigma = max(1.4826 * np.median(np.abs(vals[okk[:, 0], 0] - mu)), 0.04 * np.percentile(feat.data, 99))
    k_in, k_out = 5, 5
    for v in range(0, x.shape[0], 97):
        for i, shift in enumerate(range(-s, s + 1)):
            pin = [x[v] + (shift - j) * h * nrm[v] for j in range(1, k_in + 1)]
            pout = [x[v] + (shift + j) * h * nrm[v] for j in range(1, k_out + 1)]
            a, _ = pr.sample_profiles(feat, np.array(pin), np.zeros((k_in, 3)), np.zeros(1))
            b, _ = pr.sample_profiles(feat, np.array(pout), np.zeros((k_out, 3)), np.zeros(1))
            misfit_in = np.minimum(((a[:, 0] - mu) / sigma) ** 2, 9.0).mean()
            zb = (b[:, 0] - mu) / sigma
            contrast = min(zb.mean() ** 2, 9.0)
            spread = min(zb.var(), 9.0)
            assert got[v, i] == pytest.approx((contrast - misfit_in - spread) / 9.0, abs=1e-6)
    # the interior level is the core's (1) when sampled deep enough, the dark layer's (0.6) just under the
    # surface: the medians of the sampled depths (r = 9 - depth), within what the 1 mm blur of the r = 6 mm
    # edge adds
    assert mu == pytest.approx({None: 1.0, (1.0, 3.0): 0.6, (4.0, 7.0): 1.0}[depths], abs=0.08)


def test_weak_outward_moves_follow_the_profile_match():
    # with an unreachable outward gain, the region measure may only pull inward: a surface inside the
    # ball then moves by the NCC match alone, which (source = ball of 10 mm) also points outward
    model = _sphere_model(8.0, region_outward_gain=2.0)
    disp, ok, _ = model.external_targets()
    nrm = pr.vertex_normals(model._x, model._faces, model._incidence)
    shift = np.einsum("ij,ij->i", disp, nrm)
    assert (shift >= 0).all()
    ncc_model = _sphere_model(8.0, similarity="ncc")
    d2, _, _ = ncc_model.external_targets()
    assert np.allclose(disp, d2)


def test_region_step_fit_is_centred_on_a_blurred_edge():
    # a surface already on the (blurred) edge of the ball stays there: no inward or outward bias
    model = _sphere_model(10.0, blur_sigma_mm=1.0)
    disp, ok, _ = model.external_targets()
    nrm = pr.vertex_normals(model._x, model._faces, model._incidence)
    shift = np.einsum("ij,ij->i", disp, nrm)
    assert ok.mean() > 0.95
    assert np.abs(np.median(shift)) < 0.5
    assert (np.abs(shift) <= 1.0 + 1e-9).mean() > 0.95


def test_region_registration_on_a_blob_pair():
    src, tgt = blob_pair(0)
    model = SegmentationModel(SourceModel(src.image, src.vertices, src.faces), tgt.image, EngineParams(**SMALL))
    before = M.dice(M.rasterize(model.vertices, model.faces, tgt.image), tgt.labels)
    model.auto_register()
    after = M.dice(M.rasterize(model.vertices, model.faces, tgt.image), tgt.labels)
    assert after > 0.93 and after > before + 0.05


@pytest.mark.parametrize("field, value", [("region_inside_mm", 0.0), ("region_outside_mm", -1.0),
                                          ("region_min_score", 1.5), ("region_outward_gain", -0.1),
                                          ("region_interior_from_mm", -1.0), ("region_interior_to_mm", 2.0)])
def test_region_parameters_are_validated(field, value):
    with pytest.raises(InputError) as e:
        EngineParams(**{field: value})
    assert field in str(e.value)


def test_the_interior_depths_hash_as_before_at_their_defaults(monkeypatch):
    """Sessions made before the interior depths (and the prior's outlier rule) were parameters keep their
    state hash: at the defaults it equals the hash of parameters without those fields; other values
    change it."""
    a = _sphere_model(9.0)
    c = _sphere_model(9.0, region_interior_from_mm=6.0, region_interior_to_mm=14.0)
    d = _sphere_model(9.0, prior_outlier_mm=5.0)
    now = a.state_sha256()
    assert now != c.state_sha256() and now != d.state_sha256()
    late = ("region_interior_from_mm", "region_interior_to_mm", "prior_outlier_mm")
    params = a.params.to_dict()
    assert params["region_interior_from_mm"] == 2.0 and params["region_interior_to_mm"] == 8.0
    assert params["prior_outlier_mm"] == 0.0
    full = EngineParams.to_dict
    monkeypatch.setattr(EngineParams, "to_dict", lambda self: {k: v for k, v in full(self).items() if k not in late})
    assert a.state_sha256() == now
