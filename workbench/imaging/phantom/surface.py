"""Ground-truth tongue surface from its implicit function, and a parity rasteriser for closed surfaces."""

from __future__ import annotations

import logging

import numpy as np
import trimesh
from skimage import measure

from workbench.errors import InputError

log = logging.getLogger(__name__)


def surface_from_sdf(d: np.ndarray, origin: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangle surface of the zero level set of ``d`` (I, J, K) float, negative inside.

    ``origin`` (3,) is the world position (mm) of sample (0, 0, 0) on an axis-aligned grid of ``spacing`` mm.
    The samples are padded with an outside layer so the surface is closed. Returns (vertices (n, 3)
    float64 world mm, faces (m, 3) int64), watertight, counter-clockwise seen from outside.
    """
    inside = np.pad(-np.asarray(d, dtype=np.float64), 1, mode="constant", constant_values=-1.0)
    inside[inside == 0.0] = 1e-9  # no sample exactly on the level set: no degenerate triangles
    if not (inside > 0).any():
        raise InputError("the implicit shape is empty on this grid", "tongue")
    verts, faces, _, _ = measure.marching_cubes(inside, level=0.0, spacing=(spacing,) * 3,
                                                allow_degenerate=False)
    verts = verts - spacing + np.asarray(origin, dtype=np.float64)[None, :]
    mesh = trimesh.Trimesh(verts, faces, process=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
        if not mesh.is_watertight:
            log.warning("tongue surface is not watertight after hole filling (%d faces)", len(mesh.faces))
    if mesh.volume < 0:
        mesh.invert()
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def rasterize(vertices: np.ndarray, faces: np.ndarray, shape: tuple[int, int, int],
              affine: np.ndarray) -> np.ndarray:
    """(I, J, K) uint8: 1 at voxel centres inside the closed surface (vertices (n, 3) world mm, faces (m, 3)).

    Parity test along the voxel k axis: each triangle crossed by the line through a voxel column's centre
    toggles inside/outside above the crossing. Columns are offset by a tiny irrational fraction of a voxel
    so that no line passes exactly through an edge or vertex.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    inv = np.linalg.inv(np.asarray(affine, dtype=np.float64))
    p = v @ inv[:3, :3].T + inv[:3, 3]  # voxel index coordinates
    tri = p[f]  # (m, 3, 3)
    eps_i, eps_j = 1.0e-4 * np.sqrt(2.0), 1.0e-4 * np.sqrt(3.0)
    lo = np.ceil(tri[:, :, :2].min(axis=1) - (eps_i, eps_j)).astype(np.int64)
    hi = np.floor(tri[:, :, :2].max(axis=1) - (eps_i, eps_j)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.asarray(shape[:2]) - 1)
    ni = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    nj = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    count = ni * nj
    tid = np.repeat(np.arange(len(f)), count)
    if tid.size == 0:
        return np.zeros(shape, dtype=np.uint8)
    start = np.cumsum(count) - count
    local = np.arange(tid.size) - np.repeat(start, count)
    ci = lo[tid, 0] + local // nj[tid]
    cj = lo[tid, 1] + local % nj[tid]
    qi = ci + eps_i
    qj = cj + eps_j
    a, b, c = tri[tid, 0], tri[tid, 1], tri[tid, 2]
    # barycentric coordinates of (qi, qj) in the projected triangle
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(det) > 1e-14
    det = np.where(ok, det, 1.0)
    l1 = ((qi - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (qj - a[:, 1])) / det
    l2 = ((b[:, 0] - a[:, 0]) * (qj - a[:, 1]) - (qi - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
    l0 = 1.0 - l1 - l2
    hit = ok & (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
    zc = l0 * a[:, 2] + l1 * b[:, 2] + l2 * c[:, 2]
    ci, cj, zc = ci[hit], cj[hit], zc[hit]
    k_first = np.clip(np.ceil(zc), 0, shape[2]).astype(np.int64)  # voxels k >= k_first lie above the crossing
    toggles = np.zeros((shape[0], shape[1], shape[2] + 1), dtype=np.int32)
    np.add.at(toggles, (ci, cj, k_first), 1)
    parity = np.cumsum(toggles[:, :, :-1], axis=2) % 2
    return parity.astype(np.uint8)


def is_closed_outward(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True when the surface is watertight, consistently wound and encloses a positive volume."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    return bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)
