"""Motion input (field inversion, sampling, interpolation, readers) and the activation QP."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.errors import FormatError, InputError
from workbench.imaging.volume import sample_voxels
from workbench.inverse.motion import (
    DisplacementSeries,
    PointTrajectories,
    invert_field,
    read_series,
    read_trajectories_csv,
    save_series_npz,
)
from workbench.inverse.qp import ActivationQP, solve_dense


def _grid(shape=(24, 24, 24), spacing=2.0):
    aff = np.diag([spacing, spacing, spacing, 1.0])
    aff[:3, 3] = -spacing * (np.asarray(shape) - 1) / 2
    ijk = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1).astype(float)
    x = ijk @ aff[:3, :3].T + aff[:3, 3]
    return aff, x


def _swirl(x, amp=3.0, width=12.0):
    """A smooth, invertible displacement (mm): a rotation-like swirl about z decaying with radius."""
    r2 = (x[..., 0] ** 2 + x[..., 1] ** 2 + x[..., 2] ** 2) / width**2
    g = amp * np.exp(-r2)
    return np.stack([-x[..., 1] / width * g, x[..., 0] / width * g, 0.5 * g], axis=-1)


def test_inverse_composed_with_field_is_identity():
    aff, x = _grid()
    u = _swirl(x)
    v = invert_field(u, aff)
    # X = x + v(x); then x' = X + u(X) must return to x (inside, away from the clamped edges)
    flat = x.reshape(-1, 3)
    back = flat + v.reshape(-1, 3)
    inv = np.linalg.inv(aff)
    ijk = back @ inv[:3, :3].T + inv[:3, 3]
    uu = np.stack([sample_voxels(u[..., c], ijk) for c in range(3)], 1)
    err = np.linalg.norm(back + uu - flat, axis=1).reshape(x.shape[:3])
    core = err[6:-6, 6:-6, 6:-6]
    assert core.max() < 0.05  # mm, trilinear interpolation error of a 2 mm grid
    assert np.abs(v).max() > 1.0  # the field is not trivial


def test_frame_to_frame_motion_of_a_rigid_translation():
    aff, x = _grid((12, 12, 12), 2.0)
    fields = np.stack([np.zeros_like(x), np.broadcast_to([1.0, 0, 0], x.shape), np.broadcast_to([3.0, 0, 0], x.shape)])
    s = DisplacementSeries(fields, aff, np.array([0.0, 0.036, 0.072]))
    pts = np.array([[0.0, 0.0, 0.0], [2.0, -3.0, 1.0]]) + [1.0, 0, 0]  # at frame 1
    d = s.frame_to_frame(1, pts)
    assert np.allclose(d, [[2.0, 0, 0], [2.0, 0, 0]], atol=1e-9)


def test_sphere_average_of_a_linear_field_equals_its_centre_value():
    aff, x = _grid((16, 16, 16), 1.5)
    u = 0.1 * x  # linear: the ball average equals the centre value
    s = DisplacementSeries(u[None], aff, np.array([0.0]))
    p = np.array([[1.3, -2.1, 0.7]])
    assert np.allclose(s.sample(0, p, radius=3.0), 0.1 * p, atol=1e-9)
    with pytest.raises(InputError, match="outside"):
        s.sample(0, np.array([[100.0, 0, 0]]))


def test_cubic_interpolation_reproduces_a_cubic_path():
    t = np.linspace(0, 1, 6)
    path = np.stack([t**3 - t, 2 * t**2, np.sin(0 * t)], -1)[:, None, :]
    tr = PointTrajectories(path, t)
    tq = 0.37
    # a not-a-knot cubic spline through samples of a cubic reproduces it exactly
    assert np.allclose(tr.at(tq)[0], [tq**3 - tq, 2 * tq**2, 0.0], atol=1e-12)
    assert np.allclose(tr.velocity(tq)[0], [3 * tq**2 - 1, 4 * tq, 0.0], atol=1e-10)


def test_readers_and_bad_input(tmp_path):
    aff, x = _grid((6, 6, 6), 2.0)
    s = DisplacementSeries(np.stack([np.zeros_like(x), _swirl(x)]), aff, np.array([0.0, 0.036]))
    p = save_series_npz(s, tmp_path / "f.npz")
    back = read_series(p)
    assert back.n_frames == 2 and np.allclose(back.fields, s.fields, atol=1e-5)
    with pytest.raises(InputError, match="expected 26 frames"):
        back.check(n_frames=26)
    with pytest.raises(InputError, match="grid"):
        back.check(grid_shape=(7, 6, 6))
    import nibabel as nib

    img = nib.Nifti1Image(np.moveaxis(s.fields, 0, 3).astype(np.float32), aff)
    img.header.set_zooms((2.0, 2.0, 2.0, 0.036, 1.0))
    nib.save(img, tmp_path / "f.nii.gz")
    nb = read_series(tmp_path / "f.nii.gz")
    assert nb.n_frames == 2 and np.isclose(nb.times[1], 0.036)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(FormatError):
        read_series(tmp_path / "bad.npz")
    csvp = tmp_path / "t.csv"
    csvp.write_text("point,frame,x,y,z\n0,0,1,2,3\n0,1,2,2,3\n1,0,0,0,0\n1,1,0,1,0\n")
    tr = read_trajectories_csv(csvp, frame_interval=0.036)
    assert tr.positions.shape == (2, 2, 3) and np.isclose(tr.times[1], 0.036)
    csvp.write_text("point,frame,x,y,z\n0,0,1,2,3\n0,1,2,2,3\n1,0,0,0,0\n")
    with pytest.raises(FormatError, match="missing"):
        read_trajectories_csv(csvp, frame_interval=0.036)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_qp_matches_the_dense_reference(seed):
    rng = np.random.default_rng(seed)
    h = rng.normal(size=(30, 8))
    a_true = rng.uniform(0, 1, 8)
    a_true[:2] = [0.0, 1.0]
    v = h @ a_true + 0.3 * rng.normal(size=30) + 2.0 * h[:, 0] * 0  # noisy, some bounds active
    v -= 3.0 * h[:, 1]  # pushes control 1 below zero in the unconstrained solution
    a_prev = rng.uniform(0, 1, 8)
    qp = ActivationQP(8, alpha=0.05, beta=0.02)
    res = qp.solve(h, v, a_prev)
    ref = solve_dense(h, v, a_prev, 0.05, 0.02)
    assert np.allclose(res.activations, ref, atol=1e-4)
    assert np.all((res.activations >= 0) & (res.activations <= 1))
    # warm-started second solve with new data
    res2 = qp.solve(h, h @ a_true, res.activations)
    ref2 = solve_dense(h, h @ a_true, res.activations, 0.05, 0.02)
    assert np.allclose(res2.activations, ref2, atol=1e-4)


def test_unreachable_target_is_flagged_not_skipped():
    h = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    v = np.array([0.0, 0.0, 5.0])  # a direction no control can produce
    res = ActivationQP(2, 0.01, 0.0).solve(h, v)
    assert res.flagged and np.allclose(res.activations, 0.0, atol=1e-6)
