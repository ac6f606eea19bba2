"""Displacement fields from tagged images (workbench.tracking.tags) on analytic cases: the harmonic
phase of a translated tag pattern, and a known volume-preserving affine motion of a tagged ellipsoid imaged
with the cine protocol (thick slices, noise), recovered inside it."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.imaging.phantom.cine import acquire_image
from workbench.imaging.phantom.cine_tags import TAG_ACQUISITIONS
from workbench.imaging.volume import Volume
from workbench.tracking.tags import AnalysisGrid, fields_from_tags, harmonic_image, track_points

PERIOD = 7.0
RADII = np.array([22.0, 16.0, 13.0])  # mm, ellipsoid semi-axes
FINE = 0.9375


def _ellipsoid_mesh(n: int = 600) -> tuple[np.ndarray, np.ndarray]:
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(0)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    f = ConvexHull(p).simplices.copy()
    c = p[f].mean(axis=1)
    nrm = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    flip = np.einsum("ij,ij->i", nrm, c) < 0
    f[flip] = f[flip][:, [0, 2, 1]]
    return p * RADII, f.astype(np.int64)


def _motion(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame n's affine x = A X + t: growing shear and stretch with det A = 1, and a translation (mm)."""
    s = 0.04 * n
    a = np.array([[1.0, s, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    st = np.diag([1.0 + 0.03 * n, 1.0 / (1.0 + 0.03 * n), 1.0])
    return st @ a, np.array([0.6, -1.4, 1.0]) * n


def _tagged_stacks(frames: int, sigma: float = 0.01) -> dict[tuple[int, str], Volume]:
    """The ellipsoid (intensity 0.35) in static tissue (0.6), both tagged at frame 0, imaged per frame
    with the phantom's acquisitions (6 mm slabs, 1.875 mm in-plane, Rician noise)."""
    shape = (72, 64, 60)
    aff = np.diag([FINE, FINE, FINE, 1.0])
    aff[:3, 3] = -0.5 * FINE * (np.asarray(shape) - 1)
    g = np.stack(np.meshgrid(*[aff[c, 3] + FINE * np.arange(shape[c]) for c in range(3)], indexing="ij"), -1)
    out = {}
    rng = np.random.default_rng(5)
    for n in range(frames):
        a, t = _motion(n)
        big_x = (g - t) @ np.linalg.inv(a).T  # frame-0 positions of the tissue now at g
        inside = np.sum((big_x / RADII) ** 2, axis=-1) <= 1.0
        mat = np.where(inside[..., None], big_x, g)  # the tissue around does not move
        rho = np.where(inside, 0.35, 0.6).astype(np.float32)
        fade = np.exp(-0.04 * n)
        for name, (d, axis) in TAG_ACQUISITIONS.items():
            obj = rho * (1 - fade + fade * 0.5 * (1 + np.cos(2 * np.pi * mat[..., d] / PERIOD)))
            out[(n, name)] = acquire_image(obj.astype(np.float32), aff, rng, axis=axis, sigma=sigma)
    return out


def test_harmonic_phase_of_a_translated_tag_pattern_is_minus_k_u():
    grid = AnalysisGrid(np.diag([1.0, 1.0, 1.0, 1.0]) @ np.array(
        [[1, 0, 0, -20.0], [0, 1, 0, -20.0], [0, 0, 1, -20.0], [0, 0, 0, 1]]), (41, 41, 41))
    p = grid.points().reshape(41, 41, 41, 3)
    mask = np.all(np.abs(p) <= 14.0, axis=-1)
    k = 2 * np.pi / PERIOD
    for u in (0.0, 1.3, -2.9, 5.0):
        img = np.where(mask, 0.35 * (0.6 + 0.2 * np.cos(k * (p[..., 1] - u))), 0.6)  # tissue moved by u along y
        hh, sup = harmonic_image(img, mask, grid.affine, 1, PERIOD)
        core = mask & np.all(np.abs(p) <= 8.0, axis=-1)
        err = np.angle(hh[core] * np.exp(1j * k * u))  # the phase should be -k u
        assert np.abs(err).max() < 0.02
        assert np.allclose(np.abs(hh[core]), 0.035, rtol=0.05)  # 0.35 * 0.2 / 2
        assert sup[core].min() > 0.95  # the mask 6 mm away along all three axes at the corners


def test_tracking_follows_the_phase_beyond_half_a_period():
    # a field growing by 1 mm per frame reaches 1.7 tag periods: the branch is followed frame by frame
    grid = AnalysisGrid(np.array([[1.0, 0, 0, -5], [0, 1.0, 0, -5], [0, 0, 1.0, -5], [0, 0, 0, 1]]), (31, 11, 11))
    pts = grid.points().reshape(31, 11, 11, 3)
    k = 2 * np.pi / PERIOD
    # u_n(X) = n (1 + 0.01 X_x) mm along x: the tissue at x came from X = (x - n) / (1 + 0.01 n)
    xs = pts[..., 0]
    frames = [np.exp(1j * k * ((xs - n) / (1 + 0.01 * n) - xs)) for n in range(13)]  # psi = k (X_x - x_x)
    x0 = np.array([[0.0, 0.0, 0.0], [2.0, -1.0, 3.0]])
    u, mag = track_points(x0, [frames], [0], PERIOD, grid)
    want = np.arange(13)[:, None] * (1 + 0.01 * x0[:, 0][None])
    assert np.allclose(u[..., 0], want, atol=2e-3)
    assert np.allclose(u[..., 1:], 0.0) and np.allclose(mag, 1.0, atol=2e-3)  # trilinear between samples


@pytest.mark.parametrize("with_surface", [False, True])
def test_known_affine_motion_of_a_tagged_ellipsoid(with_surface):
    from workbench.tracking.motion import fields_from_surfaces

    n_f = 4
    stacks = _tagged_stacks(n_f)
    v, f = _ellipsoid_mesh()
    verts = np.stack([v @ _motion(n)[0].T + _motion(n)[1] for n in range(n_f)])
    times = 0.036 * np.arange(n_f)
    surf = fields_from_surfaces(verts, f, times)[0] if with_surface else None
    series, inside, info = fields_from_tags(lambda n, name: stacks[(n, name)], ["x", "y", "z"], PERIOD, verts, f,
                                            times, surface_series=surf)
    assert info["tracked_points"] > 0.9 * inside.sum()
    pts = np.argwhere(inside) @ series.affine[:3, :3].T + series.affine[:3, 3]
    # 4 mm and more inside: away from the mask's edge, where the one-sided low-pass biases a sloped phase
    core = np.sum((pts / (RADII - 4.0)) ** 2, axis=1) <= 1.0
    for n in range(1, n_f):
        a, t = _motion(n)
        true = pts @ a.T + t - pts
        err = np.linalg.norm(series.fields[n][inside] - true, axis=1)
        motion = np.linalg.norm(true, axis=1).mean()
        assert motion > 1.5 * n
        assert err[core].mean() < 0.12 and err.mean() < 0.4, (n, err[core].mean(), err.mean())


def test_bad_input():
    grid = AnalysisGrid(np.eye(4), (4, 4, 4))
    with pytest.raises(InputError, match="direction"):
        harmonic_image(np.zeros((4, 4, 4)), np.ones((4, 4, 4), dtype=bool), grid.affine, 3, PERIOD)
    with pytest.raises(InputError, match="among x, y, z"):
        fields_from_tags(lambda n, s: None, ["w"], PERIOD, np.zeros((2, 4, 3)), np.zeros((4, 3), dtype=np.int64),  # type: ignore[arg-type,return-value]
                         np.array([0.0, 1.0]))
