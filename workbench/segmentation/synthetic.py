"""Small deterministic synthetic subjects for tests, benchmarks and example sessions.

A subject is an ellipsoidal "tongue" (intensity 1) on a darker background, with a neighbouring blob of
similar intensity (0.85) touching it across a thin dark gap, blurred edges and Gaussian noise; its
ground truth is the ellipsoid (label map and surface).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.imaging.volume import Volume
from workbench.segmentation.remesh import sphere_mesh
from workbench.types import FloatArray, IntArray


@dataclass(frozen=True)
class BlobSubject:
    image: Volume
    labels: Volume
    vertices: FloatArray  #: (n, 3) mm, ground-truth surface
    faces: IntArray


def _rotation(angles: tuple[float, float, float]) -> FloatArray:
    ax, ay, az = angles
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def blob_subject(
    shape: tuple[int, int, int] = (48, 48, 40),
    spacing: float = 1.0,
    semi_axes: tuple[float, float, float] = (12.0, 9.0, 8.0),
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0),
    angles: tuple[float, float, float] = (0.0, 0.0, 0.0),
    noise: float = 0.03,
    seed: int = 0,
    surface_vertices: int = 642,
    neighbour: bool = True,
) -> BlobSubject:
    """A synthetic subject on a grid centred on the world origin (mm, RAS+ axes aligned with i, j, k)."""
    shape = tuple(int(s) for s in shape)  # type: ignore[assignment]
    affine = np.diag([spacing, spacing, spacing, 1.0])
    affine[:3, 3] = -0.5 * spacing * (np.asarray(shape) - 1)
    rot = _rotation(angles)
    axes = np.asarray(semi_axes, dtype=np.float64)
    c = np.asarray(centre, dtype=np.float64)
    ii, jj, kk = np.meshgrid(*[np.arange(s) for s in shape], indexing="ij")
    xyz = np.stack([ii, jj, kk], axis=-1) * spacing + affine[:3, 3]
    local = (xyz - c) @ rot / axes  # rotated into the ellipsoid's frame, scaled to the unit sphere
    rho = np.linalg.norm(local, axis=-1)
    mean_axis = float(np.mean(axes))
    sdf = (rho - 1.0) * mean_axis  # approximate signed distance, mm
    width = 0.6
    img = 0.15 + 0.85 / (1.0 + np.exp(np.clip(sdf / width, -50, 50)))
    if neighbour:
        # a blob of similar intensity below the tongue, separated by a ~2 mm dark gap
        nc = c + rot @ np.array([0.0, 0.0, -(axes[2] + 0.6 * axes[2] + 2.0)])
        nloc = (xyz - nc) @ rot / (axes * np.array([0.9, 0.9, 0.6]))
        nsdf = (np.linalg.norm(nloc, axis=-1) - 1.0) * mean_axis * 0.8
        img = np.maximum(img, 0.15 + 0.7 / (1.0 + np.exp(np.clip(nsdf / width, -50, 50))))
    rng = np.random.default_rng(seed)
    img = img + noise * rng.standard_normal(img.shape)
    image = Volume(img.astype(np.float32), affine, {"modality": "synthetic"})
    labels = Volume((rho <= 1.0).astype(np.uint8), affine.copy(), {"labels": {"1": "tongue"}})
    sv, sf = sphere_mesh(surface_vertices)
    verts = (sv * axes) @ rot.T + c
    return BlobSubject(image, labels, verts, sf)


def blob_pair(seed: int = 0, size: str = "small") -> tuple[BlobSubject, BlobSubject]:
    """A (source, target) pair: the target ellipsoid is shifted, rotated and rescaled relative to the source.

    size: "small" (48 x 48 x 40 at 1 mm, for tests) or "bench" (256 x 256 x 200 at 0.94 mm).
    """
    rng = np.random.default_rng(1000 + seed)
    if size == "bench":
        shape, spacing, axes = (256, 256, 200), 0.94, np.array([30.0, 22.0, 20.0])
    else:
        shape, spacing, axes = (48, 48, 40), 1.0, np.array([12.0, 9.0, 8.0])
    src = blob_subject(shape, spacing, tuple(axes), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), seed=seed,
                       surface_vertices=2502 if size == "bench" else 642)
    scale = 1.0 + rng.uniform(-0.08, 0.08, 3)
    shift = rng.uniform(-1.5, 1.5, 3) * (axes / axes.min())
    ang = tuple(rng.uniform(-0.08, 0.08, 3))
    tgt = blob_subject(shape, spacing, tuple(axes * scale), tuple(shift), ang,  # type: ignore[arg-type]
                       seed=seed + 1, surface_vertices=2502 if size == "bench" else 642)
    return src, tgt


def blob_pair_member(seed: int = 0, size: str = "small", which: str = "source") -> BlobSubject:
    """One member ("source" or "target") of :func:`blob_pair` (a session input generator)."""
    src, tgt = blob_pair(seed, size)
    return src if which == "source" else tgt


def blob_inputs(seed: int = 0, size: str = "small") -> dict[str, dict[str, object]]:
    """Session input descriptions of a :func:`blob_pair` (roles source_image, source_surface, target)."""
    def gen(which: str, attribute: str | None) -> dict[str, object]:
        return {"generator": {"name": "blob_pair", "kwargs": {"seed": seed, "size": size, "which": which},
                              "attribute": attribute}}

    return {"source_image": gen("source", "image"), "source_surface": gen("source", None),
            "target": gen("target", "image")}
