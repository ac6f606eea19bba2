"""An inverse with nothing borrowed: muscle activations of a cine series from its images alone.

Issue #28, item 4. The synthetic inverse case (:mod:`workbench.inverse.synthetic`) uses the model that
made the truth, its nodes as markers and its node motion as targets. Here, on a cine folder
(``workbench phantom cine``) and its tracking run (``workbench cine track``):

1. **Model.** A subject FE model is built from the *tracked* frame-0 tongue surface (the segmentation,
   not the truth mesh) by the existing path, :func:`workbench.meshing.subject.build_subject_model`
   (mixed-element meshing of the surface, the generic tongue registered onto it, muscle transfer; bones,
   jaw muscles and TMJ follow the similarity alignment), then built with the bones coupled
   (:meth:`~workbench.meshing.subject.SubjectModel.build`).
2. **Markers.** Points of a regular grid inside the tracked frame-0 surface, at least ``inset_mm`` from
   it, spread by farthest-point sampling (:func:`tongue_markers`); they are embedded in the subject
   mesh's elements, not taken from any node of either model.
3. **Motion.** The tracking's estimated displacement fields (``displacement.npz``) sampled at the
   markers, averaged in a sphere (:meth:`~workbench.inverse.motion.DisplacementSeries.trajectories`).
4. **Inverse.** :class:`~workbench.inverse.tracking.TrackingController` on that model.
5. **Scores** against the cine's truth, read only here: the activations (``activations.csv``, at the
   simulation steps) and the true material paths of the markers (the truth field ``displacement.npz``
   of the cine sampled at the markers' frame-0 positions).

What the solution still shares with the truth: the generic anatomy family (the subject model is the
generic tongue-jaw-hyoid model registered onto the segmented surface, the truth is that generic model
itself), the material law and its constants, the muscle definitions and the time step.
Lengths in mm at the interface, the FE model is SI.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from workbench.errors import InputError
from workbench.inverse.motion import DisplacementSeries, read_series
from workbench.inverse.run import JAW_EXCITERS, TONGUE_EXCITERS
from workbench.inverse.synthetic import default_markers
from workbench.inverse.tracking import InverseResult, TrackingController
from workbench.types import FloatArray, IntArray, StrPath
from workbench.units import MM

Progress = Callable[[float, str], None]


@dataclass(frozen=True)
class ImageInverseOptions:
    """Settings of :func:`invert_from_images` (lengths in mm, times in s).

    element_size: FE element size of the subject model. n_markers: markers in the tongue.
    marker_grid_mm: spacing of the candidate grid; inset_mm: least distance of a marker from the surface.
    radius_mm: sphere over which the fields are averaged at a marker. alpha, beta, h, iterations: as
    :class:`~workbench.inverse.tracking.TrackingController`. bones: ``coupled`` (mandible and hyoid rigid
    bodies, as in the truth) or ``fixed``. controls: exciters estimated (default: the tongue exciters,
    plus the jaw-hyoid groups when the bones are coupled). mirror_average: of the registration.
    """

    element_size: float = 8.0
    n_markers: int = 32
    marker_grid_mm: float = 2.0
    inset_mm: float = 3.0
    radius_mm: float = 2.0
    alpha: float = 1e-3
    beta: float = 1e-3
    h: float = 0.01
    iterations: int = 2
    bones: str = "coupled"
    controls: tuple[str, ...] | None = None
    mirror_average: bool = False

    def estimated_controls(self) -> tuple[str, ...]:
        if self.controls is not None:
            return tuple(self.controls)
        return (*TONGUE_EXCITERS, *JAW_EXCITERS) if self.bones == "coupled" else TONGUE_EXCITERS


@dataclass
class ImageInverseReport:
    """Result of :func:`invert_from_images`.

    result: the inverse run (activations per step, marker and target paths, mm).
    markers: (m, 3) float mm, the markers' frame-0 positions. truth_paths: (F, m, 3) mm, their true paths
    at the frames; frame_times: (F,) s. truth_activations: control -> (S + 1,) at the inverse's steps
    (0 for controls not in the truth). Errors in mm, RMSE in activation units (0..1).
    """

    result: InverseResult
    markers: FloatArray
    frame_times: FloatArray
    truth_paths: FloatArray
    truth_activations: dict[str, FloatArray]
    activation_rmse: float  #: over every estimated control and step
    pattern_rmse: float  #: over the controls the truth drives only
    per_control_rmse: dict[str, float]
    tracking_mean: float  #: mean of per-marker mean errors vs the estimated targets, frames 1.. (Table 4.2)
    tracking_sd: float
    truth_tracking_mean: float  #: the same against the markers' true paths
    truth_tracking_sd: float
    target_error_mean: float  #: the estimated targets against the true paths (the motion input's error)
    model_stats: dict[str, float]
    seconds: dict[str, float]
    options: ImageInverseOptions
    flagged_steps: int = 0
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures (mm, activation units, s)."""
        res = self.result
        peaks = {c: float(res.activations[:, j].max()) for j, c in enumerate(res.controls)}
        return {
            "activation_rmse": self.activation_rmse, "pattern_rmse": self.pattern_rmse,
            "per_control_rmse": self.per_control_rmse,
            "estimated_peaks": peaks,
            "true_peaks": {c: float(np.max(v)) for c, v in self.truth_activations.items() if np.max(v) > 0},
            "tracking_mm": {"mean": self.tracking_mean, "sd": self.tracking_sd},
            "tracking_vs_truth_mm": {"mean": self.truth_tracking_mean, "sd": self.truth_tracking_sd},
            "target_error_mm": self.target_error_mean,
            "n_markers": int(len(self.markers)), "n_steps": int(len(res.times) - 1),
            "flagged_steps": self.flagged_steps, "controls": list(res.controls),
            "model": self.model_stats, "seconds": self.seconds,
            "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.options).items()},
            "notes": self.notes,
        }


def tongue_markers(vertices: FloatArray, faces: IntArray, n: int = 32, *, spacing: float = 2.0,
                   inset: float = 3.0, within: DisplacementSeries | None = None) -> FloatArray:
    """(n, 3) float mm: points inside a closed surface, at least ``inset`` mm from it.

    Candidates are the centres of a regular grid of ``spacing`` mm inside the surface (vertices (v, 3) mm,
    faces (t, 3)) whose distance to the surface (Euclidean distance transform of the inside mask) is at
    least ``inset``; ``within``: keep only candidates inside that field's grid. The ``n`` markers are
    spread over them by farthest-point sampling (deterministic).
    """
    from scipy import ndimage as ndi

    from workbench.geometry import rasterize_surface

    v = np.asarray(vertices, dtype=np.float64)
    if n < 1:
        raise InputError(f"needs at least one marker, got {n}", "n_markers")
    lo = v.min(axis=0) - spacing
    shape = tuple(int(s) for s in np.ceil((v.max(axis=0) + spacing - lo) / spacing).astype(int) + 1)
    aff = np.diag([spacing, spacing, spacing, 1.0])
    aff[:3, 3] = lo
    inside = rasterize_surface(v, np.asarray(faces, dtype=np.int64), aff, shape)  # type: ignore[arg-type]
    depth = ndi.distance_transform_edt(inside) * spacing - 0.5 * spacing
    ijk = np.argwhere(inside & (depth >= inset))
    pts = ijk * spacing + lo
    if within is not None and len(pts):
        pts = pts[within.inside(pts)]
    if len(pts) < n:
        raise InputError(f"only {len(pts)} grid points lie {inset} mm inside the surface; lower the inset "
                         f"or the marker count ({n})", "n_markers")
    idx = default_markers(pts, np.arange(len(pts)), n)
    return np.asarray(pts[idx], dtype=np.float64)


def read_activations_csv(path: StrPath) -> tuple[FloatArray, dict[str, FloatArray]]:
    """``time_s`` then one column per control (the cine's ``activations.csv``): times (S,) s and
    control -> (S,) activations."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p} is missing: the true activations are needed for the scores", "cine")
    with p.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if len(rows) < 2 or rows[0][0] != "time_s":
        raise InputError(f"{p} is not an activation table (time_s, controls...)", "cine")
    data = np.array([[float(x) for x in r] for r in rows[1:]], dtype=np.float64)
    return data[:, 0], {name: data[:, j + 1] for j, name in enumerate(rows[0][1:])}


def build_subject(vertices: FloatArray, faces: IntArray, options: ImageInverseOptions,
                  progress: Progress | None = None) -> Any:
    """The :class:`~workbench.meshing.subject.SubjectModel` of a segmented tongue surface (mm) by the
    existing meshing and registration path."""
    from workbench.meshing.subject import SubjectOptions, build_subject_model, load_generic

    opts = SubjectOptions(element_size=float(options.element_size), mirror_average=options.mirror_average)
    return build_subject_model(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64),
                               load_generic(), opts, name="cine frame 0", progress=progress)


def invert_from_images(cine_dir: StrPath, tracking_dir: StrPath, options: ImageInverseOptions | None = None, *,
                       frames: int | None = None, subject: Any = None,
                       progress: Progress | None = None) -> ImageInverseReport:
    """Activations of the cine series ``cine_dir`` from its tracking run ``tracking_dir``.

    ``tracking_dir`` holds ``surfaces/00.ply`` (the tracked frame-0 surface) and ``displacement.npz``
    (the estimated fields); ``frames``: use the first N frames (default: all the fields hold);
    ``subject``: a subject model already built from that surface (skips the build). Returns the report.
    """
    from workbench.imaging.io import read_surface
    from workbench.tracking.cinedata import CineFolder

    opt = options or ImageInverseOptions()
    if opt.bones not in ("coupled", "fixed"):
        raise InputError(f"bones must be 'coupled' or 'fixed', got {opt.bones!r}", "bones")
    report = progress or (lambda f, m: None)
    cine = CineFolder.open(cine_dir)
    tdir = Path(tracking_dir)
    surf = tdir / "surfaces" / "00.ply"
    if not surf.is_file() or not (tdir / "displacement.npz").is_file():
        raise InputError(f"{tdir} is not a tracking run (needs surfaces/00.ply and displacement.npz; "
                         "make one with workbench cine track)", "tracking")
    series = read_series(tdir / "displacement.npz")
    n = series.n_frames if frames is None else int(frames)
    if not 2 <= n <= series.n_frames:
        raise InputError(f"frames must be in 2..{series.n_frames}, got {n}", "frames")
    if n < series.n_frames:
        series = DisplacementSeries(series.fields[:n], series.affine, series.times[:n])
    v0, f0 = read_surface(surf)
    v0 = np.asarray(v0, dtype=np.float64)
    f0 = np.asarray(f0, dtype=np.int64)
    seconds: dict[str, float] = {}

    t0 = time.perf_counter()
    if subject is None:
        report(0.0, "subject model from the frame-0 segmentation")
        subject = build_subject(v0, f0, opt, progress=lambda f, m: report(0.3 * f, f"subject model: {m}"))
    fe, _ = subject.build(bones=opt.bones)
    seconds["subject_model"] = time.perf_counter() - t0

    markers = tongue_markers(v0, f0, opt.n_markers, spacing=opt.marker_grid_mm, inset=opt.inset_mm, within=series)
    for p in markers:
        fe.add_marker(p * MM)
    embedded = fe.marker_positions() / MM
    targets = series.trajectories(markers, radius=opt.radius_mm)
    controls = [c for c in opt.estimated_controls() if c in fe.control_names]
    missing = sorted(set(opt.estimated_controls()) - set(controls))
    ctl = TrackingController(fe, targets, controls, alpha=opt.alpha, beta=opt.beta, h=opt.h,
                             iterations=opt.iterations, reuse_columns=opt.bones == "coupled")
    t1 = time.perf_counter()
    res = ctl.run(progress=lambda f: report(0.3 + 0.65 * f, "inverse simulation"))
    seconds["inverse"] = time.perf_counter() - t1

    # scores against the truth
    t_steps, acts = read_activations_csv(cine.root / "activations.csv")
    truth = {c: (np.interp(res.times, t_steps, acts[c]) if c in acts else np.zeros_like(res.times))
             for c in res.controls}
    est = res.activations
    tru = np.column_stack([truth[c] for c in res.controls])
    err = est - tru
    per = {c: float(np.sqrt(np.mean(err[:, j] ** 2))) for j, c in enumerate(res.controls)}
    driven = [j for j, c in enumerate(res.controls) if c in acts and np.max(acts[c]) > 0]
    pattern_rmse = float(np.sqrt(np.mean(err[:, driven] ** 2))) if driven else float("nan")
    tf, taff, _ = cine.truth_fields()
    true_series = DisplacementSeries(tf[:n], taff, cine.times[:n])
    truth_paths = true_series.trajectories(markers).positions  # (F, m, 3) mm
    frame_times = series.times - series.times[0]
    idx = np.clip(np.searchsorted(res.times, frame_times - 1e-9), 0, len(res.times) - 1)
    mean, sd = res.summary(frame_times)
    vs_truth = np.linalg.norm(res.marker_positions[idx] - truth_paths, axis=2)[1:].mean(axis=0)
    target_err = float(np.linalg.norm(targets.positions - truth_paths, axis=2)[1:].mean())
    notes = []
    if missing:
        notes.append(f"controls not in the subject model, not estimated: {missing}")
    embed_gap = float(np.linalg.norm(embedded - markers, axis=1).max())
    stats = {"elements": float(subject.mesh_mm.n_elements), "nodes": float(subject.mesh_mm.n_nodes),
             "ndof": float(fe.ndof), "marker_embedding_gap_max_mm": embed_gap,
             **{f"registration_{k}": float(x) for k, x in subject.report.registration.items()
                if k in ("surface_distance_mean", "surface_distance_max", "min_jacobian_ratio")}}
    report(1.0, "done")
    return ImageInverseReport(res, markers, frame_times, truth_paths, truth,
                              float(np.sqrt(np.mean(err**2))), pattern_rmse, per, mean, sd,
                              float(vs_truth.mean()), float(vs_truth.std()), target_err, stats, seconds, opt,
                              len(res.flagged_steps), notes)


def plot_activations_vs_truth(rep: ImageInverseReport, path: StrPath | BinaryIO,
                              controls: Sequence[str] | None = None) -> None:
    """PNG (to a path or a binary stream) of the estimated (solid) and true (dashed) activations over
    time, one panel per control (default: the ones the truth drives, then the largest estimated others)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = rep.result
    if controls is None:
        driven = [c for c in res.controls if np.max(rep.truth_activations[c]) > 0]
        others = sorted((c for c in res.controls if c not in driven),
                        key=lambda c: -float(res.activations[:, res.controls.index(c)].max()))
        controls = [*driven, *others[: max(0, 9 - len(driven))]]
    k = len(controls)
    cols = 3
    rows = int(np.ceil(k / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(10, 2.2 * rows), sharex=True, squeeze=False)
    for ax, c in zip(axes.ravel(), controls, strict=False):
        j = res.controls.index(c)
        ax.plot(res.times, res.activations[:, j], color="tab:red", label="estimated")
        ax.plot(res.times, rep.truth_activations[c], "k--", label="truth")
        ax.set_title(f"{c}  (RMSE {rep.per_control_rmse[c]:.3f})", fontsize=9)
        ax.set_ylim(bottom=0)
    for ax in axes.ravel()[k:]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(f"activations from the images: RMSE {rep.activation_rmse:.3f} (all), "
                 f"{rep.pattern_rmse:.3f} (driven)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path if not isinstance(path, (str, Path)) else Path(path), format="png", dpi=90)
    plt.close(fig)


__all__ = ["ImageInverseOptions", "ImageInverseReport", "build_subject", "invert_from_images",
           "plot_activations_vs_truth", "read_activations_csv", "tongue_markers"]
