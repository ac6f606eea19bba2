"""Small geometric kernels shared by several packages (inside tests, the voxeliser, mesh boundaries,
closest points on triangle surfaces).

All functions are vectorised over points / triangles; units are those of the inputs.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.spatial import cKDTree

from workbench.errors import InputError
from workbench.types import BoolArray, FloatArray, IntArray

# The scan lines run a tiny irrational fraction of a grid step away from the grid columns, so that they
# meet no mesh vertex placed on grid coordinates (box corners, marching-cubes vertices).
_JITTER = np.array([1.2345678e-6, 2.7182818e-6])
#: at most this many (triangle, column) pairs are held in memory at once
_PAIR_CHUNK = 1 << 21
#: at most this many (query, candidate triangle) pairs are evaluated at once
_CANDIDATE_CHUNK = 1 << 18


def _edge_functions(g: FloatArray, f: IntArray, px: FloatArray, py: FloatArray, tid: IntArray) -> FloatArray:
    """(3, p) orientations of the points (px, py) (p,) against the edges (b, c), (c, a), (a, b) of the
    triangles ``f[tid]`` projected on the first two axes of ``g``.

    Each edge is evaluated from its lower vertex index to its higher one (and the sign put back after), so
    two triangles that share an edge get exactly opposite values: a scan line near the edge crosses one
    of them, never both or neither.
    """
    out = np.empty((3, len(tid)))
    for e, (u, w) in enumerate(((1, 2), (2, 0), (0, 1))):
        iu, iw = f[tid, u], f[tid, w]
        lo, hi = np.minimum(iu, iw), np.maximum(iu, iw)
        x0, y0 = g[lo, 0], g[lo, 1]
        val = (g[hi, 0] - x0) * (py - y0) - (g[hi, 1] - y0) * (px - x0)
        out[e] = np.where(iu < iw, val, -val)
    return out


def inside_grid(
    vertices: np.ndarray,
    faces: np.ndarray,
    origin: np.ndarray,
    spacing: np.ndarray,
    shape: tuple[int, int, int],
) -> BoolArray:
    """Which points of a regular axis-aligned grid lie inside a closed triangle surface.

    Scan-line parity along the third axis: every grid column (i, j) casts a line along z, the triangles
    it crosses are found with watertight edge functions (see :func:`_edge_functions`), and a grid point
    is inside when an odd number of crossings lie strictly below it. The lines are offset by a tiny
    irrational fraction of a step (``_JITTER``) so that none passes through a vertex. This is the one
    closed-surface voxeliser of the workbench (labels maps, phantoms, mesh generation all use it).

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
    if len(f) == 0 or min(ni, nj, nk) <= 0:
        return np.zeros((max(ni, 0), max(nj, 0), max(nk, 0)), dtype=bool)
    g = (v - origin) / spacing  # grid coordinates
    tri = g[f]  # (m, 3, 3)
    lo = np.maximum(np.ceil(tri[:, :, :2].min(axis=1) - _JITTER).astype(np.int64), 0)
    hi = np.floor(tri[:, :, :2].max(axis=1) - _JITTER).astype(np.int64)
    hi = np.minimum(hi, [ni - 1, nj - 1])
    wi = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    wj = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    n_pairs = wi * wj
    hits_i, hits_j, hits_k = [], [], []
    ends = np.cumsum(n_pairs)
    first = 0
    while first < len(f):
        # triangles [first, last) hold at most _PAIR_CHUNK pairs (or one triangle, whatever its size)
        last = max(int(np.searchsorted(ends, ends[first] - n_pairs[first] + _PAIR_CHUNK, side="right")),
                   first + 1)
        counts = n_pairs[first:last]
        tid = np.repeat(np.arange(first, last), counts)
        local = np.arange(len(tid)) - np.repeat(np.cumsum(counts) - counts, counts)
        ci = lo[tid, 0] + local // wj[tid]
        cj = lo[tid, 1] + local % wj[tid]
        e = _edge_functions(g, f, ci + _JITTER[0], cj + _JITTER[1], tid)
        hit = np.all(e > 0, axis=0) | np.all(e < 0, axis=0)
        e, tid = e[:, hit], tid[hit]
        z = (e[0] * tri[tid, 0, 2] + e[1] * tri[tid, 1, 2] + e[2] * tri[tid, 2, 2]) / e.sum(axis=0)
        hits_i.append(ci[hit])
        hits_j.append(cj[hit])
        hits_k.append(np.clip(np.floor(z).astype(np.int64) + 1, 0, nk))  # first grid index above the crossing
        first = last
    out = np.zeros((ni, nj, nk), dtype=bool)
    ci, cj, kz = (np.concatenate(h) for h in (hits_i, hits_j, hits_k))
    if len(ci) == 0:
        return out
    # parity of the crossings below each point, on the box of grid points the crossings can change
    i0, j0, k0 = int(ci.min()), int(cj.min()), int(kz.min())
    di, dj, dk = int(ci.max()) - i0 + 1, int(cj.max()) - j0 + 1, int(kz.max()) - k0 + 1
    flat = ((ci - i0) * dj + (cj - j0)) * dk + (kz - k0)
    toggles = (np.bincount(flat, minlength=di * dj * dk) & 1).astype(np.uint8).reshape(di, dj, dk)
    parity = (np.cumsum(toggles, axis=2, dtype=np.uint8) & 1).astype(bool)
    box = out[i0:i0 + di, j0:j0 + dj]
    box[:, :, k0:k0 + dk - 1] = parity[:, :, :-1]
    box[:, :, k0 + dk - 1:] = parity[:, :, -1:]  # above every crossing (False on a closed surface)
    return out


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
    """Voxels of a grid whose centres lie inside a closed surface (:func:`inside_grid` in voxel coordinates).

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


#: Faces of each VTK cell type as local node indices, counter-clockwise seen from outside an element whose
#: corner Jacobians (:data:`workbench.fem.quality.CORNERS`) are positive.
ELEMENT_FACES: dict[str, tuple[tuple[int, ...], ...]] = {
    "tet4": ((1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)),
    "hex8": ((0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)),
    "wedge6": ((0, 1, 2), (3, 5, 4), (0, 3, 4, 1), (1, 4, 5, 2), (2, 5, 3, 0)),
    "pyr5": ((0, 3, 2, 1), (0, 1, 4), (1, 2, 4), (2, 3, 4), (3, 0, 4)),
}


def boundary_faces(cells: Mapping[str, np.ndarray]) -> tuple[IntArray, int]:
    """The faces of a volume mesh used by exactly one element, and how many faces more than two use.

    In a conforming mesh every inner face is shared by exactly two elements with the same nodes, so the
    faces used once form the closed outer boundary.

    Parameters
    ----------
    cells: cell type (a key of :data:`ELEMENT_FACES`) -> (m, nodes per cell) int connectivity (VTK order).

    Returns
    -------
    faces: (k, 4) int node indices, outward (for elements with positive Jacobians); a triangle has -1 in
        column 3. Per cell type in the order of ``cells``: its triangles, then its quads, element by element.
    over: number of distinct faces used by more than two elements (0 in a conforming mesh).
    """
    rows = []
    for cell_type, conn in cells.items():
        if cell_type not in ELEMENT_FACES:
            raise InputError(f"unknown cell type {cell_type!r}", "cells")
        c = np.asarray(conn, dtype=np.int64)
        for size in (3, 4):
            local = np.array([fc for fc in ELEMENT_FACES[cell_type] if len(fc) == size], dtype=np.int64)
            if len(local) == 0 or len(c) == 0:
                continue
            r = np.full((len(c) * len(local), 4), -1, dtype=np.int64)
            r[:, :size] = c[:, local].reshape(-1, size)
            rows.append(r)
    if not rows:
        return np.zeros((0, 4), dtype=np.int64), 0
    faces = np.concatenate(rows)
    _, inv, counts = np.unique(np.sort(faces, axis=1), axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inv.reshape(-1)] == 1], int(np.count_nonzero(counts > 2))


def triangulate_faces(faces: np.ndarray) -> IntArray:
    """(t, 3) int triangles of faces (k, 4) as :func:`boundary_faces` gives them (-1 in column 3 for a
    triangle): the triangles as they are, then each quad (a, b, c, d) as (a, b, c) and (a, c, d) (the
    quads' first halves, then their second halves); the orientation is kept."""
    f = np.asarray(faces, dtype=np.int64)
    quad = f[:, 3] >= 0
    q = f[quad]
    return np.concatenate([f[~quad, :3], q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


# --- closest points ------------------------------------------------------------------------------------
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
    """Exact closest points on a fixed triangle surface (the workbench's one closest-point method).

    Each query first takes the ``k`` triangles whose centroids are nearest to it and the exact
    point-triangle distance ``d`` to the best of them. No other triangle can be nearer when the k-th
    centroid is at least ``d + r`` away (``r``: the largest distance from a triangle's centroid to its
    corners, so every triangle lies in the ball of radius ``r`` about its centroid); queries without that
    certificate are redone with every triangle whose centroid lies within ``d + r``. The result is the
    exact closest point for every query.

    Measured against ``trimesh.proximity.closest_point`` (also exact; same distances to 1e-7 mm), 20,000
    queries scattered 0.2-1 mm (s.d.) about a surface: 0.7-1.2 s here and 1.7-1.9 s with trimesh on a
    sphere of 20,000 triangles; 2.4-3.3 s here and 3.5-4.0 s with trimesh on the phantom tongue
    (142,000 triangles); 20,000 queries spread through the sphere's bounding box take about 10 s here and
    45-55 s with trimesh, which gathers every triangle whose bounding box meets a query's search box and
    runs out of memory on larger surfaces. So this one is kept and trimesh's is not used. The k
    candidates alone (the former approximate method) are 1-3.6 times faster and were right on these
    near-uniform surfaces, but miss the closest triangle on a surface of very uneven triangles (the
    tests' box with one finely divided face), so the certificate is always applied.
    """

    def __init__(self, vertices: FloatArray, faces: IntArray, k: int = 16) -> None:
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.tri = self.vertices[self.faces]  # (m, 3, 3)
        centroids = self.tri.mean(axis=1)
        self.tree = cKDTree(centroids)
        self.k = int(min(k, self.faces.shape[0]))
        #: largest centroid-to-corner distance of a triangle (mm)
        self.radius = float(np.linalg.norm(self.tri - centroids[:, None, :], axis=2).max()) if len(self.faces) else 0.0

    def closest(self, points: FloatArray) -> tuple[FloatArray, FloatArray, IntArray]:
        """points (n, 3) -> closest points (n, 3), distances (n,) mm, triangle index (n,)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n, m = p.shape[0], self.faces.shape[0]
        if m == 0:
            raise InputError("the surface has no triangles", "surface")
        dc, idx = self.tree.query(p, k=max(self.k, 1))
        dc, idx = np.asarray(dc).reshape(n, -1), np.asarray(idx).reshape(n, -1)
        q, d, tri = self._best(p, np.repeat(np.arange(n), idx.shape[1]), idx.reshape(-1), n)
        if self.k < m:
            # the queries whose k candidates do not prove the answer: every centroid within d + r of them
            open_ = np.nonzero(dc[:, -1] < d + self.radius)[0]
            for s in range(0, open_.size, 4096):
                sel = open_[s:s + 4096]
                balls = self.tree.query_ball_point(p[sel], r=d[sel] + self.radius)
                counts = np.array([len(b) for b in balls], dtype=np.int64)
                cand = np.concatenate([np.asarray(b, dtype=np.int64) for b in balls])
                qs, ds, ts = self._best(p[sel], np.repeat(np.arange(sel.size), counts), cand, sel.size)
                better = ds < d[sel]
                q[sel[better]], d[sel[better]], tri[sel[better]] = qs[better], ds[better], ts[better]
        return q, d, tri

    def _best(self, p: FloatArray, query: IntArray, cand: IntArray,
              n: int) -> tuple[FloatArray, FloatArray, IntArray]:
        """For each of the ``n`` points ``p`` (n, 3), the nearest of its candidate triangles: pairs
        (``query``, ``cand``) (c,) grouped by query, every query with at least one candidate (a query
        with none gets an infinite distance)."""
        q_best = np.zeros((n, 3))
        d_best = np.full(n, np.inf)
        t_best = np.zeros(n, dtype=np.int64)
        for s in range(0, query.size, _CANDIDATE_CHUNK):
            qi, ti = query[s:s + _CANDIDATE_CHUNK], cand[s:s + _CANDIDATE_CHUNK]
            t = self.tri[ti]
            q = closest_point_on_triangles(p[qi], t[:, 0], t[:, 1], t[:, 2])
            d = np.linalg.norm(q - p[qi], axis=1)
            # the nearest pair of each query in this chunk (sorted by query, then distance)
            order = np.lexsort((d, qi))
            first = order[np.r_[True, qi[order][1:] != qi[order][:-1]]]
            win = d[first] < d_best[qi[first]]
            w = first[win]
            q_best[qi[w]], d_best[qi[w]], t_best[qi[w]] = q[w], d[w], ti[w]
        return q_best, d_best, t_best
