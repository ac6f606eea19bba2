"""Hyperelastic materials and their vectorised stress / tangent kernel (SI: Pa).

Strain energy per reference volume, on the isochoric invariants ``I1b = J^(-2/3) I1``, ``I2b = J^(-4/3) I2``:

    W = C10 (I1b - 3) + C01 (I2b - 3) + C11 (I1b - 3)(I2b - 3) + C20 (I1b - 3)^2 + C02 (I2b - 3)^2 + U(J)

with ``U = kappa/2 (J - 1)^2`` (``bulk="quadratic"``) or ``kappa/2 (ln J)^2`` (``bulk="log"``). With the
mean-dilatation formulation the bulk term is evaluated once per element on ``Jbar = v / V``.

The kernel works with the invariants of ``C = F^T F``: ``I1, I2, I3 = det C`` and the fibre invariant
``I4 = a0 . C a0``; it returns the energy density, the second Piola-Kirchhoff stress ``S = 2 dW/dC`` and
the material tangent ``CC = 4 d2W/dC2`` (in Voigt form).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from workbench.errors import InputError

_BULK = ("quadratic", "log")


@dataclass(frozen=True)
class MooneyRivlin:
    """Mooney-Rivlin material (Pa). ``kappa`` None -> 100 C10. ``stiffening``: C10 and C20 are scaled by
    ``1 + stiffening * a`` with ``a`` the element's summed activation clipped to 1 (9 -> 10x at a = 1);
    ``stiffen_bulk`` also scales kappa."""

    c10: float = 1037.0
    c01: float = 0.0
    c11: float = 0.0
    c20: float = 486.0
    c02: float = 0.0
    kappa: float | None = None
    bulk: str = "quadratic"
    stiffening: float = 9.0
    stiffen_bulk: bool = False

    def __post_init__(self) -> None:
        for name in ("c10", "c01", "c11", "c20", "c02", "stiffening"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise InputError(f"must be finite, got {v}", name)
        if self.kappa is not None and not (np.isfinite(self.kappa) and self.kappa >= 0):
            raise InputError(f"must be >= 0, got {self.kappa}", "kappa")
        if self.bulk not in _BULK:
            raise InputError(f"must be one of {_BULK}, got {self.bulk!r}", "bulk")
        if self.c10 < 0 or self.stiffening < 0:
            raise InputError("c10 and stiffening must be >= 0", "c10")

    @property
    def bulk_modulus(self) -> float:
        return 100.0 * self.c10 if self.kappa is None else float(self.kappa)

    def coefficients(self) -> np.ndarray:
        """(6,) [c10, c01, c11, c20, c02, kappa]."""
        return np.array([self.c10, self.c01, self.c11, self.c20, self.c02, self.bulk_modulus])


def NeoHookean(shear_modulus: float, bulk_modulus: float, bulk: str = "quadratic") -> MooneyRivlin:
    """Neo-Hookean material ``G/2 (I1b - 3) + U(J)`` (Pa), as a Mooney-Rivlin with C10 = G/2 only."""
    if not (shear_modulus > 0 and bulk_modulus >= 0):
        raise InputError("shear_modulus must be > 0 and bulk_modulus >= 0", "shear_modulus")
    return MooneyRivlin(c10=shear_modulus / 2.0, c01=0.0, c11=0.0, c20=0.0, c02=0.0, kappa=bulk_modulus,
                        bulk=bulk, stiffening=0.0)


def bulk_energy(j: np.ndarray, kappa: np.ndarray, log: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """U, U', U'' of the volume ratio ``j`` per entry (``log`` (m,) bool picks ``(ln J)^2``)."""
    j = np.asarray(j, dtype=np.float64)
    u = np.where(log, 0.5 * kappa * np.log(np.maximum(j, 1e-300)) ** 2, 0.5 * kappa * (j - 1.0) ** 2)
    lj = np.log(np.maximum(j, 1e-300))
    du = np.where(log, kappa * lj / j, kappa * (j - 1.0))
    ddu = np.where(log, kappa * (1.0 - lj) / j**2, kappa)
    return u, du, ddu


def det3(A: np.ndarray) -> np.ndarray:
    """Determinants (...,) of 3x3 matrices (..., 3, 3)."""
    return (A[..., 0, 0] * (A[..., 1, 1] * A[..., 2, 2] - A[..., 1, 2] * A[..., 2, 1])
            - A[..., 0, 1] * (A[..., 1, 0] * A[..., 2, 2] - A[..., 1, 2] * A[..., 2, 0])
            + A[..., 0, 2] * (A[..., 1, 0] * A[..., 2, 1] - A[..., 1, 1] * A[..., 2, 0]))


def inv3(A: np.ndarray, det: np.ndarray | None = None) -> np.ndarray:
    """Inverses (..., 3, 3) of 3x3 matrices (..., 3, 3) by cofactors."""
    d = det3(A) if det is None else det
    out = np.empty_like(A)
    out[..., 0, 0] = A[..., 1, 1] * A[..., 2, 2] - A[..., 1, 2] * A[..., 2, 1]
    out[..., 0, 1] = A[..., 0, 2] * A[..., 2, 1] - A[..., 0, 1] * A[..., 2, 2]
    out[..., 0, 2] = A[..., 0, 1] * A[..., 1, 2] - A[..., 0, 2] * A[..., 1, 1]
    out[..., 1, 0] = A[..., 1, 2] * A[..., 2, 0] - A[..., 1, 0] * A[..., 2, 2]
    out[..., 1, 1] = A[..., 0, 0] * A[..., 2, 2] - A[..., 0, 2] * A[..., 2, 0]
    out[..., 1, 2] = A[..., 0, 2] * A[..., 1, 0] - A[..., 0, 0] * A[..., 1, 2]
    out[..., 2, 0] = A[..., 1, 0] * A[..., 2, 1] - A[..., 1, 1] * A[..., 2, 0]
    out[..., 2, 1] = A[..., 0, 1] * A[..., 2, 0] - A[..., 0, 0] * A[..., 2, 1]
    out[..., 2, 2] = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
    return out / d[..., None, None]


# fibre energy callback: (lb (p,)) -> (W, dW/dlb, d2W/dlb2), each (p,)
FibreEnergy = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]

_EYE = np.eye(3)
#: Voigt order of symmetric 3x3 tensors: 11, 22, 33, 12, 23, 13
VOIGT_I = np.array([0, 1, 2, 0, 1, 0])
VOIGT_J = np.array([0, 1, 2, 1, 2, 2])
_VI, _VJ = VOIGT_I, VOIGT_J
_V9 = 3 * _VI + _VJ
_IK = (3 * _VI[:, None] + _VI[None, :]).ravel()
_JL = (3 * _VJ[:, None] + _VJ[None, :]).ravel()
_IL = (3 * _VI[:, None] + _VJ[None, :]).ravel()
_JK = (3 * _VJ[:, None] + _VI[None, :]).ravel()
# I x I - symmetric identity, in Voigt form
_D_I2 = np.zeros((6, 6))
_D_I2[:3, :3] = 1.0
_D_I2[np.arange(6), np.arange(6)] -= np.array([1.0, 1, 1, 0.5, 0.5, 0.5])


def invariant_kernel(
    F: np.ndarray,
    coef: np.ndarray | None = None,
    bulk_kappa: np.ndarray | None = None,
    bulk_log: np.ndarray | None = None,
    fibre: tuple[np.ndarray, FibreEnergy] | None = None,
    need_tangent: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Energy density, S and CC at p points.

    F (p, 3, 3); coef (p, 5) Mooney-Rivlin [c10, c01, c11, c20, c02] or None; bulk_kappa (p,) and
    bulk_log (p,) bool add ``U(J)`` with ``J = det F`` at each point (displacement formulation);
    fibre = (a0 (p, 3) unit reference directions, energy of the isochoric fibre stretch).
    Returns W (p,) J/m^3, S (p, 3, 3) Pa and the material tangent in Voigt form D (p, 6, 6) Pa (order
    11, 22, 33, 12, 23, 13; ``dS_v = D dE_v`` with engineering shear strains) or None.
    """
    p = F.shape[0]
    C = np.matmul(F.transpose(0, 2, 1), F)
    I1 = np.einsum("pii->p", C)
    trC2 = np.einsum("pij,pji->p", C, C)
    I2 = 0.5 * (I1 * I1 - trC2)
    I3 = det3(C)
    t = I3 ** (-1.0 / 3.0)
    dt = -t / (3.0 * I3)
    ddt = 4.0 * t / (9.0 * I3 * I3)
    # invariants x = (I1, I2, I3, I4); intermediate y = (I1b, I2b, L = I4 t, J)
    dy = np.zeros((p, 4, 4))  # dy[m, k] = d y_m / d x_k
    d2y = np.zeros((p, 4, 4, 4))
    W = np.zeros(p)
    Wy = np.zeros((p, 4))
    Wyy = np.zeros((p, 4, 4))
    if coef is not None:
        I1b, I2b = I1 * t, I2 * t * t
        a1, a2 = I1b - 3.0, I2b - 3.0
        c10, c01, c11, c20, c02 = coef.T
        W += c10 * a1 + c01 * a2 + c11 * a1 * a2 + c20 * a1 * a1 + c02 * a2 * a2
        Wy[:, 0] = c10 + c11 * a2 + 2.0 * c20 * a1
        Wy[:, 1] = c01 + c11 * a1 + 2.0 * c02 * a2
        Wyy[:, 0, 0] = 2.0 * c20
        Wyy[:, 1, 1] = 2.0 * c02
        Wyy[:, 0, 1] = Wyy[:, 1, 0] = c11
        dy[:, 0, 0] = t
        dy[:, 0, 2] = I1 * dt
        d2y[:, 0, 0, 2] = d2y[:, 0, 2, 0] = dt
        d2y[:, 0, 2, 2] = I1 * ddt
        dy[:, 1, 1] = t * t
        dy[:, 1, 2] = 2.0 * I2 * t * dt
        d2y[:, 1, 1, 2] = d2y[:, 1, 2, 1] = 2.0 * t * dt
        d2y[:, 1, 2, 2] = 2.0 * I2 * (dt * dt + t * ddt)
    a0 = None
    if fibre is not None:
        a0, fenergy = fibre
        I4 = np.einsum("pi,pi->p", a0, np.matmul(C, a0[:, :, None])[:, :, 0])
        L = I4 * t
        lb = np.sqrt(L)
        wf, dwf, ddwf = fenergy(lb)
        W += wf
        Wy[:, 2] = dwf / (2.0 * lb)
        Wyy[:, 2, 2] = (ddwf - dwf / lb) / (4.0 * L)
        dy[:, 2, 3] = t
        dy[:, 2, 2] = I4 * dt
        d2y[:, 2, 3, 2] = d2y[:, 2, 2, 3] = dt
        d2y[:, 2, 2, 2] = I4 * ddt
    if bulk_kappa is not None:
        J = np.sqrt(I3)
        u, du, ddu = bulk_energy(J, bulk_kappa, np.zeros(p, bool) if bulk_log is None else bulk_log)
        W += u
        Wy[:, 3] = du
        Wyy[:, 3, 3] = ddu
        dy[:, 3, 2] = 0.5 / J
        d2y[:, 3, 2, 2] = -0.25 / (J * J * J)
    psi = np.matmul(Wy[:, None, :], dy)[:, 0]
    Cinv = inv3(C, I3)
    dI = np.zeros((p, 4, 3, 3))
    dI[:, 0] = _EYE
    dI[:, 1] = I1[:, None, None] * _EYE - C
    dI[:, 2] = I3[:, None, None] * Cinv
    if a0 is not None:
        dI[:, 3] = a0[:, :, None] * a0[:, None, :]
    S = 2.0 * np.matmul(psi[:, None, :], dI.reshape(p, 4, 9)).reshape(p, 3, 3)
    if not need_tangent:
        return W, S, None
    psi2 = np.matmul(dy.transpose(0, 2, 1), np.matmul(Wyy, dy)) + np.einsum("pm,pmkl->pkl", Wy, d2y)
    dv = dI.reshape(p, 4, 9)[:, :, _V9]  # (p, 4, 6) tensor components in Voigt order
    D = np.matmul(dv.transpose(0, 2, 1), np.matmul(psi2, dv))
    D += psi[:, 1, None, None] * _D_I2[None]
    Ci = Cinv.reshape(p, 9)
    cv = Ci[:, _V9]
    cc = cv[:, :, None] * cv[:, None, :]
    codot = 0.5 * (Ci[:, _IK] * Ci[:, _JL] + Ci[:, _IL] * Ci[:, _JK]).reshape(p, 6, 6)
    D += (psi[:, 2] * I3)[:, None, None] * (cc - codot)
    D *= 4.0
    return W, S, D
