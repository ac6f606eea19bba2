"""Compiled element kernel (numba): energy, nodal forces and tangent of a block of elements.

Same formulation as :func:`workbench.fem.materials.invariant_kernel` (which stays the vectorised
reference): invariants of C = F^T F, isochoric Mooney-Rivlin, bulk term per element (mean dilatation) or
per quadrature point, Blemker fibre term on the isochoric fibre stretch. Used for the tangent, where the
vectorised NumPy version allocates large temporaries per quadrature point.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

_VI = np.array([0, 1, 2, 0, 1, 0])
_VJ = np.array([0, 1, 2, 1, 2, 2])


@njit(cache=True)
def _active(r: float) -> tuple[float, float, float]:
    if 0.4 <= r <= 0.6:
        return 9.0 * (r - 0.4) ** 2, 3.0 * (r - 0.4) ** 3, 18.0 * (r - 0.4)
    f14 = 0.024 + 0.8 + 4.0 / 3.0 * (-0.128)
    if 0.6 < r < 1.4:
        return 1.0 - 4.0 * (1.0 - r) ** 2, 0.024 + (r - 0.6) + 4.0 / 3.0 * ((1.0 - r) ** 3 - 0.064), 8.0 * (1.0 - r)
    if 1.4 <= r <= 1.6:
        return 9.0 * (r - 1.6) ** 2, f14 + 3.0 * (r - 1.6) ** 3 + 0.024, 18.0 * (r - 1.6)
    if r > 1.6:
        return 0.0, f14 + 0.024, 0.0
    return 0.0, 0.0, 0.0


@njit(cache=True)
def _passive(r: float, rs: float, p1: float, p2: float, p3: float, p4: float) -> tuple[float, float, float]:
    if r <= 1.0:
        return 0.0, 0.0, 0.0
    if r <= rs:
        e = np.exp(p2 * (r - 1.0))
        return p1 * (e - 1.0), p1 * ((e - 1.0) / p2 - (r - 1.0)), p1 * p2 * e
    Fs = p1 * ((np.exp(p2 * (rs - 1.0)) - 1.0) / p2 - (rs - 1.0))
    return p3 * r + p4, Fs + 0.5 * p3 * (r * r - rs * rs) + p4 * (r - rs), p3


@njit(cache=True)
def _inv3(A: np.ndarray, out: np.ndarray) -> float:
    d = (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]) - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
         + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))
    out[0, 0] = (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]) / d
    out[0, 1] = (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]) / d
    out[0, 2] = (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]) / d
    out[1, 0] = (A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]) / d
    out[1, 1] = (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) / d
    out[1, 2] = (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) / d
    out[2, 0] = (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]) / d
    out[2, 1] = (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]) / d
    out[2, 2] = (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) / d
    return d


@njit(cache=True)
def _bulk(j: float, kappa: float, log: bool) -> tuple[float, float, float]:
    if log:
        lj = np.log(j)
        return 0.5 * kappa * lj * lj, kappa * lj / j, kappa * (1.0 - lj) / (j * j)
    return 0.5 * kappa * (j - 1.0) ** 2, kappa * (j - 1.0), kappa


@njit(cache=True)
def _element_range(e_start: int, e_stop: int, x: np.ndarray, conn: np.ndarray, G: np.ndarray, wJ: np.ndarray,
                   coef: np.ndarray, kappa: np.ndarray, blog: np.ndarray, bulk_mode: int, fptr: np.ndarray,
                   fidx: np.ndarray, fdir: np.ndarray, fpar: np.ndarray, need_tangent: bool, theta: np.ndarray,
                   energy_out: np.ndarray, fe_out: np.ndarray, Ke_out: np.ndarray, vol_out: np.ndarray,
                   dvol_out: np.ndarray) -> int:
    """Energy (J), gradient (3k,) and tangent (3k, 3k) of elements e_start..e_stop-1 into the outputs.

    coef (m, 5) Mooney-Rivlin coefficients; kappa (m,), blog (m,) bulk term; bulk_mode 0 none, 1 mean
    dilatation, 2 per quadrature point, 3 mean dilatation with the carried dilatation theta (m,): the
    tangent takes the pressure U'(theta) and U''(theta), the force the linearised pressure
    U'(theta) + U''(theta) (v / V - theta) (mixed u-p Newton). Fibre families of element e: entries
    fptr[e]..fptr[e+1] of fidx (row of fpar) and fdir (entries, q, 3) unit reference directions; fpar
    (families, 8) = [activation, sigma_max, lambda_opt, r_star, p1, p2, p3, p4]. With bulk_mode 1 or 3 the
    current element volumes go to vol_out (m,) m^3 and their gradients to dvol_out (m, 3k) m^2. Returns
    the first element with a non-positive Jacobian, or -1.

    Per quadrature point the tangent is formed as the first elasticity tensor
    ``A_iJkL = F_iI C_IJKL F_kK + delta_ik S_JL`` (3, 3, 3, 3), weighted, and contracted with the
    reference gradients, ``K_(ai)(bk) = G_aJ A_iJkL G_bL``, on the node blocks b >= a (the others by
    symmetry); the element's nodes are gathered once.
    """
    q, k = G.shape[1], G.shape[2]
    nk = 3 * k
    maxfam = 1
    for e in range(e_start, e_stop):
        maxfam = max(maxfam, fptr[e + 1] - fptr[e])
    voigt = np.empty((3, 3), np.int64)
    for c in range(6):
        voigt[_VI[c], _VJ[c]] = c
        voigt[_VJ[c], _VI[c]] = c
    xe = np.empty((k, 3))
    fe = np.zeros(nk)
    Ke = np.zeros((nk, nk))
    Kv = np.zeros((nk, nk))
    F = np.empty((3, 3))
    C = np.empty((3, 3))
    Ci = np.empty((3, 3))
    Fi = np.empty((3, 3))
    S = np.empty((3, 3))
    P = np.empty((3, 3))
    dv = np.empty((3, 6))
    psi = np.empty(3)
    psi2 = np.empty((3, 3))
    famw = np.empty((maxfam, 3))
    famv = np.empty((maxfam, 6))
    D = np.empty((6, 6))
    X4 = np.empty((3, 3, 3, 3))
    A4 = np.empty((3, 3, 3, 3))
    T = np.empty((k, 3, 3, 3))
    dV = np.empty(nk)
    g = np.empty((k, 3))
    for e in range(e_start, e_stop):
        V = 0.0
        V0 = 0.0
        Ee = 0.0
        nf = fptr[e + 1] - fptr[e]
        for a in range(k):
            n_ = conn[e, a]
            for i in range(3):
                xe[a, i] = x[n_, i]
        for a in range(nk):
            fe[a] = 0.0
            dV[a] = 0.0
        if need_tangent:
            for a in range(nk):
                for b in range(nk):
                    Ke[a, b] = 0.0
                    Kv[a, b] = 0.0
        for qq in range(q):
            w = wJ[e, qq]
            V0 += w
            Gq = G[e, qq]
            for i in range(3):
                for j in range(3):
                    s = 0.0
                    for a in range(k):
                        s += xe[a, i] * Gq[a, j]
                    F[i, j] = s
            detF = _inv3(F, Fi)
            if detF <= 0.0:
                return e
            for i in range(3):
                for j in range(3):
                    C[i, j] = F[0, i] * F[0, j] + F[1, i] * F[1, j] + F[2, i] * F[2, j]
            I1 = C[0, 0] + C[1, 1] + C[2, 2]
            trC2 = 0.0
            for i in range(3):
                for j in range(3):
                    trC2 += C[i, j] * C[j, i]
            I2 = 0.5 * (I1 * I1 - trC2)
            I3 = _inv3(C, Ci)
            t = I3 ** (-1.0 / 3.0)
            dt = -t / (3.0 * I3)
            ddt = 4.0 * t / (9.0 * I3 * I3)
            W = 0.0
            for a in range(3):
                psi[a] = 0.0
                for b in range(3):
                    psi2[a, b] = 0.0
            # isochoric Mooney-Rivlin on y1 = I1 t, y2 = I2 t^2
            I1b, I2b = I1 * t, I2 * t * t
            a1, a2 = I1b - 3.0, I2b - 3.0
            c10, c01, c11, c20, c02 = coef[e, 0], coef[e, 1], coef[e, 2], coef[e, 3], coef[e, 4]
            W += c10 * a1 + c01 * a2 + c11 * a1 * a2 + c20 * a1 * a1 + c02 * a2 * a2
            W1 = c10 + c11 * a2 + 2.0 * c20 * a1
            W2 = c01 + c11 * a1 + 2.0 * c02 * a2
            W11, W22, W12 = 2.0 * c20, 2.0 * c02, c11
            d1 = (t, 0.0, I1 * dt)
            d2 = (0.0, t * t, 2.0 * I2 * t * dt)
            for a in range(3):
                psi[a] += W1 * d1[a] + W2 * d2[a]
                for b in range(3):
                    psi2[a, b] += W11 * d1[a] * d1[b] + W22 * d2[a] * d2[b] + W12 * (d1[a] * d2[b] + d2[a] * d1[b])
            psi2[0, 2] += W1 * dt
            psi2[2, 0] += W1 * dt
            psi2[2, 2] += W1 * I1 * ddt
            psi2[1, 2] += W2 * 2.0 * t * dt
            psi2[2, 1] += W2 * 2.0 * t * dt
            psi2[2, 2] += W2 * 2.0 * I2 * (dt * dt + t * ddt)
            # fibre families on L = I4 t (isochoric fibre stretch squared)
            for jf in range(nf):
                ent = fptr[e] + jf
                a0 = fdir[ent, qq, 0]
                a1_ = fdir[ent, qq, 1]
                a2_ = fdir[ent, qq, 2]
                I4 = (a0 * (C[0, 0] * a0 + C[0, 1] * a1_ + C[0, 2] * a2_)
                      + a1_ * (C[1, 0] * a0 + C[1, 1] * a1_ + C[1, 2] * a2_)
                      + a2_ * (C[2, 0] * a0 + C[2, 1] * a1_ + C[2, 2] * a2_))
                L = I4 * t
                lb = np.sqrt(L)
                pf = fidx[ent]
                act, smax, lopt = fpar[pf, 0], fpar[pf, 1], fpar[pf, 2]
                r = lb / lopt
                fa, Fa, da = _active(r)
                fp, Fp, dp = _passive(r, fpar[pf, 3], fpar[pf, 4], fpar[pf, 5], fpar[pf, 6], fpar[pf, 7])
                W += smax * (act * Fa + Fp)
                dwf = smax * (act * fa + fp) / lopt
                ddwf = smax * (act * da + dp) / (lopt * lopt)
                WL = dwf / (2.0 * lb)
                WLL = (ddwf - dwf / lb) / (4.0 * L)
                dL3 = I4 * dt
                psi[2] += WL * dL3
                psi2[2, 2] += WLL * dL3 * dL3 + WL * I4 * ddt
                famw[jf, 0] = WL * t
                famw[jf, 1] = WLL * t * t
                famw[jf, 2] = WLL * t * dL3 + WL * dt
                av = (a0, a1_, a2_)
                for c in range(6):
                    famv[jf, c] = av[_VI[c]] * av[_VJ[c]]
            if bulk_mode == 2:
                J = np.sqrt(I3)
                u, du, ddu = _bulk(J, kappa[e], blog[e])
                W += u
                dJ = 0.5 / J
                psi[2] += du * dJ
                psi2[2, 2] += ddu * dJ * dJ - du * 0.25 / (J * J * J)
            Ee += w * W
            for i in range(3):
                for j in range(3):
                    dI1 = 1.0 if i == j else 0.0
                    S[i, j] = 2.0 * (psi[0] * dI1 + psi[1] * (I1 * dI1 - C[i, j]) + psi[2] * I3 * Ci[i, j])
            for jf in range(nf):
                for c in range(6):
                    v = 2.0 * famw[jf, 0] * famv[jf, c]
                    S[_VI[c], _VJ[c]] += v
                    if c >= 3:
                        S[_VJ[c], _VI[c]] += v
            for i in range(3):  # weighted first Piola-Kirchhoff stress
                for j in range(3):
                    P[i, j] = w * (F[i, 0] * S[0, j] + F[i, 1] * S[1, j] + F[i, 2] * S[2, j])
            for a in range(k):
                for i in range(3):
                    fe[3 * a + i] += P[i, 0] * Gq[a, 0] + P[i, 1] * Gq[a, 1] + P[i, 2] * Gq[a, 2]
            if bulk_mode == 1 or bulk_mode == 3:
                wd = w * detF
                V += wd
                for a in range(k):
                    for i in range(3):
                        g[a, i] = Gq[a, 0] * Fi[0, i] + Gq[a, 1] * Fi[1, i] + Gq[a, 2] * Fi[2, i]
                        dV[3 * a + i] += wd * g[a, i]
                if need_tangent:  # w det(F) g (x) g on the blocks b >= a; the rest by symmetry per element
                    for a in range(k):
                        for i in range(3):
                            v = wd * g[a, i]
                            for b in range(a, k):
                                for kk in range(3):
                                    Kv[3 * a + i, 3 * b + kk] += v * g[b, kk]
            if not need_tangent:
                continue
            for c in range(6):
                I_, J_ = _VI[c], _VJ[c]
                dv[0, c] = 1.0 if I_ == J_ else 0.0
                dv[1, c] = I1 * dv[0, c] - C[I_, J_]
                dv[2, c] = I3 * Ci[I_, J_]
            for c in range(6):
                I_, J_ = _VI[c], _VJ[c]
                for d in range(c, 6):
                    K_, L_ = _VI[d], _VJ[d]
                    s = 0.0
                    for a in range(3):
                        for b in range(3):
                            s += psi2[a, b] * dv[a, c] * dv[b, d]
                    if c < 3 and d < 3:
                        s += psi[1]
                    if c == d:
                        s -= psi[1] * (1.0 if c < 3 else 0.5)
                    codot = 0.5 * (Ci[I_, K_] * Ci[J_, L_] + Ci[I_, L_] * Ci[J_, K_])
                    s += psi[2] * I3 * (Ci[I_, J_] * Ci[K_, L_] - codot)
                    for jf in range(nf):
                        s += (famw[jf, 1] * famv[jf, c] * famv[jf, d]
                              + famw[jf, 2] * (famv[jf, c] * dv[2, d] + dv[2, c] * famv[jf, d]))
                    D[c, d] = 4.0 * s
                    D[d, c] = 4.0 * s
            # X_iJKL = F_iI C_IJKL; A_iJkL = w (X_iJKL F_kK + delta_ik S_JL)
            for i in range(3):
                for J_ in range(3):
                    for K_ in range(3):
                        for L_ in range(3):
                            cd = voigt[K_, L_]
                            X4[i, J_, K_, L_] = (F[i, 0] * D[voigt[0, J_], cd] + F[i, 1] * D[voigt[1, J_], cd]
                                                 + F[i, 2] * D[voigt[2, J_], cd])
            for i in range(3):
                for J_ in range(3):
                    for kk in range(3):
                        for L_ in range(3):
                            s = X4[i, J_, 0, L_] * F[kk, 0] + X4[i, J_, 1, L_] * F[kk, 1] + X4[i, J_, 2, L_] * F[kk, 2]
                            if i == kk:
                                s += S[J_, L_]
                            A4[i, J_, kk, L_] = w * s
            for a in range(k):  # T_a,ikL = G_aJ A_iJkL
                g0, g1, g2 = Gq[a, 0], Gq[a, 1], Gq[a, 2]
                for i in range(3):
                    for kk in range(3):
                        for L_ in range(3):
                            T[a, i, kk, L_] = g0 * A4[i, 0, kk, L_] + g1 * A4[i, 1, kk, L_] + g2 * A4[i, 2, kk, L_]
            for a in range(k):
                for b in range(a, k):
                    h0, h1, h2 = Gq[b, 0], Gq[b, 1], Gq[b, 2]
                    for i in range(3):
                        for kk in range(3):
                            Ke[3 * a + i, 3 * b + kk] += T[a, i, kk, 0] * h0 + T[a, i, kk, 1] * h1 + T[a, i, kk, 2] * h2
        if bulk_mode == 1 or bulk_mode == 3:
            if V <= 0.0:
                return e
            u, du, ddu = _bulk(V / V0, kappa[e], blog[e])
            Ee += V0 * u
            pf = du
            if bulk_mode == 3:  # pressure and bulk stiffness from the carried dilatation
                _, du, ddu = _bulk(theta[e], kappa[e], blog[e])
                pf = du + ddu * (V / V0 - theta[e])
            vol_out[e] = V
            for a in range(nk):
                fe[a] += pf * dV[a]
                dvol_out[e, a] = dV[a]
        energy_out[e] = Ee
        for a in range(nk):
            fe_out[e, a] = fe[a]
        if need_tangent:
            # the blocks b >= a were accumulated; the others are their transposes
            for a in range(k):
                for b in range(a + 1, k):
                    for i in range(3):
                        for kk in range(3):
                            Ke[3 * b + kk, 3 * a + i] = Ke[3 * a + i, 3 * b + kk]
                            Kv[3 * b + kk, 3 * a + i] = Kv[3 * a + i, 3 * b + kk]
            if bulk_mode == 1 or bulk_mode == 3:
                Vi = 1.0 / V0
                for r_ in range(nk):
                    a, i = r_ // 3, r_ % 3
                    for col in range(nk):
                        b, kk = col // 3, col % 3
                        d2 = Kv[r_, col] - Kv[3 * a + kk, 3 * b + i]
                        Ke[r_, col] += du * d2 + ddu * Vi * dV[r_] * dV[col]
            for r_ in range(nk):
                for col in range(nk):
                    Ke_out[e, r_, col] = Ke[r_, col]
    return -1


@njit(cache=True)
def inverted_elements(x: np.ndarray, conn: np.ndarray, G: np.ndarray, out: np.ndarray) -> int:
    """Marks in out (m,) bool the elements with a non-positive det F at a quadrature point, F = x_e^T G
    (x (n, 3) node positions, conn (m, k), G (m, q, k, 3) reference gradients); returns how many."""
    m, q, k = G.shape[0], G.shape[1], G.shape[2]
    F = np.empty((3, 3))
    xe = np.empty((k, 3))
    count = 0
    for e in range(m):
        out[e] = False
        for a in range(k):
            for i in range(3):
                xe[a, i] = x[conn[e, a], i]
        for qq in range(q):
            for i in range(3):
                for j in range(3):
                    F[i, j] = 0.0
            for a in range(k):
                for i in range(3):
                    for j in range(3):
                        F[i, j] += xe[a, i] * G[e, qq, a, j]
            d = (F[0, 0] * (F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1]) - F[0, 1] * (F[1, 0] * F[2, 2] - F[1, 2] * F[2, 0])
                 + F[0, 2] * (F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]))
            if not d > 0.0:
                out[e] = True
        if out[e]:
            count += 1
    return count


@njit(cache=True)
def _nearly_psd(A: np.ndarray, work: np.ndarray) -> bool:
    """True when the symmetric A (n, n) has no eigenvalue below -1e-9 max|diag A|: a Cholesky
    factorisation of A + 1e-9 max|diag A| I (in ``work``) succeeds."""
    n = A.shape[0]
    dmax = 0.0
    for i in range(n):
        dmax = max(dmax, abs(A[i, i]))
    shift = 1e-9 * dmax
    for i in range(n):
        for j in range(n):
            work[i, j] = A[i, j]
        work[i, i] += shift
    for j in range(n):
        d = work[j, j]
        for k in range(j):
            d -= work[j, k] * work[j, k]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        work[j, j] = d
        for i in range(j + 1, n):
            v = work[i, j]
            for k in range(j):
                v -= work[i, k] * work[j, k]
            work[i, j] = v / d
    return True


@njit(cache=True)
def _project_range(e0: int, e1: int, Ke: np.ndarray, Kp: np.ndarray) -> None:
    """Element matrices e0..e1-1 of Ke (m, 3k, 3k) projected on the PSD cone into Kp (those with a
    negative eigenvalue only; Kp[e, 0, 0] is NaN for the others)."""
    nk = Ke.shape[1]
    work = np.empty((nk, nk))
    for e in range(e0, e1):
        if _nearly_psd(Ke[e], work):
            Kp[e, 0, 0] = np.nan
        else:
            w, Q = np.linalg.eigh(Ke[e])
            Kp[e] = (Q * np.maximum(w, 0.0)) @ Q.T


@njit(cache=True, parallel=True)
def _all_elements(x: np.ndarray, conn: np.ndarray, G: np.ndarray, wJ: np.ndarray, coef: np.ndarray,
                  kappa: np.ndarray, blog: np.ndarray, bulk_mode: int, fptr: np.ndarray, fidx: np.ndarray,
                  fdir: np.ndarray, fpar: np.ndarray, need_tangent: bool, theta: np.ndarray, energy: np.ndarray,
                  fe: np.ndarray, Ke: np.ndarray, vol: np.ndarray, dvol: np.ndarray, Kp: np.ndarray,
                  psd: bool, nthreads: int) -> int:
    """``_element_range`` over all elements in chunks, one per thread; with psd the projected element
    matrices go to Kp (m, 3k, 3k) (element matrices with a negative eigenvalue only, else Kp[e, 0, 0] is
    NaN). Returns the first inverted element or -1."""
    m = G.shape[0]
    nchunk = max(1, min(nthreads, m // 16))
    bad = np.full(nchunk, -1)
    for c in prange(nchunk):
        e0, e1 = c * m // nchunk, (c + 1) * m // nchunk
        b = _element_range(e0, e1, x, conn, G, wJ, coef, kappa, blog, bulk_mode, fptr, fidx, fdir, fpar,
                           need_tangent, theta, energy, fe, Ke, vol, dvol)
        bad[c] = b
        if b < 0 and psd:
            _project_range(e0, e1, Ke, Kp)
    for c in range(nchunk):
        if bad[c] >= 0:
            return bad[c]
    return -1


@njit(cache=True)
def element_kernel(x: np.ndarray, conn: np.ndarray, G: np.ndarray, wJ: np.ndarray, coef: np.ndarray,
                   kappa: np.ndarray, blog: np.ndarray, bulk_mode: int, fptr: np.ndarray, fidx: np.ndarray,
                   fdir: np.ndarray, fpar: np.ndarray, need_tangent: bool, dofs: np.ndarray, scatter: np.ndarray,
                   grad: np.ndarray, data: np.ndarray, theta: np.ndarray, vol: np.ndarray, dvol: np.ndarray,
                   data_psd: np.ndarray, nthreads: int = 1) -> tuple[float, int, int]:
    """Adds the elements' energy gradient to grad (3n,) and tangent to the CSR data (nnz,).

    coef (m, 5) Mooney-Rivlin coefficients; kappa (m,), blog (m,) bulk term; bulk_mode as in
    ``_element_range`` (theta (m,) its carried dilatations, vol (m,) and dvol (m, 3k) its element
    volumes and their gradients). Fibre families of element e: entries fptr[e]..fptr[e+1] of fidx (row of
    fpar) and fdir (entries, q, 3) unit reference directions; fpar (families, 8) = [activation, sigma_max,
    lambda_opt, r_star, p1, p2, p3, p4]. dofs (m, 3k) and scatter (m, 9k^2) map into grad and data. When
    data_psd has the length of data, it also receives the tangent with each element matrix projected on
    the positive semi-definite cone (negative eigenvalues set to zero; matrices with none below -1e-9 x
    their largest diagonal entry are kept), a modified tangent that is positive semi-definite by
    construction up to that tolerance; when no element matrix needs the projection data_psd is left
    untouched (the projected tangent is the tangent). The elements are split in ``nthreads`` chunks
    evaluated in parallel (``nthreads`` 1: serially, without entering the parallel region). Returns
    (energy J, first element with a non-positive Jacobian or -1, number
    of projected element matrices).
    """
    m, k = G.shape[0], G.shape[2]
    nk = 3 * k
    energy = np.empty(m)
    fe = np.empty((m, nk))
    Ke = np.empty((m if need_tangent else 0, nk, nk))
    psd = need_tangent and len(data_psd) == len(data)
    Kp = np.empty((m if psd else 0, nk, nk))
    if nthreads > 1 and m >= 32:
        bad = _all_elements(x, conn, G, wJ, coef, kappa, blog, bulk_mode, fptr, fidx, fdir, fpar, need_tangent,
                            theta, energy, fe, Ke, vol, dvol, Kp, psd, nthreads)
    else:  # serial: no launch of the parallel region (its threads' wake-up is dear on a loaded machine)
        bad = _element_range(0, m, x, conn, G, wJ, coef, kappa, blog, bulk_mode, fptr, fidx, fdir, fpar,
                             need_tangent, theta, energy, fe, Ke, vol, dvol)
        if bad < 0 and psd:
            _project_range(0, m, Ke, Kp)
    if bad >= 0:
        return 0.0, bad, 0
    nproj = 0
    if psd:
        for e in range(m):
            if not np.isnan(Kp[e, 0, 0]):
                nproj += 1
    if nproj:
        for e in range(m):
            src = Ke[e] if np.isnan(Kp[e, 0, 0]) else Kp[e]
            for r_ in range(nk):
                for col in range(nk):
                    data_psd[scatter[e, r_ * nk + col]] += src[r_, col]
    total = 0.0
    for e in range(m):
        total += energy[e]
        for a in range(nk):
            grad[dofs[e, a]] += fe[e, a]
    if need_tangent:
        for e in range(m):
            for r_ in range(nk):
                for col in range(nk):
                    data[scatter[e, r_ * nk + col]] += Ke[e, r_, col]
    return total, -1, nproj
