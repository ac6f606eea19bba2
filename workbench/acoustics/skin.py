"""Skinning: a surface whose vertices follow point masters (FE nodes) and rigid frames.

q_v = q_v0 + sum_i w_vi f_i, with weights that sum to one per vertex (Stavness et al. 2014):

- a point master i contributes its displacement, f_i = x_i - x_i0;
- frame masters (rigid bodies, motion T_i = T_i(t) T_i(0)^-1) contribute T_i q_v0 - q_v0 blended either
  linearly (``"linear"``) or by dual quaternions (``"dual_quaternion"``: the frame weights blend the unit
  dual quaternions of the T_i, the normalised blend moves q_v0 rigidly, scaled by the frames' total weight).

Point weights are given linear precision (sum_i w_i x_i0 = W_p q_v0 for the vertex's total point
weight W_p), so any rigid or affine motion shared by all masters moves the surface with the same motion.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from workbench.errors import InputError

Blend = Literal["linear", "dual_quaternion"]


# -- quaternions ------------------------------------------------------------------------------------
def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of (..., 4) quaternions (w, x, y, z)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def rotation_to_quaternion(rot: np.ndarray) -> np.ndarray:
    """(m, 3, 3) rotation matrices -> (m, 4) unit quaternions (w, x, y, z), w >= 0."""
    r = np.asarray(rot, dtype=float).reshape(-1, 3, 3)
    q = np.empty((r.shape[0], 4))
    tr = np.trace(r, axis1=1, axis2=2)
    cand = np.stack([tr, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    for case in range(4):
        s = k == case
        if not np.any(s):
            continue
        m = r[s]
        if case == 0:
            t = np.sqrt(1.0 + tr[s]) * 2
            q[s] = np.column_stack([0.25 * t, (m[:, 2, 1] - m[:, 1, 2]) / t, (m[:, 0, 2] - m[:, 2, 0]) / t,
                                    (m[:, 1, 0] - m[:, 0, 1]) / t])
        else:
            i = case - 1
            j, kk = (i + 1) % 3, (i + 2) % 3
            t = np.sqrt(1.0 + m[:, i, i] - m[:, j, j] - m[:, kk, kk]) * 2
            comp = np.empty((m.shape[0], 4))
            comp[:, 0] = (m[:, kk, j] - m[:, j, kk]) / t
            comp[:, 1 + i] = 0.25 * t
            comp[:, 1 + j] = (m[:, j, i] + m[:, i, j]) / t
            comp[:, 1 + kk] = (m[:, kk, i] + m[:, i, kk]) / t
            q[s] = comp
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, :1] < 0, -q, q)


def transforms_to_dual_quaternions(transforms: np.ndarray) -> np.ndarray:
    """(m, 4, 4) rigid transforms -> (m, 8) unit dual quaternions (real part, dual part)."""
    t = np.asarray(transforms, dtype=float)
    q0 = rotation_to_quaternion(t[:, :3, :3])
    tq = np.concatenate([np.zeros((t.shape[0], 1)), t[:, :3, 3]], axis=1)
    qe = 0.5 * _qmul(tq, q0)
    return np.concatenate([q0, qe], axis=1)


def apply_dual_quaternions(dq: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Moves ``points`` (n, 3) by per-point dual quaternions ``dq`` (n, 8), normalising them first."""
    q0, qe = dq[:, :4], dq[:, 4:]
    norm = np.linalg.norm(q0, axis=1, keepdims=True)
    q0, qe = q0 / norm, qe / norm
    w, v = q0[:, :1], q0[:, 1:]
    rotated = points + 2 * np.cross(v, np.cross(v, points) + w * points)
    conj = q0 * np.array([1.0, -1.0, -1.0, -1.0])
    trans = 2 * _qmul(qe, conj)[:, 1:]
    return rotated + trans


# -- weights -----------------------------------------------------------------------------------------
def linear_precision_weights(vertices: np.ndarray, points: np.ndarray, *, k: int = 8, power: float = 2.0,
                             total: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Weights of the ``k`` nearest ``points`` (p, 3) for each vertex (n, 3) with sum ``total`` (n,)
    (default 1) and first moment total * vertex (linear precision).

    Start from inverse-distance weights d^-power and correct them as w_i = w~_i (a + b . (x_i - q)), the
    closest such weights in the w~-weighted least-squares sense. Returns ``(indices (n, k) int,
    weights (n, k) float)``.
    """
    v = np.asarray(vertices, dtype=float)
    p = np.asarray(points, dtype=float)
    if p.shape[0] < 4:
        raise InputError("linear-precision weights need at least 4 point masters", "points")
    k = min(k, p.shape[0])
    dist, idx = cKDTree(p).query(v, k=k)
    dist = np.asarray(dist).reshape(v.shape[0], k)
    idx = np.asarray(idx).reshape(v.shape[0], k)
    scale = np.maximum(dist.mean(axis=1, keepdims=True), 1e-12)
    wt = (np.maximum(dist, 1e-9 * scale) / scale) ** -power
    wt /= wt.sum(axis=1, keepdims=True)
    d = (p[idx] - v[:, None, :]) / scale[:, :, None]  # (n, k, 3), scaled for conditioning
    s = np.ones(v.shape[0]) if total is None else np.asarray(total, dtype=float)
    mat = np.zeros((v.shape[0], 4, 4))
    mat[:, 0, 0] = wt.sum(axis=1)
    mat[:, 0, 1:] = np.einsum("nk,nki->ni", wt, d)
    mat[:, 1:, 0] = mat[:, 0, 1:]
    mat[:, 1:, 1:] = np.einsum("nk,nki,nkj->nij", wt, d, d)
    rhs = np.zeros((v.shape[0], 4))
    rhs[:, 0] = s
    coef = np.einsum("nij,nj->ni", np.linalg.pinv(mat, rcond=1e-12), rhs)
    w = wt * (coef[:, :1] + np.einsum("nki,ni->nk", d, coef[:, 1:]))
    return idx, w


@dataclass(eq=False)
class Skin:
    """A skinned surface.

    vertices: (n, 3) float rest positions (m). faces: (t, 3) int.
    points: (p, 3) float rest positions of point masters (FE nodes); may be empty.
    frames: (f, 4, 4) float rest poses of frame masters (rigid bodies); may be empty.
    point_weights: (n, p) float; frame_weights: (n, f) float; every row of both together sums to one.
    """

    vertices: np.ndarray
    faces: np.ndarray
    points: np.ndarray
    frames: np.ndarray
    point_weights: np.ndarray
    frame_weights: np.ndarray

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=float)
        self.faces = np.asarray(self.faces, dtype=np.int64)
        self.points = np.asarray(self.points, dtype=float).reshape(-1, 3)
        self.frames = np.asarray(self.frames, dtype=float).reshape(-1, 4, 4)
        n = self.vertices.shape[0]
        self.point_weights = np.asarray(self.point_weights, dtype=float).reshape(n, self.points.shape[0])
        self.frame_weights = np.asarray(self.frame_weights, dtype=float).reshape(n, self.frames.shape[0])
        tot = self.point_weights.sum(axis=1) + self.frame_weights.sum(axis=1)
        if not np.allclose(tot, 1.0, atol=1e-8):
            raise InputError(f"skinning weights must sum to 1 per vertex (worst {tot[np.argmax(np.abs(tot - 1))]:.6g})",
                             "weights")
        if np.any(self.frame_weights < 0):
            raise InputError("frame weights must be >= 0", "frame_weights")

    @classmethod
    def attach(cls, vertices: np.ndarray, faces: np.ndarray, *, points: np.ndarray | None = None,
               frames: np.ndarray | None = None, frame_surfaces: list[np.ndarray] | None = None,
               k: int = 8, falloff: float = 0.01) -> Skin:
        """Weights from distances: each vertex shares its weight between the frames and the points in
        proportion to exp(-d / falloff) of its distance d (m) to the nearest point master and to each
        frame's surface samples (``frame_surfaces[i]`` (k_i, 3); default the frame origin); the point share
        is then spread over the ``k`` nearest points with linear precision."""
        v = np.asarray(vertices, dtype=float)
        pts = np.zeros((0, 3)) if points is None else np.asarray(points, dtype=float).reshape(-1, 3)
        frs = np.zeros((0, 4, 4)) if frames is None else np.asarray(frames, dtype=float).reshape(-1, 4, 4)
        if pts.shape[0] == 0 and frs.shape[0] == 0:
            raise InputError("a skin needs at least one point or frame master", "masters")
        surf = frame_surfaces or [f[None, :3, 3] for f in frs]
        if len(surf) != frs.shape[0]:
            raise InputError("one surface sample set per frame", "frame_surfaces")
        dists = [cKDTree(np.asarray(s, dtype=float).reshape(-1, 3)).query(v)[0] for s in surf]
        if pts.shape[0]:
            dists.append(cKDTree(pts).query(v)[0])
        dmat = np.column_stack(dists)
        raw = np.exp(-(dmat - dmat.min(axis=1, keepdims=True)) / falloff)
        raw /= raw.sum(axis=1, keepdims=True)
        fw = raw[:, : frs.shape[0]]
        pw = np.zeros((v.shape[0], pts.shape[0]))
        if pts.shape[0]:
            share = raw[:, -1]
            idx, w = linear_precision_weights(v, pts, k=k, total=share)
            np.put_along_axis(pw, idx, w, axis=1)
        return cls(v, faces, pts, frs, pw, fw)

    def deform(self, points: np.ndarray | None = None, frames: np.ndarray | None = None,
               blend: Blend = "linear") -> np.ndarray:
        """(n, 3) float skin vertices for master positions ``points`` (p, 3) and poses ``frames`` (f, 4, 4)."""
        out = self.vertices.copy()
        if self.points.shape[0]:
            pts = self.points if points is None else np.asarray(points, dtype=float).reshape(self.points.shape)
            out += self.point_weights @ (pts - self.points)
        if self.frames.shape[0]:
            frs = self.frames if frames is None else np.asarray(frames, dtype=float).reshape(self.frames.shape)
            motion = frs @ np.linalg.inv(self.frames)  # (f, 4, 4)
            if blend == "linear":
                moved = np.einsum("fij,nj->fni", motion[:, :3, :3], self.vertices) + motion[None, :, :3, 3].transpose(1, 0, 2)
                out += np.einsum("nf,fni->ni", self.frame_weights, moved - self.vertices[None])
            elif blend == "dual_quaternion":
                dq = transforms_to_dual_quaternions(motion)
                # keep every quaternion in the hemisphere of the heaviest one (shortest path)
                wsum = self.frame_weights.sum(axis=1)
                pivot = dq[np.argmax(self.frame_weights, axis=1), :4]
                sign = np.sign(np.einsum("ni,fi->nf", pivot, dq[:, :4]))
                sign[sign == 0] = 1.0
                blended = np.einsum("nf,fi->ni", self.frame_weights * sign, dq)
                has = wsum > 0
                moved = self.vertices.copy()
                moved[has] = apply_dual_quaternions(blended[has], self.vertices[has])
                out += wsum[:, None] * (moved - self.vertices)
            else:
                raise InputError(f"unknown blend {blend!r}; use linear or dual_quaternion", "blend")
        return out


def rigid_transform(rotation_vector: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(4, 4) transform from an axis-angle vector (rad) and a translation (m)."""
    rv = np.asarray(rotation_vector, dtype=float)
    th = np.linalg.norm(rv)
    kx = np.zeros((3, 3))
    if th > 0:
        k = rv / th
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    r = np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = translation
    return t


def surface_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume of a closed, outward-oriented triangle surface (divergence theorem)."""
    p = np.asarray(vertices)[np.asarray(faces)]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)
