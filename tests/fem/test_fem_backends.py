"""The compiled element kernel against the vectorised NumPy formulation (a second implementation)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.fem.fem_cases import mixed_patch
from workbench.fem import BlemkerFibre, FEModel, MooneyRivlin


@pytest.mark.parametrize("formulation", ["mean_dilatation", "displacement"])
def test_numba_and_numpy_backends_agree(formulation: str) -> None:
    mesh = mixed_patch()
    model = FEModel(mesh, MooneyRivlin(c10=1000.0, c01=150.0, c11=60.0, c20=300.0, c02=40.0, kappa=2e4,
                                       bulk="log"), formulation=formulation)
    rng = np.random.default_rng(5)
    n = mesh.n_elements
    model.add_bundle("M", np.arange(0, n, 2), rng.normal(size=(len(range(0, n, 2)), 3)) + [2.0, 0, 0],
                     BlemkerFibre())
    x = mesh.nodes * [1.2, 0.95, 0.9] + rng.normal(0, 0.03, mesh.nodes.shape)
    coef, kappa = model.element_coefficients({"M": 0.5})
    fs = model.bundles["M"].fibres
    fs.activation = 0.5
    md = formulation == "mean_dilatation"
    a = model.assembler.evaluate(x, coef, kappa, model.bulk_log, [fs], md, True, "numba")
    b = model.assembler.evaluate(x, coef, kappa, model.bulk_log, [fs], md, True, "numpy")
    assert a.energy == pytest.approx(b.energy, rel=1e-12)
    np.testing.assert_allclose(a.gradient, b.gradient, rtol=0, atol=1e-11 * np.abs(b.gradient).max())
    assert a.stiffness is not None and b.stiffness is not None
    d = (a.stiffness - b.stiffness).toarray()
    assert np.abs(d).max() < 1e-11 * np.abs(b.stiffness.toarray()).max()
