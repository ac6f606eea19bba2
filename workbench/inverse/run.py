"""Running inverse cases end to end: the built-in synthetic case and user data on a model."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from workbench.errors import InputError
from workbench.inverse.motion import PointTrajectories
from workbench.inverse.synthetic import PATTERN, SyntheticCase, default_markers, simulate_case
from workbench.inverse.tracking import InverseResult, TrackingController
from workbench.units import MM

log = logging.getLogger(__name__)

#: the bilateral tongue exciters estimated by default (thesis 4: bundles, bilateral symmetry)
TONGUE_EXCITERS = ("GGP", "GGM", "GGA", "STY", "HG", "TRANS", "VERT", "SL", "IL", "GH", "MH")
#: all bilateral jaw-hyoid muscle groups of the coupled model (openers AD, IP, SP; closers AT, MT, PT, SM,
#: DM, MP; PD and SH on the hyoid)
ALL_JAW_EXCITERS = ("AD", "IP", "SP", "AT", "MT", "PT", "SM", "DM", "MP", "PD", "SH")
#: the jaw-hyoid groups estimated by default: one per direction of pull (the six closers act alike on the
#: tracked bone points, so from motion alone only their sum is determined)
JAW_EXCITERS = ("AD", "IP", "AT", "PT", "PD", "SH")
#: the coupled synthetic case: a tongue exciter, a jaw opener and a jaw closer (peak, frame, width)
JAW_PATTERN: dict[str, tuple[float, float, float]] = {
    "STY": (0.10, 12.0, 2.5),
    "GGP": (0.15, 16.0, 3.0),
    "AD": (0.06, 8.0, 3.0),  # jaw opening and hyoid forward for /@/
    "AT": (0.05, 18.0, 2.5),  # closing towards /i/ and /s/
}
#: bone points tracked with the tongue markers in the coupled case (model landmarks)
BONE_POINTS = ("lower_incisor", "hyoidRef")


@dataclass
class SyntheticReport:
    case: SyntheticCase
    result: InverseResult
    controls: list[str]
    marker_nodes: np.ndarray
    activation_rmse: float  #: over all controls and steps
    per_control_rmse: dict[str, float]
    tracking_mean: float  #: mm, mean of per-marker mean errors at the frames (Table 4.2)
    tracking_sd: float
    truth_error_mean: float  #: mm, model markers vs the noise-free true paths
    seconds_forward: float
    seconds_inverse: float
    settings: dict[str, float] = field(default_factory=dict)
    body_points: list[str] = field(default_factory=list)  #: tracked bone landmarks (after the markers)
    tongue_tracking: tuple[float, float] = (0.0, 0.0)  #: mm, mean +- sd over the tongue markers only
    bone_tracking: tuple[float, float] | None = None  #: mm, over the bone points only


def _fresh_model(bones: str = "fixed"):
    from workbench.anatomy.build import build_fe
    from workbench.anatomy.generic import default_model

    fe, handles = build_fe(default_model(), bones=bones)
    return fe, handles


def movable_nodes(fe) -> np.ndarray:
    """(n,) bool: nodes that can move (not fixed, not attached to a fixed body such as the maxilla)."""
    free = ~fe._fixed.any(axis=1)
    att = np.asarray(fe._attached)
    dynamic = np.array([b.dynamic for b in fe.bodies] + [False], dtype=bool)
    on_static = (att >= 0) & ~dynamic[np.where(att >= 0, att, len(fe.bodies))]
    return free & ~on_static  # type: ignore[no-any-return]


def run_synthetic(*, alpha: float = 1e-3, beta: float = 1e-3, noise_mm: float = 0.2, n_markers: int = 32,
                  h: float = 0.01, radius_mm: float = 2.0, controls: Sequence[str] | None = None,
                  seed: int = 0, iterations: int = 3, n_frames: int = 26,
                  pattern: dict[str, tuple[float, float, float]] | None = None,
                  progress: Callable[[float, str], None] | None = None, with_jaw: bool = False,
                  body_points: Sequence[str] | None = None, reuse_columns: bool | None = None) -> SyntheticReport:
    """Simulate the /@-gis/-like case on the built-in generic model and recover its activations.

    ``with_jaw``: on the coupled tongue-jaw-hyoid model (mandible and hyoid rigid bodies, TMJ and bite
    stop, the jaw-hyoid muscles), with :data:`JAW_PATTERN` and the controls ``TONGUE_EXCITERS +
    JAW_EXCITERS`` by default; the bone landmarks ``body_points`` (default :data:`BONE_POINTS`) are
    tracked too, as point paths with the same noise. Without it: the tongue with fixed attachments,
    :data:`PATTERN` and ``TONGUE_EXCITERS``. ``reuse_columns`` (default: with the jaw) as in
    :class:`~workbench.inverse.tracking.TrackingController`.
    """
    report = progress or (lambda f, m: None)
    bones = "coupled" if with_jaw else "fixed"
    if controls is None:
        controls = (*TONGUE_EXCITERS, *JAW_EXCITERS) if with_jaw else TONGUE_EXCITERS
    if pattern is None and with_jaw:
        pattern = JAW_PATTERN
    bpts = list(BONE_POINTS if body_points is None and with_jaw else (body_points or ()))
    fe_true, hd_true = _fresh_model(bones)
    refs = [hd_true.landmark_refs[b] for b in bpts if b in hd_true.landmark_refs]
    if len(refs) != len(bpts) or any(kind != "body" for kind, _ in refs):
        raise InputError(f"body points must be landmarks on moving bones, got {bpts}", "body_points")

    def bone_points(fe_model) -> np.ndarray:
        lm = hd_true.landmark_positions(fe_model)
        return np.array([lm[b] for b in bpts]).reshape(-1, 3)

    t0 = time.perf_counter()
    case = simulate_case(fe_true, h=h, noise_mm=noise_mm, seed=seed, pattern=pattern, n_frames=n_frames,
                         progress=lambda f: report(0.3 * f, "forward simulation of the known pattern"),
                         points=bone_points if bpts else None)
    t_fwd = time.perf_counter() - t0
    fe, hd = _fresh_model(bones)
    nodes_mm = fe.state.x / MM
    left = np.flatnonzero((nodes_mm[:, 0] < -1.0) & movable_nodes(fe))
    markers = default_markers(nodes_mm, left, n_markers)
    for i in markers:
        fe.add_marker(fe.state.x[i])
    targets = case.series.trajectories(nodes_mm[markers], radius=radius_mm)
    body_refs: list[tuple[str, np.ndarray]] = []
    if bpts:
        assert case.point_paths is not None
        rng = np.random.default_rng(seed + 1)
        noisy = case.point_paths + rng.normal(scale=noise_mm, size=case.point_paths.shape)
        noisy[0] = case.point_paths[0]
        targets = PointTrajectories(np.concatenate([targets.positions, noisy], axis=1), targets.times)
        rest = hd.landmark_positions(fe)
        body_refs = [(hd.body_names[int(hd.landmark_refs[b][1][0])], rest[b]) for b in bpts]
    ctl = TrackingController(fe, targets, list(controls), alpha=alpha, beta=beta, h=h,
                             iterations=iterations, body_points=body_refs,
                             reuse_columns=with_jaw if reuse_columns is None else reuse_columns)
    t0 = time.perf_counter()
    res = ctl.run(progress=lambda f: report(0.3 + 0.7 * f, "inverse simulation"))
    t_inv = time.perf_counter() - t0
    truth = np.zeros_like(res.activations)
    for j, c in enumerate(res.controls):
        if c in case.true_activations:
            truth[:, j] = np.interp(res.times, case.step_times, case.true_activations[c])
    err = res.activations - truth
    per = {c: float(np.sqrt(np.mean(err[:, j] ** 2))) for j, c in enumerate(res.controls)}
    mean, sd = res.summary(case.frame_times)
    true_paths = case.node_paths[:, markers]  # (F, nm, 3) mm at the frames
    if bpts:
        assert case.point_paths is not None
        true_paths = np.concatenate([true_paths, case.point_paths], axis=1)
    idx = np.clip(np.searchsorted(res.times, case.frame_times - 1e-9), 0, len(res.times) - 1)
    truth_err = float(np.linalg.norm(res.marker_positions[idx] - true_paths, axis=2)[1:].mean())
    per_point = res.frame_errors(case.frame_times)[1:].mean(axis=0)  # (nm + nb,) mm
    tongue = per_point[:len(markers)]
    bone = per_point[len(markers):]
    return SyntheticReport(case, res, list(res.controls), markers, float(np.sqrt(np.mean(err**2))), per, mean, sd,
                           truth_err, t_fwd, t_inv,
                           {"alpha": alpha, "beta": beta, "noise_mm": noise_mm, "h": h, "radius_mm": radius_mm},
                           bpts, (float(tongue.mean()), float(tongue.std())),
                           (float(bone.mean()), float(bone.std())) if len(bone) else None)


def smoothness(activations: np.ndarray, h: float) -> float:
    """Mean absolute rate of change of the activations, 1/s (lower = smoother)."""
    return float(np.mean(np.abs(np.diff(activations, axis=0))) / h)


__all__ = ["ALL_JAW_EXCITERS", "BONE_POINTS", "JAW_EXCITERS", "JAW_PATTERN", "PATTERN", "TONGUE_EXCITERS", "SyntheticReport", "run_synthetic", "smoothness"]
