"""Muscle laws: the Blemker continuum fibre term and the Peck / constant axial force laws (SI)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.errors import InputError


def _active_curve(r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Blemker active force-length f_a(r), its antiderivative from 0.4 and derivative; r = l / l_opt."""
    f = np.zeros_like(r)
    F = np.zeros_like(r)
    d = np.zeros_like(r)
    m1 = (r >= 0.4) & (r <= 0.6)
    m2 = (r > 0.6) & (r < 1.4)
    m3 = (r >= 1.4) & (r <= 1.6)
    m4 = r > 1.6
    f[m1] = 9.0 * (r[m1] - 0.4) ** 2
    F[m1] = 3.0 * (r[m1] - 0.4) ** 3
    d[m1] = 18.0 * (r[m1] - 0.4)
    f[m2] = 1.0 - 4.0 * (1.0 - r[m2]) ** 2
    F[m2] = 0.024 + (r[m2] - 0.6) + 4.0 / 3.0 * ((1.0 - r[m2]) ** 3 - 0.064)
    d[m2] = 8.0 * (1.0 - r[m2])
    f14 = 0.024 + 0.8 + 4.0 / 3.0 * (-0.064 - 0.064)
    f[m3] = 9.0 * (r[m3] - 1.6) ** 2
    F[m3] = f14 + 3.0 * (r[m3] - 1.6) ** 3 + 0.024
    d[m3] = 18.0 * (r[m3] - 1.6)
    F[m4] = f14 + 0.024
    return f, F, d


@dataclass(frozen=True)
class BlemkerFibre:
    """Blemker fibre term: ``lb dW/dlb = sigma_max (a f_a(r) + f_p(r)) lb / lambda_opt``, r = lb / lambda_opt.

    f_p = 0 for r <= 1, ``P1 (exp(P2 (r - 1)) - 1)`` up to ``r* = lambda_star / lambda_opt``,
    ``P3 r + P4`` beyond, with P3, P4 from C0/C1 continuity at r*. Units: sigma_max Pa.
    """

    sigma_max: float = 1.0e5
    lambda_opt: float = 1.1
    lambda_star: float = 1.5
    p1: float = 0.05
    p2: float = 6.6

    def __post_init__(self) -> None:
        if not self.sigma_max >= 0:
            raise InputError(f"must be >= 0, got {self.sigma_max}", "sigma_max")
        if not (self.lambda_opt > 0 and self.lambda_star > self.lambda_opt):
            raise InputError("need 0 < lambda_opt < lambda_star", "lambda_star")

    @property
    def p3(self) -> float:
        return self.p1 * self.p2 * float(np.exp(self.p2 * (self.lambda_star / self.lambda_opt - 1.0)))

    @property
    def p4(self) -> float:
        rs = self.lambda_star / self.lambda_opt
        return self.p1 * (float(np.exp(self.p2 * (rs - 1.0))) - 1.0) - self.p3 * rs

    def curves(self, lb: np.ndarray, activation: np.ndarray | float) -> np.ndarray:
        """Total normalised force ``a f_a + f_p`` at isochoric fibre stretches ``lb``."""
        r = np.asarray(lb, dtype=np.float64) / self.lambda_opt
        fa = _active_curve(r)[0]
        return np.asarray(activation) * fa + self._passive(r)[0]

    def _passive(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rs = self.lambda_star / self.lambda_opt
        p1, p2, p3, p4 = self.p1, self.p2, self.p3, self.p4
        f = np.zeros_like(r)
        F = np.zeros_like(r)
        d = np.zeros_like(r)
        m1 = (r > 1.0) & (r <= rs)
        m2 = r > rs
        e = np.exp(p2 * (r[m1] - 1.0))
        f[m1] = p1 * (e - 1.0)
        F[m1] = p1 * ((e - 1.0) / p2 - (r[m1] - 1.0))
        d[m1] = p1 * p2 * e
        Fs = p1 * ((np.exp(p2 * (rs - 1.0)) - 1.0) / p2 - (rs - 1.0))
        f[m2] = p3 * r[m2] + p4
        F[m2] = Fs + 0.5 * p3 * (r[m2] ** 2 - rs**2) + p4 * (r[m2] - rs)
        d[m2] = p3
        return f, F, d

    def energy(self, lb: np.ndarray, activation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """W, dW/dlb, d2W/dlb2 (J/m^3) at isochoric fibre stretches ``lb`` (p,) with activations (p,)."""
        r = lb / self.lambda_opt
        fa, Fa, da = _active_curve(r)
        fp, Fp, dp = self._passive(r)
        s = self.sigma_max
        lo = self.lambda_opt
        w = s * (activation * Fa + Fp)
        dw = s * (activation * fa + fp) / lo
        ddw = s * (activation * da + dp) / (lo * lo)
        return w, dw, ddw


@dataclass(frozen=True)
class PeckLaw:
    """Peck axial muscle: ``F = fmax (a f_a(l~) + pfrac f_p(l)) + damping dl/dt`` (N), lengths in m.

    ``l~ = (l - lopt tau) / (lopt (1 - tau))``; ``f_a = 0.5 (1 + cos 2 pi l~)`` for 0.5 < l~ < 1.5, else 0;
    ``f_p = (l - lopt) / (lmax - lopt)`` between lopt and lmax, 1 above, 0 below.
    """

    max_force: float
    lopt: float
    lmax: float
    tendon_ratio: float = 0.0
    passive_fraction: float = 0.015
    damping: float = 0.0

    def __post_init__(self) -> None:
        if not (self.max_force >= 0 and self.lopt > 0 and self.lmax > self.lopt and 0 <= self.tendon_ratio < 1):
            raise InputError("need max_force >= 0, 0 < lopt < lmax, 0 <= tendon_ratio < 1", "PeckLaw")

    def force(self, length: np.ndarray, activation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tension F (N), dF/dl (N/m) and the potential (J, up to a constant) at lengths (p,)."""
        return peck_force(length, activation, self.max_force, self.lopt, self.lmax, self.tendon_ratio,
                          self.passive_fraction)


def peck_force(length: np.ndarray, activation: np.ndarray, max_force: np.ndarray | float, lopt: np.ndarray | float,
               lmax: np.ndarray | float, tendon_ratio: np.ndarray | float, passive_fraction: np.ndarray | float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`PeckLaw.force` with the law's parameters as arrays broadcast against the lengths (p,) m
    (several muscles at once): tension (N), its derivative in the length (N/m), potential (J)."""
    length = np.asarray(length, dtype=np.float64)
    tau, lo, lm = tendon_ratio, lopt, lmax
    span = lo * (1.0 - tau)
    lt = (length - lo * tau) / span
    on = (lt > 0.5) & (lt < 1.5)
    fa = np.where(on, 0.5 * (1.0 + np.cos(2 * np.pi * lt)), 0.0)
    dfa = np.where(on, -np.pi * np.sin(2 * np.pi * lt) / span, 0.0)
    ltc = np.clip(lt, 0.5, 1.5)
    Fa = span * 0.5 * ((ltc - 0.5) + np.sin(2 * np.pi * ltc) / (2 * np.pi))
    fp = np.clip((length - lo) / (lm - lo), 0.0, 1.0)
    dfp = np.where((length > lo) & (length < lm), 1.0 / (lm - lo), 0.0)
    lc = np.clip(length, lo, lm)
    Fp = (lc - lo) ** 2 / (2 * (lm - lo)) + np.maximum(length - lm, 0.0)
    pf = passive_fraction
    fm = max_force
    return fm * (activation * fa + pf * fp), fm * (activation * dfa + pf * dfp), fm * (activation * Fa + pf * Fp)


@dataclass(frozen=True)
class ConstantForce:
    """Constant tension ``a * max_force`` (N) along a segment, whatever its length."""

    max_force: float

    def force(self, length: np.ndarray, activation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        f = self.max_force * np.asarray(activation) * np.ones_like(length)
        return f, np.zeros_like(length), f * length


@dataclass(frozen=True)
class LinearSpring:
    """Passive axial spring ``F = stiffness (l - rest_length) + damping dl/dt`` (N, m); activation unused."""

    stiffness: float
    rest_length: float
    damping: float = 0.0

    def force(self, length: np.ndarray, activation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        length = np.asarray(length, dtype=np.float64)
        d = length - self.rest_length
        return self.stiffness * d, np.full_like(length, self.stiffness), 0.5 * self.stiffness * d * d
