"""Homogeneous reference cases: uniaxial Mooney-Rivlin stretch, Blemker fibre stress, patch test, volume."""

from __future__ import annotations

import numpy as np
import pytest

from tests.fem.fem_cases import mixed_patch
from workbench.fem import BlemkerFibre, FEModel, MooneyRivlin, static_solve, structured_hex_mesh

L = 0.01  # m


def uniaxial(stretch: float, kappa: float, load_steps: int = 1) -> tuple[float, float, float]:
    """Lateral stretch, J and Cauchy sigma11 (Pa) of a block stretched along x, free lateral faces."""
    mesh = structured_hex_mesh((L, L, L), (2, 2, 2))
    model = FEModel(mesh, MooneyRivlin(c10=1037.0, c20=486.0, kappa=kappa))
    X = mesh.nodes
    for c, name in enumerate("xyz"):
        model.fix_nodes(np.flatnonzero(X[:, c] < 1e-12), name)
    right = np.flatnonzero(X[:, 0] > L - 1e-12)
    model.fix_nodes(right, "x", X[right] * np.array([stretch, 1, 1]))
    static_solve(model, tol=1e-9, load_steps=load_steps)
    x = model.state.x
    lat = float(x[:, 1].max() / L)
    coef, kap = model.element_coefficients({})
    g = model.assembler.evaluate(x, coef, kap, model.bulk_log, [], True, False).gradient.reshape(-1, 3)
    sigma = float(g[right, 0].sum()) / (lat * L) ** 2
    return lat, stretch * lat * lat, sigma


@pytest.mark.parametrize(
    ("stretch", "kappa", "lat", "J", "sigma"),
    [(1.2, 10370.0, 0.930503, 1.039003, 1213.38), (1.5, 10370.0, 0.863979, 1.119690, 3723.54),
     (1.2, 103700.0, None, 1.004383, 1363.65)],
)
def test_uniaxial_mooney_rivlin_matches_reference(stretch: float, kappa: float, lat: float | None, J: float,
                                                  sigma: float) -> None:
    got_lat, got_J, got_sigma = uniaxial(stretch, kappa)
    if lat is not None:
        assert got_lat == pytest.approx(lat, rel=1e-3)
    assert got_J == pytest.approx(J, rel=1e-3)
    assert got_sigma == pytest.approx(sigma, rel=1e-3)


@pytest.mark.parametrize(("stretch", "sigma"), [(1.2, 1384.03), (1.5, 5079.33)])
def test_uniaxial_near_incompressible_limit(stretch: float, sigma: float) -> None:
    got_lat, got_J, got_sigma = uniaxial(stretch, 1037.0 * 1e5, load_steps=8)
    assert got_J == pytest.approx(1.0, abs=1e-4)
    assert got_sigma == pytest.approx(sigma, rel=1e-3)


@pytest.mark.parametrize(
    ("lb", "alpha", "expected"),
    [(1.0, 0.0, 0.0), (1.0, 1.0, 3.0e5), (1.2, 0.0, 49381.6), (1.2, 1.0, 351782.0), (1.4, 0.0, 273277.0),
     (1.4, 1.0, 424477.0)],
)
def test_blemker_fibre_stress_of_one_element(lb: float, alpha: float, expected: float) -> None:
    """Pure fibre material, isochoric stretch lb along the fibre: sigma_ff - sigma_tt = lb f(lb) / J."""
    mesh = structured_hex_mesh((L, L, L), (1, 1, 1))
    model = FEModel(mesh, MooneyRivlin(c10=0.0, c20=0.0, kappa=0.0, stiffening=0.0))
    model.add_bundle("M", [0], [[1.0, 0.0, 0.0]], BlemkerFibre(3e5, 1.0, 1.4, 0.05, 6.6))
    t = 1.0 / np.sqrt(lb)
    x = mesh.nodes * np.array([lb, t, t])
    s = model.state.copy()
    s.x = x
    ev = model.evaluate(s, {"M": alpha}, False)
    f = -ev.force.reshape(-1, 3)  # internal nodal forces = gradient of the energy
    X = mesh.nodes
    right, top = X[:, 0] > L / 2, X[:, 1] > L / 2
    sxx = f[right, 0].sum() / (t * L) ** 2
    syy = f[top, 1].sum() / (lb * L * t * L)
    assert sxx - syy == pytest.approx(expected, rel=1e-5, abs=1e-6)
    assert sxx + 2 * syy == pytest.approx(0.0, abs=1e-6 * max(expected, 1.0))  # deviatoric


def test_patch_test_mixed_mesh_linear_field() -> None:
    from workbench.fem.quality import corner_jacobians

    mesh = mixed_patch()
    assert mesh.counts() == {"hex8": 1, "wedge6": 2, "pyr5": 7, "tet4": 10}
    for t, J in corner_jacobians(mesh).items():
        assert (J > 0).all(), t
    model = FEModel(mesh, MooneyRivlin(c10=1000.0, c01=200.0, c20=300.0, kappa=1e4))
    assert model.assembler.element_volumes().sum() == pytest.approx(4.0, rel=1e-12)
    X = mesh.nodes
    A = np.array([[1.05, 0.02, -0.01], [0.03, 0.97, 0.02], [0.0, -0.02, 1.02]])
    b = np.array([0.01, -0.02, 0.03])
    boundary = np.arange(18)
    model.fix_nodes(boundary, "xyz", X[boundary] @ A.T + b)
    static_solve(model, tol=1e-12)
    np.testing.assert_allclose(model.state.x, X @ A.T + b, atol=1e-10)


def test_volume_of_activated_block_preserved() -> None:
    mesh = structured_hex_mesh((0.02, 0.02, 0.02), (4, 4, 4))
    model = FEModel(mesh, MooneyRivlin(c10=1037.0, c20=486.0))  # kappa = 100 C10
    model.fix_nodes(np.flatnonzero(mesh.nodes[:, 2] < 1e-12))
    n = mesh.n_elements
    model.add_bundle("B", np.arange(n), np.tile([1.0, 0.0, 0.0], (n, 1)))
    v0 = model.assembler.element_volumes().sum()
    static_solve(model, {"B": 0.4}, load_steps=2)
    x = model.state.x
    moved = float(np.abs(x - mesh.nodes).max())
    assert moved > 1e-3  # it contracts visibly
    v1 = model.assembler.__class__(mesh.with_nodes(x)).element_volumes().sum()
    assert v1 == pytest.approx(v0, rel=1e-2)
