"""Forces and tangent stiffness against central finite differences of the energy."""

from __future__ import annotations

import numpy as np
import pytest

from tests.fem.fem_cases import REFERENCE, SIZE, one_element
from workbench.fem import BlemkerFibre, FEModel, MooneyRivlin, NeoHookean, PeckLaw
from workbench.fem.quality import corner_jacobians

MATERIALS = {
    "mooney_rivlin_full": MooneyRivlin(c10=1037.0, c01=300.0, c11=150.0, c20=486.0, c02=80.0, kappa=1e4),
    "mooney_rivlin_log": MooneyRivlin(c10=1037.0, c20=486.0, bulk="log"),
    "neo_hookean": NeoHookean(2000.0, 2e5),
}


def check_derivatives(model: FEModel, x: np.ndarray, controls: dict[str, float]) -> None:
    s = model.state.copy()
    s.x = x.copy()
    ev = model.evaluate(s, controls, True)
    assert ev.K is not None
    fd, _, ndof = model.layout()
    eps = 1e-7 * SIZE
    g_fd = np.zeros(ndof)
    H_fd = np.zeros((ndof, ndof))
    for i in range(ndof):
        d = np.zeros(ndof)
        d[i] = eps
        sp_, sm = model.displaced(s, d), model.displaced(s, -d)
        ep, em = model.evaluate(sp_, controls, False), model.evaluate(sm, controls, False)
        g_fd[i] = (ep.energy - em.energy) / (2 * eps)
        H_fd[:, i] = -(ep.force - em.force) / (2 * eps)
    f = ev.force
    assert np.linalg.norm(-f - g_fd) < 1e-5 * np.linalg.norm(g_fd)
    K = ev.K.toarray()
    assert np.linalg.norm(K - H_fd) < 1e-5 * np.linalg.norm(H_fd)


@pytest.mark.parametrize("cell_type", list(REFERENCE))
@pytest.mark.parametrize("material", list(MATERIALS))
@pytest.mark.parametrize("formulation", ["mean_dilatation", "displacement"])
def test_elastic_forces_and_tangent(cell_type: str, material: str, formulation: str) -> None:
    mesh = one_element(cell_type)
    model = FEModel(mesh, MATERIALS[material], formulation=formulation)
    rng = np.random.default_rng(1)
    x = mesh.nodes @ np.array([[1.1, 0.1, 0.0], [0.05, 0.9, 0.1], [0.0, -0.1, 1.05]]) + rng.normal(0, 0.05 * SIZE,
                                                                                                     mesh.nodes.shape)
    check_derivatives(model, x, {})


@pytest.mark.parametrize("cell_type", list(REFERENCE))
@pytest.mark.parametrize("activation", [0.0, 0.6])
@pytest.mark.parametrize("stretch", [0.95, 1.25, 1.75])
def test_activated_fibre_forces_and_tangent(cell_type: str, activation: float, stretch: float) -> None:
    """Blemker term (active + passive branches, per quadrature point directions) and stiffening."""
    mesh = one_element(cell_type)
    model = FEModel(mesh, MooneyRivlin(c10=1037.0, c20=486.0))
    q = {"hex8": 8, "wedge6": 6, "pyr5": 5, "tet4": 1}[cell_type]
    rng = np.random.default_rng(2)
    dirs = np.array([1.0, 0.2, 0.1]) + rng.normal(0, 0.05, (1, q, 3))
    model.add_bundle("M", [0], dirs, BlemkerFibre(sigma_max=1e5, lambda_opt=1.1, lambda_star=1.5))
    x = mesh.nodes * np.array([stretch, 1 / np.sqrt(stretch), 1 / np.sqrt(stretch)])
    x = x + rng.normal(0, 0.02 * SIZE, x.shape)
    check_derivatives(model, x, {"M": activation})


def test_fibre_muscles_and_axial_muscle_derivatives() -> None:
    mesh = one_element("hex8")
    model = FEModel(mesh, MooneyRivlin())
    model.add_fibre_muscle("F", [[0, 6], [1, 7, 4]], max_force=2.0, law=PeckLaw(2.0, 0.012, 0.02, 0.1, 0.05),
                           elements=[0])
    model.add_fibre_muscle("C", [[3, 5]], max_force=1.0)
    from workbench.fem import FixedPoint, NodePoint
    model.add_axial_muscle("A", FixedPoint((0.02, 0.0, 0.0)), NodePoint(2), PeckLaw(5.0, 0.012, 0.02, 0.2))
    x = mesh.nodes + np.random.default_rng(3).normal(0, 0.05 * SIZE, mesh.nodes.shape)
    check_derivatives(model, x, {"F": 0.7, "C": 0.4, "A": 0.5})


def test_reference_elements_are_valid() -> None:
    for t in REFERENCE:
        J = corner_jacobians(one_element(t))[t]
        assert (J > 0).all(), t
