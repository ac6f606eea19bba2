"""Segmentation metrics: Dice on label maps, modified Hausdorff distance (Dubuisson & Jain 1994),
95th-percentile Hausdorff, mean surface distance, and rasterisation of closed surfaces on a voxel grid.

Distances are in mm. ``mhd(va, vb)`` on vertex sets is the definition of the thesis; passing the
surfaces' faces measures vertex-to-surface distances instead (closest point on the other triangle
surface), which removes the bias of sparse vertex sets.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from workbench.errors import InputError
from workbench.geometry import rasterize_surface
from workbench.imaging.volume import Volume
from workbench.imaging.volume import dice as dice  # the one Dice, re-exported for the metrics' users
from workbench.segmentation.geometry import SurfaceLocator
from workbench.types import FloatArray, IntArray


def _directed(va: FloatArray, vb: FloatArray, faces_b: IntArray | None) -> FloatArray:
    va = np.asarray(va, dtype=np.float64)
    vb = np.asarray(vb, dtype=np.float64)
    if va.ndim != 2 or va.shape[1] != 3 or vb.ndim != 2 or vb.shape[1] != 3 or not len(va) or not len(vb):
        raise InputError("point sets must be non-empty (n, 3) arrays", "vertices")
    if faces_b is None:
        d, _ = cKDTree(vb).query(va)
        return np.asarray(d)
    _, d, _ = SurfaceLocator(vb, np.asarray(faces_b, dtype=np.int64)).closest(va)
    return d


def surface_distances(va: FloatArray, vb: FloatArray, faces_a: IntArray | None = None,
                      faces_b: IntArray | None = None) -> tuple[FloatArray, FloatArray]:
    """Distances (mm) from every point of A to B and from every point of B to A."""
    return _directed(va, vb, faces_b), _directed(vb, va, faces_a)


def mhd(va: FloatArray, vb: FloatArray, faces_a: IntArray | None = None, faces_b: IntArray | None = None) -> float:
    """Modified Hausdorff distance max(d(A, B), d(B, A)), d(A, B) = mean over a in A of min_b |a - b| (mm)."""
    ab, ba = surface_distances(va, vb, faces_a, faces_b)
    return float(max(ab.mean(), ba.mean()))


def hd95(va: FloatArray, vb: FloatArray, faces_a: IntArray | None = None, faces_b: IntArray | None = None) -> float:
    """95th-percentile symmetric Hausdorff distance (mm): the larger of the two directed 95th percentiles."""
    ab, ba = surface_distances(va, vb, faces_a, faces_b)
    return float(max(np.percentile(ab, 95), np.percentile(ba, 95)))


def mean_surface_distance(va: FloatArray, vb: FloatArray, faces_a: IntArray | None = None,
                          faces_b: IntArray | None = None) -> float:
    """Symmetric mean surface distance (mm): mean of all distances A->B and B->A."""
    ab, ba = surface_distances(va, vb, faces_a, faces_b)
    return float(np.concatenate([ab, ba]).mean())


def rasterize(vertices: FloatArray, faces: IntArray, like: Volume) -> Volume:
    """Label map (uint8, 1 inside) of a closed surface (vertices (n, 3) world mm, faces (m, 3)) on the grid
    of ``like``: a voxel is inside when its centre is (:func:`workbench.geometry.rasterize_surface`)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise InputError("rasterize needs (n, 3) vertices and (m, 3) faces", "surface")
    data = rasterize_surface(v, f, like.affine, like.shape).astype(np.uint8)
    return Volume(data, like.affine.copy(), {"labels": {"1": "tongue"}})
