"""The :class:`Volume`: a 3D voxel array with its voxel-to-world affine and metadata.

Conventions (see ``workbench/CONVENTIONS.md``): ``data[i, j, k]`` is the voxel with index (i, j, k);
``affine @ (i, j, k, 1)`` is its centre in the world frame, RAS+ millimetres. Metadata never holds
identifying information (names, IDs, dates): readers drop it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from workbench.errors import InputError
from workbench.types import Affine, FloatArray, Points


@dataclass(frozen=True, eq=False)
class Volume:
    """A 3D image.

    Attributes
    ----------
    data:
        (I, J, K) array (any real dtype; label maps are integer).
    affine:
        (4, 4) float, voxel index -> world RAS+ mm.
    metadata:
        Plain JSON-serialisable description (modality, source format, series description, ...).
    """

    data: np.ndarray
    affine: Affine
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        data = np.asarray(self.data)
        affine = np.asarray(self.affine, dtype=np.float64)
        if data.ndim != 3:
            raise InputError(f"a volume needs 3D data, got {data.ndim}D with shape {data.shape}", "data")
        if min(data.shape) < 1:
            raise InputError(f"empty volume of shape {data.shape}", "data")
        if affine.shape != (4, 4):
            raise InputError(f"affine must be 4x4, got shape {affine.shape}", "affine")
        if not np.all(np.isfinite(affine)) or abs(np.linalg.det(affine[:3, :3])) < 1e-12:
            raise InputError("affine is singular or not finite", "affine")
        if not np.allclose(affine[3], [0, 0, 0, 1]):
            raise InputError("affine's last row must be (0, 0, 0, 1)", "affine")
        if np.issubdtype(data.dtype, np.floating) and not np.all(np.isfinite(data)):
            raise InputError("volume contains NaN or infinite values", "data")
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "affine", affine)

    # --- geometry -------------------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(s) for s in self.data.shape)  # type: ignore[return-value]

    @property
    def spacing(self) -> FloatArray:
        """(3,) float, voxel size in mm along i, j, k."""
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    @property
    def inverse_affine(self) -> Affine:
        return np.asarray(np.linalg.inv(self.affine), dtype=np.float64)

    def voxel_to_world(self, ijk: np.ndarray) -> Points:
        """(n, 3) voxel coordinates (fractional allowed) -> (n, 3) world mm."""
        ijk = np.asarray(ijk, dtype=np.float64)
        return ijk @ self.affine[:3, :3].T + self.affine[:3, 3]

    def world_to_voxel(self, xyz: np.ndarray) -> FloatArray:
        """(n, 3) world mm -> (n, 3) fractional voxel coordinates."""
        xyz = np.asarray(xyz, dtype=np.float64)
        inv = self.inverse_affine
        return xyz @ inv[:3, :3].T + inv[:3, 3]

    def contains(self, xyz: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(n,) bool: world points inside the voxel grid's extent (voxel centres +- 0.5 - margin voxels)."""
        ijk = self.world_to_voxel(np.atleast_2d(xyz))
        lo = -0.5 + margin
        hi = np.asarray(self.shape) - 0.5 - margin
        return np.all((ijk >= lo) & (ijk <= hi), axis=1)

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        """World-space axis-aligned bounds (min (3,), max (3,)) of the voxel centres."""
        corners = np.array(np.meshgrid(*[[0, s - 1] for s in self.shape], indexing="ij")).reshape(3, -1).T
        w = self.voxel_to_world(corners)
        return w.min(axis=0), w.max(axis=0)

    # --- sampling -------------------------------------------------------------------------------------
    def sample(self, xyz: np.ndarray, fill: float = 0.0) -> FloatArray:
        """Trilinear interpolation at world points.

        Parameters
        ----------
        xyz: (..., 3) world mm.
        fill: value returned outside the grid (beyond the outermost voxel centres).

        Returns
        -------
        (...,) float64.
        """
        xyz = np.asarray(xyz, dtype=np.float64)
        lead = xyz.shape[:-1]
        ijk = self.world_to_voxel(xyz.reshape(-1, 3))
        return sample_voxels(self.data, ijk, fill).reshape(lead)

    def with_data(self, data: np.ndarray, **metadata: Any) -> Volume:
        """A copy with other voxel data on the same grid (same shape required)."""
        data = np.asarray(data)
        if data.shape != self.data.shape:
            raise InputError(f"shape {data.shape} does not match the grid {self.data.shape}", "data")
        return Volume(data, self.affine.copy(), {**self.metadata, **metadata})


def sample_voxels(data: np.ndarray, ijk: np.ndarray, fill: float = 0.0) -> FloatArray:
    """Trilinear interpolation of ``data`` (I, J, K) at fractional voxel coordinates ``ijk`` (n, 3).

    Points outside ``[0, I-1] x [0, J-1] x [0, K-1]`` get ``fill``. Returns (n,) float64.
    """
    shape = np.asarray(data.shape)
    ijk = np.asarray(ijk, dtype=np.float64)
    inside = np.all((ijk >= 0) & (ijk <= shape - 1), axis=1)
    out = np.full(ijk.shape[0], fill, dtype=np.float64)
    if not inside.any():
        return out
    p = ijk[inside]
    base = np.minimum(np.floor(p).astype(np.intp), np.maximum(shape - 2, 0))
    t = p - base
    i0, j0, k0 = base.T
    i1 = np.minimum(i0 + 1, shape[0] - 1)
    j1 = np.minimum(j0 + 1, shape[1] - 1)
    k1 = np.minimum(k0 + 1, shape[2] - 1)
    tx, ty, tz = t.T
    d = data
    c00 = d[i0, j0, k0] * (1 - tx) + d[i1, j0, k0] * tx
    c10 = d[i0, j1, k0] * (1 - tx) + d[i1, j1, k0] * tx
    c01 = d[i0, j0, k1] * (1 - tx) + d[i1, j0, k1] * tx
    c11 = d[i0, j1, k1] * (1 - tx) + d[i1, j1, k1] * tx
    c0 = c00 * (1 - ty) + c10 * ty
    c1 = c01 * (1 - ty) + c11 * ty
    out[inside] = c0 * (1 - tz) + c1 * tz
    return out


def dice(a: np.ndarray | Volume, b: np.ndarray | Volume, label: int | None = None) -> float:
    """Dice coefficient 2 |A n B| / (|A| + |B|) in [0, 1] of two label maps of the same shape.

    a, b: (I, J, K) label arrays, or volumes (their data are compared, the grids are not checked).
    label: compare the voxels equal to ``label``; None = all non-zero voxels. Two empty sets give 1.
    """
    aa = np.asarray(a.data if isinstance(a, Volume) else a)
    bb = np.asarray(b.data if isinstance(b, Volume) else b)
    if aa.shape != bb.shape:
        raise InputError(f"label maps differ in shape: {aa.shape} vs {bb.shape}", "labels")
    ma = aa != 0 if label is None else aa == label
    mb = bb != 0 if label is None else bb == label
    total = int(np.count_nonzero(ma)) + int(np.count_nonzero(mb))
    if total == 0:
        return 1.0
    return 2.0 * int(np.count_nonzero(ma & mb)) / total
