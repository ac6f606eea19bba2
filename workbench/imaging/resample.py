"""Resampling a volume onto another voxel grid (trilinear for images, nearest voxel for label maps)."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.ndimage import affine_transform

from workbench.errors import InputError
from workbench.imaging.volume import Volume
from workbench.types import Affine

#: Source positions within this many voxels outside the outermost centres count as on them.
EDGE_TOL = 1e-6


def _check_grid(affine: np.ndarray, shape: Any) -> tuple[Affine, tuple[int, int, int]]:
    a = np.asarray(affine, dtype=np.float64)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)) or abs(np.linalg.det(a[:3, :3])) < 1e-12:
        raise InputError("target affine must be a finite, non-singular 4x4 matrix", "affine")
    try:
        shp = tuple(int(s) for s in shape)
    except (TypeError, ValueError):
        raise InputError(f"target shape must be 3 positive integers, got {shape!r}", "shape") from None
    if len(shp) != 3 or min(shp) < 1:
        raise InputError(f"target shape must be 3 positive integers, got {shape!r}", "shape")
    return a, shp  # type: ignore[return-value]


def _k_interval(m: np.ndarray, shape: tuple[int, int, int], lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each target column (i, j): the k range whose source index ``m @ (i, j, k)`` lies in [lo, hi].

    Returns ``(kmin, kmax)``, each (I, J) float (kmin > kmax when the column misses the source).
    """
    ii, jj = np.meshgrid(np.arange(shape[0], dtype=np.float64), np.arange(shape[1], dtype=np.float64), indexing="ij")
    kmin = np.full(ii.shape, -np.inf)
    kmax = np.full(ii.shape, np.inf)
    for ax in range(3):
        base = m[ax, 0] * ii + m[ax, 1] * jj + m[ax, 3]
        d = m[ax, 2]
        if abs(d) < 1e-14:
            miss = (base < lo[ax]) | (base > hi[ax])
            kmin[miss] = np.inf
            kmax[miss] = -np.inf
            continue
        t1 = (lo[ax] - base) / d
        t2 = (hi[ax] - base) / d
        kmin = np.maximum(kmin, np.minimum(t1, t2))
        kmax = np.minimum(kmax, np.maximum(t1, t2))
    return kmin, kmax


def resample(
    volume: Volume, affine: np.ndarray, shape: tuple[int, int, int], order: int = 1, fill: float = 0.0
) -> Volume:
    """``volume`` sampled at the voxel centres of the grid ``(affine (4, 4), shape (3,))``.

    ``order=1``: trilinear (float32 output for float32 input, else float64); ``order=0``: nearest voxel,
    keeping the dtype (use it for label maps). Target voxels beyond the source's outermost voxel centres
    (trilinear) or outside its voxels (nearest) get ``fill``.
    """
    if order not in (0, 1):
        raise InputError(f"order must be 0 (nearest) or 1 (trilinear), got {order}", "order")
    a, shp = _check_grid(affine, shape)
    # target index -> source fractional index, one matrix
    m = volume.inverse_affine @ a
    src_shape = np.asarray(volume.shape, dtype=np.float64)
    dtype = volume.data.dtype if order == 0 else (np.float32 if volume.data.dtype == np.float32 else np.float64)
    out = np.empty(shp, dtype=dtype)
    # interpolation in C (edge voxels repeated); then everything outside the source gets ``fill``
    affine_transform(volume.data, m[:3, :3], offset=m[:3, 3], output_shape=shp, order=order, mode="nearest", output=out)
    if order == 0:  # nearest voxel: inside the voxels themselves
        lo, hi = np.full(3, -0.5), src_shape - 0.5
    else:  # trilinear: inside the outermost centres, round-off at them tolerated
        lo, hi = np.full(3, -EDGE_TOL), src_shape - 1 + EDGE_TOL
    kmin, kmax = _k_interval(m, shp, lo, hi)
    k = np.arange(shp[2], dtype=np.float64)
    outside = (k < kmin[:, :, None]) | (k > kmax[:, :, None])
    out[outside] = fill
    return Volume(out, a.copy(), dict(volume.metadata))


def resample_like(volume: Volume, other: Volume, order: int = 1, fill: float = 0.0) -> Volume:
    """``volume`` resampled onto ``other``'s grid (same affine and shape)."""
    return resample(volume, other.affine, other.shape, order=order, fill=fill)


def isotropic_grid(volume: Volume, spacing: float) -> tuple[Affine, tuple[int, int, int]]:
    """A grid with the volume's axis directions and ``spacing`` mm voxels covering its voxel centres.

    The first voxel centre coincides with the volume's; returns ``(affine (4, 4), shape (3,))``.
    """
    if not np.isfinite(spacing) or spacing <= 0:
        raise InputError(f"spacing must be positive, got {spacing}", "spacing")
    sp = volume.spacing
    extent = (np.asarray(volume.shape) - 1) * sp
    shape = tuple(int(np.floor(e / spacing + 1e-6)) + 1 for e in extent)
    a = volume.affine.copy()
    a[:3, :3] = a[:3, :3] / sp * spacing
    return a, shape  # type: ignore[return-value]


def resample_isotropic(volume: Volume, spacing: float, order: int = 1, fill: float = 0.0) -> Volume:
    """``volume`` on an isotropic grid of ``spacing`` mm (see :func:`isotropic_grid`)."""
    a, shape = isotropic_grid(volume, spacing)
    return resample(volume, a, shape, order=order, fill=fill)
