"""Procedural closed surfaces for the built-in bones: swept tubes of elliptical section and ellipsoids.

All functions return ``(vertices (n, 3) float, faces (m, 3) int)``, closed and outward (counter-clockwise
seen from outside), in the unit of the inputs (metres for the anatomy models).
"""

from __future__ import annotations

import numpy as np

from workbench.errors import InputError
from workbench.types import FloatArray, IntArray


def catmull_rom(points: np.ndarray, samples_per_segment: int = 8) -> FloatArray:
    """(k, 3) control points -> smooth (s, 3) polyline through them (centripetal-free uniform Catmull-Rom)."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        raise InputError("need at least two control points", "path")
    ext = np.vstack([2 * p[0] - p[1], p, 2 * p[-1] - p[-2]])
    t = np.linspace(0.0, 1.0, samples_per_segment, endpoint=False)[:, None]
    out = []
    for i in range(1, len(ext) - 2):
        p0, p1, p2, p3 = ext[i - 1], ext[i], ext[i + 1], ext[i + 2]
        out.append(
            0.5 * ((2 * p1) + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t**2 + (-p0 + 3 * p1 - 3 * p2 + p3) * t**3)
        )
    out.append(p[-1][None])
    return np.vstack(out)


def sweep_tube(
    path: np.ndarray,
    thin_axis: np.ndarray,
    half_thin: np.ndarray | float,
    half_wide: np.ndarray | float,
    n_ring: int = 16,
) -> tuple[FloatArray, IntArray]:
    """Tube of elliptical cross-section along a polyline, capped at both ends.

    Parameters
    ----------
    path: (s, 3) centre line. thin_axis: (s, 3) or (3,) direction of the section's short axis (made
    perpendicular to the path). half_thin, half_wide: semi-axes, scalars or (s,). n_ring: points per section.
    """
    c = np.asarray(path, dtype=np.float64)
    s = len(c)
    t = np.gradient(c, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    a = np.broadcast_to(np.asarray(thin_axis, dtype=np.float64), (s, 3)).copy()
    a -= np.einsum("ij,ij->i", a, t)[:, None] * t
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(t, a)
    ht = np.broadcast_to(np.asarray(half_thin, dtype=np.float64), (s,))
    hw = np.broadcast_to(np.asarray(half_wide, dtype=np.float64), (s,))
    phi = np.linspace(0.0, 2 * np.pi, n_ring, endpoint=False)
    ring = (
        c[:, None, :]
        + (ht[:, None] * np.cos(phi)[None, :])[..., None] * a[:, None, :]
        + (hw[:, None] * np.sin(phi)[None, :])[..., None] * b[:, None, :]
    )
    v = np.vstack([ring.reshape(-1, 3), c[0], c[-1]])
    i = np.arange(s - 1)[:, None]
    j = np.arange(n_ring)[None, :]
    v00 = i * n_ring + j
    v01 = i * n_ring + (j + 1) % n_ring
    v10 = (i + 1) * n_ring + j
    v11 = (i + 1) * n_ring + (j + 1) % n_ring
    quads = np.stack([v00, v01, v11, v10], axis=-1).reshape(-1, 4)  # outward: ring runs anticlockwise about t
    faces = [quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]
    start, end = s * n_ring, s * n_ring + 1
    jj = np.arange(n_ring)
    faces.append(np.stack([np.full(n_ring, start), (jj + 1) % n_ring, jj], axis=1))
    faces.append(np.stack([np.full(n_ring, end), (s - 1) * n_ring + jj, (s - 1) * n_ring + (jj + 1) % n_ring], axis=1))
    f = np.vstack(faces).astype(np.int64)
    return v, orient_outward(v, f)


def ellipsoid(center: np.ndarray, radii: np.ndarray, subdivisions: int = 3) -> tuple[FloatArray, IntArray]:
    """Closed ellipsoid from a subdivided icosahedron."""
    import trimesh

    sph = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = np.asarray(sph.vertices) * np.asarray(radii, dtype=np.float64) + np.asarray(center, dtype=np.float64)
    f = np.asarray(sph.faces, dtype=np.int64)
    return v, orient_outward(v, f)


def orient_outward(vertices: np.ndarray, faces: np.ndarray) -> IntArray:
    """Flip all faces if the enclosed signed volume is negative."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)).sum()
    return faces if vol >= 0 else faces[:, ::-1].copy()


def merge(*parts: tuple[np.ndarray, np.ndarray]) -> tuple[FloatArray, IntArray]:
    """Concatenate surfaces (each closed) into one vertex/face set."""
    vs, fs, off = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return np.vstack(vs), np.vstack(fs)
