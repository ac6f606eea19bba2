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
