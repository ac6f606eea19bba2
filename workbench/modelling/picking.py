"""Picking: exact distances from a view ray to fibre polylines (mesh units)."""

from __future__ import annotations

import numpy as np

from workbench.errors import InputError
from workbench.muscles.fibres import MuscleSet
from workbench.types import FloatArray


def _point_ray(p: np.ndarray, o: np.ndarray, d: np.ndarray) -> FloatArray:
    """Distance (k,) from points p (k, 3) to the ray o + t d, t >= 0 (d (3,) unit)."""
    q = p - o
    t = np.maximum(q @ d, 0.0)
    return np.asarray(np.linalg.norm(q - t[:, None] * d[None, :], axis=1))


def _point_segments(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> FloatArray:
    """Distance (k,) from the point o (3,) to segments a (k, 3) -> b (k, 3)."""
    u = b - a
    s = np.clip(np.einsum("ki,ki->k", o - a, u) / np.maximum(np.einsum("ki,ki->k", u, u), 1e-300), 0.0, 1.0)
    return np.asarray(np.linalg.norm(a + s[:, None] * u - o, axis=1))


def ray_segment_distances(
    origin: np.ndarray, direction: np.ndarray, a: np.ndarray, b: np.ndarray
) -> FloatArray:
    """Exact shortest distance (k,) between the ray origin + t direction (t >= 0) and segments a -> b (k, 3).

    The squared distance is convex in (segment parameter s, ray parameter t): the unconstrained minimum
    is used where it is feasible, otherwise the least of the three boundary minima (s = 0, s = 1, t = 0).
    """
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n == 0:
        raise InputError("the ray direction must be a non-zero vector", "ray")
    d = d / n
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    u = b - a
    w = a - o
    aa = np.einsum("ki,ki->k", u, u)
    bb = u @ d
    dd = np.einsum("ki,ki->k", u, w)
    ee = w @ d
    den = aa - bb * bb
    ok = den > 1e-12 * np.maximum(aa, 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(ok, (bb * ee - dd) / den, -1.0)
        t = np.where(ok, (aa * ee - bb * dd) / den, -1.0)
    inner = ok & (s >= 0) & (s <= 1) & (t >= 0)
    best = np.minimum(np.minimum(_point_ray(a, o, d), _point_ray(b, o, d)), _point_segments(o, a, b))
    p = a + np.clip(s, 0, 1)[:, None] * u
    q = o + np.maximum(t, 0)[:, None] * d[None, :]
    return np.asarray(np.where(inner, np.linalg.norm(p - q, axis=1), best))


def ray_fibre_distances(
    origin: np.ndarray, direction: np.ndarray, muscles: MuscleSet
) -> list[tuple[float, str, int]]:
    """Distance (mesh unit) from a ray to every fibre polyline, nearest first: ``[(distance, bundle, index)]``.

    origin, direction: (3,) (direction need not be unit length; only t >= 0 counts).
    """
    out: list[tuple[float, str, int]] = []
    for b in muscles.bundles:
        for i, f in enumerate(b.fibres):
            out.append((float(ray_segment_distances(origin, direction, f[:-1], f[1:]).min()), b.name, i))
    out.sort(key=lambda x: x[0])
    return out


def ray_point_distances(origin: np.ndarray, direction: np.ndarray, points: np.ndarray) -> FloatArray:
    """Distance (k,) from points (k, 3) to the ray origin + t direction, t >= 0 (control-point picking)."""
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n == 0:
        raise InputError("the ray direction must be a non-zero vector", "ray")
    return _point_ray(np.asarray(points, dtype=np.float64).reshape(-1, 3),
                      np.asarray(origin, dtype=np.float64).reshape(3), d / n)
