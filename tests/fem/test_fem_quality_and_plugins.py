"""Element quality measures and the material plugins."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from tests.fem.fem_cases import REFERENCE
from workbench.fem import Mesh, MooneyRivlin
from workbench.fem.elements import QUADRATURE
from workbench.fem.quality import corner_jacobians, jacobian_ratio, quadrature_jacobians, tet_aspect_ratio
from workbench.registry import registry


def test_regular_elements_have_unit_quality() -> None:
    h = np.sqrt(2.0 / 3.0)
    reg_tet = np.array([[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0], [0.5, np.sqrt(3) / 6, h]])
    mesh = Mesh(reg_tet, {"tet4": [[0, 1, 2, 3]]})
    assert tet_aspect_ratio(mesh)[0] == pytest.approx(1.0)
    for t in ("hex8", "wedge6", "tet4"):
        assert jacobian_ratio(Mesh(REFERENCE[t], {t: [list(range(len(REFERENCE[t])))]}))[0] == pytest.approx(1.0)
    pyr = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0], [0, 0, 1.0]])
    assert jacobian_ratio(Mesh(pyr, {"pyr5": [[0, 1, 2, 3, 4]]}))[0] == pytest.approx(1.0)


def test_distorted_and_inverted_elements() -> None:
    flat = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, 0.05]])
    ar = tet_aspect_ratio(Mesh(flat, {"tet4": [[0, 1, 2, 3]]}))[0]
    l2 = np.mean([np.sum((flat[a] - flat[b]) ** 2) for a in range(4) for b in range(a + 1, 4)])
    assert ar == pytest.approx(l2**1.5 / (6 * np.sqrt(2) * (0.05 / 6)))
    hexa = REFERENCE["hex8"].copy()
    hexa[6] = [2.0, 2.0, 1.0]  # stretch one corner: corner Jacobians differ
    J = corner_jacobians(Mesh(hexa, {"hex8": [list(range(8))]}))["hex8"][0]
    assert J[0] == pytest.approx(1.0)
    # corner 6 at (2, 2, 1): edges to nodes 5, 7, 2 are (-1,-2,0), (-2,-1,0), (-1,-1,-1): (e1 x e2) . e3 = 3
    assert J[6] == pytest.approx(3.0)
    assert jacobian_ratio(Mesh(hexa, {"hex8": [list(range(8))]}))[0] == pytest.approx(J.min() / J.max())
    inverted = REFERENCE["tet4"][[0, 2, 1, 3]]
    assert jacobian_ratio(Mesh(inverted, {"tet4": [[0, 1, 2, 3]]}))[0] < 0


@pytest.mark.parametrize("cell_type", list(REFERENCE))
def test_quadrature_volume_matches_convex_hull(cell_type: str) -> None:
    rng = np.random.default_rng(7)
    X = REFERENCE[cell_type] * [1.3, 0.8, 1.1] + rng.normal(0, 0.02, REFERENCE[cell_type].shape)
    if cell_type == "pyr5":  # planar base, apex anywhere above it
        X = REFERENCE[cell_type] * [1.3, 0.8, 1.1]
        X[4] += [0.3, -0.2, 0.1]
    if cell_type == "hex8" or cell_type == "wedge6":  # keep faces planar so the hull is the element
        X = REFERENCE[cell_type] * [1.3, 0.8, 1.1]
        X[:, 0] += 0.2 * X[:, 2]
    mesh = Mesh(X, {cell_type: [list(range(len(X)))]})
    vol = float((quadrature_jacobians(mesh)[cell_type] * QUADRATURE[cell_type].weights).sum())
    assert vol == pytest.approx(ConvexHull(X).volume, rel=1e-12)


def test_material_plugins() -> None:
    mr = registry().get("material_models", "mooney_rivlin").create(c10=1037.0, c20=486.0)
    assert isinstance(mr, MooneyRivlin) and mr.bulk_modulus == pytest.approx(103700.0)
    nh = registry().get("material_models", "neo_hookean").create(shear_modulus=2000.0, bulk_modulus=1e5)
    assert nh.c10 == pytest.approx(1000.0) and nh.c20 == 0.0
    with pytest.raises(ValueError):
        registry().get("material_models", "mooney_rivlin").create(bulk="cubic")


def test_compiled_inversion_check_against_the_deformation_gradients() -> None:
    """``inverted_elements`` marks the elements whose det F (from ``Assembler.deformation_gradients``)
    is non-positive at a quadrature point."""
    from workbench.fem import FEModel, structured_hex_mesh
    from workbench.fem.kernels import inverted_elements
    from workbench.fem.materials import det3

    model = FEModel(structured_hex_mesh((0.03, 0.02, 0.02), (3, 2, 2)), MooneyRivlin(c10=1000.0))
    rng = np.random.default_rng(3)
    x = model.mesh.nodes + rng.normal(0.0, 0.004, model.mesh.nodes.shape)  # some elements fold over
    b = model.assembler.blocks[0]
    ref = (det3(model.assembler.deformation_gradients(b, x)) <= 0).any(axis=1)
    out = np.zeros(len(b.conn), bool)
    assert inverted_elements(np.ascontiguousarray(x), b.conn, b.G, out) == int(ref.sum())
    assert 0 < ref.sum() < len(ref) and np.array_equal(out, ref)
