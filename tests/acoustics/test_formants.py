"""Burg formant measurement: known all-pole signals, and agreement with Praat (parselmouth)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from workbench.acoustics.area import uniform_tube
from workbench.acoustics.formants import (
    burg_lpc,
    formant_table,
    lpc_poles_to_formants,
    measure_formants,
    spectrum,
)
from workbench.acoustics.glottis import TwoMassGlottis
from workbench.acoustics.timedomain import simulate
from workbench.acoustics.vowels import vowel_area_function


def _all_pole(freqs, bws, fs, n, seed=0):
    a = np.array([1.0])
    for f, b in zip(freqs, bws, strict=True):
        r = np.exp(-np.pi * b / fs)
        a = np.convolve(a, [1, -2 * r * np.cos(2 * np.pi * f / fs), r * r])
    x = np.random.default_rng(seed).standard_normal(n)
    return lfilter([1.0], a, x)


def test_burg_recovers_known_poles():
    fs = 10000
    y = _all_pole([500, 1500, 2500], [60, 90, 120], fs, 4000)
    f, b = lpc_poles_to_formants(burg_lpc(y, 6), fs)
    np.testing.assert_allclose(f, [500, 1500, 2500], rtol=0.02)
    np.testing.assert_allclose(b, [60, 90, 120], rtol=0.5)


def test_measure_formants_on_all_pole_noise():
    # generated at the analysis rate (2 x 5000 Hz) and analysed without pre-emphasis (alpha = 0)
    fs = 10000
    y = _all_pole([700, 1200, 2500, 3500], [80, 90, 120, 150], fs, fs)
    got = measure_formants(y, fs, max_number_of_formants=4, pre_emphasis_from=1e7)
    np.testing.assert_allclose(got, [700, 1200, 2500, 3500], rtol=0.02)


def _praat(audio, fs, start):
    parselmouth = pytest.importorskip("parselmouth")
    fm = parselmouth.Sound(audio, fs).to_formant_burg(max_number_of_formants=5, maximum_formant=5000,
                                                      window_length=0.025, pre_emphasis_from=50)
    times = np.arange(start, audio.size / fs - 0.03, 0.005)
    return np.array([np.nanmedian([fm.get_value_at_time(k, t) for t in times]) for k in (1, 2, 3)])


@pytest.mark.parametrize("case", ["tube", "a", "i", "u"])
def test_agrees_with_praat_burg(case):
    af = uniform_tube() if case == "tube" else vowel_area_function(case)
    glottis = TwoMassGlottis(q=0.5, ps=600.0, ag01=0.0, ag02=0.0) if case == "tube" else None
    res = simulate(af, 0.5, glottis=glottis)
    # like Praat, keeping every pole (by default poles wider than 1000 Hz are dropped, which Praat does not:
    # for the built-in /a/ and /i/ it reports such a pole, 1700-2500 Hz wide, as F3 or F2)
    ours = measure_formants(res.audio, res.fs, start=0.25, max_bandwidth=None)[:3]
    np.testing.assert_allclose(ours, _praat(res.audio, res.fs, 0.25), rtol=0.03)


def test_spectrum_peak_and_table():
    fs = 16000
    t = np.arange(fs) / fs
    f, db = spectrum(np.sin(2 * np.pi * 1000 * t), fs)
    assert abs(f[np.argmax(db)] - 1000) <= 10 and db.max() == 0
    table = formant_table({"/a/": [730, 1090, 2440], "/x/": [np.nan, 1, 2]})
    assert "| /a/ | 730 | 1090 | 2440 |" in table and "n/a" in table
