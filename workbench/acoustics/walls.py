"""Wall models of the 1D tract solvers: ``rigid``, ``lossy`` and ``yielding``.

``rigid``: hard, lossless walls (the classical lossless tube).

``lossy``: the resistive losses of van den Doel & Ascher (2008), d(A) = d0 A^-1.5 with d0 = 1.6 m/s and
D(A) = D0 A^-1.5 with D0 = 0.002 m^3/s, on rigid walls.

``yielding``: the soft-tissue walls move. Each unit of wall area is a mass-spring-damper driven by the
acoustic pressure P, with the specific impedance (Pa s/m)

    Z_w(w) = R_w + i w M_w + K_w / (i w),        wall normal velocity v_w = P / Z_w,

and the air loses volume velocity S v_w per unit length of tract into the walls, S the vibrating wall
area per unit length. The constants are the soft-tissue values M_w = 1.5 g/cm^2, R_w = 1600 dyn s/cm^3,
K_w = 3e5 dyn/cm^3 of Sondhi & Schroeter (1987, IEEE Trans. ASSP 35, 955-967), who take them from the
measurements of Ishizaka, French & Flanagan (1975, IEEE Trans. ASSP 23, 370-373). These are the values as
commonly cited for frequency-domain tract models; the original 1975 tables were not re-read for this module.

The wall area S has two laws (``WallImpedance.area_ratio``):

- ``area_ratio = s`` (the default): S = s A, proportional to the cross-section. Then the closed tract's
  uniform-pressure mode sits at the same frequency F_w for every shape, w_w^2 = (K_w + rho c^2 s) / M_w,
  which is the premise of Fant's rule F1^2 ~ F1_rigid^2 + F_w^2 for the walls' effect on F1. s is set
  from F_w = ``CLOSED_TRACT_HZ`` = 200 Hz, the low-frequency resonance measured on closed or
  lengthened human tracts (about 200 Hz: Radolf et al. 2016, J. Sound Vib. 366, 556-570), so
  s = ((2 pi F_w)^2 M_w - K_w) / (rho c^2) = 148 1/m (a circle of 5.7 cm^2 has this S / A).
- ``area_ratio = None``: S = 2 sqrt(pi A), the perimeter of a circular section. Narrow sections then get
  relatively more wall (S / A = 2 / r), and the closed-tract mode depends on the area (230 Hz at 3 cm^2).
  Against Story (2008)'s calculated formants this law reads F1 about 5 % high for most vowels (the
  proportional law about 1 %; ``docs/results/acoustics.md``).

The air's viscous friction stays as the series resistance d(A) with d0 taken from the boundary-layer
resistance (S / A^2) sqrt(w rho mu / 2) of a circular duct at 500 Hz (the F1 of a neutral tract):
d0 = 2 sqrt(pi) sqrt(pi f mu / rho) = 0.57 m/s; the D(A) term is that of ``lossy``.

A closed-closed tube resonates at the wall resonance: the air's compliance A / (rho c^2) against the
walls' mass and stiffness per unit length gives (R_w = 0) w_c^2 = (K_w + rho c^2 S / A) / M_w
(:func:`closed_tube_resonance`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from workbench.errors import InputError

Walls = Literal["rigid", "lossy", "yielding"]
WALL_MODELS: tuple[str, ...] = ("rigid", "lossy", "yielding")
#: the wall model of the command line, the synthesizer and the lossy resonances unless told otherwise
DEFAULT_WALLS: Walls = "yielding"

#: van den Doel & Ascher (2008) resistive losses (``lossy``): m/s and m^3/s
D0_LOSSY = 1.6
DD0_LOSSY = 0.002
#: air viscosity (Pa s) and density (kg/m^3) behind the viscous d0 of ``yielding``
MU_AIR = 1.86e-5
RHO_WALLS = 1.14
#: frequency (Hz) at which the viscous boundary-layer resistance of ``yielding`` is evaluated
VISCOUS_REFERENCE_HZ = 500.0
D0_VISCOUS = 2.0 * np.sqrt(np.pi) * np.sqrt(np.pi * VISCOUS_REFERENCE_HZ * MU_AIR / RHO_WALLS)


#: Hz, the closed tract's wall resonance that sets the default wall area per unit cross-section
CLOSED_TRACT_HZ = 200.0
#: soft-tissue wall per unit area (Sondhi & Schroeter 1987): kg/m^2, Pa s/m, Pa/m
WALL_MASS = 15.0
WALL_RESISTANCE = 16000.0
WALL_STIFFNESS = 3.0e6


def area_ratio_for(closed_hz: float, mass: float = WALL_MASS, stiffness: float = WALL_STIFFNESS, *,
                   rho: float = RHO_WALLS, c: float = 350.0) -> float:
    """1/m: the wall area per unit length and unit cross-section s (S = s A) that puts the closed
    tract's wall resonance at ``closed_hz``: s = ((2 pi f)^2 M - K) / (rho c^2)."""
    s = ((2 * np.pi * closed_hz) ** 2 * mass - stiffness) / (rho * c**2)
    if not np.isfinite(s) or s <= 0:
        raise InputError(f"a wall of mass {mass} kg/m^2 and stiffness {stiffness} Pa/m resonates above "
                         f"{closed_hz} Hz on its own", "closed_hz")
    return float(s)


#: 1/m, the default S / A of ``yielding`` (148 1/m)
AREA_RATIO = area_ratio_for(CLOSED_TRACT_HZ)


@dataclass(frozen=True)
class WallImpedance:
    """Specific wall impedance per unit area, SI: mass kg/m^2, resistance Pa s/m, stiffness Pa/m, and the
    wall area per unit length: S = ``area_ratio`` A (1/m), or the circular perimeter 2 sqrt(pi A) when
    ``area_ratio`` is None.

    Defaults: 1.5 g/cm^2, 1600 dyn s/cm^3, 3e5 dyn/cm^3 (Sondhi & Schroeter 1987, after Ishizaka, French
    & Flanagan 1975) and S / A = :data:`AREA_RATIO` (closed-tract resonance 200 Hz).
    """

    mass: float = WALL_MASS
    resistance: float = WALL_RESISTANCE
    stiffness: float = WALL_STIFFNESS
    area_ratio: float | None = AREA_RATIO

    def __post_init__(self) -> None:
        for name in ("mass", "resistance", "stiffness"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise InputError("must be finite and >= 0", f"wall.{name}")
        if self.mass == 0 and self.resistance == 0:
            raise InputError("a wall needs a mass or a resistance", "wall")
        if self.area_ratio is not None and not (np.isfinite(self.area_ratio) and self.area_ratio > 0):
            raise InputError("must be a finite number > 0 (1/m) or None (circular perimeter)", "wall.area_ratio")

    def wall_area(self, area: np.ndarray) -> np.ndarray:
        """(n,) m: the vibrating wall area per unit length of sections of ``area`` (n,) m^2."""
        a = np.asarray(area, dtype=float)
        return perimeter(a) if self.area_ratio is None else self.area_ratio * a

    def impedance(self, freqs: np.ndarray) -> np.ndarray:
        """(F,) complex Pa s/m at ``freqs`` (F,) Hz > 0: R + i w M + K / (i w)."""
        w = 2 * np.pi * np.asarray(freqs, dtype=float)
        if np.any(w <= 0):
            raise InputError("frequencies must be > 0", "freqs")
        return self.resistance + 1j * w * self.mass - 1j * self.stiffness / w


@dataclass(frozen=True)
class TractLosses:
    """What a solver needs of a wall model: ``d0`` (m/s) and ``dd0`` (m^3/s) of the resistive terms
    d0 A^-1.5 and D0 A^-1.5, and the moving wall (None: rigid)."""

    d0: float
    dd0: float
    wall: WallImpedance | None


def tract_losses(walls: str, wall: WallImpedance | None = None) -> TractLosses:
    """The loss terms of the wall model ``walls`` (``rigid``, ``lossy`` or ``yielding``); ``wall``
    replaces the default soft-tissue constants of ``yielding``."""
    if walls == "rigid":
        return TractLosses(0.0, 0.0, None)
    if walls == "lossy":
        return TractLosses(D0_LOSSY, DD0_LOSSY, None)
    if walls == "yielding":
        return TractLosses(float(D0_VISCOUS), DD0_LOSSY, wall or WallImpedance())
    raise InputError(f"unknown walls {walls!r}; use {', '.join(WALL_MODELS)}", "walls")


def perimeter(area: np.ndarray) -> np.ndarray:
    """(n,) m: perimeter 2 sqrt(pi A) of circular sections of ``area`` (n,) m^2."""
    return 2.0 * np.sqrt(np.pi * np.asarray(area, dtype=float))


def closed_tube_resonance(area: float, wall: WallImpedance | None = None, *, rho: float = RHO_WALLS,
                          c: float = 350.0) -> float:
    """Hz: the uniform-pressure mode of a closed-closed circular tube of cross-section ``area`` (m^2)
    with walls ``wall`` (resistance ignored): sqrt((K + rho c^2 S / A) / M) / (2 pi), S = ``wall.wall_area``."""
    wall = wall or WallImpedance()
    if area <= 0:
        raise InputError("must be > 0", "area")
    if wall.mass <= 0:
        raise InputError("a wall without mass has no resonance", "wall.mass")
    s_over_a = float(wall.wall_area(np.array([area]))[0]) / area
    return float(np.sqrt((wall.stiffness + rho * c**2 * s_over_a) / wall.mass) / (2 * np.pi))
