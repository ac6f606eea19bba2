"""Markers, Jacobians, the inverse-solver step system, time series, errors that leave the state alone,
and derivatives of a model coupled to a rigid body."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from tests.fem.fem_cases import mixed_patch
from workbench.errors import ConvergenceError, InputError
from workbench.fem import (
    FEModel,
    FixedPoint,
    LinearSpring,
    MooneyRivlin,
    PeckLaw,
    RigidBody,
    forward_simulate,
    static_solve,
    step,
    step_system,
    structured_hex_mesh,
)


def test_markers_embed_and_follow_linear_motion() -> None:
    mesh = mixed_patch()
    model = FEModel(mesh, MooneyRivlin())
    rng = np.random.default_rng(0)
    pts = rng.uniform([0.05, 0.05, 0.05], [1.95, 0.95, 1.95], (25, 3))
    for p in pts:
        model.add_marker(p)
    np.testing.assert_allclose(model.marker_positions(), pts, atol=1e-10)
    A = np.array([[1.1, 0.1, 0.0], [0.0, 0.9, 0.05], [0.02, 0.0, 1.05]])
    model.state.x = mesh.nodes @ A.T + 0.3
    np.testing.assert_allclose(model.marker_positions(), pts @ A.T + 0.3, atol=1e-10)
    for mk in model.markers:  # weights are a partition of unity, non-negative inside the element
        assert sum(mk.weights) == pytest.approx(1.0)
        assert min(mk.weights) > -1e-9


def test_marker_jacobian_matches_finite_differences() -> None:
    mesh = structured_hex_mesh((0.02, 0.02, 0.02), (2, 2, 2))
    model = FEModel(mesh, MooneyRivlin())
    model.fix_nodes(np.flatnonzero(mesh.nodes[:, 2] < 1e-12))
    for p in ([0.005, 0.007, 0.011], [0.013, 0.002, 0.019]):
        model.add_marker(p)
    J = model.marker_jacobian().toarray()
    u = np.random.default_rng(1).normal(size=model.ndof)
    eps = 1e-6
    fd = (model.marker_positions(model.displaced(model.state, eps * u))
          - model.marker_positions(model.displaced(model.state, -eps * u))).ravel() / (2 * eps)
    np.testing.assert_allclose(J @ u, fd, rtol=1e-8, atol=1e-12)


def tongue_block() -> FEModel:
    mesh = structured_hex_mesh((0.04, 0.03, 0.03), (4, 3, 3))
    model = FEModel(mesh, MooneyRivlin(c10=1037.0, c20=486.0))
    model.fix_nodes(np.flatnonzero(mesh.nodes[:, 2] < 1e-12))
    n = mesh.n_elements
    c = mesh.nodes[mesh.cells["hex8"]].mean(axis=1)
    model.add_bundle("A", np.flatnonzero(c[:, 0] < 0.02), np.tile([1.0, 0.0, 0.0], ((c[:, 0] < 0.02).sum(), 1)))
    inb = (c[:, 2] > 0.015) & (c[:, 0] > 0.02)  # disjoint from A: element activations stay below 1
    model.add_bundle("B", np.flatnonzero(inb), np.tile([0.0, 1.0, 0.0], (inb.sum(), 1)))
    top = np.flatnonzero(mesh.nodes[:, 2] > 0.03 - 1e-12)
    model.add_fibre_muscle("P", [list(top[:4])], max_force=0.05)
    model.add_exciter("AB", {"A": 1.0, "B": 0.5})
    for p in ([0.01, 0.01, 0.02], [0.03, 0.02, 0.025]):
        model.add_marker(p)
    _ = n
    return model


def test_step_system_predicts_the_step() -> None:
    model = tongue_block()
    static_solve(model, {"AB": 0.2})
    step(model, 0.01, {"AB": 0.3, "P": 0.1})  # moving state
    a = {"AB": 0.1, "P": 0.4}
    ss = step_system(model, 0.01, a)
    assert ss.control_names == ["AB", "P"]
    u_pred = ss.velocities(np.array([a[n] for n in ss.control_names]))
    x_before = model.marker_positions()
    v_markers = ss.marker_jacobian @ u_pred
    step(model, 0.01, a)
    u = model.reduced_velocity(model.state)
    np.testing.assert_allclose(u_pred, u, rtol=0, atol=1e-7 * np.abs(u).max())
    np.testing.assert_allclose(x_before.ravel() + 0.01 * v_markers, model.marker_positions().ravel(), atol=1e-9)


def test_forward_simulate_time_series_and_trajectory_shapes() -> None:
    model = tongue_block()
    ramp = (np.array([0.0, 0.05, 0.1]), np.array([0.0, 0.2, 0.2]))
    traj = forward_simulate(model, {"AB": ramp, "P": lambda t: 0.5 * t}, 0.1, h=0.01)
    assert traj.nodes.shape == (11, model.n_nodes, 3)
    assert traj.markers.shape == (11, 2, 3)
    np.testing.assert_allclose(traj.activations[:, 0], np.interp(traj.times, *ramp))
    np.testing.assert_allclose(traj.activations[1:, 1], 0.5 * traj.times[1:])
    assert np.abs(traj.nodes[-1] - traj.nodes[0]).max() > 1e-5
    with pytest.raises(InputError, match="unknown control"):
        forward_simulate(model, {"nope": 0.1}, 0.1)


def test_failures_leave_state_unchanged() -> None:
    model = tongue_block()
    before = model.state.copy()
    with pytest.raises(ConvergenceError):
        static_solve(model, {"AB": 1.0}, max_iter=1)
    np.testing.assert_array_equal(model.state.x, before.x)
    assert model.controls == {}
    model.nodal_forces[:] = [0.0, 0.0, -50.0]  # crushes the soft block in one huge step
    with pytest.raises(ConvergenceError, match="inverted"):
        step(model, 1.0)
    np.testing.assert_array_equal(model.state.x, before.x)
    assert model.state.time == 0.0
    with pytest.raises(InputError, match="activation"):
        static_solve(model, {"AB": 1.5})


def test_derivatives_with_an_attached_rigid_body() -> None:
    """Gradient and tangent (incl. rotations of the body) against finite differences of the energy."""
    mesh = structured_hex_mesh((0.01, 0.01, 0.01), (1, 1, 1))
    model = FEModel(mesh, MooneyRivlin(c10=1000.0, c20=200.0), gravity=(0.0, -3.0, -9.81))
    plate = trimesh.creation.box(extents=(0.012, 0.01, 0.003))
    model.add_rigid_body(RigidBody.from_surface("b", plate.vertices + [0.004, 0.005, 0.012], plate.faces, 1000.0))
    model.attach_nodes(np.flatnonzero(mesh.nodes[:, 2] > 0.005), "b")
    model.fix_nodes([0])
    model.add_axial_muscle("m", FixedPoint((0.03, 0.0, 0.05)), model.body_point("b", (0.008, 0.002, 0.013)),
                           PeckLaw(2.0, 0.04, 0.06, 0.2))
    model.add_axial_muscle("s", FixedPoint((-0.02, 0.01, 0.0)), model.body_point("b", (0.0, 0.01, 0.012)),
                           LinearSpring(30.0, 0.01))
    model.nodal_forces[3] = [0.1, 0.2, -0.1]
    rng = np.random.default_rng(4)
    s = model.displaced(model.state, rng.normal(0, 0.0005, model.ndof))
    ctl = {"m": 0.6}
    ev = model.evaluate(s, ctl, True)
    n = model.ndof
    eps = 1e-5
    E = lambda d: model.evaluate(model.displaced(s, d), ctl, False).energy  # noqa: E731
    I = np.eye(n) * eps
    g = np.array([(E(I[i]) - E(-I[i])) / (2 * eps) for i in range(n)])
    assert np.linalg.norm(-ev.force - g) < 1e-5 * np.linalg.norm(g)
    H = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            H[i, j] = H[j, i] = (E(I[i] + I[j]) - E(I[i] - I[j]) - E(-I[i] + I[j]) + E(-I[i] - I[j])) / (4 * eps**2)
    assert ev.K is not None
    assert np.linalg.norm(ev.K.toarray() - H) < 1e-5 * np.linalg.norm(H)
