"""Chain-matrix (transfer-matrix) solutions of a piecewise-constant tube, plane waves, e^{i w t}.

Variables are the scaled ones of the time-domain model: ``p`` = acoustic pressure / (rho c^2)
(dimensionless) and ``u`` = volume velocity / c (m^2). Each section obeys

    i w u / A + c p' = -d(A) u + D(A) u'',     y p + c u' = 0,    y = i w A + rho c^2 S / Z_w,

with d(A) = d0 A^-1.5 and D(A) = D0 A^-1.5 (both 0 for a lossless tube) and the yielding wall of specific
impedance Z_w and wall area S per unit length (:mod:`workbench.acoustics.walls`; y = i w A on rigid walls), so
u'' = -k^2 u with k^2 = -(i w / A + d) / (D + c^2 / y) and forward-wave ratio p/u = i c k / y (= c k / (w A)
on rigid walls). For the lossless tube this is the exact classical chain matrix, the reference for every
tube model's lossless resonances.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy.optimize import brentq

from workbench.acoustics.area import MIN_AREA, AreaFunction
from workbench.acoustics.walls import D0_LOSSY, DD0_LOSSY, WallImpedance, Walls, tract_losses
from workbench.errors import InputError

Radiation = Literal["ideal", "inertance", "piston"]

#: Default physical constants (warm, moist air).
C_SOUND = 350.0  #: m/s
RHO_AIR = 1.14  #: kg/m^3
D0 = D0_LOSSY  #: m/s, wall-loss coefficient of d(A) = d0 A^-1.5 (``lossy``)
DD0 = DD0_LOSSY  #: m^3/s, coefficient of D(A) = D0 A^-1.5


def radiation_impedance(area: float, freqs: np.ndarray, kind: Radiation = "piston", c: float = C_SOUND) -> np.ndarray:
    """Scaled radiation impedance p/u at the lips, (F,) complex.

    ``ideal``: 0 (pressure-release end); ``inertance``: the end-correction mass of a piston in a baffle,
    i w L with L = 8 r / (3 pi) (length units, scaled); ``piston``: that inertance in parallel with the
    resistance 128 / (9 pi^2) (Flanagan's approximation), scaled by 1 / A.
    """
    w = 2 * np.pi * np.asarray(freqs, dtype=float)
    a = max(float(area), MIN_AREA)
    if kind == "ideal":
        return np.zeros_like(w, dtype=complex)
    r = np.sqrt(a / np.pi)
    ell = 8.0 * r / (3.0 * np.pi) / (c * a)  # scaled inertance: p = ell * du/dt
    if kind == "inertance":
        return 1j * w * ell
    if kind == "piston":
        res = 128.0 / (9.0 * np.pi**2) / a
        zl = 1j * w * ell
        return zl * res / (zl + res)
    raise InputError(f"unknown radiation {kind!r}; use ideal, inertance or piston", "radiation")


def chain_matrix(area_function: AreaFunction, freqs: np.ndarray, *, c: float = C_SOUND,
                 d0: float = 0.0, dd0: float = 0.0, wall: WallImpedance | None = None, rho: float = RHO_AIR,
                 time: float | None = None) -> np.ndarray:
    """(F, 2, 2) complex K with [p_glottis, u_glottis] = K [p_lips, u_lips]; ``freqs`` (F,) Hz > 0;
    ``wall``: yielding walls (None: rigid)."""
    f = np.asarray(freqs, dtype=float).reshape(-1)
    if np.any(f <= 0):
        raise InputError("frequencies must be > 0", "freqs")
    w = 2 * np.pi * f
    areas = np.maximum(area_function.static_areas(time), MIN_AREA)
    wall_term = 0.0 if wall is None else rho * c**2 / wall.impedance(f)  # (F,) times S gives y - i w A
    k_mat = np.broadcast_to(np.eye(2, dtype=complex), (f.size, 2, 2)).copy()
    wall_area = np.zeros_like(areas) if wall is None else wall.wall_area(areas)
    for length, a, s in zip(area_function.lengths, areas, wall_area, strict=True):
        d = d0 * a**-1.5
        dd = dd0 * a**-1.5
        y = 1j * w * a + s * wall_term
        k = np.sqrt(-(1j * w / a + d) / (dd + c**2 / y))
        z = 1j * c * k / y
        kl = k * length
        cs, sn = np.cos(kl), np.sin(kl)
        t = np.empty((f.size, 2, 2), dtype=complex)
        t[:, 0, 0] = cs
        t[:, 0, 1] = 1j * z * sn
        t[:, 1, 0] = 1j * sn / z
        t[:, 1, 1] = cs
        k_mat = k_mat @ t
    return k_mat


def _loss_terms(walls: str, losses: bool, d0: float | None, dd0: float | None,
                wall: WallImpedance | None) -> tuple[float, float, WallImpedance | None]:
    model = tract_losses(walls if losses else "rigid", wall)
    return (model.d0 if d0 is None else d0), (model.dd0 if dd0 is None else dd0), model.wall


def transfer_function(area_function: AreaFunction, freqs: np.ndarray, *, losses: bool = True,
                      walls: Walls = "lossy", radiation: Radiation = "piston", c: float = C_SOUND,
                      d0: float | None = None, dd0: float | None = None, wall: WallImpedance | None = None,
                      rho: float = RHO_AIR, time: float | None = None) -> np.ndarray:
    """(F,) complex volume-velocity transfer function U_lips / U_glottis.

    ``walls``: ``rigid``, ``lossy`` (the default of these functions, so that "lossy" keeps its meaning
    for their callers) or ``yielding`` (:mod:`workbench.acoustics.walls`; the default of the command line
    and the synthesizer); ``losses=False`` is ``rigid``; ``d0``/``dd0`` replace the model's resistive coefficients, ``wall`` its wall constants.
    """
    d0_, dd0_, wall_ = _loss_terms(walls, losses, d0, dd0, wall)
    k_mat = chain_matrix(area_function, freqs, c=c, d0=d0_, dd0=dd0_, wall=wall_, rho=rho, time=time)
    a_lips = float(area_function.static_areas(time)[-1])
    zr = radiation_impedance(a_lips, np.asarray(freqs, dtype=float).reshape(-1), radiation, c)
    return 1.0 / (k_mat[:, 1, 0] * zr + k_mat[:, 1, 1])


def lossless_resonances(area_function: AreaFunction, n: int = 4, *, c: float = C_SOUND,
                        radiation: Literal["ideal", "inertance"] = "ideal", fmax: float | None = None,
                        time: float | None = None) -> np.ndarray:
    """(n,) float Hz: the lowest resonances of the lossless tube, closed at the glottis.

    Roots of the real function g(f) = u_glottis / u_lips (chain-matrix entry), bracketed on a fine grid
    and refined by Brent's method: exact up to round-off for the piecewise-constant tube.
    """
    if radiation not in ("ideal", "inertance"):
        raise InputError("lossless resonances need radiation 'ideal' or 'inertance'", "radiation")
    fmax = fmax or max(6000.0, (2 * n + 1) * c / (4 * area_function.length) * 2.5)
    a_lips = float(area_function.static_areas(time)[-1])

    def g(f: np.ndarray) -> np.ndarray:
        k_mat = chain_matrix(area_function, np.atleast_1d(f), c=c, time=time)
        zr = radiation_impedance(a_lips, np.atleast_1d(f), radiation, c)
        return np.real(k_mat[:, 1, 0] * zr + k_mat[:, 1, 1])

    grid = np.linspace(1.0, fmax, int(fmax / 2) + 1)
    vals = g(grid)
    out: list[float] = []
    for i in np.nonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0)[0]:
        out.append(brentq(lambda x: float(g(np.array([x]))[0]), grid[i], grid[i + 1], xtol=1e-9))
        if len(out) == n:
            break
    res = np.full(n, np.nan)
    res[: len(out)] = out
    return res


def peak_frequencies(freqs: np.ndarray, magnitude: np.ndarray, n: int = 4, *, fmin: float = 100.0) -> np.ndarray:
    """(n,) float Hz: the n lowest local maxima of ``magnitude`` (F,) above ``fmin``, refined by a parabola
    through the log magnitude at the peak and its neighbours; NaN where fewer peaks exist."""
    f = np.asarray(freqs, dtype=float)
    m = np.log(np.maximum(np.asarray(magnitude, dtype=float), 1e-300))
    idx = np.nonzero((m[1:-1] > m[:-2]) & (m[1:-1] >= m[2:]))[0] + 1
    idx = idx[f[idx] >= fmin]
    out = np.full(n, np.nan)
    for j, i in enumerate(idx[:n]):
        y0, y1, y2 = m[i - 1], m[i], m[i + 1]
        den = y0 - 2 * y1 + y2
        delta = 0.5 * (y0 - y2) / den if den != 0 else 0.0
        out[j] = f[i] + delta * (f[i + 1] - f[i])
    return out


def lossy_resonances(area_function: AreaFunction, n: int = 4, *, c: float = C_SOUND, walls: Walls = "lossy",
                     d0: float | None = None, dd0: float | None = None, wall: WallImpedance | None = None,
                     radiation: Radiation = "piston", fmax: float = 6000.0, df: float = 1.0,
                     time: float | None = None) -> np.ndarray:
    """(n,) float Hz: peaks of |U_lips / U_glottis| (closed glottis) with the wall model ``walls`` and
    radiation; options as :func:`transfer_function`."""
    f = np.arange(df, fmax, df)
    h = transfer_function(area_function, f, walls=walls, radiation=radiation, c=c, d0=d0, dd0=dd0, wall=wall,
                          time=time)
    return peak_frequencies(f, np.abs(h), n)


def open_glottis_impedance(flow: float, freqs: np.ndarray, *, ps: float = 800.0, thickness: float = 0.3e-2,
                           rho: float = RHO_AIR, c: float = C_SOUND) -> np.ndarray:
    """Scaled impedance (F,) complex of an open glottis passing the mean ``flow`` (m^3/s) under the lung
    pressure ``ps`` (Pa): the orifice's small-signal resistance dP/dU = 2 ps / U (kinetic pressure
    drop 1.37 rho U^2 / 2 A^2 = ps, which also gives the area A) plus the inertance rho ``thickness`` / A
    of the slit, divided by rho c (the scaling of :func:`radiation_impedance`)."""
    if flow <= 0 or ps <= 0 or thickness < 0:
        raise InputError("flow and ps must be > 0, thickness >= 0", "open glottis")
    w = 2 * np.pi * np.asarray(freqs, dtype=float)
    area = flow * np.sqrt(1.37 * rho / (2.0 * ps))
    return (2.0 * ps / flow + 1j * w * rho * thickness / area) / (rho * c)


def loaded_resonances(area_function: AreaFunction, glottal_impedance, n: int = 4, *, c: float = C_SOUND,
                      radiation: Radiation = "ideal", walls: Walls = "lossy", d0: float | None = None,
                      dd0: float | None = None, wall: WallImpedance | None = None, fmax: float = 6000.0,
                      df: float = 0.5) -> np.ndarray:
    """(n,) float Hz: peaks of U_lips / U_source when the glottal end is loaded by
    ``glottal_impedance(freqs) -> (F,) complex`` (scaled, in parallel with the flow source; an infinite
    impedance is the closed glottis of :func:`lossy_resonances`)."""
    f = np.arange(df, fmax, df)
    d0_, dd0_, wall_ = _loss_terms(walls, True, d0, dd0, wall)
    k_mat = chain_matrix(area_function, f, c=c, d0=d0_, dd0=dd0_, wall=wall_)
    zr = radiation_impedance(float(area_function.static_areas()[-1]), f, radiation, c)
    zg = np.asarray(glottal_impedance(f), dtype=complex)
    h = 1.0 / ((k_mat[:, 1, 0] * zr + k_mat[:, 1, 1]) + (k_mat[:, 0, 0] * zr + k_mat[:, 0, 1]) / zg)
    return peak_frequencies(f, np.abs(h), n)
