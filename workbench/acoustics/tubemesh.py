"""Structured tetrahedral meshes of tubes swept along a centre line (the air volume of a duct or tract).

A disk is triangulated once (a centre point and rings of 6 i points on ring i, Delaunay), mapped onto
each cross-section (circle or ellipse, area from the area function) in a frame transported along the
centre line, and consecutive sections are joined by prisms split into three tetrahedra. The split of
every prism follows the global node numbers of its triangle, so neighbouring prisms share diagonals
and the mesh is conforming.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay

from workbench.acoustics.area import MIN_AREA, AreaFunction
from workbench.errors import InputError


@dataclass(frozen=True, eq=False)
class TubeMesh:
    """nodes (n, 3) float m; tets (m, 4) int (VTK order, positive volume); boundary triangles (k, 3) int:
    ``glottis`` (first section), ``mouth`` (last section), ``wall``."""

    nodes: np.ndarray
    tets: np.ndarray
    glottis: np.ndarray
    mouth: np.ndarray
    wall: np.ndarray

    @property
    def volume(self) -> float:
        return float(tet_volumes(self.nodes, self.tets).sum())

    def to_mesh(self):
        """The same mesh as a :class:`workbench.fem.mesh.Mesh` (tet4)."""
        from workbench.fem.mesh import Mesh

        return Mesh(self.nodes, {"tet4": self.tets})


def tet_volumes(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(m,) float signed volumes of ``tets`` (m, 4)."""
    p = nodes[tets]
    return np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6.0


def disk_triangulation(n_rings: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit disk: ``(points (p, 2), triangles (t, 3) counter-clockwise, boundary (b,) ring indices in order)``."""
    if n_rings < 1:
        raise InputError("must be >= 1", "n_rings")
    pts = [np.zeros((1, 2))]
    for i in range(1, n_rings + 1):
        m = 6 * i
        th = 2 * np.pi * np.arange(m) / m + (0.5 * np.pi / m if i % 2 else 0.0)
        pts.append(np.column_stack([np.cos(th), np.sin(th)]) * i / n_rings)
    p = np.concatenate(pts)
    tri = Delaunay(p).simplices
    a = p[tri]
    cross = (a[:, 1, 0] - a[:, 0, 0]) * (a[:, 2, 1] - a[:, 0, 1]) - (a[:, 1, 1] - a[:, 0, 1]) * (a[:, 2, 0] - a[:, 0, 0])
    tri = np.where(cross[:, None] < 0, tri[:, [0, 2, 1]], tri)
    tri = tri[np.abs(cross) > 1e-12]
    n_outer = 6 * n_rings
    boundary = np.arange(p.shape[0] - n_outer, p.shape[0])
    return p, tri, boundary


def transported_frames(centre: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tangents, normals and binormals (k, 3) along a polyline ``centre`` (k, 3), parallel transport."""
    c = np.asarray(centre, dtype=float)
    if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] < 2:
        raise InputError("centre line must be (k >= 2, 3)", "centre")
    d = np.gradient(c, axis=0)
    t = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-15)
    ref = np.array([1.0, 0.0, 0.0]) if abs(t[0, 0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    n = np.empty_like(t)
    n0 = ref - t[0] * np.dot(ref, t[0])
    n[0] = n0 / np.linalg.norm(n0)
    for i in range(1, t.shape[0]):
        v = n[i - 1] - t[i] * np.dot(n[i - 1], t[i])
        n[i] = v / max(np.linalg.norm(v), 1e-15)
    b = np.cross(t, n)
    return t, n, b


def swept_tube(centre: np.ndarray, semi_axes: np.ndarray, *, n_rings: int = 4,
               normals: np.ndarray | None = None) -> TubeMesh:
    """Tet mesh of the tube through the sections at ``centre`` (k, 3) m with ``semi_axes`` (k,) radii or
    (k, 2) ellipse semi-axes along (normal, binormal); ``normals`` (k, 3) fix the first axis (default:
    parallel transport)."""
    c = np.asarray(centre, dtype=float)
    ax = np.asarray(semi_axes, dtype=float)
    if ax.ndim == 1:
        ax = np.column_stack([ax, ax])
    if ax.shape != (c.shape[0], 2) or np.any(ax <= 0):
        raise InputError(f"semi_axes must be positive with shape ({c.shape[0]},) or ({c.shape[0]}, 2)", "semi_axes")
    t, n, b = transported_frames(c)
    if normals is not None:
        nn = np.asarray(normals, dtype=float)
        nn = nn - t * np.einsum("ij,ij->i", nn, t)[:, None]
        n = nn / np.linalg.norm(nn, axis=1, keepdims=True)
        b = np.cross(t, n)
    p2, tri, ring = disk_triangulation(n_rings)
    npts = p2.shape[0]
    k = c.shape[0]
    nodes = (c[:, None, :] + (ax[:, None, 0:1] * p2[None, :, 0:1]) * n[:, None, :]
             + (ax[:, None, 1:2] * p2[None, :, 1:2]) * b[:, None, :]).reshape(-1, 3)
    # prisms between layers l and l+1 -> 3 tets; split by the sorted global ids of the triangle
    srt = np.sort(tri, axis=1)
    layers = np.arange(k - 1)[:, None, None] * npts
    v = srt[None, :, :] + layers  # bottom (l, t, 3)
    w = v + npts  # top
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    w0, w1, w2 = w[..., 0], w[..., 1], w[..., 2]
    tets = np.concatenate([
        np.stack([v0, v1, v2, w2], -1).reshape(-1, 4),
        np.stack([v0, v1, w1, w2], -1).reshape(-1, 4),
        np.stack([v0, w0, w1, w2], -1).reshape(-1, 4),
    ])
    vol = tet_volumes(nodes, tets)
    tets = np.where(vol[:, None] < 0, tets[:, [0, 2, 1, 3]], tets)
    glottis = tri[:, [0, 2, 1]]  # facing -tangent (outward at the glottis)
    mouth = tri + (k - 1) * npts
    m = ring.size
    q0 = ring
    q1 = np.roll(ring, -1)
    lay = np.arange(k - 1)[:, None] * npts
    a0, a1 = q0[None, :] + lay, q1[None, :] + lay
    wall = np.concatenate([np.stack([a0, a1, a1 + npts], -1).reshape(-1, 3),
                           np.stack([a0, a1 + npts, a0 + npts], -1).reshape(-1, 3)])
    del m
    return TubeMesh(nodes, tets.astype(np.int64), glottis.astype(np.int64), mouth.astype(np.int64), wall.astype(np.int64))


def straight_tube(length: float, radius: float, *, n_layers: int = 60, n_rings: int = 4) -> TubeMesh:
    """A straight circular duct along +z from z = 0 (glottis end) to z = ``length``."""
    if length <= 0 or radius <= 0:
        raise InputError("length and radius must be > 0", "straight_tube")
    z = np.linspace(0.0, length, n_layers + 1)
    centre = np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
    return swept_tube(centre, np.full(z.size, radius), n_rings=n_rings)


def tube_from_area_function(area_function: AreaFunction, centre: np.ndarray | None = None, *,
                            layers_per_m: float = 400.0, n_rings: int = 4, time: float | None = None) -> TubeMesh:
    """Circular-section tube mesh of an area function along ``centre`` ((k, 3) polyline from glottis to
    lips, m, scaled about its first point to the tract length; default a straight line along +z),
    sections at the area function's own areas."""
    af = area_function
    edges = af.edges
    n_layers = max(2, int(np.ceil(af.length * layers_per_m)))
    s = np.linspace(0.0, af.length, n_layers + 1)
    areas = np.maximum(af.static_areas(time), MIN_AREA)
    idx = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, af.n_sections - 1)
    # keep the section's area on both sides of a join: sample at layer mid-points, assign to the nodes
    mid = 0.5 * (s[:-1] + s[1:])
    mid_idx = np.clip(np.searchsorted(edges, mid, side="right") - 1, 0, af.n_sections - 1)
    a_nodes = np.empty(s.size)
    a_nodes[0], a_nodes[-1] = areas[mid_idx[0]], areas[mid_idx[-1]]
    a_nodes[1:-1] = 0.5 * (areas[mid_idx[:-1]] + areas[mid_idx[1:]])
    del idx
    if centre is None:
        pts = np.column_stack([np.zeros_like(s), np.zeros_like(s), s])
    else:
        cl = np.asarray(centre, dtype=float)
        seg = np.linalg.norm(np.diff(cl, axis=0), axis=1)
        # scale the curve about its first point so that its length is the tract length
        cl = cl[0] + (cl - cl[0]) * (af.length / seg.sum())
        arc = np.concatenate([[0.0], np.cumsum(seg)]) * (af.length / seg.sum())
        pts = np.column_stack([np.interp(s, arc, cl[:, j]) for j in range(3)])
    return swept_tube(pts, np.sqrt(a_nodes / np.pi), n_rings=n_rings)
