"""Initial posture for a second utterance (thesis 4): rigid alignment, then an inverse solve to it.

The subject's head moves between acquisitions, so the first frame of a new utterance is first aligned
rigidly to the model's markers (least-squares proper rotation and translation, Kabsch); the aligned
points then become a constant target that the tracking controller reaches by activating the muscles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from workbench.errors import InputError
from workbench.inverse.motion import PointTrajectories
from workbench.inverse.tracking import InverseResult, TrackingController
from workbench.types import FloatArray
from workbench.units import MM


def rigid_fit(src: np.ndarray, dst: np.ndarray) -> tuple[FloatArray, FloatArray]:
    """(R (3, 3), t (3,)) with det R = +1 minimising sum |R src_i + t - dst_i|^2."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise InputError("a rigid fit needs two matching (n >= 3, 3) point sets", "points")
    ms, md = src.mean(0), dst.mean(0)
    u, _, vt = np.linalg.svd((dst - md).T @ (src - ms))
    d = np.sign(np.linalg.det(u @ vt))
    r = u @ np.diag([1.0, 1.0, d]) @ vt
    return r, md - r @ ms


@dataclass
class PostureResult:
    rotation: FloatArray  #: (3, 3) data frame -> model frame
    translation: FloatArray  #: (3,) mm
    rigid_residual: float  #: mm, RMS after the rigid fit (the shape change left to the muscles)
    result: InverseResult  #: the solve that reaches the aligned posture
    final_error: float  #: mm, mean marker error at the end


def reach_posture(model, first_frame_mm: np.ndarray, controls: Sequence[str], *, duration: float = 0.3,
                  alpha: float = 1e-3, beta: float = 1e-3, h: float = 0.01,
                  rigid_subset: Sequence[int] | None = None,
                  body_points: Sequence[tuple[str, Sequence[float] | np.ndarray]] = (),
                  reference: tuple[np.ndarray, np.ndarray] | None = None, iterations: int = 3,
                  reuse_columns: bool = False) -> PostureResult:
    """Align the new utterance's first-frame points (np, 3) mm to the model, then reach them.

    first_frame_mm: the markers' points, then those of ``body_points`` (np = markers + body points).
    body_points: tracked points on the model's rigid bodies, (body name, world position (3,) m at the
        model's current state), e.g. the lower incisor on the coupled model's mandible (as in
        :class:`~workbench.inverse.tracking.TrackingController`).
    rigid_subset: indices of the tracked points used for the rigid fit (default all). Points near the
        bony attachments deform least, so they separate head motion from the shape change best.
    reference: (model points (k, 3) mm, the same points seen in the first frame (k, 3) mm), k >= 3
        head-fixed points (the upper incisor, the palate, the skull base) to fit the head motion to
        instead of tracked points: on the coupled model the mandible and hyoid move, so only such points
        tell the head's motion from the jaw's. ``rigid_subset`` must then be None.
    iterations, reuse_columns: as in :class:`~workbench.inverse.tracking.TrackingController`.
    Returns the rigid transform (apply it to the whole new utterance's data) and the inverse solve.
    """
    x_model = model.marker_positions() / MM
    if body_points:
        x_model = np.concatenate([x_model, np.array([np.asarray(w, dtype=np.float64) for _, w in body_points])
                                  .reshape(-1, 3) / MM])
    pts = np.asarray(first_frame_mm, dtype=np.float64)
    if pts.shape != x_model.shape:
        raise InputError(f"{pts.shape[0] if pts.ndim == 2 else pts.shape} points for {x_model.shape[0]} markers "
                         "and body points", "first frame")
    if reference is not None:
        if rigid_subset is not None:
            raise InputError("give either reference points or a rigid subset of the tracked points", "reference")
        ref_model, ref_seen = (np.asarray(a, dtype=np.float64) for a in reference)
        r, t = rigid_fit(ref_seen, ref_model)
    else:
        sub = np.arange(len(pts)) if rigid_subset is None else np.asarray(rigid_subset, dtype=np.int64)
        r, t = rigid_fit(pts[sub], x_model[sub])
    aligned = pts @ r.T + t
    rms = float(np.sqrt(np.mean(np.sum((aligned - x_model) ** 2, axis=1))))
    n = max(2, int(round(duration / h)) + 1)
    times = np.linspace(0.0, duration, n)
    # move toward the aligned posture smoothly (half-cosine), then hold it
    w = 0.5 - 0.5 * np.cos(np.pi * np.clip(times / (0.6 * duration), 0, 1))
    path = x_model[None] + w[:, None, None] * (aligned - x_model)[None]
    ctl = TrackingController(model, PointTrajectories(path, times), controls, alpha=alpha, beta=beta, h=h,
                             body_points=body_points, iterations=iterations, reuse_columns=reuse_columns)
    res = ctl.run(duration)
    final = float(np.linalg.norm(res.marker_positions[-1] - aligned, axis=1).mean())
    return PostureResult(r, t, rms, res, final)
