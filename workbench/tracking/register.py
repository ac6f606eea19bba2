"""Frame-to-frame image registration of cine stacks (SimpleITK symmetric-forces demons).

:func:`demons_field` registers the previous frame's stack onto the current one: on the current stack's
grid it gives T (I, J, K, 3) mm (RAS+) with the current frame's point q seen at q + T(q) in the previous
frame. :func:`warp_image` resamples the previous stack into the current frame with it, and
:func:`forward_points` moves points of the previous frame into the current one by solving
q + T(q) = p (fixed-point iteration q <- p - T(q)).
"""

from __future__ import annotations

import numpy as np

from workbench.errors import InputError
from workbench.imaging.volume import Volume, sample_voxels
from workbench.types import FloatArray

#: demons iterations and the Gaussian smoothing of the displacement field (mm)
DEMONS_ITERATIONS = 50
DEMONS_SIGMA_MM = 1.5


def _check_pair(previous: Volume, current: Volume) -> None:
    if previous.shape != current.shape or not np.allclose(previous.affine, current.affine):
        raise InputError("frame-to-frame registration needs the stacks on one grid (same shape and affine)",
                         "stacks")


def demons_field(previous: Volume, current: Volume, iterations: int = DEMONS_ITERATIONS,
                 sigma_mm: float = DEMONS_SIGMA_MM) -> FloatArray:
    """T (I, J, K, 3) mm on ``current``'s grid: q (current frame) corresponds to q + T(q) (previous)."""
    import SimpleITK as sitk

    from workbench.imaging.sitk import LPS, one_thread, to_sitk

    _check_pair(previous, current)
    if iterations < 1 or not sigma_mm > 0:
        raise InputError(f"demons needs iterations >= 1 and sigma > 0 (got {iterations}, {sigma_mm})", "demons")
    d = sitk.FastSymmetricForcesDemonsRegistrationFilter()
    d.SetNumberOfIterations(int(iterations))
    d.SetStandardDeviations(float(sigma_mm))
    d.SetSmoothDisplacementField(True)
    with one_thread():
        field = d.Execute(to_sitk(current), to_sitk(previous))
    arr = np.asarray(sitk.GetArrayFromImage(field), dtype=np.float64).transpose(2, 1, 0, 3)
    return np.asarray(arr @ LPS.T)  # LPS components to RAS+


def _sample(field: FloatArray, grid: Volume, points: FloatArray) -> FloatArray:
    ijk = grid.world_to_voxel(points)
    ijk = np.clip(ijk, 0, np.asarray(grid.shape) - 1)
    return np.stack([sample_voxels(field[..., c], ijk) for c in range(3)], axis=1)


def forward_points(field: FloatArray, grid: Volume, points: FloatArray, iterations: int = 20) -> FloatArray:
    """(n, 3) mm: the current-frame positions q of previous-frame ``points`` p (q + T(q) = p)."""
    p = np.asarray(points, dtype=np.float64)
    q = p.copy()
    for _ in range(iterations):
        q = p - _sample(field, grid, q)
    return q


def warp_image(previous: Volume, field: FloatArray) -> Volume:
    """The previous stack resampled on its grid at q + T(q): the previous frame moved into the current one."""
    pts = previous.voxel_to_world(np.argwhere(np.ones(previous.shape, dtype=bool)))
    moved = pts + field.reshape(-1, 3)
    vals = sample_voxels(np.asarray(previous.data, dtype=np.float64), previous.world_to_voxel(moved),
                         float(np.median(previous.data)))
    return previous.with_data(vals.reshape(previous.shape).astype(np.float32))
