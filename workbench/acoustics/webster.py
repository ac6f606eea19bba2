"""Webster resonances in the frequency domain, with the curvature correction (Aalto et al.).

For the velocity potential Phi(s) on the centre line s in [0, L] (glottis at 0, lips at L):

    (lambda^2 / (c^2 Sigma^2) + lambda 2 pi alpha W / A) Phi = (1/A) d/ds (A dPhi/ds),

Sigma = (1 + eta^2 / 4)^-1/2 with eta = R kappa (R = sqrt(A / pi), kappa = centre-line curvature;
eta limited to ``ETA_MAX``),
W = R sqrt(R'^2 + (eta - 1)^2) (so 2 pi W is about the perimeter), alpha >= 0 a wall admittance (s/m);
Phi(L) = 0 at the lips; at the glottis either Phi'(0) = 0 (``glottis="closed"``) or the dissipative
lambda Phi - c Phi' = 0 (``glottis="absorbing"``). P1 finite elements on a fine subdivision of the
sections give K + lambda C + lambda^2 M = 0; without dissipation it is the symmetric problem
K Phi = w^2 M Phi (sparse shift-invert); with dissipation C is projected on the lowest lossless modes and
the small quadratic problem is solved exactly. Resonances are Im(lambda) / (2 pi).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.optimize import brentq
from scipy.sparse.linalg import eigsh

from workbench.acoustics.area import MIN_AREA, AreaFunction
from workbench.acoustics.chain import C_SOUND
from workbench.errors import ConvergenceError, InputError

log = logging.getLogger(__name__)

#: upper limit of eta = R kappa in the curvature correction (a section folds over itself at eta = 2)
ETA_MAX = 1.0


@dataclass(frozen=True)
class WebsterResult:
    """frequencies (n,) Hz; damping (n,) 1/s (-Re lambda, 0 when lossless); eigenvalues (n,) complex."""

    frequencies: np.ndarray
    damping: np.ndarray
    eigenvalues: np.ndarray


def _matrices(af: AreaFunction, c: float, elements_per_m: float, curvature: bool, alpha: float,
              glottis: str, time: float | None):
    areas = np.maximum(af.static_areas(time), MIN_AREA)
    m_sec = np.maximum(2, np.ceil(af.lengths * elements_per_m).astype(int))
    h = np.repeat(af.lengths / m_sec, m_sec)  # element lengths
    a = np.repeat(areas, m_sec)
    r = np.sqrt(a / np.pi)
    kap = np.repeat(af.curvature, m_sec) if (curvature and af.curvature is not None) else np.zeros_like(a)
    eta = r * kap
    if np.any(eta > ETA_MAX):
        log.info("curvature x radius up to %.2f; limited to %.1f (sections would fold over)", eta.max(), ETA_MAX)
        eta = np.minimum(eta, ETA_MAX)
    sigma2 = 1.0 / (1.0 + eta**2 / 4.0)
    # R' from the section-wise radii, at section joins only (a step): approximated by central differences
    rn = np.concatenate([[r[0]], 0.5 * (r[:-1] + r[1:]), [r[-1]]])
    dr = np.diff(rn) / h
    w = r * np.sqrt(dr**2 + (eta - 1.0) ** 2)
    ne = h.size
    nn = ne + 1
    ke = a / h
    me = a / (c**2 * sigma2) * h / 6.0
    ce = 2 * np.pi * alpha * w * h / 6.0

    def tri(e: np.ndarray, diag_w: float, off_w: float) -> sp.csc_matrix:
        d = np.zeros(nn)
        d[:-1] += diag_w * e
        d[1:] += diag_w * e
        return sp.diags([off_w * e, d, off_w * e], [-1, 0, 1], format="csc")

    k_mat = tri(ke, 1.0, -1.0)
    m_mat = tri(me, 2.0, 1.0)
    c_mat = tri(ce, 2.0, 1.0).tolil()
    if glottis == "absorbing":
        c_mat[0, 0] += a[0] / c
    elif glottis != "closed":
        raise InputError(f"unknown glottis condition {glottis!r}; use closed or absorbing", "glottis")
    free = np.arange(nn - 1)  # Phi(L) = 0
    c_mat = c_mat.tocsc()
    return k_mat[free][:, free], c_mat[free][:, free], m_mat[free][:, free]


def webster_resonances(area_function: AreaFunction, n: int = 4, *, c: float = C_SOUND, curvature: bool = True,
                       alpha: float = 0.0, glottis: Literal["closed", "absorbing"] = "closed",
                       elements_per_m: float = 2000.0, time: float | None = None) -> WebsterResult:
    """The ``n`` lowest Webster resonances of ``area_function`` (uses its ``curvature`` when present)."""
    if n < 1:
        raise InputError("must be >= 1", "n")
    if alpha < 0:
        raise InputError("must be >= 0", "alpha")
    k_mat, c_mat, m_mat = _matrices(area_function, c, elements_per_m, curvature, alpha, glottis, time)
    lossy = c_mat.nnz > 0 and abs(c_mat).sum() > 0
    n_eig = min(k_mat.shape[0] - 2, n if not lossy else max(4 * n, n + 8))
    vals, vecs = eigsh(k_mat, k=n_eig, M=m_mat, sigma=0.0, which="LM")
    order = np.argsort(vals)
    vals, vecs = vals[order], vecs[:, order]
    if not lossy:
        freqs = np.sqrt(np.maximum(vals[:n], 0.0)) / (2 * np.pi)
        return WebsterResult(freqs, np.zeros_like(freqs), 1j * 2 * np.pi * freqs)
    # dissipation projected on the lossless modes (M-orthonormal): lambda^2 I + lambda Cm + diag(w^2) = 0
    cm = vecs.T @ (c_mat @ vecs)
    q = vals.size
    a_big = np.block([[np.zeros((q, q)), np.eye(q)], [-np.diag(vals), -cm]])
    lam = sla.eigvals(a_big)
    lam = lam[np.isfinite(lam) & (lam.imag > 1.0)]
    if lam.size == 0:
        raise ConvergenceError("no oscillating Webster mode found (the tract is over-damped)")
    lam = lam[np.argsort(lam.imag)][:n]
    return WebsterResult(lam.imag / (2 * np.pi), -lam.real, lam)


def scaled_resonances(area_function: AreaFunction, reference: np.ndarray, *, n_match: int = 3,
                      **options) -> tuple[float, np.ndarray]:
    """SR: ``(factor, resonances)`` after scaling the centre-line length by ``factor`` so the ``n_match``
    lowest Webster resonances match ``reference`` (e.g. Helmholtz, Hz) on average (mean ratio 1)."""
    ref = np.asarray(reference, dtype=float)[:n_match]
    n_out = max(n_match, int(options.pop("n", n_match)))

    def mismatch(s: float) -> float:
        f = webster_resonances(area_function.scaled(s), n_match, **options).frequencies
        return float(np.mean(f / ref) - 1.0)

    lo, hi = 0.5, 2.0
    if mismatch(lo) * mismatch(hi) > 0:
        raise ConvergenceError("no length scaling in [0.5, 2] matches the reference resonances")
    s = brentq(mismatch, lo, hi, xtol=1e-8)
    return s, webster_resonances(area_function.scaled(s), n_out, **options).frequencies
