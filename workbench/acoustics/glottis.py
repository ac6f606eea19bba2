"""Two-mass model of the vocal folds (Ishizaka & Flanagan 1972), SI units.

Each fold is two masses on nonlinear springs, coupled by a spring; the glottal areas are
``A_k = ag0_k + 2 l x_k``. The flow is quasi-steady: the pressure drop across the glottis is the sum of
the entry contraction (1.37 rho U^2 / 2 A1^2), the viscous losses in both slits
(12 mu l^2 d_k U / A_k^3), the Bernoulli change between the masses and the pressure recovery at the exit
into the tract of area S. The masses are driven by the mean pressure over their slit times ``l d_k``.
Closed slits add a contact spring (h_k = 3 k_k with cubic term) and extra damping. Scaling masses by 1/q
and stiffnesses by q raises the natural frequency by q.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from workbench.errors import InputError


@dataclass(frozen=True)
class TwoMassGlottis:
    """Parameters (SI). Defaults: Ishizaka & Flanagan's fold values (0.125 / 0.025 g, 80000 / 8000 dyne/cm,
    coupling 25000 dyne/cm, l = 1.4 cm, d = 0.25 / 0.05 cm) in modal phonation: folds adducted at rest
    (rest areas 0; Ishizaka & Flanagan's 0.05 cm^2 is a slightly abducted glottis) under a conversational
    lung pressure of 500 Pa (5 cm H2O). The glottis then passes peak flows of about 300-400 cm^3/s into
    adult male vowel tracts (700-800 cm^3/s with 0.05 cm^2 and 800 Pa), and its load on the tract, which
    raises the F1 read from whole glottal cycles, is about half as strong (``docs/results/acoustics.md``)."""

    m1: float = 0.125e-3  #: kg
    m2: float = 0.025e-3  #: kg
    k1: float = 80.0  #: N/m
    k2: float = 8.0  #: N/m
    kc: float = 25.0  #: N/m
    zeta1: float = 0.1  #: damping ratio, open
    zeta2: float = 0.6
    zeta1_closed: float = 1.1  #: damping ratio, in contact
    zeta2_closed: float = 1.9
    eta_k: float = 1e6  #: 1/m^2, cubic spring term (100 / cm^2)
    eta_h: float = 5e6  #: 1/m^2, cubic contact term (500 / cm^2)
    contact_factor: float = 3.0  #: h_k = contact_factor * k_k
    length: float = 1.4e-2  #: m, glottal length l
    d1: float = 0.25e-2  #: m, thickness of mass 1
    d2: float = 0.05e-2  #: m, thickness of mass 2
    ag01: float = 0.0  #: m^2, rest area of slit 1
    ag02: float = 0.0  #: m^2, rest area of slit 2
    ps: float = 500.0  #: Pa, subglottal (lung) pressure
    q: float = 0.6  #: tension factor (f0 scales about linearly with q; 0.6 gives about 100-110 Hz)
    mu: float = 1.86e-5  #: Pa s, air viscosity
    onset: float = 0.02  #: s, rise time of the lung pressure

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not np.isfinite(value):
                raise InputError("must be finite", f"glottis.{name}")
        for name in ("m1", "m2", "k1", "k2", "length", "d1", "d2", "q"):
            if getattr(self, name) <= 0:
                raise InputError("must be > 0", f"glottis.{name}")
        for name in ("kc", "ag01", "ag02", "ps", "mu", "onset", "zeta1", "zeta2", "zeta1_closed", "zeta2_closed"):
            if getattr(self, name) < 0:
                raise InputError("must be >= 0", f"glottis.{name}")

    def packed(self) -> np.ndarray:
        """(16,) float array for the compiled kernel: m1 m2 k1 k2 kc r1 r2 r1c r2c eta_k eta_h h1 h2 l d1 d2."""
        m1, m2 = self.m1 / self.q, self.m2 / self.q
        k1, k2, kc = self.k1 * self.q, self.k2 * self.q, self.kc * self.q
        r1 = 2 * self.zeta1 * np.sqrt(m1 * k1)
        r2 = 2 * self.zeta2 * np.sqrt(m2 * k2)
        r1c = 2 * self.zeta1_closed * np.sqrt(m1 * k1)
        r2c = 2 * self.zeta2_closed * np.sqrt(m2 * k2)
        return np.array([m1, m2, k1, k2, kc, r1, r2, r1c, r2c, self.eta_k, self.eta_h,
                         self.contact_factor * k1, self.contact_factor * k2, self.length, self.d1, self.d2])
