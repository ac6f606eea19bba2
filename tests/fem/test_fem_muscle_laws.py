"""Muscle laws against hand-computed values (Peck, thesis Table 2.2 AT parameters) and exciters."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.fem import FEModel, MooneyRivlin, PeckLaw, structured_hex_mesh
from workbench.fem.actuators import BlemkerFibre


def test_peck_law_at_known_lengths() -> None:
    at = PeckLaw(158.0, 0.07554, 0.09592, 0.5)  # AT: fmax N, lopt m, lmax m, tendon ratio
    f, _, _ = at.force(np.array([0.07554, 0.09592, 0.03]), np.array([1.0, 1.0, 1.0]))
    # at lopt: normalised fibre length 1 -> full active force, no passive force
    assert f[0] == pytest.approx(158.0)
    # at lmax: l~ = (0.09592 - 0.03777) / 0.03777 = 1.54 > 1.5 -> no active force; passive = pfrac * fmax
    assert f[1] == pytest.approx(0.015 * 158.0)
    # very short: l~ = (0.03 - 0.03777) / 0.03777 < 0.5 -> nothing
    assert f[2] == 0.0
    lt = (0.085 - 0.5 * 0.07554) / (0.5 * 0.07554)
    expect = 158.0 * (0.4 * 0.5 * (1 + np.cos(2 * np.pi * lt)) + 0.015 * (0.085 - 0.07554) / (0.09592 - 0.07554))
    assert at.force(np.array([0.085]), np.array([0.4]))[0][0] == pytest.approx(expect)


def test_blemker_continuity_constants() -> None:
    b = BlemkerFibre(3e5, 1.0, 1.4, 0.05, 6.6)  # ArtiSynth defaults in fe-anchors
    assert b.p3 == pytest.approx(4.62436, rel=1e-5)
    assert b.p4 == pytest.approx(-5.82344, rel=1e-5)
    lb = np.array([1.4 - 1e-9, 1.4 + 1e-9])
    f = b.curves(lb, 0.0)
    assert f[0] == pytest.approx(f[1], abs=1e-6)  # C0 at lambda*


def test_exciters_combine_and_clip() -> None:
    mesh = structured_hex_mesh((0.02, 0.01, 0.01), (2, 1, 1))
    model = FEModel(mesh, MooneyRivlin())
    model.add_bundle("A", [0], [[1.0, 0.0, 0.0]])
    model.add_bundle("B", [1], [[1.0, 0.0, 0.0]])
    model.add_fibre_muscle("F", [[0, 1]], 1.0)
    model.add_exciter("E", {"A": 1.0, "B": 0.5})
    assert model.control_names == ["E", "F"]
    act = model.actuator_activations({"E": 0.6, "A": 0.7})
    assert act == {"A": 1.0, "B": pytest.approx(0.3), "F": 0.0}
    np.testing.assert_allclose(model.element_activation(act), [1.0, 0.3])
    coef, _ = model.element_coefficients(act)
    np.testing.assert_allclose(coef[:, 0], 1037.0 * (1 + 9 * np.array([1.0, 0.3])))
