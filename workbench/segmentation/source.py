"""The source model: a source image and its expert surface (the prior that is deformed onto a target)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from workbench.errors import InputError
from workbench.imaging.volume import Volume
from workbench.segmentation.remesh import check_closed_surface, remesh
from workbench.segmentation.shape_prior import ShapePrior
from workbench.sessions.checksums import surface_sha256, volume_sha256
from workbench.types import FloatArray, IntArray, StrPath


@dataclass(eq=False)
class SourceModel:
    """Source image + surface (mm, RAS+), the surface remeshed to ``n_vertices`` if given.

    image: the source Volume; vertices (n, 3) float64 mm; faces (m, 3) int64 (watertight, outward).
    ``origin`` records where the inputs came from (paths or generators) for session files.
    ``prior``: an optional statistical shape prior built on this (remeshed) mesh
    (:mod:`~workbench.segmentation.shape_prior`); the engine uses it with ``prior_blend`` > 0.
    Raises :class:`InputError` for a non-watertight surface or one lying outside its image.
    """

    image: Volume
    vertices: FloatArray
    faces: IntArray
    n_vertices: int | None = None
    origin: dict[str, Any] = field(default_factory=dict)
    prior: ShapePrior | None = None

    def __post_init__(self) -> None:
        v, f = check_closed_surface(self.vertices, self.faces, "source surface")
        self.original_sha256 = surface_sha256(v, f)
        if self.n_vertices is not None and self.n_vertices != v.shape[0]:
            v, f = remesh(v, f, self.n_vertices, source="source surface")
        inside = self.image.contains(v)
        if not inside.all():
            raise InputError(
                f"{int((~inside).sum())} of {v.shape[0]} surface vertices lie outside the source image "
                "(check that surface and image share the world frame, mm)", "source surface",
            )
        self.vertices = v
        self.faces = f
        self.image_sha256 = volume_sha256(self.image)
        if self.prior is not None:
            self.check_prior(self.prior)

    def check_prior(self, prior: ShapePrior) -> None:
        """Raises :class:`InputError` unless ``prior`` was built on this (remeshed) source mesh."""
        from workbench.sessions.checksums import array_sha256

        if prior.n_vertices != self.vertices.shape[0]:
            raise InputError(f"the shape prior has {prior.n_vertices} vertices, the source surface "
                             f"{self.vertices.shape[0]}: build the prior on the remeshed source", "prior")
        if prior.source_sha256 and prior.source_sha256 != array_sha256(self.vertices, self.faces):
            raise InputError("the shape prior was built on another source mesh (checksum differs)", "prior")

    @classmethod
    def from_files(cls, image: StrPath, surface: StrPath, n_vertices: int | None = 2502) -> SourceModel:
        """Reads the source image (any readable volume format) and surface (STL/PLY/OBJ), remeshes the surface."""
        from workbench.imaging.io import read_surface, read_volume

        vol = read_volume(image)
        v, f = read_surface(surface)
        origin = {"source_image": {"path": str(Path(image).resolve())},
                  "source_surface": {"path": str(Path(surface).resolve())}}
        src = cls(vol, np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64), n_vertices, origin)
        return src
