"""Inverse simulation on the coupled tongue-jaw-hyoid model: H with the joints (TMJ, bite stop) and the
rigid bodies' degrees of freedom, and recovery of a pattern mixing a tongue exciter and jaw muscles."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.anatomy.build import build_fe
from workbench.anatomy.generic import default_model
from workbench.fem import step
from workbench.fem.linear import factorize
from workbench.fem.solvers import implicit_step_system
from workbench.inverse.motion import PointTrajectories
from workbench.inverse.run import movable_nodes, run_synthetic
from workbench.inverse.tracking import TrackingController

H = 0.01
CONTROLS = ["GGP", "AD", "AT", "SH"]


@pytest.fixture(scope="module")
def moving_jaw():
    """The coupled model after a few steps of opening (condyles on their paths, bodies moving)."""
    fe, hd = build_fe(default_model(), bones="coupled")
    for _ in range(6):
        step(fe, H, {"AD": 0.05, "GGP": 0.05})
    nodes = fe.state.x
    for i in np.flatnonzero(movable_nodes(fe))[::150]:
        fe.add_marker(nodes[i])
    lm = hd.landmark_positions(fe)
    bodies = [("mandible", lm["lower_incisor"]), ("hyoid", lm["hyoidRef"])]
    n_pts = len(fe.markers) + len(bodies)
    targets = PointTrajectories(np.zeros((2, n_pts, 3)), np.array([0.0, 1.0]))
    ctl = TrackingController(fe, targets, CONTROLS, body_points=bodies)
    return fe, ctl


def _forward(fe, state, a):
    """Reduced velocities after one constrained forward step from ``state`` (the model is restored)."""
    fe.state = state.copy()
    step(fe, H, dict(zip(CONTROLS, a)))
    u = fe.reduced_velocity(fe.state)
    fe.state = state.copy()
    return u


def test_H_with_joints_matches_finite_differences_of_the_constrained_step(moving_jaw):
    fe, ctl = moving_jaw
    s0 = fe.state.copy()
    a0 = np.array([0.05, 0.05, 0.0, 0.0])
    u, hu, cols = ctl._linearised_step(a0)
    assert len(ctl.active_rows) >= 2  # the condyles press on their articular paths
    ub = _forward(fe, s0, a0)
    assert np.linalg.norm(u - ub) <= 1e-8 * np.linalg.norm(ub)  # the same constrained step
    eps = 1e-3
    fd = np.column_stack([(_forward(fe, s0, a0 + eps * np.eye(4)[j]) - ub) / eps for j in range(4)])
    rel = np.linalg.norm(fd - hu, axis=0) / np.linalg.norm(fd, axis=0)
    body = slice(fe.ndof - 12, fe.ndof)  # mandible and hyoid: 6 dofs each, after the node dofs
    rel_body = np.linalg.norm(fd[body] - hu[body], axis=0) / np.linalg.norm(fd[body], axis=0)
    # GGP and AD are active: the tangent's change with activation (stiffening, the Peck law's slope) is
    # neglected, a few per cent; AT and SH at zero activation have no such change
    assert rel[0] < 0.08 and rel[1] < 0.08
    assert rel[2] < 1e-3 and rel[3] < 0.01
    assert np.all(rel_body < 0.08)
    # without the joints' rows the closer's column is far off (AT pushes the condyles into the fossae,
    # which the TMJ holds; the opener AD pulls them along their paths): the check can tell
    a_mat, _, _, _ = implicit_step_system(fe, H, {**{n: 0.0 for n in fe.control_names}, **dict(zip(CONTROLS, a0))})
    free = factorize(a_mat)(cols)
    rel_free = np.linalg.norm(fd - free, axis=0) / np.linalg.norm(fd, axis=0)
    assert rel_free[2] > 1.0


def test_tracked_points_include_the_bones(moving_jaw):
    fe, ctl = moving_jaw
    s0 = fe.state.copy()
    x0 = ctl.point_positions()
    j = ctl.point_jacobian()
    step(fe, H, {"AD": 0.05, "AT": 0.02})
    u = fe.reduced_velocity(fe.state)
    v = (ctl.point_positions() - x0) / H
    fe.state = s0
    pred = (np.asarray(j @ u)).reshape(-1, 3)
    nb = len(ctl.body_points)
    # incisor and hyoid points: first-order rigid motion (exponential map of h w), agreement to ~1 %
    assert np.linalg.norm(v[-nb:] - pred[-nb:]) < 0.02 * np.linalg.norm(v[-nb:])
    assert np.allclose(v[:-nb], pred[:-nb], atol=1e-6)
    assert np.linalg.norm(v[-nb:]) > 1e-3  # the bones moved (m/s)


@pytest.mark.slow
def test_short_coupled_case_recovers_tongue_and_jaw_muscles():
    pattern = {"GGP": (0.12, 5.0, 1.5), "AD": (0.06, 2.5, 1.2), "AT": (0.05, 6.0, 1.2)}
    rep = run_synthetic(with_jaw=True, controls=("GGP", "STY", "AD", "AT", "PT", "SH"), n_frames=8,
                        pattern=pattern, iterations=2)
    assert rep.body_points == ["lower_incisor", "hyoidRef"]
    assert rep.tracking_mean <= 0.5  # mm (issue target for the full case)
    assert rep.activation_rmse <= 0.03
    for c in ("GGP", "AD", "AT"):
        assert rep.per_control_rmse[c] < 0.015, c
        est = rep.result.activations[:, rep.controls.index(c)].max()
        assert abs(est - pattern[c][0]) < 0.3 * pattern[c][0], (c, est)
    assert rep.per_control_rmse["PT"] < 0.01 and rep.per_control_rmse["STY"] < 0.01  # not driven


def test_bad_body_points_and_counts_are_rejected(moving_jaw):
    from workbench.errors import InputError

    fe, ctl = moving_jaw
    n = len(fe.markers)
    tg = PointTrajectories(np.zeros((2, n + 1, 3)), np.array([0.0, 1.0]))
    with pytest.raises(InputError, match="no rigid body"):
        TrackingController(fe, tg, CONTROLS, body_points=[("skull", [0.0, 0.0, 0.0])])
    with pytest.raises(InputError, match="target points"):
        TrackingController(fe, tg, CONTROLS)  # n + 1 targets for n markers
    fixed, _ = build_fe(default_model(), bones="fixed")
    with pytest.raises(InputError, match="unknown controls"):
        TrackingController(fixed, PointTrajectories(np.zeros((2, 0, 3)), np.array([0.0, 1.0])), ["GGP", "AD"])
