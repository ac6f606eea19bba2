"""A global automatic start: where the source tongue lies in a target that shares no frame with the
source (any head position and field of view, a rotation of some tens of degrees, another voxel size or
slice thickness, another contrast).

Two stages, both on the images only (no assumption about either world frame):

1. **Search** (:func:`similarity_search`): both images are blurred and resampled onto world-axis grids
   of ``search_mm`` voxels (6 mm). The source tongue and a thin shell around it (its own shape, rotated
   and scaled with each candidate: the tongue and its boundary are what one head shares with another,
   the tissue farther around is not), in two contrast-tolerant features (the normalised intensity and
   the gradient magnitude), is tried for every candidate of a lattice of rotations (about each axis)
   and scales; for each candidate the masked normalised cross-correlation with the target at *every*
   translation of the target grid comes from FFTs. The best few distinct poses are kept. (A ball
   around the tongue, whose statistics do not depend on the rotation, is the cheaper option.)
2. **Refinement** (:func:`refine_similarity`): each kept pose starts a similarity (rotation, translation,
   uniform scale) registration by Mattes mutual information (which tolerates other contrasts) with the
   source tongue and a few millimetres around it as the fixed image, so every candidate is scored on
   the same samples; the best final metric wins.

:func:`global_start` runs both and returns the (4, 4) source-to-target matrix (RAS mm). Deterministic:
the refinement samples on a fixed seed and runs on one thread.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.fft as sfft
import scipy.ndimage as ndi

from workbench.errors import InputError
from workbench.imaging.volume import Volume
from workbench.types import FloatArray

#: the search's defaults (mm, degrees): grid spacing, rotations tried about each axis, scales tried
SEARCH_MM = 6.0
SEARCH_ANGLES_DEG = (-24.0, -12.0, 0.0, 12.0, 24.0)
SEARCH_SCALES = (1.0,)
#: the search correlates the tongue and a shell of this thickness (mm) around it (None: the ball)
SEARCH_SHELL_MM: float | None = 3.0
#: margin (mm) around the source tongue of the refinement's mask. The tissue farther around differs
#: from head to head. Chosen with the shell on two development sets (the project's hard cohort, seed 0,
#: 6 pairs, and a second generator's subjects 0-2 with two sources): Dice after the start alone, mean
#: (worst) 75.3 (65.4) and 72.2 (64.3) % against 77.7 (72.8) and 54.9 (26.2) % with the ball and a
#: 12 mm margin)
REFINE_MARGIN_MM = 4.0
#: grid spacing (mm) of the refinement's images (its levels: twice and once this)
REFINE_MM = 2.0
#: margin (mm) of the search's ball around the source tongue and of the refinement's mask
BALL_MARGIN_MM = 12.0
#: the least share of the ball that must lie inside the target's field of view
MIN_INSIDE = 0.6


@dataclass(frozen=True)
class Candidate:
    """A pose of the search: source world x -> target world ``scale * rotation @ (x - centre_source) +
    centre_target`` (mm); ``score`` is the search's mean NCC over the features (-1..1)."""

    rotation: FloatArray
    scale: float
    centre_source: FloatArray
    centre_target: FloatArray
    score: float

    def matrix(self) -> FloatArray:
        """(4, 4) source world -> target world."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.rotation
        m[:3, 3] = self.centre_target - m[:3, :3] @ self.centre_source
        return m


@dataclass(frozen=True)
class GlobalStart:
    """The result of :func:`global_start`: ``matrix`` (4, 4) source world -> target world (mm); the
    refinement's metric (Mattes MI, lower is better) of the chosen pose; the candidates searched."""

    matrix: FloatArray
    metric: float
    candidates: tuple[Candidate, ...]
    metrics: tuple[float, ...]


def rotation_xyz(angles_deg: FloatArray) -> FloatArray:
    """(3, 3) rotation Rz(c) Ry(b) Rx(a) for angles (a, b, c) in degrees."""
    a, b, c = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


# --- resampling onto coarse world grids -------------------------------------------------------------------------
@dataclass(frozen=True)
class _Grid:
    """A world-axis grid: ``origin`` (3,) mm of voxel (0, 0, 0), spacing ``h`` mm, and two features
    (intensity, gradient magnitude) on it, each (I, J, K) float32 normalised to the robust range."""

    origin: FloatArray
    h: float
    features: tuple[np.ndarray, ...]
    inside: np.ndarray


def _resampled(image: Volume, h: float, lo: FloatArray | None = None,
               hi: FloatArray | None = None) -> tuple[np.ndarray, np.ndarray, FloatArray]:
    """The image blurred to a resolution of about ``h`` mm and sampled on a world-axis grid of ``h`` mm
    over its bounding box (or the world box [lo, hi]): values (I, J, K) float32 (0 outside the image),
    the inside mask (I, J, K) bool and the grid's origin (3,) mm."""
    data = np.asarray(image.data, dtype=np.float32)
    sigma_vox = [0.5 * np.sqrt(max(h * h - s * s, 0.0)) / s for s in image.spacing]
    data = ndi.gaussian_filter(data, sigma_vox, mode="nearest")
    n = np.array(image.shape) - 1
    corners = image.voxel_to_world(np.array(list(itertools.product(*[(0, v) for v in n])), dtype=np.float64))
    box_lo, box_hi = corners.min(axis=0), corners.max(axis=0)
    lo = box_lo if lo is None else np.maximum(lo, box_lo - h)
    hi = box_hi if hi is None else np.minimum(hi, box_hi + h)
    shape = np.maximum(1, np.floor((hi - lo) / h).astype(int) + 1)
    axes = [lo[d] + h * np.arange(shape[d]) for d in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    ijk = image.world_to_voxel(pts).T
    vals = ndi.map_coordinates(data, ijk, order=1, mode="constant", cval=np.nan).reshape(tuple(shape))
    inside = np.isfinite(vals)
    return np.where(inside, vals, 0.0).astype(np.float32), inside, np.asarray(lo, dtype=np.float64)


def _features(image: Volume, h: float, lo: FloatArray | None = None, hi: FloatArray | None = None) -> _Grid:
    """The search's two features of ``image`` on a world-axis grid of ``h`` mm (see :func:`_resampled`)."""
    vals, inside, origin = _resampled(image, h, lo, hi)
    scale = float(np.percentile(vals[inside], 99)) if inside.any() else 1.0
    vals /= max(scale, 1e-12)
    grad = np.sqrt(sum(g * g for g in np.gradient(vals, h))).astype(np.float32)
    grad[~ndi.binary_erosion(inside, iterations=1)] = 0.0
    gscale = float(np.percentile(grad[inside], 99)) if inside.any() else 1.0
    grad /= max(gscale, 1e-12)
    return _Grid(origin, float(h), (vals, grad), inside)


def _grid_volume(vals: np.ndarray, origin: FloatArray, h: float) -> Volume:
    affine = np.eye(4)
    affine[:3, :3] *= h
    affine[:3, 3] = origin
    return Volume(vals, affine, {"kind": "image"})


def _sample(grid: _Grid, feature: int, pts: FloatArray) -> FloatArray:
    ijk = ((pts - grid.origin) / grid.h).T
    return ndi.map_coordinates(grid.features[feature], ijk, order=1, mode="constant", cval=0.0)


# --- the search -------------------------------------------------------------------------------------------------
def _spectrum(a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    return sfft.rfftn(a, shape, workers=-1)


def _correlate(fa: np.ndarray, kernel: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Circular correlation sum_u A(k + u) K(u) of a padded image (its spectrum ``fa``) with ``kernel``."""
    fk = sfft.rfftn(kernel, shape, workers=-1)
    return sfft.irfftn(fa * np.conj(fk), shape, workers=-1)


def _tongue_mask(grid: _Grid, vertices: FloatArray, faces: np.ndarray, shell_mm: float) -> np.ndarray:
    """(I, J, K) float32 on ``grid``: 1 inside the surface or within ``shell_mm`` of it, else 0."""
    from workbench.segmentation.metrics import rasterize

    like = _grid_volume(np.zeros(grid.inside.shape, dtype=np.float32), grid.origin, grid.h)
    inside = np.asarray(rasterize(vertices, faces, like).data) > 0
    if not inside.any():  # a surface thinner than the grid: its vertices' voxels
        ijk = np.clip(np.rint((vertices - grid.origin) / grid.h).astype(int), 0, np.array(inside.shape) - 1)
        inside[tuple(ijk.T)] = True
    out = ndi.distance_transform_edt(~inside) * grid.h <= shell_mm
    return out.astype(np.float32)  # type: ignore[no-any-return]


def similarity_search(source: Volume, vertices: FloatArray, target: Volume, *, search_mm: float = SEARCH_MM,
                      angles_deg: tuple[float, ...] = SEARCH_ANGLES_DEG, scales: tuple[float, ...] = SEARCH_SCALES,
                      margin_mm: float = BALL_MARGIN_MM, keep: int = 3,
                      min_separation_mm: float = 10.0, faces: np.ndarray | None = None,
                      shell_mm: float | None = None) -> list[Candidate]:
    """The ``keep`` best distinct poses of the source tongue in the target (best first).

    source, target: the images; vertices (n, 3) mm: the source tongue where it lies in ``source``.
    Every rotation Rz Ry Rx with angles from ``angles_deg`` about each axis and every scale of ``scales``
    is tried at every translation of the target's ``search_mm`` grid; the score is the mean over the two
    features of the masked normalised cross-correlation over a ball of the tongue's radius plus
    ``margin_mm``. Two kept poses lie ``min_separation_mm`` apart or differ in rotation or scale.

    With ``faces`` (m, 3) and ``shell_mm``, the correlation runs over the tongue itself and a shell of
    ``shell_mm`` around it (rotated and scaled with each candidate) instead of the ball: the tongue and
    its boundary are what one subject's image shares with another's, while the tissue farther around
    differs from head to head. It costs about two and a half times the ball's correlations.
    """
    if not search_mm > 0 or keep < 1 or not angles_deg or not scales:
        raise InputError("global start: the search needs a positive spacing, angles, scales and keep >= 1",
                         "global_start")
    v = np.asarray(vertices, dtype=np.float64)
    c_s = v.mean(axis=0)
    radius = float(np.linalg.norm(v - c_s, axis=1).max()) + margin_mm
    lo_s, hi_s = c_s - radius * 1.2 - 2 * search_mm, c_s + radius * 1.2 + 2 * search_mm
    src = _features(source, search_mm, lo_s, hi_s)
    tgt = _features(target, search_mm)
    shaped = faces is not None and shell_mm is not None
    if shaped:
        src_mask = _tongue_mask(src, v, np.asarray(faces), float(shell_mm))  # type: ignore[arg-type]
    tshape = tgt.inside.shape
    results: list[tuple[float, int, int, np.ndarray]] = []  # score, rotation index, scale index, voxel
    rotations = [rotation_xyz(np.array(a)) for a in itertools.product(angles_deg, repeat=3)]
    for si, s in enumerate(scales):
        m = int(np.ceil(radius * s / search_mm))
        off = search_mm * np.arange(-m, m + 1)
        u = np.stack(np.meshgrid(off, off, off, indexing="ij"), axis=-1).reshape(-1, 3)
        ball = (np.linalg.norm(u, axis=1) <= radius * s).reshape((2 * m + 1,) * 3)
        n_ball = float(ball.sum())
        shape = tuple(sfft.next_fast_len(n + 2 * m, real=True) for n in tshape)

        def padded(a: np.ndarray, m: int = m, shape: tuple[int, ...] = shape) -> np.ndarray:
            out = np.zeros(shape, dtype=np.float32)
            out[m:m + tshape[0], m:m + tshape[1], m:m + tshape[2]] = a
            return out

        ballf = ball.astype(np.float32)
        spec_inside = _spectrum(padded(tgt.inside.astype(np.float32)), shape)
        inside = _correlate(spec_inside, ballf, shape)
        inside_ok = inside[:tshape[0], :tshape[1], :tshape[2]] >= MIN_INSIDE * n_ball
        spectra, spectra2, sums, var_f = [], [], [], []
        for f in tgt.features:
            spec = _spectrum(padded(f), shape)
            spec2 = _spectrum(padded(f * f), shape)
            spectra.append(spec)
            if shaped:
                spectra2.append(spec2)
                continue
            s1 = _correlate(spec, ballf, shape)[:tshape[0], :tshape[1], :tshape[2]]
            s2 = _correlate(spec2, ballf, shape)[:tshape[0], :tshape[1], :tshape[2]]
            sums.append(s1)
            var_f.append(np.maximum(s2 - s1 * s1 / n_ball, 1e-9))
        for ri, rot in enumerate(rotations):
            if shaped:
                # the tongue's own mask under this rotation and scale, and the target's sums under it
                all_pts = c_s + (u @ rot) / s
                ijk = ((all_pts - src.origin) / src.h).T
                mask = ndi.map_coordinates(src_mask, ijk, order=0, mode="constant", cval=0.0) > 0.5
                ball = (mask & (np.linalg.norm(u, axis=1) <= radius * s)).reshape(ball.shape)
                n_ball = float(ball.sum())
                if n_ball < 8:
                    continue
                fm = sfft.rfftn(ball.astype(np.float32), shape, workers=-1)
                inside = sfft.irfftn(spec_inside * np.conj(fm), shape, workers=-1)
                inside_ok = inside[:tshape[0], :tshape[1], :tshape[2]] >= MIN_INSIDE * n_ball
                var_f = []
                for fi in range(len(tgt.features)):
                    s1 = sfft.irfftn(spectra[fi] * np.conj(fm), shape, workers=-1)[:tshape[0], :tshape[1], :tshape[2]]
                    s2 = sfft.irfftn(spectra2[fi] * np.conj(fm), shape, workers=-1)[:tshape[0], :tshape[1], :tshape[2]]
                    var_f.append(np.maximum(s2 - s1 * s1 / n_ball, 1e-9))
            pts = c_s + (u[ball.reshape(-1)] @ rot) / s  # source point of each ball offset: c_s + R^T u / s
            score = np.zeros(tshape)
            for fi in range(len(tgt.features)):
                t_vals = _sample(src, fi, pts)
                t_vals = t_vals - t_vals.mean()
                var_t = float(t_vals @ t_vals)
                if var_t <= 0:
                    score -= 1.0
                    continue
                kernel = np.zeros(ball.shape, dtype=np.float32)
                kernel[ball] = t_vals
                # sum T (F - mean F) = sum T F, since T has zero mean over the ball
                num = _correlate(spectra[fi], kernel, shape)[:tshape[0], :tshape[1], :tshape[2]]
                score += num / np.sqrt(var_t * var_f[fi])
            score /= len(tgt.features)
            score[~inside_ok] = -np.inf
            flat = np.argsort(score, axis=None)[::-1][: 4 * keep]
            for k in flat:
                results.append((float(score.flat[k]), ri, si, np.array(np.unravel_index(k, tshape))))
    results.sort(key=lambda r: -r[0])
    kept: list[Candidate] = []
    for sc, ri, si, k in results:
        if not np.isfinite(sc):
            break
        c_t = tgt.origin + tgt.h * k
        if any(np.linalg.norm(c.centre_target - c_t) < min_separation_mm for c in kept):
            continue
        kept.append(Candidate(rotations[ri], float(scales[si]), c_s, c_t, sc))
        if len(kept) >= keep:
            break
    if not kept:
        raise InputError("global start: the source tongue's neighbourhood fits nowhere inside the target's "
                         "field of view", "global_start")
    return kept


# --- the refinement -----------------------------------------------------------------------------------------------
def refine_similarity(source: Volume, vertices: FloatArray, faces: np.ndarray, target: Volume,
                      start: FloatArray, *, margin_mm: float = BALL_MARGIN_MM, iterations: int = 40,
                      shrink: tuple[int, ...] = (2, 1), sampling: float = 0.5, seed: int = 1,
                      prepared: tuple[Any, Any, Any] | None = None) -> tuple[FloatArray, float]:
    """A similarity registration by Mattes mutual information from ``start`` (4, 4, source world ->
    target world mm); returns the refined matrix and its final metric (lower is better).

    The fixed image is the source around its tongue (``vertices`` (n, 3) mm, ``faces`` (m, 3)) with a
    mask of the tongue and ``margin_mm`` around it, the moving image the target: every start is scored on
    the same samples. ``prepared``: the (fixed, mask, moving) SimpleITK images from an earlier call."""
    import SimpleITK as sitk

    from workbench.imaging.sitk import mutual_information_registration, one_thread

    fixed, mask, moving = prepared if prepared is not None else prepare_refinement(source, vertices, faces, target,
                                                                                   margin_mm)
    flip = np.diag([-1.0, -1.0, 1.0])
    a = np.asarray(start, dtype=np.float64)
    lin = a[:3, :3]
    scale = float(np.cbrt(abs(np.linalg.det(lin))))
    u, _, vt = np.linalg.svd(lin / scale)
    rot = u @ vt
    c = np.asarray(vertices, dtype=np.float64).mean(axis=0)
    tf = sitk.Similarity3DTransform()
    # LPS: x_lps = F x_ras; the transform maps fixed (source) LPS points to moving (target) LPS points
    tf.SetCenter([float(v) for v in flip @ c])
    tf.SetMatrix([float(v) for v in (flip @ rot @ flip).ravel()])
    tf.SetScale(scale)
    moved_c = a[:3, :3] @ c + a[:3, 3]
    tf.SetTranslation([float(v) for v in flip @ (moved_c - c)])
    reg = mutual_information_registration(tf, sampling=sampling, seed=seed, shrink=shrink, iterations=iterations,
                                          fixed_mask=mask)
    try:
        with one_thread():
            reg.Execute(fixed, moving)
            metric = float(reg.MetricEvaluate(fixed, moving))
    except RuntimeError:  # the pose left the target: too few samples fall inside it
        return np.asarray(start, dtype=np.float64), float("inf")
    r = np.asarray(tf.GetMatrix(), dtype=np.float64).reshape(3, 3)
    cc = np.asarray(tf.GetCenter(), dtype=np.float64)
    t = np.asarray(tf.GetTranslation(), dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = flip @ r @ flip
    out[:3, 3] = flip @ (cc + t - r @ cc)
    return out, metric


def prepare_refinement(source: Volume, vertices: FloatArray, faces: np.ndarray, target: Volume,
                       margin_mm: float = BALL_MARGIN_MM, h: float = REFINE_MM) -> tuple[Any, Any, Any]:
    """The refinement's SimpleITK images, resampled to world-axis grids of ``h`` mm: the source around
    its tongue, the mask (tongue plus ``margin_mm``) and the target."""
    from workbench.imaging.sitk import to_sitk
    from workbench.segmentation.metrics import rasterize

    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0) - margin_mm - 6.0, v.max(axis=0) + margin_mm + 6.0
    vals, _, origin = _resampled(source, h, lo, hi)
    box = _grid_volume(vals, origin, h)
    inside = np.asarray(rasterize(v, faces, box).data).astype(bool)
    if not inside.any():
        raise InputError("the source surface encloses no voxel of the source image", "source_surface")
    far = ndi.distance_transform_edt(~inside, sampling=box.spacing)
    mask = Volume((far <= margin_mm).astype(np.uint8), box.affine.copy(), {"kind": "labels"})
    tvals, _, torigin = _resampled(target, h)
    return to_sitk(box), to_sitk(mask, np.uint8), to_sitk(_grid_volume(tvals, torigin, h))


def global_start(source: Volume, vertices: FloatArray, faces: np.ndarray, target: Volume, *,
                 keep: int = 3, search_mm: float = SEARCH_MM, iterations: int = 30,
                 identity: bool = True, shell_mm: float | None = SEARCH_SHELL_MM,
                 refine_margin_mm: float = REFINE_MARGIN_MM) -> GlobalStart:
    """The source tongue's pose in the target: :func:`similarity_search`; its ``keep`` best poses (and,
    with ``identity``, the two images' shared world frame, should they share one) refined on the coarse
    level (twice ``REFINE_MM``); the one with the lowest metric refined on the fine level. vertices
    (n, 3) mm, faces (m, 3): the source tongue in ``source``. The search correlates the tongue and a
    ``shell_mm`` shell around it; the refinement's mask is the tongue and ``refine_margin_mm`` around it."""
    cands = similarity_search(source, vertices, target, search_mm=search_mm, keep=keep, faces=faces,
                              shell_mm=shell_mm)
    prepared = prepare_refinement(source, vertices, faces, target, margin_mm=refine_margin_mm)
    starts = [c.matrix() for c in cands] + ([np.eye(4)] if identity else [])
    coarse = [refine_similarity(source, vertices, faces, target, m0, iterations=iterations, shrink=(2,),
                                prepared=prepared) for m0 in starts]
    metrics = tuple(m for _, m in coarse)
    k = int(np.argmin(metrics))
    if not np.isfinite(metrics[k]):
        raise InputError("global start: no pose could be scored", "global_start")
    m, metric = refine_similarity(source, vertices, faces, target, coarse[k][0], iterations=iterations,
                                  shrink=(1,), prepared=prepared)
    if not metric <= metrics[k] + 0.05:  # the fine level lost the pose (it left the target)
        m, metric = coarse[k]
    return GlobalStart(m, metric, tuple(cands), metrics)
