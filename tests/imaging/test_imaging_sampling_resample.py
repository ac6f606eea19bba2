"""Trilinear sampling and resampling against analytic fields."""

from __future__ import annotations

import numpy as np
import pytest
from imaging_factories import linear_field, oblique_affine, voxel_centres

from workbench.errors import InputError
from workbench.imaging.resample import isotropic_grid, resample, resample_isotropic, resample_like
from workbench.imaging.volume import Volume

SHAPE = (12, 10, 8)


def _field_volume(field, affine=None, shape=SHAPE, dtype=np.float64):
    affine = oblique_affine() if affine is None else affine
    return Volume(field(voxel_centres(affine, shape)).astype(dtype), affine)


def _inside_points(vol, n, rng):
    ijk = rng.uniform(0, np.asarray(vol.shape) - 1, size=(n, 3))
    return vol.voxel_to_world(ijk)


def test_sample_linear_field_is_exact_on_oblique_grid():
    vol = _field_volume(linear_field)
    pts = _inside_points(vol, 2000, np.random.default_rng(0))
    np.testing.assert_allclose(vol.sample(pts), linear_field(pts), atol=1e-9)
    # (..., 3) input keeps its leading shape
    assert vol.sample(pts.reshape(40, 50, 3)).shape == (40, 50)


def test_sample_smooth_field_second_order_convergence():
    def smooth(x):
        return np.sin(x[..., 0] / 6.0) * np.cos(x[..., 1] / 9.0) + 0.1 * x[..., 2]

    rng = np.random.default_rng(2)
    errors = []
    for h in (2.0, 1.0, 0.5):
        shape = tuple(int(40 / h) for _ in range(3))
        a = np.diag([h, h, h, 1.0])
        vol = _field_volume(smooth, a, shape)
        pts = rng.uniform(5, 30, size=(3000, 3))
        errors.append(np.max(np.abs(vol.sample(pts) - smooth(pts))))
    # trilinear error bound: h^2/8 * sum |d2f/dx_i^2| <= h^2/8 * (1/36 + 1/81)
    for h, e in zip((2.0, 1.0, 0.5), errors):
        assert e <= h**2 / 8 * (1 / 36 + 1 / 81) + 1e-12
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 3.0) & (ratios < 5.0)), ratios  # O(h^2)


def test_sample_outside_returns_fill():
    vol = _field_volume(linear_field)
    far = vol.voxel_to_world([[-1.0, 0, 0], [0, 0, SHAPE[2] - 0.5], [100, 100, 100]])
    np.testing.assert_array_equal(vol.sample(far, fill=-5.0), [-5.0, -5.0, -5.0])


def test_resample_linear_field_onto_axis_aligned_grid():
    src = _field_volume(linear_field)
    lo, hi = src.bounds()
    target = np.diag([0.7, 0.7, 0.7, 1.0])
    target[:3, 3] = lo
    shape = tuple(int(v) for v in np.floor((hi - lo) / 0.7) + 1)
    out = resample(src, target, shape, fill=-999.0)
    centres = voxel_centres(target, shape)
    ijk = src.world_to_voxel(centres.reshape(-1, 3)).reshape(*shape, 3)
    inside = np.all((ijk >= 1e-9) & (ijk <= np.asarray(src.shape) - 1 - 1e-9), axis=-1)
    assert inside.sum() > 500
    np.testing.assert_allclose(out.data[inside], linear_field(centres[inside]), atol=1e-9)
    outside = np.all((ijk < -1e-6) | (ijk > np.asarray(src.shape) - 1 + 1e-6), axis=-1)
    assert np.all(out.data[outside] == -999.0)
    np.testing.assert_allclose(out.affine, target)


def test_resample_identity_and_float32_kept():
    src = _field_volume(linear_field, dtype=np.float32)
    out = resample(src, src.affine, src.shape)
    assert out.data.dtype == np.float32
    np.testing.assert_array_equal(out.data, src.data)


def test_nearest_for_labels_integer_shift():
    rng = np.random.default_rng(4)
    labels = rng.integers(0, 4, size=SHAPE).astype(np.uint8)
    src = Volume(labels, oblique_affine(), {"kind": "labels"})
    shifted = src.affine.copy()
    shifted[:3, 3] = src.voxel_to_world([[2, 1, 0]])[0]  # target voxel (i, j, k) = source (i+2, j+1, k)
    out = resample(src, shifted, (8, 6, 8), order=0, fill=0)
    assert out.data.dtype == np.uint8
    np.testing.assert_array_equal(out.data, labels[2:10, 1:7, :])
    assert out.metadata["kind"] == "labels"


def test_nearest_values_are_source_values():
    rng = np.random.default_rng(5)
    labels = rng.choice([0, 3, 7], size=SHAPE).astype(np.uint8)
    src = Volume(labels, oblique_affine())
    a, shape = isotropic_grid(src, 0.5)
    out = resample(src, a, shape, order=0)
    assert set(np.unique(out.data)) <= {0, 3, 7}


def test_resample_like_and_isotropic():
    src = _field_volume(linear_field, np.diag([0.9, 0.9, 3.0, 1.0]), shape=(20, 20, 6))
    iso = resample_isotropic(src, 0.9)
    np.testing.assert_allclose(iso.spacing, [0.9, 0.9, 0.9])
    assert iso.shape == (20, 20, 17)  # 5 * 3.0 / 0.9 = 16.67 -> 17 centres
    np.testing.assert_allclose(iso.data, linear_field(voxel_centres(iso.affine, iso.shape)), atol=1e-9)
    back = resample_like(iso, src, fill=-1.0)
    assert back.shape == src.shape
    np.testing.assert_allclose(back.affine, src.affine)
    # iso's last centre is at z = 16 * 0.9 = 14.4 mm, before src's last slice (15 mm): that one is fill
    np.testing.assert_allclose(back.data[..., :5], src.data[..., :5], atol=1e-9)
    assert np.all(back.data[..., 5] == -1.0)


def test_resample_agrees_with_volume_sample_everywhere():
    """Second method: the resampled grid equals Volume.sample at its voxel centres (fill outside)."""
    rng = np.random.default_rng(6)
    src = Volume(rng.normal(size=SHAPE), oblique_affine())
    target = oblique_affine(spacing=(0.8, 0.8, 0.8), origin=(-18.0, 12.0, -28.0), angle=-0.3)
    shape = (20, 22, 18)
    out = resample(src, target, shape, fill=-7.0)
    expected = src.sample(voxel_centres(target, shape), fill=-7.0)
    assert (expected == -7.0).sum() > 100 and (expected != -7.0).sum() > 100
    np.testing.assert_allclose(out.data, expected, atol=1e-12)


def test_nearest_agrees_with_rounding_the_source_index():
    rng = np.random.default_rng(7)
    labels = rng.integers(1, 5, size=SHAPE).astype(np.uint8)
    src = Volume(labels, oblique_affine())
    target = oblique_affine(spacing=(0.7, 0.7, 0.7), origin=(-21.0, 14.0, -31.0), angle=0.1)
    shape = (22, 20, 24)
    out = resample(src, target, shape, order=0, fill=0)
    ijk = src.world_to_voxel(voxel_centres(target, shape).reshape(-1, 3))
    r = np.rint(ijk).astype(int)
    ok = np.all((ijk > -0.5) & (ijk < np.asarray(SHAPE) - 0.5), axis=1)
    expected = np.zeros(len(r), np.uint8)
    expected[ok] = labels[r[ok, 0], r[ok, 1], r[ok, 2]]
    frac = np.abs(ijk - np.floor(ijk) - 0.5)
    clear = np.all(frac > 1e-6, axis=1)  # leave out exact half-voxel ties
    assert ok.sum() > 100 and (~ok).sum() > 100
    np.testing.assert_array_equal(out.data.reshape(-1)[clear], expected[clear])


def test_resample_bad_arguments():
    src = _field_volume(linear_field)
    with pytest.raises(InputError, match="order"):
        resample(src, src.affine, src.shape, order=3)
    with pytest.raises(InputError, match="shape"):
        resample(src, src.affine, (4, 4))
    with pytest.raises(InputError, match="affine"):
        resample(src, np.zeros((4, 4)), src.shape)
    with pytest.raises(InputError, match="spacing"):
        isotropic_grid(src, -1.0)
