"""Formants of synthesized audio with the default glottis: closed-phase analysis against the chain
matrix, and the open-glottis load that raises the whole-cycle F1."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.acoustics.area import uniform_tube
from workbench.acoustics.chain import (
    C_SOUND,
    loaded_resonances,
    lossless_resonances,
    lossy_resonances,
    open_glottis_impedance,
)
from workbench.acoustics.formants import closed_phase_formants, measure_formants
from workbench.acoustics.glottis import TwoMassGlottis
from workbench.acoustics.timedomain import simulate
from workbench.acoustics.vowels import vowel_area_function
from workbench.errors import InputError

REF = np.array([500.0, 1500.0, 2500.0, 3500.0])
TUBE = uniform_tube(0.175, 3e-4, 40)


@pytest.fixture(scope="module")
def tube_run():
    return simulate(TUBE, 0.8, radiation="ideal", walls="lossy")  # default two-mass glottis, rigid lossy walls


def test_default_glottis_tube_closed_phase_formants_within_3_percent(tube_run):
    r = tube_run
    f = closed_phase_formants(r.audio, r.fs, r.glottal_flow, delay=TUBE.length / C_SOUND, start=0.4)
    np.testing.assert_allclose(f, REF, rtol=0.01)  # the goal is 3 %


def test_whole_cycle_f1_rise_is_the_open_glottis_load(tube_run):
    """Burg over whole cycles puts F1 between the closed-glottis resonance and the resonance of the tube
    loaded by the open glottis at the cycle's peak flow (the orifice impedance 2 ps / U)."""
    r = tube_run
    burg = measure_formants(r.audio, r.fs, start=0.4)
    closed_f1 = lossless_resonances(TUBE, 1)[0]
    flow = r.glottal_flow[r.fs // 2:]
    peak = float(flow.max())
    mean_open = float(flow[flow > 0.05 * peak].mean())
    ps = TwoMassGlottis().ps
    f1_peak = loaded_resonances(TUBE, lambda f: open_glottis_impedance(peak, f, ps=ps), 1)[0]
    f1_mean = loaded_resonances(TUBE, lambda f: open_glottis_impedance(mean_open, f, ps=ps), 1)[0]
    assert closed_f1 < f1_mean < f1_peak
    assert closed_f1 * 1.02 < burg[0] < f1_peak
    # F2-F4 of the whole-cycle analysis stay within 3 % (the closure excites them; they decay faster)
    np.testing.assert_allclose(burg[1:], REF[1:], rtol=0.03)


def test_open_glottis_load_vanishes_for_small_flow():
    f = loaded_resonances(TUBE, lambda fr: open_glottis_impedance(1e-9, fr), 4)
    np.testing.assert_allclose(f, lossy_resonances(TUBE, 4, radiation="ideal"), atol=1.0)
    with pytest.raises(InputError):
        open_glottis_impedance(-1.0, np.array([100.0]))


@pytest.mark.parametrize("walls", ["lossy", "yielding"])
@pytest.mark.parametrize("vowel", ["a", "i", "u"])
def test_vowel_closed_phase_formants_match_the_chain_matrix(vowel, walls):
    af = vowel_area_function(vowel)
    r = simulate(af, 0.6, walls=walls)
    f = closed_phase_formants(r.audio, r.fs, r.glottal_flow, delay=af.length / C_SOUND, start=0.3)
    np.testing.assert_allclose(f[:3], lossy_resonances(af, 3, walls=walls), rtol=0.03)


def test_closed_phase_needs_closures():
    r = simulate(TUBE, 0.3, radiation="ideal")
    with pytest.raises(InputError, match="hardly closes"):
        closed_phase_formants(r.audio, r.fs, r.glottal_flow + 1e-4, start=0.15)  # a flow that never stops
    with pytest.raises(InputError):
        closed_phase_formants(r.audio, r.fs, r.glottal_flow[:-1])


def test_whole_cycle_f1_excess_is_the_source_tract_interaction():
    """The audio is the closed-glottis tract driven by the glottal flow; driven by the flow of the same glottis
    into a short wide tube (almost no acoustic load, so no formant ripple in the flow), Burg finds the
    tract's own F1, and the excess of the synthesized vowel's whole-cycle F1 is the interaction. It is about
    twice as large for a slightly abducted glottis at a high lung pressure (Ishizaka & Flanagan's rest area
    0.05 cm^2, 800 Pa) as for the default modal glottis (adducted, 500 Pa)."""
    from workbench.acoustics.area import uniform_tube as tube
    from workbench.acoustics.published import published_area_function

    af = published_area_function("story2008", "i")
    fs = 44100
    f1 = lossy_resonances(af, 1, walls="yielding")[0]
    lips = simulate(af, 0.5, walls="yielding", impulse=True, normalize=False).lips_flow_scaled
    assert lips is not None

    def burg_f1(flow: np.ndarray) -> float:
        audio = np.convolve(np.diff(flow, prepend=0.0), lips)[: flow.size]
        return float(measure_formants(audio, fs, start=0.25)[0])

    abducted = TwoMassGlottis(ag01=0.05e-4, ag02=0.05e-4, ps=800.0)
    own = simulate(af, 0.5, walls="yielding", glottis=abducted)
    unloaded = simulate(tube(0.02, 30e-4, 4), 0.5, walls="yielding", glottis=abducted).glottal_flow
    assert burg_f1(own.glottal_flow) == pytest.approx(measure_formants(own.audio, fs, start=0.25)[0], rel=0.01)
    assert burg_f1(unloaded) == pytest.approx(f1, rel=0.03)
    excess_abducted = burg_f1(own.glottal_flow) / f1 - 1
    assert excess_abducted > 0.10
    modal = simulate(af, 0.5, walls="yielding")
    excess_modal = measure_formants(modal.audio, fs, start=0.25)[0] / f1 - 1
    assert 0.0 < excess_modal < 0.6 * excess_abducted
    # the modal glottis passes a peak flow of a few hundred cm^3/s, the abducted one about twice that
    assert 2e-4 < modal.glottal_flow[fs // 4:].max() < 4.5e-4 < 6e-4 < own.glottal_flow[fs // 4:].max()
