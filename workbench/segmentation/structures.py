"""Segmenting the mandible, the hyoid and the airway with the tongue's engine and gestures.

Each structure starts from its own template, the generic model's (:func:`workbench.anatomy.generic.
default_model`): its mandible and hyoid surfaces, and the pharyngeal part of its airway
(:func:`workbench.acoustics.airway.airway_for_model`, the vertical tube from the glottis up to the bend
into the mouth, capped at both ends). The generic model is in metres with its origin at the genial
tubercle; :data:`PLACEMENT` maps each template (mm) into the phantom's anatomical frame, where an
ordinary cohort's subjects lie within a few mm and degrees (similarity transforms fitted once on
development subjects, seed 0; see :func:`fit_placement`).

The engine matches image profiles with the source's: a template has no expert-segmented image, so its
source image is drawn from the template itself (:func:`template_image`): the structure's nominal T2
intensities (:data:`APPEARANCE`: a dark cortex over bright marrow for the bones, air for the airway) in
muscle, blurred by 1 mm. Then the validated preset without a prior (the template stands in for one),
with the per-structure overrides of :data:`STRUCTURE_ENGINE`, segments as for the tongue: initialisation
(similarity), deformation, then the expert's gestures (point / drag / outside / inside).

:func:`airway_baseline` is the plain threshold-plus-connectivity row: the air threshold and inside-body
air of :mod:`workbench.imaging.airway`, the 26-connected component holding a seed, inside a box around
the placed template.

Lengths in mm, world frame RAS+; label maps uint8 on the target's grid, 1 = the structure.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from scipy import ndimage as ndi

from workbench.errors import InputError
from workbench.imaging.volume import Volume
from workbench.types import FloatArray, IntArray

#: the structures ``workbench segment --structure`` and the protocol know
STRUCTURE_NAMES = ("tongue", "mandible", "hyoid", "airway")
#: the structures segmented from a generic template (the tongue uses a source subject instead)
TEMPLATE_STRUCTURES = ("mandible", "hyoid", "airway")

#: generic-model mm -> phantom anatomical mm, per structure: rotation (3, 3) row-major times a uniform
#: scale, then translation (mm). Fitted by :func:`fit_placement` on the development cohort (seed 0,
#: subject M01, spacing 0.94 mm): similarity ICP of the template onto the subject's label surface.
PLACEMENT: dict[str, tuple[tuple[float, ...], tuple[float, float, float]]] = {
    # scale 0.920, pitched 3.6 degrees
    "mandible": ((0.9196, 0.0, 0.0, 0.0, 0.9178, -0.0576, 0.0, 0.0576, 0.9178), (0.0, 18.63, -41.99)),
    # scale 1.141, pitched 12.5 degrees
    "hyoid": ((1.1411, 0.0, 0.0, 0.0, 1.1142, -0.246, 0.0, 0.246, 1.1142), (0.0, 23.34, -24.6)),
    # scale 1.137
    "airway": ((1.1374, 0.0, 0.0, 0.0, 1.1374, 0.0065, 0.0, -0.0065, 1.1374), (0.0, 18.39, -29.06)),
}
#: the symmetric part of the fits is kept (x-terms and x-translations of under 0.01 and 0.4 mm dropped)

#: nominal T2 appearance of each template's source image: (outside, shell, core) intensities (fat = 1,
#: the phantom's base table) and the shell's thickness (mm); the airway is air all through
APPEARANCE: dict[str, tuple[float, float, float, float]] = {
    "mandible": (0.30, 0.05, 0.72, 2.2),
    "hyoid": (0.30, 0.05, 0.72, 1.4),
    "airway": (0.33, 0.0, 0.0, 0.0),
}

#: engine overrides on top of the validated preset (without a prior), per structure. Chosen on the
#: development cohort (seed 0, subjects M02 and F01, automatic registration) only; see
#: docs/results/segmentation-structures.md. The bones take the thesis' NCC profile match (min similarity
#: 0.5): the region measure samples the interior 6-14 mm deep, beyond a 6-13 mm thick bone, and pushed the
#: surfaces off (mandible Dice 27 % against 64 / 73 %, hyoid 46 % against 69 / 68 %; sampling 1-4 mm
#: and 0.5-2.5 mm deep instead: 25 % and 49 %); the airway, dark inside and 15-30 mm across, keeps the region measure
#: (Dice 86 % on M02 against 56 % with NCC).
STRUCTURE_ENGINE: dict[str, dict[str, Any]] = {
    "mandible": {"similarity": "ncc", "min_similarity": 0.5},
    "hyoid": {"similarity": "ncc", "min_similarity": 0.5},
    "airway": {},
}
#: how a structure's template is coarsely aligned before the initialisation mode ("none": it starts where
#: :data:`PLACEMENT` puts it, the ordinary cohort's shared frame)
STRUCTURE_PREALIGN: dict[str, str] = {"mandible": "none", "hyoid": "none", "airway": "none"}
#: iteration caps: initialisation, deformation, after the gestures
STRUCTURE_ITERATIONS: dict[str, int] = {"init_iterations": 60, "deform_iterations": 150, "click_iterations": 100}


def _check_name(name: str, allowed: tuple[str, ...] = TEMPLATE_STRUCTURES) -> str:
    if name not in allowed:
        raise InputError(f"unknown structure {name!r}; choose one of {', '.join(allowed)}", "structure")
    return name


# --- templates -----------------------------------------------------------------------------------------
def _cap_tube(vertices: FloatArray, faces: IntArray, rings: int, around: int) -> tuple[FloatArray, IntArray]:
    """Closes an open tube of ``rings`` x ``around`` vertices (ring-major) with a fan at each end."""
    v = np.asarray(vertices, dtype=np.float64)
    first = v[:around].mean(axis=0)
    last = v[(rings - 1) * around:].mean(axis=0)
    a, b = len(v), len(v) + 1
    j = np.arange(around)
    cap0 = np.stack([np.full(around, a), (j + 1) % around, j], axis=1)
    off = (rings - 1) * around
    cap1 = np.stack([np.full(around, b), off + j, off + (j + 1) % around], axis=1)
    f = np.vstack([faces, cap0, cap1]).astype(np.int64)
    out = np.vstack([v, first, last])
    from workbench.segmentation.remesh import check_closed_surface

    try:
        return check_closed_surface(out, f, "airway template")
    except InputError:  # the caps wound the other way round
        f = np.vstack([faces, cap0[:, ::-1], cap1[:, ::-1]]).astype(np.int64)
        return check_closed_surface(out, f, "airway template")


@cache
def generic_surface(name: str) -> tuple[FloatArray, IntArray]:
    """The generic model's surface of ``name`` in its own frame, mm: (n, 3) float64, (m, 3) int64,
    watertight and outward. The airway: the pharyngeal rings of the model's airway (centre line within
    45 degrees of vertical from the glottis), capped."""
    from workbench.anatomy.generic import default_model
    from workbench.segmentation.remesh import check_closed_surface

    _check_name(name)
    model = default_model()
    if name in ("mandible", "hyoid"):
        body = next(b for b in model.bodies if b.name == name)
        v, f = check_closed_surface(np.asarray(body.vertices) * 1000.0, np.asarray(body.faces), name)
        return v, f
    from workbench.acoustics.airway import airway_for_model

    n_rings, n_around = 80, 24
    air = airway_for_model(model, n_rings=n_rings, n_around=n_around)
    rings = np.asarray(air.vertices).reshape(n_rings, n_around, 3) * 1000.0
    centre = rings.mean(axis=1)
    t = np.gradient(centre, axis=0)
    vertical = np.abs(t[:, 2]) / np.linalg.norm(t, axis=1) > np.cos(np.deg2rad(45.0))
    keep = int(np.argmin(vertical)) if not vertical.all() else n_rings  # rings up to the bend
    keep = max(keep, 3)
    v = rings[:keep].reshape(-1, 3)
    i = np.arange(keep - 1)[:, None] * n_around
    j = np.arange(n_around)[None, :]
    a0, a1 = i + j, i + (j + 1) % n_around
    faces = np.concatenate([np.stack([a0, a1, a1 + n_around], -1).reshape(-1, 3),
                            np.stack([a0, a1 + n_around, a0 + n_around], -1).reshape(-1, 3)])
    return _cap_tube(v, faces, keep, n_around)


def placement_matrix(name: str) -> FloatArray:
    """(4, 4) homogeneous map generic-model mm -> phantom anatomical mm of :data:`PLACEMENT`."""
    rot, trans = PLACEMENT[_check_name(name)]
    m = np.eye(4)
    m[:3, :3] = np.asarray(rot, dtype=np.float64).reshape(3, 3)
    m[:3, 3] = trans
    return m


def template(name: str, pose: np.ndarray | None = None) -> tuple[FloatArray, IntArray]:
    """The template of ``name`` placed in the world (mm): :func:`generic_surface` mapped by
    :func:`placement_matrix`, then by ``pose`` (4, 4; anatomical -> world, identity by default)."""
    v, f = generic_surface(name)
    m = placement_matrix(name)
    if pose is not None:
        m = np.asarray(pose, dtype=np.float64) @ m
    return v @ m[:3, :3].T + m[:3, 3], f.copy()


def template_image(vertices: FloatArray, faces: IntArray, name: str, spacing_mm: float = 1.0,
                   margin_mm: float = 25.0) -> Volume:
    """The template's source image: a grid of ``spacing_mm`` covering the surface plus ``margin_mm``,
    painted with :data:`APPEARANCE` (outside, a shell of the given thickness, the core inside it) and
    blurred by a Gaussian of 1 mm. float32 (I, J, K), world mm."""
    from workbench.segmentation.metrics import rasterize

    outside, shell, core, thick = APPEARANCE[_check_name(name)]
    v = np.asarray(vertices, dtype=np.float64)
    lo = v.min(axis=0) - margin_mm
    shape = tuple(int(n) for n in np.ceil((v.max(axis=0) + margin_mm - lo) / spacing_mm) + 1)
    affine = np.diag([spacing_mm, spacing_mm, spacing_mm, 1.0])
    affine[:3, 3] = lo
    grid = Volume(np.zeros(shape, dtype=np.uint8), affine, {})
    inside = np.asarray(rasterize(v, faces, grid).data) > 0
    img = np.full(shape, outside, dtype=np.float32)
    img[inside] = shell
    if thick > 0:
        depth = ndi.distance_transform_edt(inside, sampling=spacing_mm)
        img[depth > thick] = core
    img = ndi.gaussian_filter(img, 1.0 / spacing_mm, mode="nearest").astype(np.float32)
    return Volume(img, affine, {"kind": "image", "source_format": "template", "structure": name})


def template_image_of(name: str, spacing_mm: float = 1.0) -> Volume:
    """:func:`template_image` of the template of ``name`` where :data:`PLACEMENT` puts it (the session
    generator "structure_template_image")."""
    v, f = template(name)
    return template_image(v, f, name, spacing_mm)


def structure_params(name: str, **overrides: Any) -> Any:
    """EngineParams of ``name``: the validated preset without a prior, :data:`STRUCTURE_ENGINE`'s
    overrides, then ``overrides``."""
    from workbench.segmentation.params import preset_params

    return preset_params("validated", prior=False, **{**STRUCTURE_ENGINE[_check_name(name)], **overrides})


# --- segmenting ----------------------------------------------------------------------------------------
@dataclass(eq=False)
class StructureSegmentation:
    """The result of :func:`segment_structure`: the surface (vertices (n, 3) mm, faces (m, 3)), its label
    map on the target's grid (uint8 Volume), the model (for its session) and the iterations run."""

    name: str
    vertices: FloatArray
    faces: IntArray
    labels: Volume
    model: Any
    iterations: int


def structure_model(target: Volume, name: str, params: Any = None, pose: np.ndarray | None = None) -> Any:
    """A :class:`~workbench.segmentation.engine.SegmentationModel` of ``name`` on ``target``, not yet run:
    the placed template (:func:`template`) on its drawn source image (:func:`template_image`)."""
    from workbench.segmentation.engine import SegmentationModel
    from workbench.segmentation.source import SourceModel

    v, f = template(name, pose)
    spacing = float(np.min(target.spacing))
    image = template_image(v, f, name, spacing_mm=spacing)
    if pose is None:  # replayable: the session names the generators (in the allow-list of workbench.sessions.inputs) that remake them
        origin: dict[str, Any] = {
            "source_image": {"generator": {"name": "structure_template_image",
                                           "kwargs": {"name": name, "spacing_mm": spacing}}},
            "source_surface": {"generator": {"name": "structure_template", "kwargs": {"name": name}}}}
    else:
        origin = {}
    source = SourceModel(image, v, f, None, origin)
    return SegmentationModel(source, target, params if params is not None else structure_params(name),
                             inputs=origin)


def segment_structure(target: Volume, name: str, gestures: list[Any] | None = None, *, params: Any = None,
                      pose: np.ndarray | None = None, prealign: str | None = None,
                      init_iterations: int | None = None, deform_iterations: int | None = None,
                      click_iterations: int | None = None) -> StructureSegmentation:
    """Segments structure ``name`` (:data:`TEMPLATE_STRUCTURES`) in ``target``: prealignment
    (:data:`STRUCTURE_PREALIGN` by default), initialisation, deformation, then ``gestures``
    (:mod:`workbench.segmentation.gestures`: points, drags, outside / inside) and convergence."""
    from workbench.segmentation.gestures import apply_gestures
    from workbench.segmentation.metrics import rasterize

    model = structure_model(target, name, params, pose)
    it = STRUCTURE_ITERATIONS
    model.auto_register(init_iterations=init_iterations or it["init_iterations"],
                        deform_iterations=deform_iterations or it["deform_iterations"],
                        prealign=STRUCTURE_PREALIGN[name] if prealign is None else prealign)
    if gestures:
        apply_gestures(model, list(gestures))
        model.converge(max_iterations=click_iterations or it["click_iterations"])
    labels = rasterize(model.vertices, model.faces, target)
    return StructureSegmentation(name, model.vertices.copy(), model.faces.copy(), labels, model, model.iteration)


# --- the airway baseline -------------------------------------------------------------------------------
def default_airway_seed(pose: np.ndarray | None = None) -> FloatArray:
    """(3,) mm: the seed of :func:`airway_baseline`, the centroid of the placed airway template."""
    v, _ = template("airway", pose)
    return np.asarray(v.mean(axis=0))


def airway_baseline(target: Volume, seed: np.ndarray | None = None, *, threshold: float | None = None,
                    roi_margin_mm: float = 15.0, pose: np.ndarray | None = None,
                    reach_mm: float = 15.0) -> Volume:
    """Threshold plus connectivity: the airway as the 26-connected component of inside-body air
    (:func:`workbench.imaging.airway.inside_air` at ``threshold``) that holds ``seed`` (3,) mm (default
    :func:`default_airway_seed`; snapped to the nearest air voxel within ``reach_mm``), inside the box of
    the placed airway template grown by ``roi_margin_mm`` (the region of interest). The default threshold
    is the half-maximum of the air-tissue edge inside the region: half-way between its air level (2nd
    percentile) and its soft-tissue level (median, most of the region being soft tissue); the whole
    volume's :func:`~workbench.imaging.airway.air_threshold` takes fat for the tissue level in T2 MRI.
    Returns a uint8 Volume on the target's grid."""
    from workbench.imaging.airway import inside_air

    v, _ = template("airway", pose)
    corners = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], dtype=np.float64)
    lo_w, hi_w = v.min(axis=0) - roi_margin_mm, v.max(axis=0) + roi_margin_mm
    box_w = lo_w + corners * (hi_w - lo_w)
    ijk = target.world_to_voxel(box_w)
    lo = np.clip(np.floor(ijk.min(axis=0)).astype(int), 0, np.asarray(target.shape) - 1)
    hi = np.clip(np.ceil(ijk.max(axis=0)).astype(int) + 1, 1, np.asarray(target.shape))
    box = (slice(lo[0], hi[0]), slice(lo[1], hi[1]), slice(lo[2], hi[2]))
    if threshold is None:
        low, mid = np.percentile(np.asarray(target.data, dtype=np.float64)[box], [2.0, 50.0])
        thr = float(0.5 * (low + mid))
    else:
        thr = float(threshold)
    air = inside_air(target, thr)
    roi = np.zeros(air.shape, dtype=bool)
    roi[box] = True
    air &= roi
    out = np.zeros(air.shape, dtype=np.uint8)
    if air.any():
        comp, _ = ndi.label(air, structure=np.ones((3, 3, 3)))
        p = default_airway_seed(pose) if seed is None else np.asarray(seed, dtype=np.float64)
        where = np.argwhere(air)
        d = np.linalg.norm(target.voxel_to_world(where) - p, axis=1)
        k = int(np.argmin(d))
        if d[k] > reach_mm:
            raise InputError(f"no air voxel within {reach_mm:g} mm of the seed {np.round(p, 1).tolist()} mm",
                             "seed")
        out[comp == comp[tuple(where[k])]] = 1
    return Volume(out, target.affine.copy(), {"kind": "labels", "labels": {"1": "airway"},
                                                "method": "threshold + connectivity", "threshold": thr})


# --- metrics -------------------------------------------------------------------------------------------
def label_surface(labels: Volume) -> tuple[FloatArray, IntArray]:
    """Marching-cubes surface (mm) of a label map's non-zero voxels (outward faces)."""
    from skimage.measure import marching_cubes

    mask = (np.asarray(labels.data) > 0).astype(np.float32)
    if not mask.any():
        raise InputError("the label map is empty", "labels")
    verts, faces, _, _ = marching_cubes(np.pad(mask, 1), 0.5)
    return labels.voxel_to_world(verts - 1.0), faces[:, ::-1].astype(np.int64)


def score(labels: Volume, truth: Volume, vertices: FloatArray | None = None, faces: IntArray | None = None,
          truth_surface: tuple[FloatArray, IntArray] | None = None) -> dict[str, float]:
    """Dice (%) of two label maps on one grid and MHD (mm) between the surfaces (``vertices``/``faces``,
    default the label's marching cubes, against ``truth_surface``, default the truth's)."""
    from workbench.segmentation import metrics as M

    tv, tf = truth_surface if truth_surface is not None else label_surface(truth)
    if vertices is None or faces is None:
        if not np.any(np.asarray(labels.data)):
            return {"dice": 0.0, "mhd": float("inf")}
        vertices, faces = label_surface(labels)
    return {"dice": 100.0 * float(M.dice(labels, truth)), "mhd": float(M.mhd(vertices, tv, faces, tf))}


# --- placement (development only) ----------------------------------------------------------------------
def fit_placement(name: str, truth: Volume, pose: np.ndarray | None = None, iterations: int = 40) -> FloatArray:
    """Similarity ICP of the generic surface of ``name`` onto ``truth``'s label surface (mm), returned as
    the (4, 4) generic mm -> anatomical mm map (``pose``: the subject's anatomical -> world map, identity
    by default). Starts from the current :data:`PLACEMENT`. How :data:`PLACEMENT` was made."""
    from scipy.spatial import cKDTree

    gv, _ = generic_surface(name)
    tv, _ = label_surface(truth)
    if pose is not None:
        inv = np.linalg.inv(np.asarray(pose, dtype=np.float64))
        tv = tv @ inv[:3, :3].T + inv[:3, 3]
    tree = cKDTree(tv)
    m = placement_matrix(name)
    for _ in range(iterations):
        x = gv @ m[:3, :3].T + m[:3, 3]
        _, j = tree.query(x)
        _, i = cKDTree(x).query(tv)  # symmetric pairs: thin shapes do not collapse onto one side
        src = np.vstack([gv, gv[i]])
        dst = np.vstack([tv[j], tv])
        mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
        a, b = src - mu_s, dst - mu_d
        u, sv, wt = np.linalg.svd(b.T @ a)
        d = np.sign(np.linalg.det(u @ wt))
        r = u @ np.diag([1.0, 1.0, d]) @ wt
        s = float((sv * [1.0, 1.0, d]).sum() / (a * a).sum())
        m = np.eye(4)
        m[:3, :3] = s * r
        m[:3, 3] = mu_d - s * r @ mu_s
    return m


def frozen_structure_settings(names: list[str] | tuple[str, ...] = TEMPLATE_STRUCTURES) -> dict[str, Any]:
    """What the structure runs' figures depend on besides the data, per structure in ``names``: the engine
    overrides, the prealignment, the iteration caps, the placement and the appearance (chosen on the
    development cohort, seed 0, only)."""
    return {n: {"engine": dict(sorted(STRUCTURE_ENGINE[n].items())), "prealign": STRUCTURE_PREALIGN[n],
                "iterations": dict(STRUCTURE_ITERATIONS), "placement": [list(PLACEMENT[n][0]), list(PLACEMENT[n][1])],
                "appearance": list(APPEARANCE[n])}
            for n in names if n in TEMPLATE_STRUCTURES}

