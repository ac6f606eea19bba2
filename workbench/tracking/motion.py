"""Displacement fields from tracked surfaces.

An image of a uniform tongue shows where its surface is, not which material point of it is where: a
surface point's motion along the surface is not seen. So the vertices' own paths are not trusted as
material paths. Per frame n the field is

1. the affine map A_n that best carries the frame-0 surface onto the frame-n one (symmetric iterated
   closest points, point to surface, least squares; it holds the bulk of the motion, translation, rotation,
   stretch, that the surface's shape does reveal), plus
2. the thin-plate-spline interpolant of what is left: at each vertex v the gap from A_n(x_v(0)) to the
   closest point of the frame-n surface (one smoothed RBF fit for every frame and component at once,
   :class:`scipy.interpolate.RBFInterpolator`).

With ``method="vertices"`` it is the plain interpolant of the vertex displacements x_v(n) - x_v(0)
instead (the vertex paths taken as material paths). The field is given on a regular grid covering the frame-0 surface, in
the inverse module's NPZ format (:class:`~workbench.inverse.motion.DisplacementSeries`: ``fields``
(T, I, J, K, 3) mm relative to frame 0, ``affine``, ``times``; plus ``inside`` (I, J, K) bool, the grid
points inside the frame-0 surface).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.errors import InputError
from workbench.inverse.motion import DisplacementSeries
from workbench.types import FloatArray, IntArray, StrPath

#: grid spacing (mm) and margin around the frame-0 surface (mm) of the estimated fields
FIELD_SPACING_MM = 2.0
FIELD_MARGIN_MM = 4.0
#: RBF smoothing of the surface displacements (thin-plate spline, mm^2-scale; 0 interpolates exactly)
RBF_SMOOTHING = 1.0
#: iterations of the affine closest-point fit
ICP_ITERATIONS = 40
#: at most this many surface vertices enter the RBF fit (every k-th vertex beyond)
RBF_MAX_CENTRES = 1500


def field_grid(vertices0: FloatArray, spacing: float = FIELD_SPACING_MM,
               margin: float = FIELD_MARGIN_MM) -> tuple[FloatArray, tuple[int, int, int]]:
    """Affine (4, 4) and shape of an axis-aligned grid of ``spacing`` mm over ``vertices0`` (n, 3) mm
    with ``margin`` mm around."""
    v = np.asarray(vertices0, dtype=np.float64)
    if not (spacing > 0 and margin >= 0):
        raise InputError(f"grid spacing must be positive and margin non-negative (got {spacing}, {margin})", "grid")
    lo = v.min(axis=0) - margin
    n = np.ceil((v.max(axis=0) + margin - lo) / spacing).astype(int) + 1
    aff = np.diag([spacing, spacing, spacing, 1.0])
    aff[:3, 3] = lo
    return aff, (int(n[0]), int(n[1]), int(n[2]))


def affine_icp(moving: FloatArray, moving_faces: IntArray, target: FloatArray, target_faces: IntArray,
               iterations: int = ICP_ITERATIONS) -> tuple[FloatArray, FloatArray]:
    """The affine map (4, 3) (``[x, 1] @ M``) carrying the surface ``moving`` (n, 3) mm onto the surface
    ``target`` (m, 3) mm by symmetric iterated closest points (pairs both ways: each moved vertex with
    its closest target point, each target vertex with its closest moved point mapped back; one least
    squares fit of both), and the closest target points (n, 3) of the moved vertices at the end."""
    from workbench.segmentation.geometry import SurfaceLocator

    p = np.asarray(moving, dtype=np.float64)
    y = np.asarray(target, dtype=np.float64)
    mf = np.asarray(moving_faces, dtype=np.int64)
    loc = SurfaceLocator(y, np.asarray(target_faces, dtype=np.int64))
    xs = np.c_[p, np.ones(len(p))]
    m = np.eye(4)[:, :3]
    for _ in range(iterations):
        moved = xs @ m
        q, _, _ = loc.closest(moved)
        c, _, _ = SurfaceLocator(moved, mf).closest(y)
        back = (c - m[3]) @ np.linalg.inv(m[:3])  # the moved points' preimages
        a = np.vstack([xs, np.c_[back, np.ones(len(back))]])
        m_new = np.linalg.lstsq(a, np.vstack([q, y]), rcond=None)[0]
        done = np.max(np.abs(xs @ (m_new - m))) < 1e-4
        m = m_new
        if done:
            break
    q, _, _ = loc.closest(xs @ m)
    return m, np.asarray(q)


def fields_from_surfaces(vertices: FloatArray, faces: IntArray, times: FloatArray, *,
                         spacing: float = FIELD_SPACING_MM, margin: float = FIELD_MARGIN_MM,
                         smoothing: float = RBF_SMOOTHING, method: str = "affine"
                         ) -> tuple[DisplacementSeries, np.ndarray]:
    """Fields relative to frame 0 from tracked surfaces (see the module docstring for ``method``:
    "affine" or "vertices").

    vertices: (F, n, 3) mm, one mesh in every frame; faces: (m, 3); times: (F,) s.
    Returns the :class:`DisplacementSeries` (fields (F, I, J, K, 3) mm) and ``inside`` (I, J, K) bool.
    """
    from scipy.interpolate import RBFInterpolator

    from workbench.geometry import rasterize_surface

    x = np.asarray(vertices, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3 or x.shape[0] < 1:
        raise InputError(f"tracked vertices must be (F, n, 3), got {x.shape}", "vertices")
    t = np.asarray(times, dtype=np.float64)
    if t.shape != (x.shape[0],):
        raise InputError(f"{x.shape[0]} frames but {t.size} times", "times")
    if method not in ("affine", "vertices"):
        raise InputError(f"method must be 'affine' or 'vertices', got {method!r}", "method")
    if not np.all(np.isfinite(x)):
        raise InputError("tracked vertices contain NaN or infinite values", "vertices")
    aff, shape = field_grid(x[0], spacing, margin)
    ijk = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1).reshape(-1, 3)
    grid = ijk * spacing + aff[:3, 3]
    inside = rasterize_surface(x[0], np.asarray(faces, dtype=np.int64), aff, shape)
    f = np.asarray(faces, dtype=np.int64)
    n_f = x.shape[0]
    bulk = np.zeros((n_f, grid.shape[0], 3))
    if method == "affine":
        resid = np.zeros_like(x)
        xs = np.c_[x[0], np.ones(x.shape[1])]
        gs = np.c_[grid, np.ones(grid.shape[0])]
        for n in range(1, n_f):
            m, q = affine_icp(x[0], f, x[n], f)
            resid[n] = q - xs @ m
            bulk[n] = gs @ m - grid
    else:
        resid = x - x[0]
    step = max(1, int(np.ceil(x.shape[1] / RBF_MAX_CENTRES)))
    centres = x[0, ::step]
    disp = resid[:, ::step].transpose(1, 0, 2).reshape(centres.shape[0], -1)  # (c, F * 3)
    rbf = RBFInterpolator(centres, disp, kernel="thin_plate_spline", smoothing=smoothing)
    u = bulk + rbf(grid).reshape(-1, n_f, 3).transpose(1, 0, 2)  # (F, P, 3)
    u[0] = 0.0
    fields = u.reshape(x.shape[0], *shape, 3)
    return DisplacementSeries(fields, aff, t), inside


def save_fields(series: DisplacementSeries, inside: np.ndarray, path: StrPath) -> Path:
    """Writes the inverse module's NPZ (float32 fields, affine, times) plus ``inside``."""
    path = Path(path)
    np.savez_compressed(path, fields=series.fields.astype(np.float32), affine=series.affine, times=series.times,
                        inside=np.asarray(inside, dtype=bool))
    return path
