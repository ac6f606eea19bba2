"""The statistical shape prior: Procrustes + PCA, bounded fits, correspondence, files, engine and sessions."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.errors import CommandError, FormatError, InputError
from workbench.imaging.volume import Volume
from workbench.segmentation import EngineParams, SegmentationModel, SourceModel
from workbench.segmentation import profiles as pr
from workbench.segmentation.geometry import SurfaceLocator, fibonacci_sphere
from workbench.segmentation.shape_prior import ShapePrior, build_prior, correspond, similarity_fit
from workbench.segmentation.synthetic import _rotation, blob_subject
from workbench.sessions.checksums import array_sha256
from workbench.sessions.replay import replay


def _similar(x: np.ndarray, s: float, angles: tuple[float, float, float], t: tuple[float, float, float]) -> np.ndarray:
    return s * x @ _rotation(angles).T + np.asarray(t)


@pytest.fixture(scope="module")
def family():
    """Shapes from a known 2-mode model: mean = unit sphere x 10 mm, mode A stretches x, mode B bulges +z;
    each training shape gets its own similarity transform (which the prior must factor out)."""
    base = 10.0 * fibonacci_sphere(400)
    mode_a = np.zeros_like(base)
    mode_a[:, 0] = base[:, 0]
    mode_b = np.zeros_like(base)
    mode_b[:, 2] = np.clip(base[:, 2], 0.0, None)
    rng = np.random.default_rng(3)
    coef = rng.normal(size=(12, 2)) * np.array([0.3, 0.2])
    coef -= coef.mean(axis=0)
    shapes = []
    for i, (a, b) in enumerate(coef):
        x = base + a * mode_a + b * mode_b
        shapes.append(_similar(x, 1.0 + 0.1 * np.sin(i), (0.1 * i, -0.05 * i, 0.02 * i), (i, -2.0 * i, 0.5)))
    return base, mode_a, mode_b, np.array(shapes)


def test_similarity_fit_recovers_a_known_transform():
    x = np.random.default_rng(0).normal(size=(50, 3))
    y = _similar(x, 1.7, (0.3, -0.2, 0.9), (4.0, 5.0, -6.0))
    s, r, t = similarity_fit(x, y)
    assert s == pytest.approx(1.7, rel=1e-10)
    assert np.allclose(r, _rotation((0.3, -0.2, 0.9)), atol=1e-10)
    assert np.allclose(s * x @ r.T + t, y, atol=1e-9)


def test_prior_finds_the_generating_modes(family):
    base, mode_a, mode_b, shapes = family
    prior = ShapePrior.build(shapes)
    # the variation spans the two modes and the size change they bring (shapes are aligned with a scale):
    # three modes, the rest numerically zero
    assert prior.sdev[3] < 1e-3 * prior.sdev[0]
    span = prior.modes[:3]  # orthonormal rows (3n,)
    for m in (mode_a, mode_b):
        # each true mode lies in the learnt span, up to a translation (the centroid is aligned away)
        v = m - m.mean(axis=0)
        r = v.ravel() - span.T @ (span @ v.ravel())
        assert np.linalg.norm(r) / np.linalg.norm(v) < 0.02
    # a new member of the family is reproduced exactly (pose and shape)
    x = base + 0.25 * mode_a - 0.15 * mode_b
    x = _similar(x, 0.8, (0.4, 0.3, -0.2), (10.0, 0.0, 3.0))
    assert np.abs(prior.fit(x) - x).max() < 1e-6


def test_prior_bounds_the_coefficients(family):
    base, mode_a, _, shapes = family
    prior = ShapePrior.build(shapes, limit=1.0)
    far = base + 5.0 * mode_a  # far outside the training range along mode A
    b, sc, r, t = prior.fit_parameters(far)
    assert np.all(np.abs(b) <= prior.sdev + 1e-9) and np.isclose(np.abs(b / prior.sdev).max(), 1.0)
    fitted = prior.fit(far)
    assert np.allclose(fitted, sc * prior.shape(b) @ r.T + t)
    free = ShapePrior(prior.mean, prior.modes, prior.sdev, limit=100.0).fit(far)
    # bounded, the fit cannot reach the extreme shape; unbounded it can (the shape is in the span)
    assert np.abs(fitted - far).max() > 1.0 > 0.05 > np.abs(free - far).max()


def test_weighted_fit_follows_the_weighted_points(family):
    base, mode_a, mode_b, shapes = family
    prior = ShapePrior.build(shapes)
    truth = base + 0.2 * mode_a + 0.2 * mode_b
    noisy = truth.copy()
    top = base[:, 2] < 0
    noisy[top] += 3.0  # half the points are wrong
    w = np.where(top, 1e-6, 1.0)
    # (3 alternations of pose and shape: close to, not exactly at, the optimum)
    assert np.abs(prior.fit(noisy, w) - truth)[~top].max() < 0.02
    assert np.abs(prior.fit(noisy) - truth)[~top].max() > 0.5  # unweighted, the wrong half drags it


def test_correspond_puts_a_sphere_mesh_on_an_ellipsoid():
    src = blob_subject((40, 40, 40), 1.0, (9.0, 9.0, 9.0), seed=0)
    tv = src.vertices * np.array([1.3, 1.0, 0.8]) + np.array([1.0, 2.0, 0.0])
    x = correspond(src.vertices, src.faces, tv, src.faces)
    # analytic: every result point lies on the ellipsoid (x/a)^2 + ... = 1
    q = (x - np.array([1.0, 2.0, 0.0])) / (np.array([1.3, 1.0, 0.8]) * np.linalg.norm(src.vertices, axis=1).mean())
    assert np.abs(np.linalg.norm(q, axis=1) - 1.0).max() < 0.04
    _, d, _ = SurfaceLocator(x, src.faces).closest(tv)
    assert d.mean() < 0.15  # and the target is covered


def test_prior_files_round_trip_and_bad_files(tmp_path, family):
    prior = ShapePrior.build(family[3], source_sha256="ab" * 32)
    p = prior.save(tmp_path / "p.npz")
    back = ShapePrior.load(p)
    assert back.sha256() == prior.sha256() and back.source_sha256 == prior.source_sha256
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="cannot read the shape prior"):
        ShapePrior.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", mean=np.zeros((3, 3)))
    with pytest.raises(InputError, match="not a shape prior"):
        ShapePrior.load(tmp_path / "other.npz")
    with pytest.raises(InputError, match=">= 2 shapes"):
        ShapePrior.build(family[3][:1])


def test_engine_prior_blend_and_checks(blob_case, replay_with_prior):
    src, tgt, others = blob_case
    source = SourceModel(src.image, src.vertices, src.faces)
    prior = build_prior(source.vertices, source.faces, [(o.vertices, o.faces) for o in others])
    assert prior.source_sha256 == array_sha256(source.vertices, source.faces)
    base = SegmentationModel(source, tgt.image, EngineParams(clusters=20, radius_mm=5.0))
    h0 = base.state_sha256()
    # a prior that belongs to another mesh is refused, the source keeps none
    wrong = ShapePrior(prior.mean[:-1], np.zeros((0, prior.mean[:-1].size)), np.zeros(0))
    with pytest.raises(InputError, match="vertices"):
        source.check_prior(wrong)
    moved = ShapePrior(prior.mean, prior.modes, prior.sdev, prior.limit, "0" * 64)
    with pytest.raises(InputError, match="another source mesh"):
        source.check_prior(moved)
    # prior_blend 0 hashes as before the field existed
    assert SegmentationModel(SourceModel(src.image, src.vertices, src.faces, prior=prior), tgt.image,
                             EngineParams(clusters=20, radius_mm=5.0)).state_sha256() == h0
    with pytest.raises(InputError, match="prior_blend"):
        EngineParams(prior_blend=1.0)
    with pytest.raises(InputError, match="prior_blend"):
        EngineParams(prior_blend=0.6, global_blend=0.5)
    # with the prior, a click acts on the whole shape: the training shapes differ in length along x, so
    # pulling the +x pole out also moves the -x pole out
    blank = Volume(np.full(tgt.image.shape, 0.5, np.float32), tgt.image.affine, {})
    ends = {}
    for name, pr_ in (("plain", None), ("prior", prior)):
        m = SegmentationModel(SourceModel(src.image, src.vertices, src.faces, prior=pr_), blank,
                              EngineParams(clusters=20, radius_mm=5.0, prior_blend=0.5))
        m.set_mode("deform")
        tip = int(np.argmax(m.vertices[:, 0]))
        back = int(np.argmin(m.vertices[:, 0]))
        x0 = m.vertices[back, 0]
        m.add_spring(m.vertices[tip] + np.array([2.0, 0.0, 0.0]))
        m.run(40)
        ends[name] = m.vertices[back, 0] - x0
        if name == "prior":
            m_prior = m
    # (without the prior the whole blob drifts a little toward the click)
    assert ends["prior"] < 0.0 < ends["plain"] and ends["plain"] - ends["prior"] > 0.25
    m = m_prior
    # the session records the prior; replay needs it and checks it
    got, path = replay_with_prior(m, prior, src, blank)
    assert np.array_equal(got.vertices, m.vertices)
    other = ShapePrior.build(np.array([source.vertices, prior.mean * 1.01]), source_sha256=prior.source_sha256)
    with pytest.raises(FormatError, match="prior"):
        replay(path, inputs={"source_image": src.image, "source_surface": (src.vertices, src.faces),
                             "target": blank, "prior": other})


def test_size_factor_is_the_training_shapes_typical_size(family, tmp_path):
    base = family[0]
    scales = np.array([1.0, 1.3, 0.8, 1.1])
    shapes = np.array([_similar(base, s, (0.2 * i, 0.1, -0.1 * i), (3.0 * i, 1.0, -i)) for i, s in enumerate(scales)])
    prior = ShapePrior.build(shapes)
    # the Procrustes mean has the first shape's size (scale 1): the factor is the scales' geometric mean
    want = float(np.exp(np.log(scales).mean()))
    assert prior.size_factor == pytest.approx(want, rel=1e-6)
    t = prior.template()
    c = prior.mean.mean(axis=0)
    assert np.allclose(t.mean(axis=0), c)
    assert np.allclose(t - c, want * (prior.mean - c), atol=1e-9)
    # saved and read back; a factor of 1 hashes as priors without the field did, another factor does not
    back = ShapePrior.load(prior.save(tmp_path / "sized.npz"))
    assert back.size_factor == prior.size_factor and back.sha256() == prior.sha256()
    unit = ShapePrior(prior.mean, prior.modes, prior.sdev, prior.limit)
    assert unit.size_factor == 1.0 and unit.sha256() != prior.sha256()
    z = dict(np.load(unit.save(tmp_path / "unit.npz")))
    del z["size_factor"]
    np.savez(tmp_path / "old.npz", **z)
    old = ShapePrior.load(tmp_path / "old.npz")
    assert old.size_factor == 1.0 and old.sha256() == unit.sha256()
    with pytest.raises(InputError, match="size factor"):
        ShapePrior(prior.mean, prior.modes, prior.sdev, size_factor=0.0)
    # the size from a subset (say the new subject's own group): the geometric mean of those scales only
    sub = np.array([True, False, True, False])
    part = ShapePrior.build(shapes, size_from=sub)
    assert part.size_factor == pytest.approx(float(np.sqrt(1.0 * 0.8)), rel=1e-6)
    assert np.allclose(part.mean, prior.mean) and np.allclose(part.sdev, prior.sdev)  # the modes are unchanged
    for bad in (np.zeros(4, bool), np.ones(3, bool)):
        with pytest.raises(InputError, match="size_from"):
            ShapePrior.build(shapes, size_from=bad)


def test_build_prior_size_from_counts_the_source(blob_case):
    src = blob_case[0]
    c = src.vertices.mean(axis=0)
    scales = (1.25, 0.8, 1.5)
    scaled = [(c + k * (src.vertices - c), src.faces) for k in scales]
    whole = build_prior(src.vertices, src.faces, scaled)
    part = build_prior(src.vertices, src.faces, scaled, size_from=[False, False, True])
    # shapes: the source (1.0, always counted), then the scaled copies; by the scales alone (the
    # correspondences put the points a little differently on each copy) ...
    assert whole.size_factor == pytest.approx((1.0 * 1.25 * 0.8 * 1.5) ** 0.25, rel=2e-2)
    assert part.size_factor == pytest.approx((1.0 * 1.5) ** 0.5, rel=2e-2)  # 1.5 ** 1 if the source were left out
    # ... and exactly, from the corresponded shapes' centroid sizes over the Procrustes mean's
    def size(x):
        return float(np.sqrt(((x - x.mean(axis=0)) ** 2).sum(axis=1).mean()))
    last = correspond(src.vertices, src.faces, *scaled[2])
    assert part.size_factor == pytest.approx(np.sqrt(size(src.vertices) * size(last)) / size(part.mean), rel=1e-9)
    assert np.allclose(part.mean, whole.mean) and np.allclose(part.modes, whole.modes)
    with pytest.raises(InputError, match="size_from has 2 entries for 3"):
        build_prior(src.vertices, src.faces, scaled, size_from=[True, False])


def test_engine_template_prior_mean(blob_case, replay_with_prior):
    src, tgt, others = blob_case
    source = SourceModel(src.image, src.vertices, src.faces)
    prior = build_prior(source.vertices, source.faces, [(o.vertices, o.faces) for o in others])
    p = EngineParams(clusters=20, radius_mm=5.0, template="prior_mean")
    with pytest.raises(InputError, match="needs a shape prior"):
        SegmentationModel(source, tgt.image, p)
    with pytest.raises(InputError, match="template"):
        EngineParams(template="mean")
    sp = SourceModel(src.image, src.vertices, src.faces, prior=prior)
    m = SegmentationModel(sp, tgt.image, p)
    # the training blobs are longer along x than the source (11-13 mm against 10): so is the start
    assert np.array_equal(m.vertices, prior.template()) and np.array_equal(m.reference, prior.template())
    ext = lambda v: np.ptp(v[:, 0])  # noqa: E731
    assert ext(m.vertices) > 1.05 * ext(src.vertices)
    # the source image's own profiles are still sampled at the source's surface
    plain = SegmentationModel(sp, tgt.image, EngineParams(clusters=20, radius_mm=5.0))
    assert all(np.array_equal(a, b) for a, b in zip(m._reference_profiles(), plain._reference_profiles()))
    # "source" hashes as before the field existed; the template cannot change on a built model
    assert plain.state_sha256() == SegmentationModel(SourceModel(src.image, src.vertices, src.faces), tgt.image,
                                                     EngineParams(clusters=20, radius_mm=5.0)).state_sha256()
    h = m.state_sha256()
    with pytest.raises(CommandError, match="template"):
        m.set_params(template="source")
    assert m.state_sha256() == h and m.params.template == "prior_mean"
    # the mutual-information prealignment looks at the source's own tongue in its image: the same
    # transform whichever shape the model starts from, applied to that shape
    mats = [np.array(mm.apply("prealign", method="rigid")) for mm in (plain, m)]
    assert np.array_equal(mats[0], mats[1])
    rot, t = mats[1].reshape(3, 4)[:, :3], mats[1].reshape(3, 4)[:, 3]
    assert np.allclose(m.vertices, prior.template() @ rot.T + t)
    # a session made with the template replays bit for bit
    m.set_mode("deform")
    m.run(10)
    got, _ = replay_with_prior(m, prior, src, tgt.image, "t")
    assert np.array_equal(got.vertices, m.vertices)


def test_prior_fit_weights_evidence_or_uniform(blob_case):
    src, tgt, others = blob_case
    source = SourceModel(src.image, src.vertices, src.faces)
    prior = build_prior(source.vertices, source.faces, [(o.vertices, o.faces) for o in others])
    sp = SourceModel(src.image, src.vertices, src.faces, prior=prior)
    n = sp.vertices.shape[0]
    rng = np.random.default_rng(5)
    y = sp.vertices + rng.normal(scale=0.5, size=(n, 3))
    y[sp.vertices[:, 0] > 0] += np.array([1.5, 0.0, 0.0])  # one half pulled out: the weighting matters
    goals = sp.vertices.copy()
    ev = np.where(sp.vertices[:, 0] > 0, 0.9, 0.0)  # image evidence where it was pulled out only
    scores = np.stack([ev - 0.1, ev, np.full(n, np.nan)], axis=1)  # best score per vertex = ev
    got = {}
    for fit in ("evidence", "uniform"):
        m = SegmentationModel(sp, tgt.image, EngineParams(clusters=20, radius_mm=5.0, prior_fit=fit))
        got[fit] = m._prior_goals(goals, y, scores, None, 0.5)
        w = np.ones(n) if fit == "uniform" else 0.2 + ev
        want = goals + (0.5 * (1.0 - ev))[:, None] * (prior.fit(y, w) - goals)
        assert np.allclose(got[fit], want, atol=1e-9)
    assert np.abs(got["evidence"] - got["uniform"]).max() > 0.1
    with pytest.raises(InputError, match="prior_fit"):
        EngineParams(prior_fit="robust")


def test_prior_outlier_refit_ignores_an_outward_leak(blob_case):
    """A cap of the surface pushed 4 mm outward (a leak) with a clear edge everywhere: the plain fit is
    dragged toward the cap and the goals ignore the prior (full evidence); with prior_outlier_mm = 2 the
    refit recovers the shape without the cap and the cap's goals move blend x 1 toward it. An inward dent
    is no outlier, and near a click (treated = 0) the cap is left to the expert."""
    src, tgt, others = blob_case
    source = SourceModel(src.image, src.vertices, src.faces)
    prior = build_prior(source.vertices, source.faces, [(o.vertices, o.faces) for o in others])
    sp = SourceModel(src.image, src.vertices, src.faces, prior=prior)
    n = sp.vertices.shape[0]
    shape = prior.fit(sp.vertices)  # a shape the prior represents
    assert np.abs(prior.fit(shape) - shape).max() < 1e-6
    m = SegmentationModel(sp, tgt.image, EngineParams(clusters=20, radius_mm=5.0, prior_fit="uniform",
                                                      prior_outlier_mm=2.0))
    normals = pr.vertex_normals(shape, m._faces, m._incidence)
    cap = shape[:, 0] > shape[:, 0].max() - 3.0
    assert 5 < cap.sum() < n // 5
    scores = np.ones((n, 3))  # full evidence: the plain rule never pulls toward the prior
    goals = shape + 0.01 * normals
    blend = 0.5
    for sign in (+1.0, -1.0):
        y = shape + np.where(cap, sign * 4.0, 0.0)[:, None] * normals
        plain = prior.fit(y)
        got = m._prior_goals(goals, y, scores, None, blend)
        if sign > 0:
            # the plain fit follows the leak; the refit does not
            assert np.abs(plain - shape)[cap].max() > 0.3
            d_out = np.einsum("ij,ij->i", y - plain, pr.vertex_normals(plain, m._faces, m._incidence))
            assert np.allclose(m._outward_distances(y, plain), np.maximum(d_out, 0.0))
            refit = goals.copy()
            refit[cap] = (got[cap] - (1 - blend) * goals[cap]) / blend
            assert np.abs(refit[cap] - shape[cap]).max() < 0.05
            assert np.abs(got[~cap] - goals[~cap]).max() < 1e-6
            # near a click the cap keeps its weight and its image goals
            keep = m._prior_goals(goals, y, scores, None, blend, np.where(cap, 0.0, 1.0))
            assert np.abs(keep[cap] - goals[cap]).max() < 1e-12
        else:
            assert np.array_equal(got[cap], goals[cap])  # a dent is not pulled back
    off = SegmentationModel(sp, tgt.image, EngineParams(clusters=20, radius_mm=5.0, prior_fit="uniform"))
    y = shape + np.where(cap, 4.0, 0.0)[:, None] * normals
    assert np.array_equal(off._prior_goals(goals, y, scores, None, blend), goals)
    # the field is part of the model's state; negative values are refused
    assert off.state_sha256() != m.state_sha256()
    with pytest.raises(InputError, match="prior_outlier_mm"):
        EngineParams(prior_outlier_mm=-1.0)
    # with image steps past the best shift the rule is refused, and a model keeps its parameters
    assert EngineParams(prior_outlier_mm=5.0, alpha_e=1.0).alpha_e == 1.0
    with pytest.raises(InputError, match="alpha_e <= 1"):
        EngineParams(prior_outlier_mm=5.0, alpha_e=1.5)
    h = m.state_sha256()
    with pytest.raises(CommandError, match="alpha_e"):
        m.set_params(alpha_e=1.5)
    assert m.state_sha256() == h and m.params.alpha_e == 1.0


def test_click_free_ramp_around_the_springs(blob_case):
    """The outlier rule's fade near clicks: 0 at each spring's vertex, (d / reach)^2 out to reach =
    max(spring_radius_mm, spring_brush_mm), 1 beyond, the minimum over springs; None without springs."""
    src, tgt, _ = blob_case
    m = SegmentationModel(SourceModel(src.image, src.vertices, src.faces), tgt.image,
                          EngineParams(clusters=20, radius_mm=5.0, spring_radius_mm=4.0, spring_brush_mm=6.0))
    x = m.vertices
    assert m._click_free(x) is None
    tip, back = int(np.argmax(x[:, 0])), int(np.argmin(x[:, 0]))
    for v in (tip, back):
        m.add_spring(x[v] + np.array([0.5, 0.0, 0.0]) * np.sign(x[v, 0]))
    m.step(1)  # the springs pick their vertices
    x = m.vertices
    verts = [s.vertex for s in m.springs]
    free = m._click_free(x)
    d = np.min([np.linalg.norm(x - x[v], axis=1) for v in verts], axis=0)
    assert np.allclose(free, np.minimum(d / 6.0, 1.0) ** 2, atol=1e-12)
    assert free[verts].max() == 0.0 and 0 < (free < 1).sum() < x.shape[0] // 2
