"""The lagged-tangent step stays close to the per-step tangent and reaches the same equilibrium."""

from __future__ import annotations

import numpy as np

from workbench.fem import FEModel, MooneyRivlin, forward_simulate, static_solve, structured_hex_mesh


def block() -> FEModel:
    mesh = structured_hex_mesh((0.03, 0.02, 0.02), (3, 2, 2))
    model = FEModel(mesh, MooneyRivlin())
    model.fix_nodes(np.flatnonzero(mesh.nodes[:, 0] < 1e-12))
    n = mesh.n_elements
    model.add_bundle("M", np.arange(n), np.tile([1.0, 0.0, 0.0], (n, 1)))
    return model


def test_lagged_tangent_matches_per_step_tangent_and_statics() -> None:
    a = forward_simulate(block(), {"M": 0.2}, 0.6, h=0.01)
    b = forward_simulate(block(), {"M": 0.2}, 0.6, h=0.01, tangent_interval=5)
    span = np.abs(a.nodes[-1] - a.nodes[0]).max()
    assert span > 1e-4
    assert np.abs(a.nodes - b.nodes).max() < 0.25 * span  # same transient, within the method's error
    ref = block()
    static_solve(ref, {"M": 0.2})
    np.testing.assert_allclose(b.nodes[-1], ref.state.x, atol=0.02 * span)
    np.testing.assert_allclose(a.nodes[-1], ref.state.x, atol=0.02 * span)
