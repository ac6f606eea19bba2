"""Inverse tracking on a small FE block: recover known activations from simulated marker motion."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.fem import FEModel, MooneyRivlin, forward_simulate, step_system, structured_hex_mesh
from workbench.inverse.motion import PointTrajectories
from workbench.inverse.tracking import TrackingController, symmetry_map
from workbench.units import MM

STIFF = True


def _block():
    mesh = structured_hex_mesh((0.03, 0.02, 0.02), (6, 4, 4))
    model = FEModel(mesh, MooneyRivlin(c10=1037.0, c20=486.0), density=1040.0)
    base = np.flatnonzero(mesh.nodes[:, 0] < 1e-9)  # clamp the x = 0 face
    model.fix_nodes(base)
    c = mesh.nodes[mesh.cells["hex8"]].mean(axis=1)
    top = np.flatnonzero(c[:, 2] > 0.01)
    bottom = np.flatnonzero(c[:, 2] <= 0.01)
    model.add_bundle("TOP_L", top, np.tile([1.0, 0, 0], (len(top), 1)), stiffening=STIFF)
    model.add_bundle("BOT_L", bottom, np.tile([1.0, 0, 0], (len(bottom), 1)), stiffening=STIFF)
    tip = np.flatnonzero(mesh.nodes[:, 0] > 0.03 - 1e-9)
    for i in tip[:: max(1, len(tip) // 6)]:
        model.add_marker(mesh.nodes[i])
    mid = np.flatnonzero(np.isclose(mesh.nodes[:, 0], 0.015))
    for i in mid[:: max(1, len(mid) // 4)]:
        model.add_marker(mesh.nodes[i])
    return model


def _truth(t):
    return {"TOP_L": 0.3 * np.sin(np.pi * t / 0.3) ** 2, "BOT_L": 0.15 * (t > 0.1) * (1 - np.exp(-(t - 0.1) / 0.05))}


def test_H_matches_finite_differences_of_the_forward_step():
    from workbench.fem import step

    model = _block()
    h = 0.01
    sys = step_system(model, h)
    j = sys.control_names.index("TOP_L")
    hu = sys.solve(h * sys.unit_forces[:, j])
    pred = np.asarray(sys.marker_jacobian @ hu)
    s0 = model.state.copy()
    eps = 1e-3
    step(model, h, {"TOP_L": 0.0, "BOT_L": 0.0})
    v0 = (model.marker_positions() - 0).copy()
    model.state = s0.copy()
    step(model, h, {"TOP_L": eps, "BOT_L": 0.0})
    v1 = model.marker_positions()
    fd = ((v1 - v0) / h / eps).ravel()
    # the linearisation neglects the stiffness change with activation: agreement to a few per cent
    assert np.linalg.norm(fd - pred) / np.linalg.norm(fd) < 0.05


def test_symmetry_map_pairs_sides():
    names, s = symmetry_map(["GGP_L", "GGP_R", "SL", "HG_L"])
    assert names == ["GGP", "SL", "HG_L"]
    assert np.array_equal(s @ np.array([0.2, 0.5, 0.7]), [0.2, 0.2, 0.5, 0.7])


@pytest.fixture(scope="module")
def recovered():
    model = _block()
    s0 = model.state.copy()
    dur = 0.3
    traj = forward_simulate(model, {"TOP_L": lambda t: _truth(t)["TOP_L"], "BOT_L": lambda t: _truth(t)["BOT_L"]}, dur, h=0.01)
    frames = np.arange(0, len(traj.times), 3)  # sampled like image frames
    targets = PointTrajectories(traj.markers[frames] / MM, traj.times[frames] - traj.times[0])
    model.state = s0
    ctl = TrackingController(model, targets, alpha=1e-4, beta=1e-4)
    return ctl.run(), traj


def test_tracking_recovers_markers_and_activations(recovered):
    res, traj = recovered
    mean, sd = res.summary()
    assert mean < 0.05  # mm on a 3 cm block with sub-mm motion
    truth = np.array([[_truth(t)[c] for c in res.controls] for t in res.times])
    rmse = np.sqrt(np.mean((res.activations[2:] - truth[2:]) ** 2))
    assert rmse < 0.03
    assert not res.flagged_steps
