"""Yielding walls: closed-form tube cases, agreement of the three 1D solvers, published area functions."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.acoustics.area import uniform_tube
from workbench.acoustics.chain import C_SOUND, RHO_AIR, chain_matrix, lossy_resonances, peak_frequencies
from workbench.acoustics.published import STORY_2008, published_area_function, published_vowel
from workbench.acoustics.timedomain import impulse_transfer_function, simulate
from workbench.acoustics.walls import (
    AREA_RATIO,
    CLOSED_TRACT_HZ,
    D0_VISCOUS,
    WallImpedance,
    area_ratio_for,
    closed_tube_resonance,
    tract_losses,
)
from workbench.acoustics.webster import webster_resonances
from workbench.errors import InputError

#: the soft-tissue wall without its resistance: the closed-form cases are lossless
ELASTIC = WallImpedance(resistance=0.0)
#: the soft-tissue wall on the perimeter of circular sections (S = 2 sqrt(pi A))
CIRCULAR = WallImpedance(area_ratio=None)
AREA = 3e-4
LENGTH = 0.175


def _closed_open_roots(wall: WallImpedance, n: int) -> np.ndarray:
    """Resonances (Hz) of a uniform closed-open tube with lossless yielding walls, by hand: with the wall
    shunt q = rho c^2 S / A, k^2 c^2 = w^2 (1 - q / (M w^2 - K)), and k L = (2m - 1) pi / 2 gives
    M w^4 - (K + q + M w_m^2) w^2 + K w_m^2 = 0 for each rigid resonance w_m."""
    q = RHO_AIR * C_SOUND**2 * float(wall.wall_area(np.array([AREA]))[0]) / AREA
    out = []
    for m in range(1, n + 1):
        wm2 = ((2 * m - 1) * np.pi * C_SOUND / (2 * LENGTH)) ** 2
        b = wall.stiffness + q + wall.mass * wm2
        disc = np.sqrt(b * b - 4 * wall.mass * wall.stiffness * wm2)
        out.append(np.sqrt((b + disc) / (2 * wall.mass)) / (2 * np.pi))  # the acoustic root (the other is the wall's)
    return np.array(out)


def test_closed_tube_resonance_by_hand():
    # circular perimeter, 1.5 g/cm^2 wall on a 3 cm^2 tube: S / A = 2 / r, w^2 = (3e6 + 1.14 * 350^2 * 2 / r) / 15
    r = np.sqrt(AREA / np.pi)
    expected = np.sqrt((3.0e6 + 1.14 * 350.0**2 * 2.0 / r) / 15.0) / (2 * np.pi)
    assert closed_tube_resonance(AREA, CIRCULAR) == pytest.approx(expected, rel=1e-12)
    assert 200.0 < expected < 260.0  # the closed tract no longer resonates at 0 Hz
    # the default wall area S = s A: s = ((2 pi 200)^2 1.5e-3 kg/cm^2 ... ) by hand, in SI
    s = ((2 * np.pi * 200.0) ** 2 * 15.0 - 3.0e6) / (1.14 * 350.0**2)
    assert AREA_RATIO == pytest.approx(s, rel=1e-12) and 140.0 < s < 155.0
    # and every cross-section's closed tract rings at the same 200 Hz
    for area in (0.3e-4, AREA, 8e-4):
        assert closed_tube_resonance(area) == pytest.approx(CLOSED_TRACT_HZ, rel=1e-12)
    assert area_ratio_for(CLOSED_TRACT_HZ) == pytest.approx(AREA_RATIO, rel=1e-12)
    with pytest.raises(InputError):
        area_ratio_for(50.0)  # the wall's own resonance (71 Hz) is above it


@pytest.mark.parametrize("elastic", [ELASTIC, WallImpedance(resistance=0.0, area_ratio=None)],
                         ids=["area-proportional", "perimeter"])
def test_closed_closed_tube_resonates_at_the_wall_resonance(elastic):
    tube = uniform_tube(LENGTH, AREA, 40)
    fc = closed_tube_resonance(AREA, elastic)
    web = webster_resonances(tube, 2, wall=elastic, lips="closed").frequencies
    assert web[0] == pytest.approx(fc, rel=1e-4)
    assert web[1] > C_SOUND / (2 * LENGTH)  # the first axial mode (1000 Hz rigid) is raised a little
    rigid = webster_resonances(tube, 1, lips="closed").frequencies
    assert rigid[0] == pytest.approx(C_SOUND / (2 * LENGTH), rel=1e-4)  # rigid: nothing below c / 2L
    # chain matrix, closed lips (u_lips = 0): p_lips / u_glottis = 1 / K_10, peaks above the walls' own 71 Hz
    f = np.arange(100.0, 1500.0, 0.05)
    k = chain_matrix(tube, f, wall=elastic)
    assert peak_frequencies(f, 1.0 / np.abs(k[:, 1, 0]), 1)[0] == pytest.approx(fc, rel=1e-4)


@pytest.mark.parametrize("elastic", [ELASTIC, WallImpedance(resistance=0.0, area_ratio=None)],
                         ids=["area-proportional", "perimeter"])
def test_closed_open_tube_with_walls_by_hand(elastic):
    tube = uniform_tube(LENGTH, AREA, 40)
    ref = _closed_open_roots(elastic, 4)
    fd = lossy_resonances(tube, 4, walls="yielding", wall=elastic, d0=0.0, dd0=0.0, radiation="ideal", df=0.3)
    np.testing.assert_allclose(fd, ref, rtol=2e-4)
    web = webster_resonances(tube, 4, wall=elastic).frequencies
    np.testing.assert_allclose(web, ref, rtol=2e-4)
    # without wall stiffness it is the classical rule F1^2 = F1_rigid^2 + F_closed^2
    mass_only = WallImpedance(resistance=0.0, stiffness=0.0)
    f1 = _closed_open_roots(mass_only, 1)[0]
    assert f1 == pytest.approx(np.hypot(500.0, closed_tube_resonance(AREA, mass_only)), rel=1e-9)


@pytest.mark.parametrize("wall", [WallImpedance(), CIRCULAR], ids=["area-proportional", "perimeter"])
@pytest.mark.parametrize("vowel", ["i", "a", "u"])
def test_time_domain_and_chain_matrix_agree_with_yielding_walls(vowel, wall):
    af = published_area_function("story2008", vowel)
    f, h = impulse_transfer_function(af, duration=0.4, walls="yielding", wall=wall)
    td = peak_frequencies(f, np.abs(h), 4)
    fd = lossy_resonances(af, 4, walls="yielding", wall=wall)
    np.testing.assert_allclose(td, fd, rtol=0.01)
    # the solver step is not a whole fraction of the audio period; whole substeps give the same formants
    assert af.n_sections == 44
    f3, h3 = impulse_transfer_function(af, duration=0.4, walls="yielding", wall=wall, substeps=3)
    np.testing.assert_allclose(peak_frequencies(f3, np.abs(h3), 4), td, rtol=0.005)


@pytest.mark.parametrize("vowel", ["i", "a", "u"])
def test_webster_and_chain_matrix_agree_with_yielding_walls(vowel):
    af = published_area_function("story2008", vowel)
    web = webster_resonances(af, 3, wall=WallImpedance()).frequencies
    fd = lossy_resonances(af, 3, walls="yielding", d0=0.0, dd0=0.0, radiation="ideal")
    np.testing.assert_allclose(web, fd, rtol=0.01)
    assert webster_resonances(af, 3, wall=WallImpedance(), n_modes=96).frequencies == pytest.approx(web, rel=1e-4)


def test_yielding_walls_raise_the_low_f1_of_close_vowels_to_the_published_values():
    # Story (2008): the paper's calculated F1-F3 (a model with yielding walls) for the 2002 set
    for vowel in ("i", "u"):
        pv = published_vowel("story2008", vowel)
        af = pv.area_function()
        lossy = lossy_resonances(af, 3, walls="lossy")
        yielding = lossy_resonances(af, 3, walls="yielding")
        assert lossy[0] < 0.82 * pv.formants_hz[0]  # rigid lossy walls: F1 some 20 % low
        assert yielding[0] > 1.2 * lossy[0]  # the walls raise it by tens of percent
        np.testing.assert_allclose(yielding, pv.formants_hz, rtol=0.06)


def test_yielding_resonances_of_all_story_2008_vowels():
    errors = []
    for pv in STORY_2008.values():
        f = lossy_resonances(pv.area_function(), 3, walls="yielding")
        errors.append(np.abs(f / np.asarray(pv.formants_hz) - 1))
    err = np.array(errors)
    assert err.shape == (11, 3)
    assert err.max() < 0.05 and np.median(err) < 0.015


def test_synthesis_with_walls_closed_phase_matches_resonances():
    af = published_area_function("story2008", "i")
    from workbench.acoustics.formants import closed_phase_formants

    res = simulate(af, 0.5, walls="yielding")
    cp = closed_phase_formants(res.audio, res.fs, res.glottal_flow, delay=af.length / C_SOUND, start=0.25)
    np.testing.assert_allclose(cp[:3], lossy_resonances(af, 3, walls="yielding"), rtol=0.03)


def test_wall_models_and_bad_input():
    assert tract_losses("rigid").wall is None and tract_losses("rigid").d0 == 0.0
    assert tract_losses("lossy").d0 == 1.6 and tract_losses("lossy").wall is None
    y = tract_losses("yielding")
    assert y.wall == WallImpedance() and y.d0 == pytest.approx(D0_VISCOUS)
    # viscous boundary-layer resistance at 500 Hz by hand: 2 sqrt(pi) sqrt(pi 500 mu / rho)
    assert D0_VISCOUS == pytest.approx(2 * np.sqrt(np.pi) * np.sqrt(np.pi * 500 * 1.86e-5 / 1.14), rel=1e-12)
    with pytest.raises(InputError):
        tract_losses("soft")
    with pytest.raises(InputError):
        WallImpedance(mass=-1.0)
    with pytest.raises(InputError):
        simulate(uniform_tube(), 0.05, walls="soft")  # type: ignore[arg-type]
    with pytest.raises(InputError):
        published_vowel("story2008", "y")
    with pytest.raises(InputError):
        webster_resonances(uniform_tube(), 2, lips="half")  # type: ignore[arg-type]


def test_praat_burg_of_the_synthesized_audio():
    parselmouth = pytest.importorskip("parselmouth")
    from workbench.acoustics.formants import measure_formants

    af = published_area_function("story2008", "a")
    res = simulate(af, 0.5, walls="yielding")
    fm = parselmouth.Sound(res.audio, res.fs).to_formant_burg(
        time_step=None, max_number_of_formants=5, maximum_formant=5000, window_length=0.025, pre_emphasis_from=50)
    times = np.arange(0.27, 0.48, 0.005)
    praat = np.nanmedian([[fm.get_value_at_time(k, t) for t in times] for k in (1, 2, 3)], axis=1)
    ours = measure_formants(res.audio, res.fs, start=0.25)[:3]
    np.testing.assert_allclose(ours, praat, rtol=0.02)  # the built-in Burg measures as Praat does


@pytest.mark.parametrize("vowel", ["i", "a", "u"])
def test_audio_burg_formants_of_the_corner_vowels_near_the_published(vowel):
    """The audio's whole-cycle Burg F1-F3 (default walls and modal glottis) within 10 % of Story (2008)'s
    calculated formants; its closed-phase formants within 2 % of the chain matrix's resonances."""
    from workbench.acoustics.formants import closed_phase_formants, measure_formants

    pv = published_vowel("story2008", vowel)
    af = pv.area_function()
    res = simulate(af, 0.5)
    burg = measure_formants(res.audio, res.fs, start=0.25)[:3]
    np.testing.assert_allclose(burg, pv.formants_hz, rtol=0.10)
    cp = closed_phase_formants(res.audio, res.fs, res.glottal_flow, delay=af.length / C_SOUND, start=0.25)[:3]
    np.testing.assert_allclose(cp, lossy_resonances(af, 3, walls="yielding"), rtol=0.02)
