"""The appearance model: mean unit profiles over training subjects, in the prior file, the engine and sessions."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from workbench.errors import CommandError, InputError
from workbench.imaging.volume import Volume
from workbench.segmentation import EngineParams, SegmentationModel, SourceModel
from workbench.segmentation import profiles as pr
from workbench.segmentation.appearance import AppearanceModel, unit_profiles
from workbench.segmentation.geometry import fibonacci_sphere
from workbench.segmentation.shape_prior import ShapePrior, build_prior

CENTRE = np.array([24.0, 24.0, 24.0])


def test_unit_profiles_hand_case():
    got = unit_profiles(np.array([[1.0, 1.0, 0.0, 0.0], [2.0, 2.0, 2.0, 2.0], [0.0, 3.0, 0.0, 3.0]]))
    # zero mean, unit norm; a flat row stays zero
    assert np.allclose(got, [[0.5, 0.5, -0.5, -0.5], [0, 0, 0, 0], [-0.5, 0.5, -0.5, 0.5]])


def _ball(shell: tuple[float, float] | None, gain: float = 1.0, offset: float = 0.0) -> Volume:
    """A 10 mm ball of intensity 1 on 0 (1 mm voxels, the world = voxel indices), with an optional neighbour:
    a bright shell between the two radii (mm); the intensities scaled by ``gain`` and shifted by ``offset``."""
    ii, jj, kk = np.meshgrid(*[np.arange(49.0)] * 3, indexing="ij")
    r = np.sqrt((ii - CENTRE[0]) ** 2 + (jj - CENTRE[1]) ** 2 + (kk - CENTRE[2]) ** 2)
    img = (r < 10.0).astype(np.float32)
    if shell is not None:
        img[(r >= shell[0]) & (r < shell[1])] = 1.0
    return Volume(gain * img + offset, np.eye(4), {})


def _best_shifts(reference: np.ndarray, target: Volume, x: np.ndarray, nrm: np.ndarray, s: int = 4) -> np.ndarray:
    feat = pr.feature_volume(target, "intensity", 0.0)
    prof, _ = pr.sample_profiles(feat, x, nrm, pr.profile_offsets(20, 1.0, pad=s))
    best, _ = pr.best_shifts(pr.ncc_scores(reference, pr.windows(prof, 20)), np.ones((x.shape[0], 2 * s + 1), bool),
                             -1.0)
    return best - s  # type: ignore[no-any-return]


def test_mean_profile_ignores_contrast_and_washes_out_the_neighbours():
    """Profiles of L = 20 samples (1 mm) along the radius of a 10 mm ball. The source has a neighbour 4-6 mm
    outside the ball, the target one 6-8 mm out: the source's own profile matches best 2 mm outward (its two
    neighbour edges line up with the target's, against one ball edge). Averaged over training subjects whose
    neighbours sit at other distances, the shared ball edge wins and the match is at 0."""
    unit = fibonacci_sphere(60)
    x = CENTRE + 10.0 * unit
    off = pr.profile_offsets(20, 1.0)
    feat = pr.feature_volume(_ball((14.0, 16.0)), "intensity", 0.0)
    own, ok = pr.sample_profiles(feat, x, unit, off)
    assert ok.all()
    # a scanner's gain and offset change nothing
    scaled = pr.sample_profiles(pr.feature_volume(_ball((14.0, 16.0), 3.0, 5.0), "intensity", 0.0), x, unit, off)[0]
    assert np.allclose(unit_profiles(scaled), unit_profiles(own), atol=1e-9)
    target = _ball((16.0, 18.0), 0.7, 0.2)
    wrong = _best_shifts(unit_profiles(own), target, x, unit)
    assert np.median(wrong) == 2
    shells = [(14.0, 16.0), (12.5, 13.5), (17.5, 19.5), (13.0, 15.0), (19.0, 21.0), None]
    mean = np.mean([unit_profiles(pr.sample_profiles(pr.feature_volume(_ball(sh, 1.0 + 0.2 * i), "intensity", 0.0),
                                                     x, unit, off)[0]) for i, sh in enumerate(shells)], axis=0)
    right = _best_shifts(mean, target, x, unit)
    assert np.mean(wrong == 2) > 0.9 and np.mean(right == 0) > 0.95


SETTINGS = {"feature": "gradient_magnitude", "blur_sigma_mm": 1.0, "length": 12, "spacing_mm": 1.0}


def test_build_prior_with_images_averages_the_subjects(blob_case):
    src, tgt, others = blob_case
    source = SourceModel(src.image, src.vertices, src.faces)
    prior = build_prior(source.vertices, source.faces, [(o.vertices, o.faces) for o in others],
                        images=[o.image for o in others], source_image=src.image, appearance=SETTINGS)
    ap = prior.appearance
    assert ap is not None and ap.subjects == 4 and ap.valid.all()
    # by hand: the source's own unit profile and the first training subject's, sampled the same way
    plain = build_prior(source.vertices, source.faces, [(o.vertices, o.faces) for o in others])
    inc = pr.vertex_face_matrix(source.vertices.shape[0], source.faces)
    off = pr.profile_offsets(12, 1.0)
    parts = []
    from workbench.segmentation.shape_prior import cached_correspondence

    for img, v in [(src.image, source.vertices)] + [
            (o.image, cached_correspondence(source.vertices, source.faces, o.vertices, o.faces)) for o in others]:
        nrm = pr.vertex_normals(v, source.faces, inc)
        parts.append(unit_profiles(pr.sample_profiles(pr.feature_volume(img, "gradient_magnitude", 1.0), v, nrm,
                                                      off)[0]))
    assert np.allclose(ap.profiles, np.mean(parts, axis=0), atol=1e-12)
    # the shapes are those of the prior without images; the checksum covers the appearance
    assert np.array_equal(plain.mean, prior.mean) and plain.sha256() != prior.sha256()
    with pytest.raises(InputError, match="one image per surface"):
        build_prior(source.vertices, source.faces, [(o.vertices, o.faces) for o in others],
                    images=[others[0].image], appearance=SETTINGS)
    with pytest.raises(InputError, match="appearance settings"):
        build_prior(source.vertices, source.faces, [(o.vertices, o.faces) for o in others],
                    images=[o.image for o in others])


def test_prior_file_round_trip_keeps_the_appearance_and_old_checksums(tmp_path):
    rng = np.random.default_rng(0)
    n = 30
    ap = AppearanceModel(rng.normal(size=(n, 8)), rng.random(n) > 0.2, "directional", 0.5, 8, 0.75, 5)
    shapes = rng.normal(size=(4, n, 3)) + np.linspace(0, 1, n)[None, :, None]
    with_ap = ShapePrior.build(shapes, appearance=ap)
    back = ShapePrior.load(with_ap.save(tmp_path / "a.npz"))
    assert back.appearance is not None and back.sha256() == with_ap.sha256()
    assert np.array_equal(back.appearance.profiles, ap.profiles) and np.array_equal(back.appearance.valid, ap.valid)
    assert back.appearance.settings() == ("directional", 0.5, 8, 0.75) and back.appearance.subjects == 5
    # a prior without an appearance model (and a size factor of 1, as files saved before it read) hashes
    # exactly as the format always did
    built = ShapePrior.build(shapes)
    plain = ShapePrior(built.mean, built.modes, built.sdev, built.limit)
    h = hashlib.sha256()
    for a in (plain.mean, plain.modes, plain.sdev, np.array([plain.limit])):
        h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    assert plain.sha256() == h.hexdigest() != with_ap.sha256()
    assert ShapePrior.load(plain.save(tmp_path / "p.npz")).appearance is None
    with pytest.raises(InputError, match="appearance model has 30 vertices"):
        ShapePrior(plain.mean[:-1], np.zeros((0, 3 * (n - 1))), np.zeros(0), appearance=ap)
    with pytest.raises(InputError, match=r"\(n, 8\)"):
        AppearanceModel(np.zeros((n, 7)), np.ones(n, bool), "intensity", 0.0, 8, 1.0, 1)


def test_engine_uses_the_model_profiles_and_refuses_bad_settings(blob_case, replay_with_prior):
    src, tgt, others = blob_case
    source = SourceModel(src.image, src.vertices, src.faces)
    prior = build_prior(source.vertices, source.faces, [(o.vertices, o.faces) for o in others],
                        images=[o.image for o in others], source_image=src.image, appearance=SETTINGS)
    params = EngineParams(clusters=20, radius_mm=5.0, profile_length=12, search_range=3, prior_blend=0.3)
    # no prior, or a prior without images: "model" is refused, at construction and as a command
    with pytest.raises(InputError, match="needs a shape prior built with training images"):
        SegmentationModel(source, tgt.image, params.updated(appearance="model"))
    with pytest.raises(InputError, match="appearance"):
        EngineParams(appearance="mean")
    plain = SegmentationModel(SourceModel(src.image, src.vertices, src.faces), tgt.image, params)
    h0 = plain.state_sha256()
    with pytest.raises((InputError, CommandError), match="training images"):
        plain.set_params(appearance="model")
    assert plain.state_sha256() == h0 and plain.params.appearance == "source"
    m = SegmentationModel(SourceModel(src.image, src.vertices, src.faces, prior=prior), tgt.image,
                          params.updated(appearance="model"))
    ref, ok = m._reference_profiles()
    assert ref is not None and np.array_equal(ref, prior.appearance.profiles) and np.array_equal(ok, prior.appearance.valid)
    # other profile settings than the model's: named in the error, the model unchanged
    h1 = m.state_sha256()
    with pytest.raises((InputError, CommandError), match="profile_length 20"):
        m.set_params(profile_length=20)
    assert m.state_sha256() == h1
    m.set_mode("deform")
    m.run(15)
    assert m.history[-1]["matched_fraction"] > 0.3
    # a session with the model replays bit for bit from the prior file
    got, _ = replay_with_prior(m, prior, src, tgt.image, "s")
    assert np.array_equal(got.vertices, m.vertices)
