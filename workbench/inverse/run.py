"""Running inverse cases end to end: the built-in synthetic case and user data on a model."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from workbench.inverse.synthetic import PATTERN, SyntheticCase, default_markers, simulate_case
from workbench.inverse.tracking import InverseResult, TrackingController
from workbench.units import MM

log = logging.getLogger(__name__)

#: the bilateral tongue exciters estimated by default (thesis 4: bundles, bilateral symmetry)
TONGUE_EXCITERS = ("GGP", "GGM", "GGA", "STY", "HG", "TRANS", "VERT", "SL", "IL", "GH", "MH")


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


def _fresh_model():
    from workbench.anatomy.build import build_fe
    from workbench.anatomy.generic import default_model

    fe, handles = build_fe(default_model(), bones="fixed")
    return fe, handles


def run_synthetic(*, alpha: float = 1e-3, beta: float = 1e-3, noise_mm: float = 0.2, n_markers: int = 32,
                  h: float = 0.01, radius_mm: float = 2.0, controls: Sequence[str] = TONGUE_EXCITERS,
                  seed: int = 0, iterations: int = 3, n_frames: int = 26,
                  pattern: dict[str, tuple[float, float, float]] | None = None, progress: Callable[[float, str], None] | None = None) -> SyntheticReport:
    """Simulate the /@-gis/-like case on the built-in generic model and recover its activations."""
    report = progress or (lambda f, m: None)
    fe_true, _ = _fresh_model()
    t0 = time.perf_counter()
    case = simulate_case(fe_true, h=h, noise_mm=noise_mm, seed=seed, pattern=pattern, n_frames=n_frames,
                         progress=lambda f: report(0.3 * f, "forward simulation of the known pattern"))
    t_fwd = time.perf_counter() - t0
    fe, _ = _fresh_model()
    nodes_mm = fe.state.x / MM
    free = ~fe._fixed.any(axis=1)  # markers on moving tissue only
    left = np.flatnonzero((nodes_mm[:, 0] < -1.0) & free)
    markers = default_markers(nodes_mm, left, n_markers)
    for i in markers:
        fe.add_marker(fe.state.x[i])
    targets = case.series.trajectories(nodes_mm[markers], radius=radius_mm)
    ctl = TrackingController(fe, targets, list(controls), alpha=alpha, beta=beta, h=h,
                             iterations=iterations)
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
    idx = np.clip(np.searchsorted(res.times, case.frame_times - 1e-9), 0, len(res.times) - 1)
    truth_err = float(np.linalg.norm(res.marker_positions[idx] - true_paths, axis=2)[1:].mean())
    return SyntheticReport(case, res, list(res.controls), markers, float(np.sqrt(np.mean(err**2))), per, mean, sd,
                           truth_err, t_fwd, t_inv,
                           {"alpha": alpha, "beta": beta, "noise_mm": noise_mm, "h": h, "radius_mm": radius_mm})


def smoothness(activations: np.ndarray, h: float) -> float:
    """Mean absolute rate of change of the activations, 1/s (lower = smoother)."""
    return float(np.mean(np.abs(np.diff(activations, axis=0))) / h)


__all__ = ["PATTERN", "TONGUE_EXCITERS", "SyntheticReport", "run_synthetic", "smoothness"]
