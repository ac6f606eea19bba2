"""Built-in profile similarity measures (``similarity_measures`` extension point).

Both take ``reference (n, L)`` (one intensity profile per vertex) and ``windows (n, k, L)`` (k candidate
profiles per vertex, e.g. shifts along the normal) and return ``(n, k)`` float64 scores where higher
means more similar. NaN in an input profile gives NaN for that score.
"""

from __future__ import annotations

import numpy as np

from workbench.errors import InputError


def _check(reference: np.ndarray, windows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = np.asarray(reference, dtype=np.float64)
    w = np.asarray(windows, dtype=np.float64)
    if r.ndim != 2 or w.ndim != 3 or w.shape[0] != r.shape[0] or w.shape[2] != r.shape[1]:
        raise InputError(
            f"expected reference (n, L) and windows (n, k, L), got {r.shape} and {w.shape}", "profiles"
        )
    if r.shape[1] < 2:
        raise InputError("profiles need at least 2 samples", "profiles")
    return r, w


class NormalizedCrossCorrelation:
    """Pearson correlation of each window with its reference, in [-1, 1].

    A flat profile (variance below ``rel_tol`` times the squared mean magnitude, or exactly zero) has
    no defined correlation: its scores are NaN.
    """

    name = "ncc"

    def __init__(self, rel_tol: float = 1e-12) -> None:
        self.rel_tol = rel_tol

    def score(self, reference: np.ndarray, windows: np.ndarray) -> np.ndarray:
        r, w = _check(reference, windows)
        rc = r - r.mean(axis=1, keepdims=True)
        wc = w - w.mean(axis=2, keepdims=True)
        rr = np.einsum("nl,nl->n", rc, rc)
        ww = np.einsum("nkl,nkl->nk", wc, wc)
        rw = np.einsum("nl,nkl->nk", rc, wc)
        scale_r = np.einsum("nl,nl->n", r, r) / r.shape[1]
        scale_w = np.einsum("nkl,nkl->nk", w, w) / w.shape[2]
        flat_r = rr <= self.rel_tol * np.maximum(scale_r, 1e-300) * r.shape[1]
        flat_w = ww <= self.rel_tol * np.maximum(scale_w, 1e-300) * w.shape[2]
        with np.errstate(invalid="ignore", divide="ignore"):
            out = rw / np.sqrt(rr[:, None] * ww)
        out[flat_r[:, None] | flat_w] = np.nan
        return np.clip(out, -1.0, 1.0)


class SumOfSquaredDifferences:
    """Negative mean squared difference, ``-mean((window - reference)^2)`` (0 = identical).

    Defined for flat profiles too; only NaN inputs give NaN.
    """

    name = "ssd"

    def score(self, reference: np.ndarray, windows: np.ndarray) -> np.ndarray:
        r, w = _check(reference, windows)
        d = w - r[:, None, :]
        return -np.einsum("nkl,nkl->nk", d, d) / r.shape[1]


NCC = NormalizedCrossCorrelation()
SSD = SumOfSquaredDifferences()
