"""Segmentation metrics: Dice on label maps, modified Hausdorff distance (Dubuisson & Jain 1994),
95th-percentile Hausdorff, mean surface distance, and rasterisation of closed surfaces on a voxel grid.

Distances are in mm. ``mhd(va, vb)`` on vertex sets is the definition of the thesis; passing the
surfaces' faces measures vertex-to-surface distances instead (closest point on the other triangle
surface), which removes the bias of sparse vertex sets.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.spatial import cKDTree

from workbench.errors import InputError
from workbench.imaging.volume import Volume
from workbench.segmentation.geometry import SurfaceLocator
from workbench.types import FloatArray, IntArray


def dice(a: np.ndarray | Volume, b: np.ndarray | Volume, label: int | None = None) -> float:
    """Dice coefficient 2 |A n B| / (|A| + |B|) in [0, 1] of two label arrays (same shape).

    label: compare voxels equal to ``label``; None = all non-zero voxels.
    """
    aa = np.asarray(a.data if isinstance(a, Volume) else a)
    bb = np.asarray(b.data if isinstance(b, Volume) else b)
    if aa.shape != bb.shape:
        raise InputError(f"label maps differ in shape: {aa.shape} vs {bb.shape}", "labels")
    ma = aa != 0 if label is None else aa == label
    mb = bb != 0 if label is None else bb == label
    total = int(ma.sum()) + int(mb.sum())
    if total == 0:
        return 1.0
    return 2.0 * int(np.logical_and(ma, mb).sum()) / total


def _directed(va: FloatArray, vb: FloatArray, faces_b: IntArray | None) -> FloatArray:
    va = np.asarray(va, dtype=np.float64)
    vb = np.asarray(vb, dtype=np.float64)
    if va.ndim != 2 or va.shape[1] != 3 or vb.ndim != 2 or vb.shape[1] != 3 or not len(va) or not len(vb):
        raise InputError("point sets must be non-empty (n, 3) arrays", "vertices")
    if faces_b is None:
        d, _ = cKDTree(vb).query(va)
        return np.asarray(d)
    _, d, _ = SurfaceLocator(vb, np.asarray(faces_b, dtype=np.int64)).closest(va)
    return d


def surface_distances(va: FloatArray, vb: FloatArray, faces_a: IntArray | None = None,
                      faces_b: IntArray | None = None) -> tuple[FloatArray, FloatArray]:
    """Distances (mm) from every point of A to B and from every point of B to A."""
    return _directed(va, vb, faces_b), _directed(vb, va, faces_a)


def mhd(va: FloatArray, vb: FloatArray, faces_a: IntArray | None = None, faces_b: IntArray | None = None) -> float:
    """Modified Hausdorff distance max(d(A, B), d(B, A)), d(A, B) = mean over a in A of min_b |a - b| (mm)."""
    ab, ba = surface_distances(va, vb, faces_a, faces_b)
    return float(max(ab.mean(), ba.mean()))


def hd95(va: FloatArray, vb: FloatArray, faces_a: IntArray | None = None, faces_b: IntArray | None = None) -> float:
    """95th-percentile symmetric Hausdorff distance (mm): the larger of the two directed 95th percentiles."""
    ab, ba = surface_distances(va, vb, faces_a, faces_b)
    return float(max(np.percentile(ab, 95), np.percentile(ba, 95)))


def mean_surface_distance(va: FloatArray, vb: FloatArray, faces_a: IntArray | None = None,
                          faces_b: IntArray | None = None) -> float:
    """Symmetric mean surface distance (mm): mean of all distances A->B and B->A."""
    ab, ba = surface_distances(va, vb, faces_a, faces_b)
    return float(np.concatenate([ab, ba]).mean())


@numba.njit(cache=True)
def _edge(vx, vy, u, w, px, py):  # pragma: no cover - compiled
    # orientation of p against the edge (u, w), evaluated with the lower vertex index first so that the
    # two triangles sharing an edge get exactly opposite values (no gaps, no double hits)
    if u < w:
        return (vx[w] - vx[u]) * (py - vy[u]) - (vy[w] - vy[u]) * (px - vx[u])
    return -((vx[u] - vx[w]) * (py - vy[w]) - (vy[u] - vy[w]) * (px - vx[w]))


@numba.njit(cache=True)
def _column_hits(pts, faces, ni, nj, nk):  # pragma: no cover - compiled
    # for each triangle (vertices in voxel coordinates), the k-coordinates where it crosses column (i, j)
    cap = 64
    counts = np.zeros((ni, nj), dtype=np.int64)
    hits = np.empty((ni, nj, cap))
    overflow = False
    vx = pts[:, 0]
    vy = pts[:, 1]
    vz = pts[:, 2]
    for t in range(faces.shape[0]):
        a, b, c = faces[t, 0], faces[t, 1], faces[t, 2]
        i_lo = max(int(np.ceil(min(vx[a], vx[b], vx[c]) - 1.41421356e-4)), 0)
        i_hi = min(int(np.floor(max(vx[a], vx[b], vx[c]) - 1.41421356e-4)), ni - 1)
        j_lo = max(int(np.ceil(min(vy[a], vy[b], vy[c]) - 1.73205081e-4)), 0)
        j_hi = min(int(np.floor(max(vy[a], vy[b], vy[c]) - 1.73205081e-4)), nj - 1)
        for i in range(i_lo, i_hi + 1):
            # the ray runs a tiny irrational offset away from the voxel centre so that it meets no vertex
            px = i + 1.41421356e-4
            for j in range(j_lo, j_hi + 1):
                py = j + 1.73205081e-4
                e0 = _edge(vx, vy, b, c, px, py)
                e1 = _edge(vx, vy, c, a, px, py)
                e2 = _edge(vx, vy, a, b, px, py)
                if not ((e0 > 0 and e1 > 0 and e2 > 0) or (e0 < 0 and e1 < 0 and e2 < 0)):
                    continue
                tot = e0 + e1 + e2
                z = (e0 * vz[a] + e1 * vz[b] + e2 * vz[c]) / tot
                cnt = counts[i, j]
                if cnt < cap:
                    hits[i, j, cnt] = z
                    counts[i, j] = cnt + 1
                else:
                    overflow = True
    return hits, counts, overflow


@numba.njit(cache=True)
def _fill(hits, counts, nk):  # pragma: no cover - compiled
    ni, nj = counts.shape
    out = np.zeros((ni, nj, nk), dtype=np.uint8)
    for i in range(ni):
        for j in range(nj):
            c = counts[i, j]
            if c < 2:
                continue
            z = np.sort(hits[i, j, :c])
            for p in range(0, c - 1, 2):
                k0 = max(int(np.ceil(z[p])), 0)
                k1 = min(int(np.floor(z[p + 1])), nk - 1)
                for k in range(k0, k1 + 1):
                    out[i, j, k] = 1
    return out


def rasterize(vertices: FloatArray, faces: IntArray, like: Volume) -> Volume:
    """Label map (uint8, 1 inside) of a closed surface on the grid of ``like``: a voxel is inside when its
    centre is (parity of surface crossings along the voxel's k column)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise InputError("rasterize needs (n, 3) vertices and (m, 3) faces", "surface")
    ijk = like.world_to_voxel(v)
    ni, nj, nk = like.shape
    data = np.zeros((ni, nj, nk), dtype=np.uint8)
    lo = np.maximum(np.floor(ijk.min(axis=0)).astype(int), 0)
    hi = np.minimum(np.ceil(ijk.max(axis=0)).astype(int), np.asarray(like.shape) - 1)
    if np.any(hi < lo):
        return Volume(data, like.affine.copy(), {"labels": {"1": "tongue"}})
    sub = np.ascontiguousarray(ijk - np.array([lo[0], lo[1], 0.0]))
    hits, counts, overflow = _column_hits(sub, np.ascontiguousarray(f), int(hi[0] - lo[0] + 1),
                                          int(hi[1] - lo[1] + 1), nk)
    if overflow:
        raise InputError("surface crosses a voxel column more than 64 times; is it closed?", "surface")
    data[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1] = _fill(hits, counts, nk)
    return Volume(data, like.affine.copy(), {"labels": {"1": "tongue"}})
