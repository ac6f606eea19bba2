"""Cook's membrane, plane strain, nearly incompressible neo-Hookean (nu = 0.499) against the F-bar Q1
reference top-corner displacements; a plain displacement formulation locks."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.fem import FEModel, NeoHookean, static_solve, structured_hex_mesh


def cook_tip_displacement(n: int, formulation: str = "mean_dilatation") -> float:
    """Vertical displacement (mm) of the top-right corner; geometry mm, loads N, moduli MPa."""
    m = structured_hex_mesh((1.0, 1.0, 1.0), (n, n, 1))
    xi, eta, z = m.nodes.T
    X = np.column_stack([48.0 * xi, 44.0 * xi + eta * (44.0 - 28.0 * xi), z])  # corners (0,0) (48,44) (48,60) (0,44)
    mesh = m.with_nodes(X)
    E, nu = 240.565, 0.499
    model = FEModel(mesh, NeoHookean(E / (2 * (1 + nu)), E / (3 * (1 - 2 * nu))), formulation=formulation)
    model.fix_nodes(np.arange(mesh.n_nodes), "z")  # plane strain, one element thick
    model.fix_nodes(np.flatnonzero(xi < 1e-12), "xy")  # clamped left edge
    right = np.flatnonzero(xi > 1 - 1e-12)
    j = np.round(eta[right] * n).astype(int)
    # 6.25 MPa shear on the 16 mm x 1 mm right face, lumped to its nodes (two per height level)
    model.nodal_forces[right, 1] = 6.25 * (16.0 / n) * np.where((j == 0) | (j == n), 0.5, 1.0) / 2.0
    assert model.nodal_forces[:, 1].sum() == pytest.approx(100.0)
    static_solve(model, load_steps=4)
    corner = np.flatnonzero((xi > 1 - 1e-12) & (eta > 1 - 1e-12))
    return float((model.state.x[corner, 1] - X[corner, 1]).mean())


@pytest.mark.parametrize(("n", "reference"), [(20, 6.859), (30, 6.891)])
def test_cook_membrane_mean_dilatation_does_not_lock(n: int, reference: float) -> None:
    assert cook_tip_displacement(n) == pytest.approx(reference, rel=0.01)


def test_cook_membrane_displacement_formulation_locks() -> None:
    d = cook_tip_displacement(20, "displacement")
    assert 2.29 <= d <= 4.70
