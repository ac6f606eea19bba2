"""Automatic coarse initialisation: the translation of the source that best aligns the source image
with the target around the source surface (what the user's first drag does in the initialisation mode).

The source image (Gaussian-blurred) is sampled in a band around the surface (points along the vertex
normals within ``+-band_mm``); every translation on a lattice within ``+-range_mm`` is scored by the
normalised cross-correlation of those samples with the blurred target at the shifted points, then the
best one is refined on finer lattices. Exhaustive and deterministic.
"""

from __future__ import annotations

import numpy as np
import scipy.ndimage as ndi

from workbench.errors import InputError
from workbench.imaging.volume import Volume
from workbench.segmentation.profiles import _sample_profiles
from workbench.types import FloatArray


def _blurred(image: Volume, sigma_mm: float) -> np.ndarray:
    data = np.asarray(image.data, dtype=np.float32)
    if sigma_mm > 0:
        data = ndi.gaussian_filter(data, [sigma_mm / s for s in image.spacing], mode="nearest")
    return np.ascontiguousarray(data)


def _points(data: np.ndarray, inv: np.ndarray, pts: FloatArray) -> tuple[FloatArray, np.ndarray]:
    vals, ok = _sample_profiles(data, inv, np.ascontiguousarray(pts), np.zeros_like(pts), np.zeros(1))
    return vals[:, 0], ok[:, 0]


def _ncc(a: FloatArray, b: FloatArray) -> float:
    aa = a - a.mean()
    bb = b - b.mean()
    den = float(np.sqrt((aa @ aa) * (bb @ bb)))
    return float(aa @ bb) / den if den > 0 else -1.0


def translation_prealign(source: Volume, vertices: FloatArray, normals: FloatArray, target: Volume,
                         range_mm: float = 15.0, step_mm: float = 5.0, band_mm: float = 16.0,
                         sigma_mm: float = 2.0) -> tuple[FloatArray, float]:
    """Best translation (3,) mm of the source onto the target and its NCC score.

    vertices, normals: (n, 3) source surface (mm) and unit vertex normals.
    """
    if not range_mm > 0 or not step_mm > 0:
        raise InputError("prealign range and step must be positive", "prealign")
    offsets = np.linspace(-band_mm, band_mm, 9)
    pts = (vertices[:, None, :] + offsets[None, :, None] * normals[:, None, :]).reshape(-1, 3)
    a, ok_a = _points(_blurred(source, sigma_mm), source.inverse_affine, pts)
    pts, a = pts[ok_a], a[ok_a]
    tdata = _blurred(target, sigma_mm)
    inv = target.inverse_affine

    def score(t: FloatArray) -> float:
        b, ok = _points(tdata, inv, pts + t)
        if ok.mean() < 0.8:
            return -1.0
        return _ncc(a[ok], b[ok])

    best_t = np.zeros(3)
    best = score(best_t)
    for rng, step in ((range_mm, step_mm), (step_mm, step_mm / 2.0), (step_mm / 2.0, step_mm / 4.0)):
        centre = best_t.copy()
        k = np.arange(-rng, rng + 1e-9, step)
        for dx in k:
            for dy in k:
                for dz in k:
                    t = centre + np.array([dx, dy, dz])
                    sc = score(t)
                    if sc > best + 1e-12:
                        best, best_t = sc, t
    return best_t, best


def prealign_method(value: bool | str | None) -> str | None:
    """The ``prealign`` command's method for a switch value: False, None or "none" -> None (no
    prealignment); True -> "translation"; a method name as it is."""
    if value is None or value is False or value == "none":
        return None
    return "translation" if value is True else str(value)


def _crop(volume: Volume, lo: FloatArray, hi: FloatArray) -> Volume:
    """The part of ``volume`` whose voxels lie in the world box [lo, hi] (mm), with its own affine."""
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    ijk = volume.world_to_voxel(corners)
    a = np.clip(np.floor(ijk.min(axis=0)).astype(int), 0, np.array(volume.shape) - 1)
    b = np.clip(np.ceil(ijk.max(axis=0)).astype(int) + 1, a + 1, np.array(volume.shape))
    affine = volume.affine.copy()
    affine[:3, 3] = volume.voxel_to_world(a[None].astype(np.float64))[0]
    data = np.asarray(volume.data)[a[0]:b[0], a[1]:b[1], a[2]:b[2]]
    return Volume(np.ascontiguousarray(data), affine, dict(volume.metadata))


def rigid_prealign(source: Volume, vertices: FloatArray, faces: np.ndarray, target: Volume,
                   margin_mm: float = 10.0, iterations: int = 100, sampling: float = 0.2,
                   shrink: tuple[int, ...] = (4, 2), seed: int = 1, scaling: bool = False) -> FloatArray:
    """Rigid (6 DOF; with ``scaling`` 7, a uniform scale added) mutual-information registration of the
    source image onto the target, restricted to the source tongue and a ``margin_mm`` band around it;
    returns the (4, 4) matrix that maps source world points (RAS mm) to target world points.

    vertices (n, 3) mm, faces (m, 3): the source surface where it lies in the source image. Mattes mutual
    information tolerates the contrast, gain and bias differences between scanners that defeat a plain
    correlation.
    """
    import SimpleITK as sitk

    from workbench.imaging.sitk import mutual_information_registration, one_thread, to_sitk
    from workbench.segmentation.metrics import rasterize

    if not margin_mm > 0 or not iterations >= 1 or not 0 < sampling <= 1:
        raise InputError("rigid prealign: margin, iterations and sampling must be positive (sampling <= 1)",
                         "prealign")
    lo = vertices.min(axis=0) - margin_mm - 15.0
    hi = vertices.max(axis=0) + margin_mm + 15.0
    src_box = _crop(source, lo, hi)
    inside = np.asarray(rasterize(vertices, faces, src_box).data).astype(bool)
    if not inside.any():
        raise InputError("the source surface encloses no voxel of the source image", "source_surface")
    far = ndi.distance_transform_edt(~inside, sampling=src_box.spacing)
    mask = Volume((far <= margin_mm).astype(np.uint8), src_box.affine.copy(), {"kind": "labels"})
    fixed = to_sitk(_crop(target, lo, hi))
    moving = to_sitk(src_box)
    flip = np.array([-1.0, -1.0, 1.0])
    centre = vertices.mean(axis=0) * flip  # LPS
    tf = sitk.Similarity3DTransform() if scaling else sitk.Euler3DTransform()
    tf.SetCenter([float(c) for c in centre])
    reg = mutual_information_registration(tf, sampling=sampling, seed=seed, shrink=shrink, iterations=iterations,
                                          moving_mask=to_sitk(mask, np.uint8))
    with one_thread():  # the result (and a session that records it) repeats bit for bit
        reg.Execute(fixed, moving)
    # the transform maps target (fixed) LPS points to source (moving) LPS points; invert it, in RAS
    r = np.asarray(tf.GetMatrix(), dtype=np.float64).reshape(3, 3)
    c = np.asarray(tf.GetCenter(), dtype=np.float64)
    t = np.asarray(tf.GetTranslation(), dtype=np.float64)
    f = np.diag(flip)
    fwd = np.eye(4)  # target RAS -> source RAS
    fwd[:3, :3] = f @ r @ f
    fwd[:3, 3] = f @ (r @ (-c) + c + t)
    return np.linalg.inv(fwd)
