"""The fully implicit backward-Euler step (chord iterations on a kept step matrix): closed-form cases,
the linear regime against the linearised step, and the converged answer against Newton's method."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from tests.fem.test_fem_rigid import body_only_model, spring_run
from workbench.fem import FEModel, MooneyRivlin, RigidBody
from workbench.fem.solvers import forward_simulate, implicit_step, implicit_step_stats
from workbench.fem.structured import structured_hex_mesh


def test_free_fall_follows_the_backward_euler_recurrence() -> None:
    """A body falling under gravity: u_{k+1} = u_k + h g, z_k = -g h^2 k (k + 1) / 2, exactly."""
    model = body_only_model(gravity=(0.0, 0.0, -9.81))
    box = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    model.add_rigid_body(RigidBody.from_surface("b", box.vertices, box.faces, 2000.0))
    h, n = 0.002, 50
    traj = forward_simulate(model, {}, n * h, h=h, method="implicit")
    t = traj.times
    np.testing.assert_allclose(traj.body_positions[:, 0, 2], -0.5 * 9.81 * t * (t + h), atol=1e-12)


def test_damped_spring_equals_the_linearised_step() -> None:
    """A linear spring with linear damping: the implicit equations are linear, so the implicit step is the
    linearised one (which the closed-form test of ``test_fem_rigid`` checks)."""
    t1, x1, _, _ = spring_run(2 * np.pi / 20.0 / 200, 0.4, 0.1, 0.3)
    t2, x2, _, _ = spring_run(2 * np.pi / 20.0 / 200, 0.4, 0.1, 0.3, method="implicit")
    np.testing.assert_allclose(t2, t1)
    np.testing.assert_allclose(x2, x1, atol=1e-12)


def _cantilever() -> FEModel:
    mesh = structured_hex_mesh((0.06, 0.02, 0.02), (6, 2, 2))
    model = FEModel(mesh, MooneyRivlin(c10=1037.0, c20=486.0), density=1040.0, gravity=(0.0, 0.0, -9.81))
    model.fix_nodes(np.flatnonzero(mesh.nodes[:, 0] < 1e-9))
    return model


def test_chord_iterations_converge_to_the_newton_answer() -> None:
    """A soft cantilever dropping under gravity (large motion, nonlinear): the kept step matrix with its
    guard gives the nodes of Newton's method on the same equations to 1e-6 of the displacement, with
    fewer factorisations than iterations; the linearised step differs at first order in h."""
    runs = {}
    for newton in (True, False):
        model = _cantilever()
        for _ in range(20):
            implicit_step(model, 0.01, {}, newton=newton, tol=1e-11)
        runs[newton] = (model.state.x.copy(), implicit_step_stats(model))
    x0 = _cantilever().mesh.nodes
    span = float(np.abs(runs[True][0] - x0).max())
    assert span > 0.005  # the tip has moved by several millimetres
    assert float(np.abs(runs[False][0] - runs[True][0]).max()) <= 1e-6 * span
    newton_stats, chord_stats = runs[True][1], runs[False][1]
    assert newton_stats.refreshes == newton_stats.iterations
    assert chord_stats.refreshes < chord_stats.iterations
    lin = _cantilever()
    forward_simulate(lin, {}, 0.2, h=0.01)
    assert float(np.abs(lin.state.x - runs[True][0]).max()) > 1e-6 * span


def test_rejects_a_bad_method() -> None:
    with pytest.raises(Exception, match="linearised"):
        forward_simulate(_cantilever(), {}, 0.02, method="explicit")
