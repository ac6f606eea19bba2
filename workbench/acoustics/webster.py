"""Webster resonances in the frequency domain, with the curvature correction (Aalto et al.).

For the velocity potential Phi(s) on the centre line s in [0, L] (glottis at 0, lips at L):

    (lambda^2 / (c^2 Sigma^2) + lambda 2 pi alpha W / A) Phi = (1/A) d/ds (A dPhi/ds),

Sigma = (1 + eta^2 / 4)^-1/2 with eta = R kappa (R = sqrt(A / pi), kappa = centre-line curvature;
eta limited to ``ETA_MAX``),
W = R sqrt(R'^2 + (eta - 1)^2) (so 2 pi W is about the perimeter), alpha >= 0 a wall admittance (s/m);
Phi(L) = 0 at the lips (``lips="open"``, or Phi'(L) = 0 with ``lips="closed"``); at the glottis either
Phi'(0) = 0 (``glottis="closed"``) or the dissipative lambda Phi - c Phi' = 0 (``glottis="absorbing"``).
Yielding walls (``wall``, :mod:`workbench.acoustics.walls`) add the wall's normal displacement Xi(s),
driven by the pressure -rho lambda Phi through the specific impedance per unit area:

    lambda^2 A Phi / (c^2 Sigma^2) = (A Phi')' + lambda S Xi,   (M_w lambda^2 + R_w lambda + K_w) Xi = -rho lambda Phi,

with S the wall area per unit length of the wall model (``WallImpedance.wall_area``; the same as the chain
matrix and the time-domain model). P1 finite
elements on a fine subdivision of the sections give K + lambda C + lambda^2 M (+ the wall); without
dissipation or walls it is the symmetric problem K Phi = w^2 M Phi (sparse shift-invert); otherwise Phi
(and Xi, which is proportional to Phi node by node) is expanded on the lowest lossless modes and the small
problem, linear in lambda after adding lambda Phi, Xi and lambda Xi as unknowns, is solved exactly.
Resonances are Im(lambda) / (2 pi).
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
from workbench.acoustics.chain import C_SOUND, RHO_AIR
from workbench.acoustics.walls import WallImpedance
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
              glottis: str, time: float | None, lips: str = "open", wall: WallImpedance | None = None):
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
    s_wall = 2 * np.pi * r if wall is None else wall.wall_area(a)
    se = s_wall * h / 6.0  # wall-area-weighted mass matrix of the wall term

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
    if lips not in ("open", "closed"):
        raise InputError(f"unknown lips condition {lips!r}; use open or closed", "lips")
    free = np.arange(nn - 1) if lips == "open" else np.arange(nn)  # Phi(L) = 0 at open lips
    c_mat = c_mat.tocsc()
    w_mat = tri(se, 2.0, 1.0)
    return k_mat[free][:, free], c_mat[free][:, free], m_mat[free][:, free], w_mat[free][:, free]


def webster_resonances(area_function: AreaFunction, n: int = 4, *, c: float = C_SOUND, curvature: bool = True,
                       alpha: float = 0.0, glottis: Literal["closed", "absorbing"] = "closed",
                       lips: Literal["open", "closed"] = "open", wall: WallImpedance | None = None,
                       rho: float = RHO_AIR, n_modes: int | None = None, elements_per_m: float = 2000.0,
                       time: float | None = None) -> WebsterResult:
    """The ``n`` lowest Webster resonances of ``area_function`` (uses its ``curvature`` when present).

    ``wall``: yielding walls (None: rigid); ``n_modes``: lossless modes of the expansion when there is
    dissipation or a wall (default max(4 n, n + 8), 48 at least with a wall).
    """
    if n < 1:
        raise InputError("must be >= 1", "n")
    if alpha < 0:
        raise InputError("must be >= 0", "alpha")
    if wall is not None and wall.mass <= 0:
        raise InputError("Webster resonances need a wall mass > 0", "wall.mass")
    k_mat, c_mat, m_mat, w_mat = _matrices(area_function, c, elements_per_m, curvature, alpha, glottis, time, lips,
                                            wall)
    lossy = (c_mat.nnz > 0 and abs(c_mat).sum() > 0) or wall is not None
    q_default = max(4 * n, n + 8, 48 if wall is not None else 0)
    n_rigid = n + (1 if lips == "closed" else 0)  # closed lips: the uniform mode at 0 Hz comes first
    n_eig = min(k_mat.shape[0] - 2, n_rigid if not lossy else (n_modes or q_default))
    vals, vecs = eigsh(k_mat, k=n_eig, M=m_mat, sigma=-1.0, which="LM")
    order = np.argsort(vals)
    vals, vecs = vals[order], vecs[:, order]
    if not lossy:
        keep = vals > (2 * np.pi) ** 2  # a closed-closed tube's uniform mode (0 Hz) is no resonance
        freqs = np.sqrt(vals[keep][:n]) / (2 * np.pi)
        if freqs.size < n:
            freqs = np.concatenate([freqs, np.full(n - freqs.size, np.nan)])
        return WebsterResult(freqs, np.zeros_like(freqs), 1j * 2 * np.pi * freqs)
    # dissipation projected on the lossless modes (M-orthonormal): lambda^2 I + lambda Cm + diag(w^2) = 0,
    # with walls + lambda Wm xi = 0 and M_w lambda^2 xi + R_w lambda xi + K_w xi = -rho lambda a
    cm = vecs.T @ (c_mat @ vecs)
    q = vals.size
    z, eye = np.zeros((q, q)), np.eye(q)
    if wall is None:
        a_big = np.block([[z, eye], [-np.diag(vals), -cm]])
    else:
        wm = vecs.T @ (w_mat @ vecs)
        mw, rw, kw = wall.mass, wall.resistance, wall.stiffness
        a_big = np.block([[z, eye, z, z],
                          [-np.diag(vals), -cm, z, wm],
                          [z, z, z, eye],
                          [z, -rho / mw * eye, -kw / mw * eye, -rw / mw * eye]])
    if wall is None:
        lam = sla.eigvals(a_big)
    else:
        # keep the modes of the air: the wall's own (mass-spring) modes hold nearly all their energy in the
        # wall; energies rho (|b|^2 + a^H diag(w^2) a) / 2 and (M_w eta^H Wm eta + K_w xi^H Wm xi) / 2
        lam, vec = sla.eig(a_big)
        a_, b_, xi, eta = vec[:q], vec[q:2 * q], vec[2 * q:3 * q], vec[3 * q:]
        e_air = rho * (np.sum(np.abs(b_) ** 2, axis=0) + np.sum(vals[:, None] * np.abs(a_) ** 2, axis=0))
        e_wall = (mw * np.real(np.sum(eta.conj() * (wm @ eta), axis=0))
                  + kw * np.real(np.sum(xi.conj() * (wm @ xi), axis=0)))
        lam = lam[e_air >= 0.5 * e_wall]  # at least a third of the energy in the air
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
