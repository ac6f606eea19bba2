"""The tracked segmentation and fields against a cine phantom's truth, per frame.

- Dice (%) of the tracked surface rasterised on the truth label grid against the truth tongue label;
- MHD (mm, vertex-to-surface both ways, :func:`workbench.segmentation.metrics.mhd`) against the truth
  tongue surface;
- field error (mm): |u_est(X) - u_true(X)| at the truth grid's points X inside the frame-0 truth tongue
  (the estimate sampled trilinearly there), its mean and 95th percentile; next to it the same of
  |u_true| (the error of assuming no motion), for scale.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from workbench.errors import InputError
from workbench.inverse.motion import DisplacementSeries
from workbench.tracking.cinedata import CineFolder
from workbench.types import FloatArray, IntArray


def surface_scores(cine: CineFolder, frame: int, vertices: FloatArray, faces: IntArray) -> dict[str, float]:
    """{"dice" %, "mhd" mm} of one frame's tracked surface against the truth."""
    from workbench.imaging.phantom.cine import TONGUE
    from workbench.segmentation import metrics as M

    lab = cine.labels(frame)
    seg = M.rasterize(vertices, faces, lab)
    tv, tf = cine.tongue(frame)
    return {"dice": 100.0 * M.dice(seg.data, (np.asarray(lab.data) == TONGUE).astype(np.uint8)),
            "mhd": M.mhd(vertices, tv, faces, tf)}


def field_errors(estimate: DisplacementSeries, truth: FloatArray, truth_affine: FloatArray,
                 truth_inside: np.ndarray) -> list[dict[str, float]]:
    """Per frame {"field_mean", "field_p95", "motion_mean", "motion_p95"} (mm) inside the truth tongue.

    truth: (F, I, J, K, 3) mm; truth_affine (4, 4); truth_inside (I, J, K) bool.
    """
    t = np.asarray(truth, dtype=np.float64)
    if t.shape[0] != estimate.n_frames or t.shape[1:4] != np.asarray(truth_inside).shape:
        raise InputError(f"truth fields {t.shape} do not fit the estimate's {estimate.n_frames} frames "
                         f"or the mask {np.asarray(truth_inside).shape}", "truth")
    ijk = np.argwhere(truth_inside)
    pts = ijk @ truth_affine[:3, :3].T + truth_affine[:3, 3]
    out = []
    for f in range(t.shape[0]):
        est = estimate.sample_field(estimate.fields[f], pts)
        true = t[f][truth_inside]
        err = np.linalg.norm(np.nan_to_num(est, nan=0.0) - true, axis=1)
        mot = np.linalg.norm(true, axis=1)
        out.append({"field_mean": float(err.mean()), "field_p95": float(np.percentile(err, 95)),
                    "motion_mean": float(mot.mean()), "motion_p95": float(np.percentile(mot, 95)),
                    "outside_estimate": int(np.isnan(est).any(axis=1).sum())})
    return out


def evaluate(cine: CineFolder, vertices: FloatArray, faces: IntArray, estimate: DisplacementSeries,
             frames: Sequence[int] | None = None, workers: int = 1) -> list[dict[str, Any]]:
    """One row per frame: frame, time, Dice, MHD and the field errors (see the module docstring).

    vertices: (F, n, 3) mm tracked surfaces; the frames are scored as a batch (``workers`` threads).
    """
    x = np.asarray(vertices, dtype=np.float64)
    sel = list(range(x.shape[0])) if frames is None else [int(f) for f in frames]
    with ThreadPoolExecutor(max_workers=max(1, int(workers))) as pool:
        scores = list(pool.map(lambda f: surface_scores(cine, f, x[f], faces), sel))
    tf, taff, tin = cine.truth_fields()
    ferr = field_errors(estimate, tf[: x.shape[0]], taff, tin)
    times = cine.times
    return [{"frame": f, "time_s": float(times[f]), **s, **ferr[f]} for f, s in zip(sel, scores, strict=True)]
