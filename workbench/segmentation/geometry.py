"""Triangle-surface geometry used by the engine, the metrics and the oracle (vectorised, mm)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from workbench.types import FloatArray, IntArray


def closest_point_on_triangles(p: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """Closest point to each ``p`` on the triangle (a, b, c); all arrays (..., 3), result (..., 3).

    Region tests on the barycentric coordinates (vertex, edge and face regions of the triangle).
    """
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = np.einsum("...i,...i->...", ab, ap)
    d2 = np.einsum("...i,...i->...", ac, ap)
    bp = p - b
    d3 = np.einsum("...i,...i->...", ab, bp)
    d4 = np.einsum("...i,...i->...", ac, bp)
    cp = p - c
    d5 = np.einsum("...i,...i->...", ab, cp)
    d6 = np.einsum("...i,...i->...", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = va + vb + vc
        v_face = vb / denom
        w_face = vc / denom
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    out = a + v_face[..., None] * ab + w_face[..., None] * ac
    # edge BC
    m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    out = np.where(m[..., None], b + t_bc[..., None] * (c - b), out)
    # edge AC
    m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out = np.where(m[..., None], a + t_ac[..., None] * ac, out)
    # edge AB
    m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out = np.where(m[..., None], a + t_ab[..., None] * ab, out)
    # vertices
    m = (d6 >= 0) & (d5 <= d6)
    out = np.where(m[..., None], c, out)
    m = (d3 >= 0) & (d4 <= d3)
    out = np.where(m[..., None], b, out)
    m = (d1 <= 0) & (d2 <= 0)
    out = np.where(m[..., None], a, out)
    return out


class SurfaceLocator:
    """Closest points on a fixed triangle surface.

    Candidates are the ``k`` triangles whose centroids are nearest to the query, refined by the exact
    point-triangle distance; with near-uniform meshes this finds the true closest point.
    """

    def __init__(self, vertices: FloatArray, faces: IntArray, k: int = 16) -> None:
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.tri = self.vertices[self.faces]  # (m, 3, 3)
        self.tree = cKDTree(self.tri.mean(axis=1))
        self.k = int(min(k, self.faces.shape[0]))

    def closest(self, points: FloatArray) -> tuple[FloatArray, FloatArray, IntArray]:
        """points (n, 3) -> closest points (n, 3), distances (n,) mm, triangle index (n,)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        _, idx = self.tree.query(p, k=self.k)
        idx = np.asarray(idx).reshape(p.shape[0], -1)
        t = self.tri[idx]  # (n, k, 3, 3)
        q = closest_point_on_triangles(p[:, None, :], t[:, :, 0], t[:, :, 1], t[:, :, 2])
        d = np.linalg.norm(q - p[:, None, :], axis=2)
        best = np.argmin(d, axis=1)
        rows = np.arange(p.shape[0])
        return q[rows, best], d[rows, best], idx[rows, best]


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
