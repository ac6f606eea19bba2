"""Chain-matrix and Webster resonances against closed-form tube solutions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from workbench.acoustics.area import AreaFunction, uniform_tube
from workbench.acoustics.chain import lossless_resonances, lossy_resonances, peak_frequencies
from workbench.acoustics.webster import scaled_resonances, webster_resonances

REF = np.array([500.0, 1500.0, 2500.0, 3500.0])


def test_uniform_tube_lossless_chain_matrix():
    f = lossless_resonances(uniform_tube(0.175, 3e-4, 40), 4, c=350.0)
    np.testing.assert_allclose(f, REF, rtol=0.005)


def test_uniform_tube_webster_fe():
    f = webster_resonances(uniform_tube(0.175, 3e-4, 40), 4, c=350.0).frequencies
    np.testing.assert_allclose(f, REF, rtol=0.005)


def test_end_inertance_matches_analytic_condition():
    # closed-open tube with an end mass of length dl: cos(kL) = k dl sin(kL)
    length, area = 0.175, 3e-4
    dl = 8 * np.sqrt(area / np.pi) / (3 * np.pi)
    g = lambda f: np.cos(2 * np.pi * f / 350 * length) - 2 * np.pi * f / 350 * dl * np.sin(2 * np.pi * f / 350 * length)  # noqa: E731
    expected = [brentq(g, lo, lo + 999) for lo in (1, 1001, 2001)]
    f = lossless_resonances(uniform_tube(length, area, 40), 3, radiation="inertance")
    np.testing.assert_allclose(f, expected, rtol=1e-6)
    np.testing.assert_allclose(f, [479, 1436, 2393], rtol=0.01)  # 0.8 r end correction estimate


def test_two_tube_closed_form():
    # back tube (glottis) A1, l1; front tube A2, l2: tan(k l1) tan(k l2) = A2 / A1
    a1, l1, a2, l2 = 1e-4, 0.09, 7e-4, 0.08
    af = AreaFunction(np.array([l1, l2]), np.array([a1, a2]))
    # pole-free form: a1 sin(k l1) sin(k l2) - a2 cos(k l1) cos(k l2) = 0
    def g(f):
        k = 2 * np.pi * f / 350
        return a1 * np.sin(k * l1) * np.sin(k * l2) - a2 * np.cos(k * l1) * np.cos(k * l2)

    grid = np.linspace(10, 4000, 40000)
    v = g(grid)
    roots = [brentq(g, grid[i], grid[i + 1]) for i in np.nonzero(np.sign(v[:-1]) != np.sign(v[1:]))[0]]
    got = lossless_resonances(af, 3)
    np.testing.assert_allclose(got, roots[:3], rtol=1e-6)


def test_losses_lower_and_broaden_but_stay_close():
    af = uniform_tube(0.175, 3e-4, 40)
    lossy = lossy_resonances(af, 4, radiation="ideal")
    np.testing.assert_allclose(lossy, REF, rtol=0.01)
    assert np.all(lossy < REF)


def test_curvature_correction_scales_constant_bend():
    kappa = 30.0
    base = uniform_tube(0.175, 3e-4, 40)
    bent = AreaFunction(base.lengths, base.areas, curvature=np.full(40, kappa))
    r = np.sqrt(3e-4 / np.pi)
    f0 = webster_resonances(base, 3).frequencies
    f1 = webster_resonances(bent, 3).frequencies
    np.testing.assert_allclose(f1, f0 / np.sqrt(1 + (r * kappa) ** 2 / 4), rtol=1e-6)
    np.testing.assert_allclose(webster_resonances(bent, 3, curvature=False).frequencies, f0, rtol=1e-9)


def test_webster_equals_chain_matrix_on_a_vowel():
    from workbench.acoustics.vowels import vowel_area_function

    af = vowel_area_function("a")
    np.testing.assert_allclose(webster_resonances(af, 4).frequencies, lossless_resonances(af, 4), rtol=1e-3)


def test_wall_admittance_damps():
    res = webster_resonances(uniform_tube(), 3, alpha=2e-5)
    assert np.all(res.damping > 0)
    np.testing.assert_allclose(res.frequencies, REF[:3], rtol=0.02)


def test_scaled_resonances_recovers_length_factor():
    af = uniform_tube(0.175, 3e-4, 40)
    ref = webster_resonances(af, 3).frequencies / 1.1
    factor, sr = scaled_resonances(af, ref, n_match=3)
    assert factor == pytest.approx(1.1, rel=1e-4)
    np.testing.assert_allclose(sr, ref, rtol=1e-4)


def test_peak_frequencies_parabolic_refinement():
    f = np.arange(0, 3000, 10.0)
    mag = np.exp(-((f - 1234.0) / 50) ** 2) + np.exp(-((f - 2345.0) / 50) ** 2)
    np.testing.assert_allclose(peak_frequencies(f, mag, 2), [1234.0, 2345.0], atol=0.5)
