"""Appearance model: the mean image profile of each source vertex over several training subjects.

The thesis' external force compares the target's profile at a vertex with the *source's* profile at the same
vertex. One subject's profile carries that subject's neighbours: where the source's gland, floor of the
mouth or palate lies at another distance from the tongue than in the target, the match pulls the boundary
toward the wrong edge. Averaging the profiles of several expert-segmented subjects at corresponding
vertices (the correspondences of the shape prior, :mod:`~workbench.segmentation.shape_prior`) keeps what
they share, the tongue's own boundary, and washes out what varies between them.

Each subject's profile is made zero-mean and unit-norm first (the normalised cross-correlation the engine
uses is blind to offset and scale, and contrast differs between scanners), then the profiles are averaged
over the subjects whose samples all lie inside their image. Profiles are (n, L) arrays, offsets in mm along
the outward vertex normal as in :mod:`~workbench.segmentation.profiles`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from workbench.errors import InputError
from workbench.imaging.volume import Volume
from workbench.segmentation import profiles as pr
from workbench.types import FloatArray, IntArray


@dataclass(eq=False)
class AppearanceModel:
    """Mean unit profiles (n, L) float64, per-vertex validity (n,) bool, and the settings they were sampled
    with: feature kind, blur sigma (mm), profile length L (samples), sample spacing (mm), and how many
    subjects were averaged."""

    profiles: FloatArray
    valid: np.ndarray
    feature: str
    blur_sigma_mm: float
    length: int
    spacing_mm: float
    subjects: int

    def __post_init__(self) -> None:
        self.profiles = np.asarray(self.profiles, dtype=np.float64)
        self.valid = np.asarray(self.valid, dtype=bool).ravel()
        self.length = int(self.length)
        self.blur_sigma_mm = float(self.blur_sigma_mm)
        self.spacing_mm = float(self.spacing_mm)
        self.subjects = int(self.subjects)
        if self.profiles.ndim != 2 or self.profiles.shape[1] != self.length:
            raise InputError(f"appearance profiles must be (n, {self.length}), got {self.profiles.shape}",
                             "appearance")
        if self.valid.shape[0] != self.profiles.shape[0]:
            raise InputError("appearance model: one validity flag per vertex is needed", "appearance")
        if not np.isfinite(self.profiles).all():
            raise InputError("appearance model holds non-finite numbers", "appearance")

    def settings(self) -> tuple[str, float, int, float]:
        """(feature, blur_sigma_mm, length, spacing_mm)."""
        return (self.feature, self.blur_sigma_mm, self.length, self.spacing_mm)

    def mismatch(self, feature: str, blur_sigma_mm: float, length: int, spacing_mm: float) -> str:
        """Empty if the model was sampled with these settings, else a sentence naming the difference."""
        diff = []
        if feature != self.feature:
            diff.append(f"feature {feature!r} (model: {self.feature!r})")
        if abs(float(blur_sigma_mm) - self.blur_sigma_mm) > 1e-9:
            diff.append(f"blur_sigma_mm {float(blur_sigma_mm)!r} (model: {self.blur_sigma_mm!r})")
        if int(length) != self.length:
            diff.append(f"profile_length {int(length)} (model: {self.length})")
        if abs(float(spacing_mm) - self.spacing_mm) > 1e-9:
            diff.append(f"profile spacing {float(spacing_mm):g} mm (model: {self.spacing_mm:g} mm)")
        return "; ".join(diff)


def profile_settings(params: Any, target_spacing_mm: float) -> dict[str, Any]:
    """The settings (feature, blur_sigma_mm, length, spacing_mm) an appearance model must be sampled with
    to serve an engine with ``params`` (EngineParams) on a target whose smallest voxel size is
    ``target_spacing_mm`` (mm; the profile spacing unless ``params.profile_spacing_mm`` is set)."""
    return {"feature": params.feature, "blur_sigma_mm": float(params.blur_sigma_mm),
            "length": int(params.profile_length),
            "spacing_mm": float(params.profile_spacing_mm or target_spacing_mm)}


def unit_profiles(profiles: FloatArray) -> FloatArray:
    """(n, L) rows made zero-mean and unit-norm (flat rows stay zero)."""
    p = np.asarray(profiles, dtype=np.float64)
    p = p - p.mean(axis=1, keepdims=True)
    norm = np.sqrt(np.einsum("ij,ij->i", p, p))
    return p / np.where(norm > 1e-12, norm, 1.0)[:, None]


def build_appearance(faces: IntArray, samples: Sequence[tuple[Volume, FloatArray]], feature: str,
                     blur_sigma_mm: float, length: int, spacing_mm: float) -> AppearanceModel:
    """Mean unit profile per vertex over ``samples`` [(image, vertices (n, 3) mm in correspondence), ...].

    faces: (m, 3) of the shared mesh (outward normals). A subject counts at a vertex only if its whole profile
    lies inside its image; a vertex no subject sees is marked invalid (the engine then gives it no force).
    """
    if not samples:
        raise InputError("an appearance model needs at least one image with its surface", "appearance")
    f = np.asarray(faces, dtype=np.int64)
    n = np.asarray(samples[0][1]).shape[0]
    incidence = pr.vertex_face_matrix(n, f)
    off = pr.profile_offsets(int(length), float(spacing_mm))
    total = np.zeros((n, int(length)))
    count = np.zeros(n)
    for i, (image, verts) in enumerate(samples):
        x = np.asarray(verts, dtype=np.float64)
        if x.shape != (n, 3):
            raise InputError(f"appearance sample {i}: vertices must be ({n}, 3), got {x.shape}", "appearance")
        feat = pr.feature_volume(image, feature, blur_sigma_mm)
        nrm = pr.vertex_normals(x, f, incidence)
        prof, ok = pr.sample_profiles(feat, x, nrm, off)
        good = ok.all(axis=1)
        total[good] += unit_profiles(prof[good])
        count[good] += 1.0
    valid = count > 0
    mean = np.where(valid[:, None], total / np.maximum(count, 1.0)[:, None], 0.0)
    return AppearanceModel(mean, valid, feature, blur_sigma_mm, length, spacing_mm, len(samples))
