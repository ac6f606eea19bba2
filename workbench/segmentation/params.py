"""Engine parameters of the shape-matching segmentation (Section 3.2 of the thesis).

All lengths are millimetres; ``search_range`` and ``profile_length`` count profile samples, whose
spacing ``profile_spacing_mm`` defaults to the target's smallest voxel size (so "+-5 voxels").
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from workbench.errors import InputError

FEATURES = ("gradient_magnitude", "directional", "intensity")
#: where the reference profiles come from (see ``EngineParams.appearance``)
APPEARANCES = ("source", "model")
#: shapes a model can start from (EngineParams.template)
TEMPLATES = ("source", "prior_mean")
#: how the shape prior is fitted to the pulled positions (EngineParams.prior_fit)
PRIOR_FITS = ("evidence", "uniform")
#: what stands in for a statistical shape prior when the source has none (EngineParams.prior_fallback)
PRIOR_FALLBACKS = ("none", "template")


@dataclass(frozen=True)
class EngineParams:
    """Parameters of :class:`~workbench.segmentation.engine.SegmentationModel` (validated on creation).

    Attributes
    ----------
    clusters: number of shape-matching clusters in deformation mode (>= 1).
    radius_mm: cluster radius around each centre vertex, mm (> 0).
    profile_length: samples per 1D profile (L, >= 3).
    search_range: shifts +-s profile samples searched by the similarity measure (>= 1).
    profile_spacing_mm: distance between profile samples, mm; None = smallest target voxel size.
    alpha_e: external (image) force weight, fraction of the best shift applied per iteration (0, 2].
    alpha_i: internal force weight toward the shape-matching goals (0, 1].
    spring_stiffness: default stiffness of click springs, fraction of the gap closed per iteration (0, 1].
    spring_weight: weight of a spring's vertex in the cluster fits (>= 1); plain vertices weigh 1.
    drag_stiffness: stiffness of the drag spring (0, 1].
    plastic: rate of the plastic reference update x_ref <- x_ref + plastic (x - x_ref), [0, 1].
    feature: profile feature, one of "gradient_magnitude", "directional" (gradient . normal), "intensity".
    blur_sigma_mm: Gaussian blur of the images before the gradient, mm (>= 0).
    similarity: name of the similarity measure: "ncc" (the thesis), "region" (appearance of the tongue's
        interior for inward and strong outward moves, NCC elsewhere), or a "similarity_measures" plugin.
    min_similarity: shifts whose best score is below this are not applied (with the "region" measure: the
        threshold of its NCC profile match).
    tolerance_mm: convergence threshold on the mean vertex displacement per iteration, mm (> 0).
    max_iterations: iteration cap of ``converge`` (>= 1).
    init_transform: motion of the single cluster in initialisation mode: "rigid" (6 DOF, the thesis) or
        "similarity" (7 DOF, adds a uniform scale).
    global_blend: in deformation mode, weight in [0, 1) of the whole-surface fit (of ``init_transform``
        kind) blended into the cluster goals; > 0 bounds how far the shape drifts from the source shape.
    min_gain: a vertex moves only if its best shift's score beats the unshifted score by this much (>= 0).
    spring_radius_mm: around each spring's vertex the image force fades out (zero at the vertex, full at
        this distance): the expert's click overrides the image locally (0 = no fading).
    spring_brush_mm: a click moves a patch: the spring's pull on its vertex is also applied to the
        vertices within this distance, fading smoothly to zero at it (0 = the vertex alone, the thesis).
    spring_hysteresis_mm: a spring is re-attached to the vertex nearest its point every iteration, but
        keeps the vertex it pulled last while that one is within this distance of being the nearest
        (0 = always the nearest, the thesis). Without it the pulled vertex and its neighbours can trade
        places every iteration, and the surface streams through the spring point and folds.
    prior_blend: in deformation mode, weight in [0, 1) of the source's statistical shape prior
        (:mod:`~workbench.segmentation.shape_prior`): a vertex's goal moves prior_blend x (1 - e) toward
        the prior's fit, e in [0, 1] being the image evidence there (its best similarity score), so the
        prior fills in where the boundary is invisible; no effect without a prior (0 = the thesis).
    region_inside_mm, region_outside_mm: lengths of the profile inside / outside a boundary candidate
        that the "region" measure compares with the tongue's interior intensity, mm (> 0).
    region_interior_from_mm, region_interior_to_mm: the depths under the current surface, mm, between which
        the "region" measure samples the tongue's interior intensity (0 <= from < to).
    region_min_score: a "region" shift is applied only if its score reaches this, in [-1, 1].
    region_outward_gain: an outward "region" shift must beat the unshifted score by this much; other
        outward moves follow the NCC profile match (>= 0).
    appearance: the reference profiles the target's are matched with: "source" (the source image's, the
        thesis) or "model" (the mean over the shape prior's training subjects,
        :mod:`~workbench.segmentation.appearance`; needs a prior built with training images).
    template: the shape the model starts from and the shape-matching reference: "source" (the source's
        expert surface, the thesis) or "prior_mean" (the shape prior's mean at its training shapes'
        typical size, :meth:`~workbench.segmentation.shape_prior.ShapePrior.template`; needs a prior).
        Fixed when the model is built.
    prior_fit: how the shape prior is fitted to the pulled positions each iteration: "evidence" (each vertex
        weighted by 0.2 + its image evidence) or "uniform" (every vertex alike); clicks weigh as in the
        cluster fits either way.
    prior_outlier_mm: with a prior, surface lying farther than this outside the prior's fit is taken for a
        leak into a tongue-like neighbour: left out of a refit and pulled toward it as if unseen, in
        proportion to (distance / this)^2, away from the expert's clicks (mm, >= 0; 0 = off; > 0 needs
        alpha_e <= 1).
    prior_fallback: without a statistical shape prior, "none" (``prior_blend`` and ``prior_outlier_mm``
        have no effect) or "template": the template itself stands in for one, a shape model of no modes
        whose fit is the template under a similarity pose. With ``prior_outlier_mm`` it then keeps the
        surface from running far outside the template's best-fitting pose (a leak into a tongue-like
        neighbour), and ``prior_blend`` fills in, with the template's shape, where the image shows little.
    gesture_radius_mm: influence radius of a drag or an outside / inside gesture, mm (> 0): the patch of
        surface within it moves with the vertex pressed (weight (1 - (d / radius)^2)^2 of the distance d),
        and inside it the image force fades out. The default covers a bulge up to 20 mm across and leaves
        the surface 15 mm from the press alone.
    side_margin_mm: an outside (inside) point closer than this to the surface, or on the wrong side of
        it, pushes the surface this far past it, mm (> 0).
    """

    clusters: int = 300
    radius_mm: float = 6.0
    profile_length: int = 50
    search_range: int = 5
    profile_spacing_mm: float | None = None
    alpha_e: float = 1.0
    alpha_i: float = 1.0
    spring_stiffness: float = 0.5
    spring_weight: float = 20.0
    drag_stiffness: float = 0.3
    plastic: float = 0.0
    feature: str = "gradient_magnitude"
    blur_sigma_mm: float = 1.0
    similarity: str = "ncc"
    min_similarity: float = 0.2
    tolerance_mm: float = 0.01
    max_iterations: int = 400
    init_transform: str = "rigid"
    global_blend: float = 0.0
    min_gain: float = 0.0
    spring_radius_mm: float = 8.0
    spring_brush_mm: float = 0.0
    spring_hysteresis_mm: float = 0.0
    prior_blend: float = 0.0
    region_inside_mm: float = 5.0
    region_outside_mm: float = 5.0
    region_min_score: float = 0.1
    region_outward_gain: float = 0.6
    region_interior_from_mm: float = 2.0
    region_interior_to_mm: float = 8.0
    appearance: str = "source"
    template: str = "source"
    prior_fit: str = "evidence"
    prior_outlier_mm: float = 0.0
    prior_fallback: str = "none"
    gesture_radius_mm: float = 12.0
    side_margin_mm: float = 1.0

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> InputError:
            return InputError(f"{why} (got {getattr(self, name)!r})", name)

        for name in ("clusters", "profile_length", "search_range", "max_iterations"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                if isinstance(v, float) and v.is_integer():
                    object.__setattr__(self, name, int(v))
                else:
                    raise bad(name, "must be an integer")
        for name in ("radius_mm", "profile_spacing_mm", "alpha_e", "alpha_i", "spring_stiffness", "spring_weight",
                     "drag_stiffness", "plastic", "blur_sigma_mm", "min_similarity", "tolerance_mm", "global_blend",
                     "min_gain", "spring_radius_mm", "spring_brush_mm", "spring_hysteresis_mm", "prior_blend", "region_inside_mm",
                     "region_outside_mm", "region_min_score", "region_outward_gain", "region_interior_from_mm",
                     "region_interior_to_mm", "prior_outlier_mm", "gesture_radius_mm", "side_margin_mm"):
            v = getattr(self, name)
            if v is None and name == "profile_spacing_mm":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise bad(name, "must be a number")
            object.__setattr__(self, name, float(v))
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise bad(f.name, "must be finite")
        if self.clusters < 1:
            raise bad("clusters", "must be at least 1")
        if not self.radius_mm > 0:
            raise bad("radius_mm", "must be positive")
        if self.profile_length < 3:
            raise bad("profile_length", "must be at least 3 samples")
        if self.search_range < 1:
            raise bad("search_range", "must be at least 1 sample")
        if self.profile_spacing_mm is not None and not self.profile_spacing_mm > 0:
            raise bad("profile_spacing_mm", "must be positive")
        if not 0 < self.alpha_e <= 2:
            raise bad("alpha_e", "must be in (0, 2]")
        if not 0 < self.alpha_i <= 1:
            raise bad("alpha_i", "must be in (0, 1]")
        for name in ("spring_stiffness", "drag_stiffness"):
            if not 0 < getattr(self, name) <= 1:
                raise bad(name, "must be in (0, 1]")
        if not self.spring_weight >= 1:
            raise bad("spring_weight", "must be at least 1")
        if not 0 <= self.plastic <= 1:
            raise bad("plastic", "must be in [0, 1]")
        if self.feature not in FEATURES:
            raise bad("feature", f"must be one of {', '.join(FEATURES)}")
        if not self.blur_sigma_mm >= 0:
            raise bad("blur_sigma_mm", "must be >= 0")
        if not isinstance(self.similarity, str) or not self.similarity:
            raise bad("similarity", "must be the name of a similarity measure")
        if not self.tolerance_mm > 0:
            raise bad("tolerance_mm", "must be positive")
        if not 0 <= self.global_blend < 1:
            raise bad("global_blend", "must be in [0, 1)")
        if not self.spring_radius_mm >= 0:
            raise bad("spring_radius_mm", "must be >= 0")
        if not self.spring_brush_mm >= 0:
            raise bad("spring_brush_mm", "must be >= 0")
        if not self.spring_hysteresis_mm >= 0:
            raise bad("spring_hysteresis_mm", "must be >= 0")
        if not 0 <= self.prior_blend < 1 or not 0 <= self.global_blend + self.prior_blend < 1:
            raise bad("prior_blend", "must be in [0, 1), and with global_blend below 1")
        if not self.min_gain >= 0:
            raise bad("min_gain", "must be >= 0")
        for name in ("region_inside_mm", "region_outside_mm"):
            if not getattr(self, name) > 0:
                raise bad(name, "must be positive")
        if not -1 <= self.region_min_score <= 1:
            raise bad("region_min_score", "must be in [-1, 1]")
        if not self.region_outward_gain >= 0:
            raise bad("region_outward_gain", "must be >= 0")
        if not self.region_interior_from_mm >= 0:
            raise bad("region_interior_from_mm", "must be >= 0")
        if not self.region_interior_to_mm > self.region_interior_from_mm:
            raise bad("region_interior_to_mm", "must be deeper than region_interior_from_mm")
        if self.appearance not in APPEARANCES:
            raise bad("appearance", f"must be one of {', '.join(APPEARANCES)}")
        if self.template not in TEMPLATES:
            raise bad("template", f"must be one of {', '.join(TEMPLATES)}")
        for name in ("gesture_radius_mm", "side_margin_mm"):
            if not getattr(self, name) > 0:
                raise bad(name, "must be positive")
        if not self.prior_outlier_mm >= 0:
            raise bad("prior_outlier_mm", "must be >= 0")
        if self.prior_outlier_mm > 0 and self.alpha_e > 1:
            # measured: at alpha_e 1.5 and 2 the outlier rule fed on the image step's overshoot and the
            # surface drifted off the tongue (Dice 82.6 % and 44.3 % on the protocol's 8 sweep pairs)
            raise InputError(f"prior_outlier_mm > 0 needs alpha_e <= 1 (got alpha_e {self.alpha_e!r}): with longer "
                             "image steps the outlier rule feeds on their overshoot and the surface drifts off; "
                             "set prior_outlier_mm to 0 to use alpha_e > 1", "prior_outlier_mm")
        if self.prior_fallback not in PRIOR_FALLBACKS:
            raise bad("prior_fallback", f"must be one of {', '.join(PRIOR_FALLBACKS)}")
        if self.prior_fit not in PRIOR_FITS:
            raise bad("prior_fit", f"must be one of {', '.join(PRIOR_FITS)}")
        if self.init_transform not in ("rigid", "similarity"):
            raise bad("init_transform", "must be 'rigid' or 'similarity'")
        if self.max_iterations < 1:
            raise bad("max_iterations", "must be at least 1")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> EngineParams:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InputError(f"unknown engine parameter(s): {', '.join(unknown)}", "params")
        return cls(**values)

    def updated(self, **changes: Any) -> EngineParams:
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise InputError(f"unknown engine parameter(s): {', '.join(unknown)}", "params")
        return replace(self, **changes)


# --- presets -----------------------------------------------------------------------------------------------
#: the validated settings: chosen on the development cohort (synthetic seed 0) only, and reported on
#: cohorts no choice was made on (see docs/results/segmentation.md). They are what `workbench segment`, the
#: browser and the evaluation protocol use unless told otherwise. The region measure (the tongue's interior
#: appearance), 150 clusters, short profiles (L = 20) and half-length image steps; springs with a 20 mm
#: brush and 1 mm hysteresis; with a statistical shape prior, its appearance model and mean shape, robust to
#: leaks farther than 5 mm outside it; without a prior, the template itself in its place.
VALIDATED_ENGINE: dict[str, Any] = {
    "init_transform": "similarity", "clusters": 150, "similarity": "region", "profile_length": 20,
    "alpha_e": 0.5, "global_blend": 0.0, "min_gain": 0.05,
    "spring_stiffness": 1.0, "spring_weight": 100.0, "spring_brush_mm": 20.0, "spring_hysteresis_mm": 1.0,
    "prior_blend": 0.5, "appearance": "model", "template": "prior_mean", "prior_fit": "uniform",
    "region_interior_from_mm": 6.0, "region_interior_to_mm": 14.0, "prior_outlier_mm": 5.0,
    "min_similarity": 0.65, "prior_fallback": "template",
}
#: the validated settings that need a statistical shape prior with an appearance model, and their values
#: without one (the source's own profiles and shape; the template then stands in for the prior,
#: ``prior_fallback``: chosen on the development sets, 12 pairs: Dice 80.6 / 76.1 % against 79.8 / 75.5 %
#: without it, the worst pair 70.1 against 64.7 %)
PRIOR_ONLY: dict[str, Any] = {"appearance": "source", "template": "source"}
#: the presets: "validated" (above) and "thesis" (the thesis' own values, the EngineParams field defaults)
PRESETS = ("validated", "thesis")
#: each preset's coarse alignment before the initialisation mode: the global start assumes no shared
#: frame between source and target; the thesis starts the template where the source surface lies
PRESET_PREALIGN: dict[str, str] = {"validated": "global", "thesis": "none"}
#: each preset's iteration caps of the initialisation and deformation modes (None = ``max_iterations``)
PRESET_ITERATIONS: dict[str, dict[str, int | None]] = {
    "validated": {"init_iterations": 60, "deform_iterations": 150},
    "thesis": {"init_iterations": 150, "deform_iterations": None},
}


def preset_params(name: str = "validated", prior: bool = False, **overrides: Any) -> EngineParams:
    """EngineParams of the preset ``name`` ("validated" or "thesis"), with ``overrides`` on top.

    ``prior``: whether the source has a statistical shape prior with an appearance model; without one the
    validated preset's prior settings fall back to :data:`PRIOR_ONLY` (the source's own shape and profiles).
    """
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}", "preset")
    values: dict[str, Any] = {}
    if name == "validated":
        values.update(VALIDATED_ENGINE)
        if not prior:
            values.update(PRIOR_ONLY)
    values.update(overrides)
    return EngineParams.from_dict(values)
