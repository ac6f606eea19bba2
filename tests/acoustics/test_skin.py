"""Skinning to point masters and rigid frames: rigidity, dual-quaternion volume preservation, weights."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.acoustics.skin import (
    Skin,
    apply_dual_quaternions,
    linear_precision_weights,
    rigid_transform,
    surface_volume,
    transforms_to_dual_quaternions,
)
from workbench.errors import InputError


def _closed_cylinder(r=0.01, length=0.1, n_around=32, n_rings=41):
    th = 2 * np.pi * np.arange(n_around) / n_around
    z = np.linspace(-length / 2, length / 2, n_rings)
    v = np.stack([np.repeat(np.cos(th)[None] * r, n_rings, 0), np.repeat(np.sin(th)[None] * r, n_rings, 0),
                  np.repeat(z[:, None], n_around, 1)], -1).reshape(-1, 3)
    i = np.arange(n_rings - 1)[:, None] * n_around
    j = np.arange(n_around)[None]
    a0, a1 = i + j, i + (j + 1) % n_around
    faces = np.concatenate([np.stack([a0, a1, a1 + n_around], -1).reshape(-1, 3),
                            np.stack([a0, a1 + n_around, a0 + n_around], -1).reshape(-1, 3)])
    c0, c1 = len(v), len(v) + 1
    v = np.vstack([v, [[0, 0, -length / 2], [0, 0, length / 2]]])
    bottom = np.stack([np.full(n_around, c0), (j[0] + 1) % n_around, j[0]], -1)
    top = np.stack([np.full(n_around, c1), j[0] + (n_rings - 1) * n_around, (j[0] + 1) % n_around + (n_rings - 1) * n_around], -1)
    faces = np.vstack([faces, bottom, top])
    if surface_volume(v, faces) < 0:
        faces = faces[:, [0, 2, 1]]
    return v, faces


def _two_frame_skin():
    v, f = _closed_cylinder()
    t0, t1 = rigid_transform([0, 0, 0], [0, 0, -0.05]), rigid_transform([0, 0, 0], [0, 0, 0.05])
    w = np.clip((v[:, 2] + 0.05) / 0.1, 0, 1)
    return Skin(v, f, np.zeros((0, 3)), np.stack([t0, t1]), np.zeros((len(v), 0)), np.column_stack([1 - w, w])), t0, t1


@pytest.mark.parametrize("blend", ["linear", "dual_quaternion"])
def test_rigid_motion_of_frames_moves_skin_rigidly(blend):
    skin, t0, t1 = _two_frame_skin()
    motion = rigid_transform([0.4, -0.3, 1.1], [0.01, -0.02, 0.03])
    out = skin.deform(frames=np.stack([motion @ t0, motion @ t1]), blend=blend)
    expected = skin.vertices @ motion[:3, :3].T + motion[:3, 3]
    np.testing.assert_allclose(out, expected, atol=1e-12)


@pytest.mark.parametrize("blend", ["linear", "dual_quaternion"])
def test_rigid_motion_of_points_and_frames(blend):
    v, f = _closed_cylinder()
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, (60, 3)) * [0.015, 0.015, 0.06]
    frame = rigid_transform([0.1, 0.2, 0.3], [0.0, 0.0, -0.05])
    skin = Skin.attach(v, f, points=pts, frames=frame[None], k=8, falloff=0.01)
    total = skin.point_weights.sum(axis=1) + skin.frame_weights.sum(axis=1)
    np.testing.assert_allclose(total, 1.0, atol=1e-10)  # partition of unity
    assert skin.point_weights.sum() > 10 and skin.frame_weights.sum() > 10  # both kinds used
    motion = rigid_transform([-0.7, 0.2, 0.5], [0.02, 0.01, 0.0])
    out = skin.deform(points=pts @ motion[:3, :3].T + motion[:3, 3], frames=(motion @ frame)[None], blend=blend)
    np.testing.assert_allclose(out, v @ motion[:3, :3].T + motion[:3, 3], atol=1e-9)


def test_dual_quaternions_preserve_volume_better_under_twist():
    skin, t0, t1 = _two_frame_skin()
    twisted = rigid_transform([0, 0, np.radians(150)], [0, 0, 0.05])
    vol0 = surface_volume(skin.vertices, skin.faces)
    lin = surface_volume(skin.deform(frames=np.stack([t0, twisted]), blend="linear"), skin.faces) / vol0
    dq = surface_volume(skin.deform(frames=np.stack([t0, twisted]), blend="dual_quaternion"), skin.faces) / vol0
    assert abs(dq - 1) < 0.02  # DQ: volume kept
    assert lin < 0.7  # linear blending collapses ("candy wrapper")
    assert abs(dq - 1) < 0.1 * abs(lin - 1)


def test_dual_quaternion_round_trip():
    t = rigid_transform([0.3, 1.2, -0.4], [0.1, -0.2, 0.3])
    pts = np.random.default_rng(0).normal(size=(10, 3))
    dq = np.repeat(transforms_to_dual_quaternions(t[None]), 10, axis=0)
    np.testing.assert_allclose(apply_dual_quaternions(dq, pts), pts @ t[:3, :3].T + t[:3, 3], atol=1e-12)


def test_linear_precision_weights():
    rng = np.random.default_rng(1)
    pts = rng.uniform(size=(40, 3))
    v = rng.uniform(0.2, 0.8, size=(25, 3))
    idx, w = linear_precision_weights(v, pts, k=10)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nk,nki->ni", w, pts[idx]), v, atol=1e-12)


def test_bad_weights_rejected():
    v, f = _closed_cylinder(n_rings=3)
    with pytest.raises(InputError, match="sum to 1"):
        Skin(v, f, np.zeros((0, 3)), np.eye(4)[None], np.zeros((len(v), 0)), np.full((len(v), 1), 0.5))
    with pytest.raises(InputError):
        Skin.attach(v, f)
