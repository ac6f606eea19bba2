"""Tagged MRI of the cine phantom (:mod:`workbench.imaging.phantom.cine`): SPAMM-like tag planes laid on
the tissue at frame 0, carried by the simulated motion, fading with T1, imaged like the cine stacks.

Tagging: at the start of the series (frame 0, t = 0) the longitudinal magnetisation is modulated along
one direction e_d: m(X) = (1 + cos(2 pi X . e_d / ``TAG_SPACING_MM``)) / 2, X the tissue's frame-0
(material) position. The tissue keeps its tag as it moves; by time t the modulation has relaxed towards
1 with T1 (``TAG_T1_S``): the object at frame n is

    rho(x) * (1 - a + a m(X(x))),  a = exp(-t_n / T1),

rho the cine intensity of the tissue at x (:data:`~workbench.imaging.phantom.cine.INTENSITY`) and X(x)
the frame-0 position of the tissue at x (:func:`material_coordinates`): for the tongue the inverse of the
truth's node motion (the same piecewise-linear map as the truth field,
:func:`~workbench.imaging.phantom.cine.displacement_fields`, inverted by fixed-point iteration
X <- x - u(X)), for the mandible and hyoid their rigid motion inverted, for everything else (soft tissue,
maxilla, air) no motion.

Acquisitions (:data:`TAG_ACQUISITIONS`): one per tag direction, each one multi-slice stack per frame with
the cine protocol (:func:`~workbench.imaging.phantom.cine.acquire_image`: 6 mm slabs, 1.875 mm in-plane,
Rician noise of the cine's sigma): tags normal to y and to z on sagittal stacks (the cine's grid), tags
normal to x on axial stacks (a 6 mm slab along x would average tags normal to x away). The noise comes
from a stream of its own per frame and acquisition (:func:`tag_seed`), so the cine stacks are the same
with or without tags.

What the tags share with the truth: the same FE motion renders them (the estimate of the motion from them
never reads the truth field).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.errors import InputError
from workbench.imaging.phantom.cine import (
    HYOID,
    INTENSITY,
    MANDIBLE,
    THICKNESS_MM,
    TONGUE,
    CineTruth,
    acquire_image,
    delaunay_weights,
    node_grid,
)
from workbench.imaging.volume import Volume

#: tag period (mm), T1 of the tag fading (s)
TAG_SPACING_MM = 7.0
TAG_T1_S = 0.9
#: acquisition name -> (tag direction axis: 0 x, 1 y, 2 z; slice axis of its stacks)
TAG_ACQUISITIONS: dict[str, tuple[int, int]] = {"x": (0, 2), "y": (1, 0), "z": (2, 0)}
#: fixed-point iterations of the inversion x -> X
INVERSION_ITERATIONS = 12


def tag_seed(seed: int, frame: int, acquisition: str) -> np.random.Generator:
    """The noise generator of one tagged stack (a stream of its own, apart from the cine frames')."""
    return np.random.default_rng([int(seed), int(frame), 7, "xyz".index(acquisition)])


def fading(t: float | np.ndarray, t1: float = TAG_T1_S) -> np.ndarray:
    """Tag contrast a(t) = exp(-t / T1) (1 at tagging)."""
    return np.exp(-np.asarray(t, dtype=np.float64) / t1)


@dataclass(frozen=True, eq=False)
class TongueMotion:
    """The truth's tongue motion as a map on a fine grid over the frame-0 tongue.

    affine: (4, 4) of the grid (isotropic ``spacing`` mm); disp: (F, I, J, K, 3) float32 mm, displacement
    of the material point X at each grid point (barycentric in the Delaunay tetrahedra of the frame-0 nodes,
    like the truth field; nearest node outside their hull).
    """

    affine: np.ndarray
    disp: np.ndarray

    @classmethod
    def of(cls, truth: CineTruth, spacing: float, margin: float = 6.0) -> TongueMotion:
        from scipy.spatial import cKDTree

        rest = truth.nodes[0]
        aff, shape, pts = node_grid(rest, spacing, margin)
        found, verts, w = delaunay_weights(rest, pts)
        _, nn = cKDTree(rest).query(pts[~found])
        disp = np.zeros((truth.n_frames, pts.shape[0], 3), dtype=np.float32)
        for f in range(1, truth.n_frames):
            d = truth.nodes[f] - rest
            disp[f, found] = np.einsum("mk,mkc->mc", w, d[verts])
            disp[f, ~found] = d[nn]
        return cls(aff, disp.reshape(truth.n_frames, *shape, 3))

    def __call__(self, frame: int, points: np.ndarray) -> np.ndarray:
        """(n, 3) mm displacement at material points (n, 3) mm (trilinear; edge values outside)."""
        from scipy.ndimage import map_coordinates

        ijk = (np.asarray(points, dtype=np.float64) - self.affine[:3, 3]) / self.affine[0, 0]
        d = self.disp[frame]
        return np.stack([map_coordinates(d[..., c], ijk.T, order=1, mode="nearest") for c in range(3)], axis=1)

    def material(self, frame: int, points: np.ndarray, iterations: int = INVERSION_ITERATIONS) -> np.ndarray:
        """(n, 3) mm: the frame-0 positions X of the tissue at ``points`` x (n, 3) mm of ``frame``
        (X = x - u(X) by fixed-point iteration)."""
        x = np.asarray(points, dtype=np.float64)
        big_x = x.copy()
        for _ in range(iterations):
            big_x = x - self(frame, big_x)
        return big_x


def material_coordinates(truth: CineTruth, frame: int, labels: np.ndarray, affine: np.ndarray,
                         motion: TongueMotion) -> np.ndarray:
    """(I, J, K, 3) float32 mm: the frame-0 position X of the tissue at every voxel of the fine grid
    (``labels`` (I, J, K) of ``frame`` on ``affine``); see the module docstring."""
    shape = labels.shape
    axes = [affine[c, 3] + affine[c, c] * np.arange(shape[c]) for c in range(3)]
    out = np.empty((*shape, 3), dtype=np.float32)
    for c in range(3):
        out[..., c] = axes[c].reshape([-1 if d == c else 1 for d in range(3)])
    if frame == 0:
        return out
    for code, name in ((MANDIBLE, "mandible"), (HYOID, "hyoid")):
        if name in truth.poses:
            m = labels == code
            r, t = truth.poses[name]
            out[m] = ((out[m] - t[frame]) @ r[frame]).astype(np.float32)  # R^T (x - t) row-wise
    m = labels == TONGUE
    out[m] = motion.material(frame, out[m]).astype(np.float32)
    return out


def tagged_object(labels: np.ndarray, material: np.ndarray, t: float, direction: int,
                  spacing: float = TAG_SPACING_MM, t1: float = TAG_T1_S) -> np.ndarray:
    """(I, J, K) float32: the tagged object rho (1 - a + a (1 + cos(2 pi X_d / spacing)) / 2) at time ``t``
    s for tags normal to grid axis ``direction``; ``material`` (I, J, K, 3) mm from
    :func:`material_coordinates`."""
    if direction not in (0, 1, 2) or not spacing > 0:
        raise InputError(f"tag direction must be 0, 1 or 2 and spacing positive (got {direction}, {spacing})", "tags")
    lut = np.zeros(256, dtype=np.float32)
    for code, value in INTENSITY.items():
        lut[code] = value
    a = np.float32(fading(t, t1))
    mod = 0.5 * (1.0 + np.cos(np.float32(2 * np.pi / spacing) * material[..., direction]))
    return (lut[labels] * (1.0 - a + a * mod)).astype(np.float32)


def acquire_tagged(truth: CineTruth, frame: int, labels: np.ndarray, affine: np.ndarray, motion: TongueMotion,
                   seed: int, *, spacing: float = TAG_SPACING_MM, t1: float = TAG_T1_S,
                   thickness: float = THICKNESS_MM) -> dict[str, Volume]:
    """Acquisition name -> the frame's tagged stack (:data:`TAG_ACQUISITIONS`) as a Volume (float32, mm),
    from its fine label map (I, J, K) on ``affine``."""
    mat = material_coordinates(truth, frame, labels, affine, motion)
    t = float(truth.times[frame])
    out = {}
    for name, (direction, axis) in TAG_ACQUISITIONS.items():
        obj = tagged_object(labels, mat, t, direction, spacing, t1)
        meta: dict[str, object] = {
            "modality": "MR", "kind": "tagged stack", "orientation": ("sagittal", "coronal", "axial")[axis],
            "slice_thickness_mm": thickness, "tag_direction": "xyz"[direction], "tag_spacing_mm": spacing,
            "tag_t1_s": t1, "frame": frame, "time_s": t}
        out[name] = acquire_image(obj, affine, tag_seed(seed, frame, name), axis=axis, thickness=thickness,
                                  metadata=meta)
    return out
