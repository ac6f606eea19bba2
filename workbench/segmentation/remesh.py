"""Remeshing of a closed surface to a chosen vertex count with near-uniform, well-shaped triangles.

Method: a near-uniform spherical point set with exactly ``n`` points (its convex hull gives a closed
triangulation with 2n - 4 faces) is projected radially from the surface's centroid onto the surface,
then relaxed tangentially (umbrella smoothing) and re-projected onto the surface a few times.

Radial projection needs the surface to be nearly star-shaped from its volume centroid. Tongues often
are not quite (a tip curled up, a root bent back under the body): the few triangles that fold where rays
graze the surface are untangled by local smoothing on the surface. A surface where rays from the
centroid miss it, or that stays folded, is refused with a clear error.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp
from scipy.spatial import ConvexHull

from workbench.errors import InputError
from workbench.segmentation.geometry import (
    SurfaceLocator,
    face_normals,
    fibonacci_sphere,
    mesh_volume,
    ray_hits,
)
from workbench.types import FloatArray, IntArray

log = logging.getLogger(__name__)


def check_closed_surface(vertices: np.ndarray, faces: np.ndarray, source: str = "surface") -> tuple[FloatArray, IntArray]:
    """Validates a triangle surface: shapes, finite values, watertight, consistently oriented; returns it
    outward-oriented ((n, 3) float64, (m, 3) int64). Raises :class:`InputError` naming ``source``."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 4:
        raise InputError(f"vertices must be an (n >= 4, 3) array, got shape {v.shape}", source)
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 4:
        raise InputError(f"faces must be an (m >= 4, 3) integer array, got shape {f.shape}", source)
    if not np.issubdtype(f.dtype, np.integer):
        raise InputError("faces must be integers", source)
    f = f.astype(np.int64)
    if not np.all(np.isfinite(v)):
        raise InputError("vertices contain NaN or infinite values", source)
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise InputError("faces reference vertices that do not exist", source)
    # watertight and consistently oriented: every directed edge appears once and its reverse once
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = v.shape[0]
    key = e[:, 0] * n + e[:, 1]
    rkey = e[:, 1] * n + e[:, 0]
    uk, cnt = np.unique(key, return_counts=True)
    if np.any(cnt > 1):
        raise InputError("surface is not consistently oriented or not manifold (a directed edge repeats)", source)
    if not np.all(np.isin(rkey, uk)):
        raise InputError("surface is not watertight (it has boundary edges)", source)
    vol = mesh_volume(v, f)
    if abs(vol) < 1e-9:
        raise InputError("surface encloses no volume", source)
    if vol < 0:
        f = f[:, ::-1].copy()
    return v, f


def sphere_mesh(n: int) -> tuple[FloatArray, IntArray]:
    """A closed triangulated unit sphere with exactly ``n`` vertices (outward faces)."""
    p = fibonacci_sphere(n)
    hull = ConvexHull(p)
    f = hull.simplices.astype(np.int64)
    # orient outward
    t = p[f]
    nrm = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    flip = np.einsum("ij,ij->i", nrm, t.mean(axis=1)) < 0
    f[flip] = f[flip][:, ::-1]
    return p, f


def _umbrella(n: int, faces: IntArray) -> sp.csr_matrix:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    a = sp.coo_matrix((np.ones(e.shape[0]), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    a = ((a + a.T) > 0).astype(np.float64)
    deg = np.asarray(a.sum(axis=1)).ravel()
    return (sp.diags(1.0 / deg) @ a).tocsr()


def remesh(vertices: np.ndarray, faces: np.ndarray, n_vertices: int = 2502, relax_iterations: int = 8,
           source: str = "surface") -> tuple[FloatArray, IntArray]:
    """Remeshes a closed, star-shaped surface to exactly ``n_vertices`` vertices (watertight, outward).

    vertices (n, 3) mm, faces (m, 3) int -> (n_vertices, 3) float64, (2 n_vertices - 4, 3) int64.
    """
    if n_vertices < 12:
        raise InputError(f"n_vertices must be at least 12 (got {n_vertices})", "n_vertices")
    v, f = check_closed_surface(vertices, faces, source)
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vol6 = np.einsum("ij,ij->i", tri[:, 0], cross)
    centroid = (vol6[:, None] * tri.sum(axis=1)).sum(axis=0) / (4.0 * vol6.sum())
    dirs, sf = sphere_mesh(n_vertices)
    loc = SurfaceLocator(v, f)
    lap = _umbrella(n_vertices, sf)
    dist, ok = ray_hits(centroid, dirs, v, f)
    if not np.all(ok):
        raise InputError(
            "surface is not star-shaped from its centroid (some rays from the centroid miss it); "
            "cannot remesh it to a vertex count; supply a surface that already has the wanted vertex count",
            source,
        )
    x = _relax(centroid + dirs * dist[:, None], sf, lap, loc, relax_iterations)
    x, bad = _repair_folds(x, sf, lap, v, f, loc)
    if bad.any():
        raise InputError(
            f"remeshing to {n_vertices} vertices folded {int(bad.sum())} triangles: the surface is too far "
            "from star-shaped from its centroid; supply a surface that already has the wanted vertex count",
            source,
        )
    rel = abs(mesh_volume(x, sf) / mesh_volume(v, f) - 1.0)
    if rel > 0.05:
        raise InputError(f"remeshing changed the enclosed volume by {100 * rel:.1f} %", source)
    return x, sf


def _relax(x: FloatArray, sf: IntArray, lap: sp.csr_matrix, loc: SurfaceLocator, iterations: int) -> FloatArray:
    """Tangential umbrella relaxation of the points ``x`` (n, 3) on the surface behind ``loc``."""
    for _ in range(iterations):
        nrm = _vertex_normals(x, sf)
        delta = lap @ x - x
        delta -= np.einsum("ij,ij->i", delta, nrm)[:, None] * nrm
        x, _, _ = loc.closest(x + 0.5 * delta)
    return x


def _folded(x: FloatArray, sf: IntArray, v: FloatArray, f: IntArray, loc: SurfaceLocator) -> np.ndarray:
    """(2n - 4,) bool: remeshed faces that face against the surface under them."""
    fn = face_normals(x, sf)
    _, _, tri_idx = loc.closest(x[sf].mean(axis=1))
    return np.einsum("ij,ij->i", fn, face_normals(v, f)[tri_idx]) < 0  # type: ignore[no-any-return]


#: rounds of local smoothing that may untangle a few folded triangles (see ``_repair_folds``)
REPAIR_ROUNDS = 30


def _repair_folds(x: FloatArray, sf: IntArray, lap: sp.csr_matrix, v: FloatArray, f: IntArray,
                  loc: SurfaceLocator, rounds: int = REPAIR_ROUNDS) -> tuple[FloatArray, np.ndarray]:
    """Untangles folded triangles of the remeshed points ``x`` (n, 3): the corners of folded faces and
    their neighbours move to their neighbours' mean and back onto the surface, round after round, until
    none is folded or ``rounds`` pass. Returns the points and the faces still folded (bool)."""
    bad = _folded(x, sf, v, f, loc)
    for _ in range(rounds):
        if not bad.any():
            break
        corners = np.unique(sf[bad])
        moving = np.union1d(corners, np.unique(lap[corners].indices))
        y = x.copy()
        y[moving] = (lap @ x)[moving]
        x, _, _ = loc.closest(y)
        bad = _folded(x, sf, v, f, loc)
    return x, bad


def _vertex_normals(x: FloatArray, faces: IntArray) -> FloatArray:
    t = x[faces]
    fn = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    vn = np.zeros_like(x)
    for c in range(3):
        np.add.at(vn, faces[:, c], fn)
    ln = np.linalg.norm(vn, axis=1, keepdims=True)
    ln[ln == 0] = 1.0
    return vn / ln
