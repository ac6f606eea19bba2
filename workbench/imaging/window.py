"""Display window/level: a robust default from voxel percentiles and its application to images."""

from __future__ import annotations

import numpy as np

from workbench.errors import InputError
from workbench.imaging.volume import Volume
from workbench.types import FloatArray

#: Above this many voxels the percentiles are estimated from a regular subsample.
MAX_SAMPLES = 2_000_000


def default_window(volume: Volume | np.ndarray, lower: float = 1.0, upper: float = 99.0) -> tuple[float, float]:
    """``(level, width)`` spanning the ``lower``..``upper`` percentiles of the nonzero voxels.

    Zeros are left out because most scans hold a large empty background. A constant or empty image
    gives a width of 1 around its value. Large volumes are subsampled with a regular stride.
    """
    if not 0.0 <= lower < upper <= 100.0:
        raise InputError(f"percentiles must satisfy 0 <= lower < upper <= 100, got {lower}, {upper}", "percentiles")
    data = np.asarray(volume.data if isinstance(volume, Volume) else volume)
    flat = data.reshape(-1)
    if flat.size > MAX_SAMPLES:
        flat = flat[:: int(np.ceil(flat.size / MAX_SAMPLES))]
    flat = flat[np.isfinite(flat)] if flat.dtype.kind == "f" else flat
    values = flat[flat != 0]
    if values.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(values.astype(np.float64), [lower, upper])
    if hi - lo <= 0:
        return float(lo), 1.0
    return float((lo + hi) / 2), float(hi - lo)


def apply_window(image: np.ndarray, level: float, width: float) -> FloatArray:
    """Maps intensities to [0, 1]: ``level - width/2`` -> 0 and ``level + width/2`` -> 1, clipped.

    Returns an array of ``image``'s shape, float64.
    """
    if not np.isfinite(level) or not np.isfinite(width) or width <= 0:
        raise InputError(f"window width must be positive and finite, got level {level}, width {width}", "window")
    x = (np.asarray(image, dtype=np.float64) - (level - width / 2)) / width
    return np.clip(x, 0.0, 1.0)
