"""Small geometric kernels shared by several packages (inside tests, rasterisation).

All functions are vectorised over points / triangles; units are those of the inputs.
"""

from __future__ import annotations

import numpy as np

from workbench.errors import InputError
from workbench.types import BoolArray, FloatArray

# A tiny irrational offset of the scan lines keeps them off mesh edges and vertices.
_JITTER = np.array([1.2345678e-6, 2.7182818e-6])


def inside_grid(
    vertices: np.ndarray,
    faces: np.ndarray,
    origin: np.ndarray,
    spacing: np.ndarray,
    shape: tuple[int, int, int],
) -> BoolArray:
    """Which points of a regular axis-aligned grid lie inside a closed triangle surface.

    Scan-line parity along the third axis: every grid column (i, j) casts a ray along +z and counts the
    triangles it crosses below each grid point.

    Parameters
    ----------
    vertices: (n, 3) float, surface vertices (same frame and unit as the grid).
    faces: (m, 3) int, triangles (closed surface; orientation does not matter).
    origin: (3,) float, position of grid point (0, 0, 0).
    spacing: (3,) float, grid step along each axis (> 0).
    shape: grid size (I, J, K).

    Returns
    -------
    (I, J, K) bool.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    origin = np.asarray(origin, dtype=np.float64)
    spacing = np.asarray(spacing, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"expected (n, 3) vertices and (m, 3) faces, got {v.shape} and {f.shape}", "surface")
    if np.any(spacing <= 0):
        raise InputError("grid spacing must be positive", "spacing")
    ni, nj, nk = (int(s) for s in shape)
    out_counts = np.zeros((ni, nj, nk + 1), dtype=np.int32)
    if len(f) == 0:
        return np.zeros((ni, nj, nk), dtype=bool)
    g = (v - origin) / spacing  # grid coordinates
    tri = g[f]  # (m, 3, 3)
    lo = np.ceil(tri[:, :, :2].min(axis=1) - _JITTER).astype(np.int64)
    hi = np.floor(tri[:, :, :2].max(axis=1) - _JITTER).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi[:, 0] = np.minimum(hi[:, 0], ni - 1)
    hi[:, 1] = np.minimum(hi[:, 1], nj - 1)
    wi = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    wj = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    n_pairs = wi * wj
    total = int(n_pairs.sum())
    if total == 0:
        return np.zeros((ni, nj, nk), dtype=bool)
    tid = np.repeat(np.arange(len(f)), n_pairs)
    start = np.cumsum(n_pairs) - n_pairs
    local = np.arange(total) - np.repeat(start, n_pairs)
    ci = lo[tid, 0] + local // wj[tid]
    cj = lo[tid, 1] + local % wj[tid]
    px = ci + _JITTER[0]
    py = cj + _JITTER[1]
    a, b, c = tri[tid, 0], tri[tid, 1], tri[tid, 2]
    # 2D barycentric coordinates of the column in the projected triangle
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(det) > 1e-300
    det_safe = np.where(ok, det, 1.0)
    l1 = ((px - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (py - a[:, 1])) / det_safe
    l2 = ((b[:, 0] - a[:, 0]) * (py - a[:, 1]) - (px - a[:, 0]) * (b[:, 1] - a[:, 1])) / det_safe
    l0 = 1.0 - l1 - l2
    hit = ok & (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
    z = l0 * a[:, 2] + l1 * b[:, 2] + l2 * c[:, 2]
    ci, cj, z = ci[hit], cj[hit], z[hit]
    kz = np.clip(np.floor(z).astype(np.int64) + 1, 0, nk)  # first grid index strictly above the crossing
    np.add.at(out_counts, (ci, cj, kz), 1)
    below = np.cumsum(out_counts, axis=2)[:, :, :nk]
    return (below % 2) == 1


def inside_points(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, chunk: int = 2048) -> BoolArray:
    """Inside test for arbitrary points by the generalised winding number (robust to small defects).

    Parameters
    ----------
    vertices: (n, 3) float; faces: (m, 3) int, closed outward-oriented surface; points: (p, 3) float.

    Returns
    -------
    (p,) bool, True where the winding number exceeds 1/2.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    out = np.empty(len(pts), dtype=bool)
    tri = v[f]
    for s in range(0, len(pts), chunk):
        p = pts[s : s + chunk]
        a = tri[None, :, 0, :] - p[:, None, :]
        b = tri[None, :, 1, :] - p[:, None, :]
        c = tri[None, :, 2, :] - p[:, None, :]
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        num = np.einsum("pti,pti->pt", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("pti,pti->pt", a, b) * lc
            + np.einsum("pti,pti->pt", b, c) * la
            + np.einsum("pti,pti->pt", c, a) * lb
        )
        w = np.arctan2(num, den).sum(axis=1) / (2.0 * np.pi)
        out[s : s + chunk] = w > 0.5
    return out


def rasterize_surface(vertices: np.ndarray, faces: np.ndarray, affine: np.ndarray, shape: tuple[int, int, int]) -> BoolArray:
    """Voxels of a grid whose centres lie inside a closed surface.

    Parameters
    ----------
    vertices: (n, 3) float, world mm; faces: (m, 3) int.
    affine: (4, 4) voxel -> world; shape: (I, J, K).

    Returns
    -------
    (I, J, K) bool.
    """
    inv = np.linalg.inv(np.asarray(affine, dtype=np.float64))
    ijk = np.asarray(vertices, dtype=np.float64) @ inv[:3, :3].T + inv[:3, 3]
    return inside_grid(ijk, faces, np.zeros(3), np.ones(3), shape)


def triangle_normals(vertices: np.ndarray, faces: np.ndarray) -> FloatArray:
    """(m, 3) float unit normals of triangles (zero for degenerate ones)."""
    t = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
