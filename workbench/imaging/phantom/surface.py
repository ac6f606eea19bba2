"""Ground-truth tongue surface from its implicit function (its voxelisation: :func:`workbench.geometry.rasterize_surface`)."""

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


def is_closed_outward(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True when the surface is watertight, consistently wound and encloses a positive volume."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    return bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)
