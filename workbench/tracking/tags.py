"""Displacement fields from tagged MRI: harmonic phase (HARP-like) tracking inside the tracked tongue,
then a regularised fit of the tag motion and the tracked surfaces.

Tagged images (:mod:`workbench.imaging.phantom.cine_tags`): per frame n and tag direction d (grid axis,
tag period ``L`` mm, k = 2 pi / L) an image I_d,n ~ rho (c_n + b_n cos(k X_d(x))), X(x) the frame-0
position of the tissue at x. Its harmonic phase is k X_d(x); it moves with the tissue.

1. **Harmonic images** (:func:`harmonic_image`). On each tagged stack's own grid, slice by slice, inside
   the frame's tongue mask (the tracked surface rasterised on that grid, eroded by ``ERODE_MM`` in-plane)
   the local mean is removed (Gaussian normalised convolution, sigma ``MEAN_SIGMA_MM``) and the rest
   demodulated by exp(-i k x_d) and low-passed the same way (sigma ``HARMONIC_SIGMA_MM``): the complex
   H_d,n(x) = A exp(i psi), psi = k (X_d(x) - x_d) = -k u_d(X(x)). Working only inside the mask keeps the
   static tags of the tissue around the tongue out; the normalised convolution keeps the estimate defined
   up to the mask's edge. The demodulated harmonic varies slowly, so it (not the tagged image) is then
   interpolated (trilinear) onto one isotropic analysis grid, where the acquisitions meet.
2. **Tracking** (:func:`track_points`). A material point X (a field-grid point inside the frame-0 mask) is
   at x_n = X + u_n(X) in frame n with psi_d(x_n, n) = psi_d(X, 0) - k u_d: fixed-point iteration
   u <- (psi(X, 0) - psi(X + u, n)) / k, the 2 pi ambiguity resolved towards frame n - 1's u (the
   motion between frames is far below half a tag period). The phase is matched against frame 0's
   (not the previous frame's), so errors do not accumulate; the harmonic magnitude |H| weighs each match.
3. **Fit** (:func:`fit_field`). On the field grid, per frame (started from frame n - 1's), u minimises
   sum_i w_i |u(X_i) - u_tag,i|^2 + beta sum_v (n_v . (u(X_v) - r_v))^2 + alpha |grad u|^2
   + gamma (div u)^2 (X_i grid points with tag motion, w_i their weights; X_v frame-0 surface vertices,
   n_v their normals, r_v the surface motion there from :func:`~workbench.tracking.motion.fields_from_surfaces`
   (only its normal part is trusted); the divergence term keeps the field near-incompressible, like the
   thesis' incompressible spline; sparse least squares, conjugate gradients). The surface term is
   there but off by default (``SURFACE_WEIGHT`` = 0): the surfaces enter through the masks (the harmonic
   images are taken inside each frame's tracked surface only).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.linalg import cg

from workbench.errors import InputError
from workbench.imaging.volume import Volume
from workbench.inverse.motion import DisplacementSeries
from workbench.types import FloatArray, IntArray

#: analysis grid spacing (mm) and margin around every tracked surface (mm)
ANALYSIS_MM = 1.25
ANALYSIS_MARGIN_MM = 8.0
#: the tongue mask is eroded by this much (mm) before the harmonic images
ERODE_MM = 1.25
#: Gaussian sigmas (mm) of the local mean and of the harmonic low-pass
MEAN_SIGMA_MM = 3.5
HARMONIC_SIGMA_MM = 3.0
#: low-pass passes, each demodulated by the phase of the one before
HARMONIC_PASSES = 1
#: a harmonic value counts where the mask's Gaussian weight is at least this
MIN_SUPPORT = 0.2
#: fixed-point iterations of the phase match per frame
TRACK_ITERATIONS = 8
#: fit weights: surface normal term, gradient (smoothness) and divergence penalties. The surface term is
#: off: on the development cine (seed 0) the tracked surfaces' normal motion made the field worse (mean
#: error over frames 0.30 mm without, 0.32 mm at weight 0.1)
SURFACE_WEIGHT = 0.0
SMOOTHNESS = 0.3
DIVERGENCE = 1.0
#: conjugate gradients (Jacobi-preconditioned): relative tolerance and iteration cap
CG_RTOL = 1e-5
CG_MAXITER = 600


def tag_settings() -> dict[str, float]:
    """The method's settings (module constants), for the record."""
    return {"analysis_mm": ANALYSIS_MM, "erode_mm": ERODE_MM, "mean_sigma_mm": MEAN_SIGMA_MM,
            "harmonic_sigma_mm": HARMONIC_SIGMA_MM, "harmonic_passes": HARMONIC_PASSES,
            "min_support": MIN_SUPPORT,
            "track_iterations": TRACK_ITERATIONS, "surface_weight": SURFACE_WEIGHT, "smoothness": SMOOTHNESS,
            "divergence": DIVERGENCE, "cg_rtol": CG_RTOL}


@dataclass(frozen=True, eq=False)
class AnalysisGrid:
    """An isotropic axis-aligned grid: ``affine`` (4, 4), ``shape`` (I, J, K)."""

    affine: np.ndarray
    shape: tuple[int, int, int]

    @classmethod
    def around(cls, vertices: FloatArray, spacing: float = ANALYSIS_MM,
               margin: float = ANALYSIS_MARGIN_MM) -> AnalysisGrid:
        """Covering ``vertices`` (..., 3) mm (every frame's) with ``margin`` mm around."""
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        lo = v.min(axis=0) - margin
        n = np.ceil((v.max(axis=0) + margin - lo) / spacing).astype(int) + 1
        aff = np.diag([spacing, spacing, spacing, 1.0])
        aff[:3, 3] = lo
        return cls(aff, (int(n[0]), int(n[1]), int(n[2])))

    @property
    def spacing(self) -> float:
        return float(self.affine[0, 0])

    def axis(self, c: int) -> np.ndarray:
        """(shape[c],) world coordinate (mm) of the voxel centres along axis ``c``."""
        return self.affine[c, 3] + self.spacing * np.arange(self.shape[c])

    def points(self) -> np.ndarray:
        """(I * J * K, 3) mm, voxel centres in C order."""
        g = np.meshgrid(*[self.axis(c) for c in range(3)], indexing="ij")
        return np.stack(g, -1).reshape(-1, 3)

    def sample(self, data: np.ndarray, points: FloatArray) -> np.ndarray:
        """``data`` (I, J, K) (real or complex) at ``points`` (n, 3) mm, trilinear, edge values outside."""
        ijk = ((np.asarray(points, dtype=np.float64) - self.affine[:3, 3]) / self.spacing).T
        if np.iscomplexobj(data):
            return (ndimage.map_coordinates(data.real, ijk, order=1, mode="nearest")
                    + 1j * ndimage.map_coordinates(data.imag, ijk, order=1, mode="nearest"))
        return ndimage.map_coordinates(data, ijk, order=1, mode="nearest")


def resample(data: np.ndarray, affine: np.ndarray, grid: AnalysisGrid) -> np.ndarray:
    """``data`` (real or complex, on a grid with voxel-to-world ``affine``) trilinearly on ``grid``
    (I, J, K) (edge values outside)."""
    ijk = (np.linalg.inv(np.asarray(affine, dtype=np.float64)) @ np.c_[grid.points(), np.ones(int(np.prod(grid.shape)))].T)[:3]
    if np.iscomplexobj(data):
        out = (ndimage.map_coordinates(data.real, ijk, order=1, mode="nearest")
               + 1j * ndimage.map_coordinates(data.imag, ijk, order=1, mode="nearest"))
    else:
        out = ndimage.map_coordinates(data, ijk, order=1, mode="nearest")
    return np.asarray(out).reshape(grid.shape)


def _gauss(a: np.ndarray, sigmas: Sequence[float] | np.ndarray) -> np.ndarray:
    if np.iscomplexobj(a):
        return np.asarray(ndimage.gaussian_filter(a.real, sigmas, mode="constant")
                          + 1j * ndimage.gaussian_filter(a.imag, sigmas, mode="constant"))
    return np.asarray(ndimage.gaussian_filter(a, sigmas, mode="constant"))


def harmonic_image(image: np.ndarray, mask: np.ndarray, affine: np.ndarray, direction: int, period_mm: float,
                   *, mean_sigma_mm: float = MEAN_SIGMA_MM,
                   harmonic_sigma_mm: float = HARMONIC_SIGMA_MM, passes: int = HARMONIC_PASSES
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The demodulated first harmonic H (I, J, K) complex of a tagged ``image`` (I, J, K) on its own
    axis-aligned grid (``affine`` (4, 4) voxel to world mm) inside ``mask`` (I, J, K) bool (tags normal to
    world axis ``direction``, period ``period_mm`` mm), and its support (I, J, K) float in [0, 1] (the
    mask's Gaussian weight; the harmonic means little where it is small). Its phase is k (X_d(x) - x_d)
    (see the module docstring). The filters work within slices: along an axis spaced more than twice the
    finest (the slice axis of a multi-slice stack) nothing is smoothed. ``passes`` > 1: the low-pass is
    repeated on the image demodulated by the phase of the pass before (near the mask's edge a Gaussian
    average of a sloped phase is biased towards the inside; of a flat one it is not)."""
    if direction not in (0, 1, 2) or not period_mm > 0:
        raise InputError(f"tag direction must be 0, 1 or 2 and the period positive ({direction}, {period_mm})",
                         "tags")
    aff = np.asarray(affine, dtype=np.float64)
    step = np.abs(np.diag(aff)[:3])
    if not np.allclose(aff[:3, :3], np.diag(np.diag(aff)[:3])):
        raise InputError("the tagged image's grid must be axis-aligned", "affine")
    in_plane = step <= 2.0 * step.min()
    s_mean = np.where(in_plane, mean_sigma_mm / step, 0.0)
    s_harm = np.where(in_plane, harmonic_sigma_mm / step, 0.0)
    w = np.asarray(mask, dtype=np.float64)
    img = np.asarray(image, dtype=np.float64)
    local = _gauss(w * img, s_mean) / np.maximum(_gauss(w, s_mean), 1e-6)
    k = 2 * np.pi / period_mm
    n_d = img.shape[direction]
    xd = (aff[direction, 3] + aff[direction, direction] * np.arange(n_d)).reshape(
        [-1 if c == direction else 1 for c in range(3)])
    wb = _gauss(w, s_harm)
    r = w * (img - local) * np.exp(-1j * k * xd)
    hh = _gauss(r, s_harm) / np.maximum(wb, 1e-6)
    for _ in range(passes - 1):
        # demodulate by the phase found so far: what is left is near flat, and an average over a one-sided
        # neighbourhood (at the mask's edge) no longer shifts it
        unit = np.exp(1j * np.angle(hh))
        hh = unit * _gauss(r * np.conj(unit), s_harm) / np.maximum(wb, 1e-6)
    return hh, wb


def _erode_mm(mask: np.ndarray, affine: np.ndarray, mm: float) -> np.ndarray:
    """``mask`` eroded by about ``mm`` along every axis that is spaced finer than 2 ``mm``."""
    step = np.abs(np.diag(np.asarray(affine))[:3])
    n = np.maximum(np.round(mm / step), 0).astype(int)
    size = tuple(int(2 * v + 1) for v in n)
    if max(size) <= 1:
        return mask
    return np.asarray(ndimage.binary_erosion(mask, structure=np.ones(size, dtype=bool)))


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def track_points(points: FloatArray, harmonics: Sequence[Sequence[np.ndarray]], directions: Sequence[int],
                 period_mm: float, grid: AnalysisGrid, iterations: int = TRACK_ITERATIONS
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Tag motion of material points.

    points: (P, 3) mm frame-0 positions X; harmonics: per tag direction, per frame F, H (I, J, K) complex
    on ``grid`` (:func:`harmonic_image`); directions: the grid axis of each. Returns u (F, P, 3) mm
    (components along axes without tags stay 0) and the magnitudes (F, P, D) of the harmonics at the
    matched points (the weight of each match).
    """
    x0 = np.asarray(points, dtype=np.float64)
    nd = len(directions)
    n_f = len(harmonics[0])
    k = 2 * np.pi / period_mm
    ref = np.stack([np.angle(grid.sample(harmonics[d][0], x0)) for d in range(nd)], axis=1)  # (P, D)
    u = np.zeros((n_f, x0.shape[0], 3))
    mag = np.zeros((n_f, x0.shape[0], nd))
    mag[0] = np.stack([np.abs(grid.sample(harmonics[d][0], x0)) for d in range(nd)], axis=1)
    cols = list(directions)
    for n in range(1, n_f):
        prev = u[n - 1]
        cur = prev.copy()
        for _ in range(iterations):
            x = x0 + cur
            vals = np.stack([grid.sample(harmonics[d][n], x) for d in range(nd)], axis=1)
            delta = np.angle(vals) - ref  # = -k u_d (mod 2 pi)
            est = -delta / k
            # the branch nearest the previous frame's motion
            est = prev[:, cols] + _wrap(k * (est - prev[:, cols])) / k
            cur = cur.copy()
            cur[:, cols] = est
        u[n] = cur
        mag[n] = np.abs(np.stack([grid.sample(harmonics[d][n], x0 + cur) for d in range(nd)], axis=1))
    return u, mag


def _difference_ops(shape: tuple[int, int, int], spacing: float) -> list[sparse.csr_matrix]:
    """Forward-difference operators (one per axis) on a grid of ``shape`` (C order), 1 / mm."""
    n = int(np.prod(shape))
    idx = np.arange(n).reshape(shape)
    ops = []
    for a in range(3):
        sl0 = [slice(None)] * 3
        sl1 = [slice(None)] * 3
        sl0[a] = slice(0, shape[a] - 1)
        sl1[a] = slice(1, shape[a])
        i0 = idx[tuple(sl0)].ravel()
        i1 = idx[tuple(sl1)].ravel()
        m = i0.size
        rows = np.r_[np.arange(m), np.arange(m)]
        ops.append(sparse.csr_matrix((np.r_[-np.ones(m), np.ones(m)] / spacing, (rows, np.r_[i0, i1])),
                                     shape=(m, n)))
    return ops


def _central_ops(shape: tuple[int, int, int], spacing: float) -> list[sparse.csr_matrix]:
    """Central-difference derivative operators (one per axis; one-sided at the edges), n x n, 1 / mm."""
    ops = []
    for a in range(3):
        d = sparse.diags([-0.5, 0.5], [-1, 1], shape=(shape[a], shape[a])).tolil()
        d[0, 0], d[0, 1] = -1.0, 1.0
        d[-1, -2], d[-1, -1] = -1.0, 1.0
        eyes = [sparse.identity(s) for s in shape]
        eyes[a] = d.tocsr() / spacing
        ops.append(sparse.csr_matrix(sparse.kron(sparse.kron(eyes[0], eyes[1]), eyes[2])))
    return ops


def _interp_matrix(points: FloatArray, affine: np.ndarray, shape: tuple[int, int, int]) -> sparse.csr_matrix:
    """(P, N) trilinear interpolation from grid values (C order) to ``points`` (P, 3) mm (clamped)."""
    ijk = (np.asarray(points, dtype=np.float64) - affine[:3, 3]) / affine[0, 0]
    sh = np.asarray(shape)
    ijk = np.clip(ijk, 0, sh - 1)
    base = np.minimum(np.floor(ijk).astype(np.int64), np.maximum(sh - 2, 0))
    t = ijk - base
    rows, cols, vals = [], [], []
    p = np.arange(ijk.shape[0])
    for di in (0, 1):
        for dj in (0, 1):
            for dk in (0, 1):
                w = ((t[:, 0] if di else 1 - t[:, 0]) * (t[:, 1] if dj else 1 - t[:, 1])
                     * (t[:, 2] if dk else 1 - t[:, 2]))
                c = np.ravel_multi_index(((base[:, 0] + di), (base[:, 1] + dj), (base[:, 2] + dk)), shape)
                rows.append(p)
                cols.append(c)
                vals.append(w)
    return sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(ijk.shape[0], int(np.prod(shape))))


def fit_field(shape: tuple[int, int, int], spacing: float, data_index: IntArray, data_u: FloatArray,
              data_w: FloatArray, *, surface_matrix: sparse.csr_matrix | None = None,
              surface_normals: FloatArray | None = None, surface_u: FloatArray | None = None,
              surface_weight: float = SURFACE_WEIGHT, smoothness: float = SMOOTHNESS,
              divergence: float = DIVERGENCE, x0: FloatArray | None = None) -> np.ndarray:
    """The regularised field (N, 3) mm on a grid of ``shape`` (N points, C order, ``spacing`` mm).

    data_index: (P,) grid indices with tag motion data_u (P, 3) mm, weights data_w (P, 3) (per component;
    0 where a component is unknown). surface_matrix: (V, N) interpolation to the frame-0 surface points,
    surface_normals (V, 3), surface_u (V, 3) mm: only n . u is fitted there. Penalties: ``smoothness``
    |grad u|^2 and ``divergence`` (div u)^2 (per mm^2 of the grid, summed over grid points).
    """
    n = int(np.prod(shape))
    dops = _difference_ops(shape, spacing)
    cops = _central_ops(shape, spacing)
    lap = sum(d.T @ d for d in dops)
    blocks: list[list[sparse.spmatrix]] = [[None] * 3 for _ in range(3)]  # type: ignore[list-item]
    rhs = np.zeros(3 * n)
    for a in range(3):
        for b in range(3):
            m = divergence * (cops[a].T @ cops[b])
            if a == b:
                dw = np.zeros(n)
                np.add.at(dw, data_index, data_w[:, a])
                m = m + smoothness * lap + sparse.diags(dw)
            blocks[a][b] = m
        np.add.at(rhs[a * n:(a + 1) * n], data_index, data_w[:, a] * data_u[:, a])
    big = sparse.bmat(blocks, format="csr")
    if surface_matrix is not None and surface_normals is not None and surface_u is not None and surface_weight > 0:
        nv = np.asarray(surface_normals, dtype=np.float64)
        rows = sparse.hstack([surface_matrix.multiply(nv[:, [a]]) for a in range(3)]).tocsr()  # (V, 3N)
        target = np.einsum("vc,vc->v", nv, surface_u)
        big = big + surface_weight * (rows.T @ rows)
        rhs = rhs + surface_weight * (rows.T @ target)
    start = None if x0 is None else np.asarray(x0, dtype=np.float64).T.ravel()
    diag = big.diagonal()
    pre = sparse.diags(1.0 / np.where(diag > 0, diag, 1.0))
    sol, _ = cg(big, rhs, x0=start, rtol=CG_RTOL, maxiter=CG_MAXITER, M=pre)
    return np.asarray(sol.reshape(3, n).T)


def vertex_normals(vertices: FloatArray, faces: IntArray) -> np.ndarray:
    """(n, 3) unit area-weighted vertex normals of a closed outward-oriented mesh."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    out = np.zeros_like(v)
    for c in range(3):
        np.add.at(out, f[:, c], fn)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def fields_from_tags(tagged: Callable[[int, str], Volume], names: Sequence[str], period_mm: float,
                     vertices: FloatArray, faces: IntArray, times: FloatArray, *,
                     surface_series: DisplacementSeries | None = None, surface_weight: float = SURFACE_WEIGHT,
                     smoothness: float = SMOOTHNESS, divergence: float = DIVERGENCE,
                     progress: Callable[[float, str], None] | None = None) -> tuple[DisplacementSeries, np.ndarray,
                                                                                     dict[str, object]]:
    """Fields relative to frame 0 from tagged stacks and tracked surfaces.

    tagged: (frame, name) -> tagged stack; names: acquisitions, each "x", "y" or "z" (the axis its tags
    are normal to); period_mm: the tag period; vertices: (F, n, 3) mm tracked surfaces (one mesh), faces
    (m, 3); times (F,) s; surface_series: the surface-only estimate on the same grid
    (:func:`~workbench.tracking.motion.fields_from_surfaces`), whose normal motion at the surface enters
    the fit (none when not given), with ``surface_weight``; ``smoothness`` and ``divergence``: the fit's
    penalties (:func:`fit_field`). Returns the series (fields (F, I, J, K, 3) mm on the grid of
    :func:`~workbench.tracking.motion.field_grid`), ``inside`` (I, J, K) bool and diagnostics.
    """
    from workbench.geometry import rasterize_surface
    from workbench.tracking.motion import FIELD_MARGIN_MM, FIELD_SPACING_MM, field_grid

    report = progress or (lambda f, m: None)
    x = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n_f = x.shape[0]
    if x.ndim != 3 or x.shape[2] != 3:
        raise InputError(f"tracked vertices must be (F, n, 3), got {x.shape}", "vertices")
    if not names or any(nm not in ("x", "y", "z") for nm in names):
        raise InputError(f"tag acquisitions must be among x, y, z, got {list(names)}", "names")
    dirs = ["xyz".index(nm) for nm in names]
    grid = AnalysisGrid.around(x)
    harm: list[list[np.ndarray]] = [[] for _ in names]
    support: list[np.ndarray] = []
    for n in range(n_f):
        sup_n = None
        for i, (nm, d) in enumerate(zip(names, dirs, strict=True)):
            stack = tagged(n, nm)
            smask = rasterize_surface(x[n], f, stack.affine, stack.shape)
            smask = _erode_mm(smask, stack.affine, ERODE_MM)
            hh, sup = harmonic_image(np.asarray(stack.data), smask, stack.affine, d, period_mm)
            harm[i].append(resample(hh, stack.affine, grid).astype(np.complex64))
            sup_i = resample(sup, stack.affine, grid)
            sup_n = sup_i if sup_n is None else np.minimum(sup_n, sup_i)
        assert sup_n is not None
        support.append(sup_n.astype(np.float32))
        report(0.6 * (n + 1) / n_f, f"harmonic images, frame {n}")
    aff, shape = field_grid(x[0], FIELD_SPACING_MM, FIELD_MARGIN_MM)
    inside = rasterize_surface(x[0], f, aff, shape)
    pts_all = np.argwhere(np.ones(shape, dtype=bool)) * FIELD_SPACING_MM + aff[:3, 3]
    sup0 = grid.sample(support[0], pts_all)
    use = np.flatnonzero(sup0 >= MIN_SUPPORT)
    u_tag, mag = track_points(pts_all[use], harm, dirs, period_mm, grid)
    report(0.75, "tag motion")
    # weights: harmonic magnitude relative to its frame-0 median, times the support at both ends
    scale = np.median(mag[0], axis=0)
    fields = np.zeros((n_f, int(np.prod(shape)), 3))
    smat = None
    normals = None
    if surface_series is not None and surface_weight > 0:
        smat = _interp_matrix(x[0], aff, shape)
        normals = vertex_normals(x[0], f)
    for n in range(1, n_f):
        sup_n = grid.sample(support[n], pts_all[use] + u_tag[n])
        w = np.zeros((use.size, 3))
        rel = np.clip(mag[n] / np.maximum(scale, 1e-9), 0, 1) ** 2 * (np.minimum(sup0[use], sup_n) >= MIN_SUPPORT)[:, None]
        w[:, dirs] = rel
        su = None
        if smat is not None and surface_series is not None:
            su = surface_series.sample_field(surface_series.fields[n], x[0])
        fields[n] = fit_field(shape, FIELD_SPACING_MM, use, u_tag[n], w, surface_matrix=smat, surface_normals=normals,
                              surface_u=su, surface_weight=surface_weight, smoothness=smoothness,
                              divergence=divergence, x0=fields[n - 1])
        report(0.75 + 0.25 * n / max(1, n_f - 1), f"fit, frame {n}")
    series = DisplacementSeries(fields.reshape(n_f, *shape, 3), aff, np.asarray(times, dtype=np.float64))
    diag: dict[str, object] = {"analysis_grid_mm": grid.spacing, "tracked_points": int(use.size),
                               "acquisitions": list(names), "tag_period_mm": float(period_mm)}
    return series, inside, diag
