"""Triangle-surface geometry used by the engine, the metrics and the oracle (vectorised, mm)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from workbench.geometry import SurfaceLocator as SurfaceLocator  # the closest-point kernels, re-exported
from workbench.geometry import closest_point_on_triangles as closest_point_on_triangles
from workbench.types import FloatArray, IntArray


def ray_hits(origin: FloatArray, directions: FloatArray, vertices: FloatArray, faces: IntArray,
             k: int = 24) -> tuple[FloatArray, np.ndarray]:
    """Farthest intersection of rays from one ``origin`` (3,) along unit ``directions`` (n, 3) with the surface.

    Candidate triangles are those whose centroid directions (seen from the origin) are nearest to each ray;
    rays without a hit are retried with 8 and 64 times more candidates.
    Returns distances (n,) mm (NaN where nothing was hit) and a (n,) bool hit flag.
    """
    tri = vertices[faces]
    cen = tri.mean(axis=1) - origin
    cen /= np.linalg.norm(cen, axis=1, keepdims=True)
    tree = cKDTree(cen)
    dist, ok = _ray_hits_k(origin, directions, tri, tree, min(k, faces.shape[0]))
    for kk in (8 * k, 64 * k):
        miss = ~ok
        if not miss.any():
            break
        d2, ok2 = _ray_hits_k(origin, directions[miss], tri, tree, min(kk, faces.shape[0]))
        dist[miss] = d2
        ok[miss] = ok2
    return dist, ok


def _ray_hits_k(origin: FloatArray, directions: FloatArray, tri: FloatArray, tree: cKDTree,
                k: int) -> tuple[FloatArray, np.ndarray]:
    _, idx = tree.query(directions, k=k)
    idx = np.asarray(idx).reshape(directions.shape[0], -1)
    t = tri[idx]  # (n, k, 3, 3)
    v0 = t[:, :, 0]
    e1 = t[:, :, 1] - v0
    e2 = t[:, :, 2] - v0
    d = directions[:, None, :]
    pvec = np.cross(d, e2)
    det = np.einsum("nki,nki->nk", e1, pvec)
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = 1.0 / det
        tvec = origin - v0
        u = np.einsum("nki,nki->nk", tvec, pvec) * inv
        qvec = np.cross(tvec, e1)
        v = np.einsum("nki,nki->nk", d, qvec) * inv
        dist = np.einsum("nki,nki->nk", e2, qvec) * inv
    eps = 1e-9
    hit = (np.abs(det) > 1e-14) & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (dist > 0)
    dist = np.where(hit, dist, -np.inf)
    far = dist.max(axis=1)
    ok = np.isfinite(far)
    return np.where(ok, far, np.nan), ok


def mesh_volume(vertices: FloatArray, faces: IntArray) -> float:
    """Signed enclosed volume (mm^3), positive for outward-oriented closed surfaces."""
    t = vertices[faces]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


def face_normals(vertices: FloatArray, faces: IntArray) -> FloatArray:
    """(m, 3) unit face normals (counter-clockwise = outward)."""
    t = vertices[faces]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    ln[ln == 0] = 1.0
    return n / ln


def fibonacci_sphere(n: int) -> FloatArray:
    """(n, 3) near-uniform unit vectors on the sphere (golden-angle spiral)."""
    i = np.arange(n, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
