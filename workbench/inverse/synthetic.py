"""A built-in ground-truth case: a /@-gis/-like utterance simulated on the generic model.

A known activation pattern of the bilateral tongue exciters is forward-simulated (backward Euler,
h = 10 ms) over 26 image frames (TR 36 ms); the tissue motion is sampled as displacement fields
relative to the first frame on a 2 mm grid with added noise, as a tagged-MRI motion estimator would
export them. The inverse solver then has to recover the activations from those fields alone. On the
coupled tongue-jaw-hyoid model the pattern may include jaw-hyoid muscles, and points on the bones
(incisor, hyoid) are recorded as point paths alongside (:func:`simulate_case` ``points``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.interpolate import LinearNDInterpolator
from scipy.spatial import cKDTree

from workbench.inverse.motion import DisplacementSeries
from workbench.types import FloatArray
from workbench.units import MM

N_FRAMES = 26
FRAME_INTERVAL = 0.036  #: s (TR of the thesis' cine/tagged acquisition)
#: frames of the sounds @, g, i, s (thesis Table 4.1, speaker A)
SOUND_FRAMES = {"@": 8, "g": 12, "i": 16, "s": 21}

#: exciter -> (peak activation, frame of the peak, width in frames): a plausible pattern, not a measurement
PATTERN: dict[str, tuple[float, float, float]] = {
    "STY": (0.10, 12.0, 2.5),  # dorsum up and back for /g/
    "GGP": (0.15, 16.0, 3.0),  # tongue body forward and up for /i/
    "GGA": (0.08, 20.0, 2.5),  # blade down for /s/
    "SL": (0.10, 21.0, 2.0),  # tip up for an apical /s/
    "TRANS": (0.05, 18.0, 4.0),  # narrowing through /i/-/s/
    "HG": (0.04, 9.0, 2.5),  # slight retraction at /@/
}


def activation_pattern(t: np.ndarray | float, pattern: dict[str, tuple[float, float, float]] | None = None
                       ) -> dict[str, np.ndarray]:
    """Exciter -> activation at times t (s): Gaussian bumps at the given frames."""
    pat = PATTERN if pattern is None else pattern
    tt = np.asarray(t, dtype=np.float64)
    return {k: peak * np.exp(-0.5 * ((tt / FRAME_INTERVAL - f) / w) ** 2) for k, (peak, f, w) in pat.items()}


def default_markers(nodes: np.ndarray, candidates: np.ndarray, n: int = 32) -> np.ndarray:
    """``n`` node indices spread over ``candidates`` by farthest-point sampling (deterministic)."""
    cand = np.asarray(candidates)
    pts = nodes[cand]
    chosen = [int(np.argmin(np.linalg.norm(pts - pts.mean(0), axis=1)))]
    d = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    for _ in range(n - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(pts - pts[i], axis=1))
    return cand[np.array(chosen)]


@dataclass
class SyntheticCase:
    """The ground truth: frame times, true activations at the step times, node paths and the fields."""

    frame_times: FloatArray  #: (26,) s
    step_times: FloatArray  #: (S + 1,) s
    true_activations: dict[str, FloatArray]  #: exciter -> (S + 1,)
    node_paths: FloatArray  #: (F, n, 3) mm at the frame times
    series: DisplacementSeries  #: noisy displacement fields (mm)
    noise_mm: float
    point_paths: FloatArray | None = None  #: (F, k, 3) mm of the recorded extra points (e.g. bone landmarks)


def fields_from_nodes(rest: np.ndarray, paths: np.ndarray, spacing: float = 2.0, noise: float = 0.0,
                      seed: int = 0) -> DisplacementSeries:
    """Displacement fields (mm) on a grid covering ``rest`` (n, 3) mm from node paths (F, n, 3) mm.

    Inside the tissue the field interpolates the node displacements linearly (Delaunay); outside it takes
    the nearest node's displacement; Gaussian noise of SD ``noise`` mm is added to every component.
    """
    lo = rest.min(0) - 2 * spacing
    hi = rest.max(0) + 2 * spacing
    shape = tuple(int(s) for s in np.ceil((hi - lo) / spacing).astype(int) + 1)
    aff = np.diag([spacing, spacing, spacing, 1.0])
    aff[:3, 3] = lo
    ijk = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1).reshape(-1, 3)
    grid = ijk * spacing + lo
    rng = np.random.default_rng(seed)
    tree = cKDTree(rest)
    _, nn = tree.query(grid)
    interp = LinearNDInterpolator(rest, np.zeros((len(rest), 3)))
    fields = np.zeros((len(paths), *shape, 3))
    for f in range(len(paths)):
        disp = paths[f] - rest
        interp.values = np.ascontiguousarray(disp, dtype=np.float64)
        u = interp(grid)
        bad = ~np.isfinite(u[:, 0])
        u[bad] = disp[nn[bad]]
        if noise > 0 and f > 0:
            u = u + rng.normal(scale=noise, size=u.shape)
        fields[f] = u.reshape(*shape, 3)
    return DisplacementSeries(fields, aff, np.arange(len(paths)) * FRAME_INTERVAL)


def simulate_case(fe, h: float = 0.01, noise_mm: float = 0.2, seed: int = 0,
                  pattern: dict[str, tuple[float, float, float]] | None = None, n_frames: int = N_FRAMES,
                  progress=None, points: Callable[[Any], np.ndarray] | None = None) -> SyntheticCase:
    """Forward-simulate the pattern on the FE model ``fe`` (its state advances) and sample the fields.

    ``points(fe)`` -> (k, 3) m, if given, is recorded at every step too (e.g. incisor and hyoid points on
    the bones, which tagged MRI of the tongue does not cover); their noise-free paths at the frame times
    are ``point_paths``.
    """
    from workbench.fem import step

    duration = (n_frames - 1) * FRAME_INTERVAL
    n_steps = int(round(duration / h))
    step_times = fe.state.time + h * np.arange(n_steps + 1)
    t0 = step_times[0]
    truth = activation_pattern(step_times - t0, pattern)
    for k in truth:
        if k not in fe.control_names:
            raise KeyError(f"the model has no control {k!r}")
    frame_times = np.arange(n_frames) * FRAME_INTERVAL
    x_steps = [fe.state.x.copy()]
    p_steps = [] if points is None else [np.asarray(points(fe), dtype=np.float64).copy()]
    for n in range(n_steps):
        step(fe, h, {c: float(v[n + 1]) for c, v in truth.items()})
        x_steps.append(fe.state.x.copy())
        if points is not None:
            p_steps.append(np.asarray(points(fe), dtype=np.float64).copy())
        if progress is not None:
            progress((n + 1) / n_steps)
    xs = np.asarray(x_steps) / MM  # (S + 1, n, 3) mm
    # node paths at the frame times (linear between the 10 ms steps)
    paths = _at_frames(xs, step_times - t0, frame_times)
    series = fields_from_nodes(xs[0], paths, noise=noise_mm, seed=seed)
    ppaths = None if points is None else _at_frames(np.asarray(p_steps) / MM, step_times - t0, frame_times)
    return SyntheticCase(frame_times, step_times - t0, truth, paths, series, noise_mm, ppaths)


def _at_frames(xs: np.ndarray, step_times: np.ndarray, frame_times: np.ndarray) -> FloatArray:
    """(F, n, 3) positions at the frame times from (S + 1, n, 3) at the step times (linear in between)."""
    flat = xs.reshape(len(xs), -1)
    out = np.stack([np.interp(frame_times, step_times, flat[:, j]) for j in range(flat.shape[1])], axis=1)
    return out.reshape(len(frame_times), *xs.shape[1:])
