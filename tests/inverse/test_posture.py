"""Initial posture for a second utterance: rigid alignment recovers head motion, muscles reach the shape."""

from __future__ import annotations

import numpy as np

from workbench.fem import static_solve
from workbench.inverse.posture import reach_posture, rigid_fit
from workbench.units import MM

from .test_tracking import _block


def _rot(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_rigid_fit_recovers_a_known_motion():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(20, 3)) * 10
    r = _rot(0.2) @ np.array([[1, 0, 0], [0, np.cos(0.1), -np.sin(0.1)], [0, np.sin(0.1), np.cos(0.1)]])
    q = p @ r.T + [3.0, -1.0, 2.0]
    rr, tt = rigid_fit(p, q)
    assert np.allclose(rr, r, atol=1e-12) and np.allclose(tt, [3.0, -1.0, 2.0], atol=1e-10)


def _block_with_base_markers():
    m = _block()
    n0 = len(m.marker_positions())
    near = np.flatnonzero(np.isclose(m.state.x[:, 0], 0.005))  # the layer next to the clamped face
    yz = m.state.x[near, 1:]
    corners = [near[np.argmin(np.linalg.norm(yz - c, axis=1))] for c in
               ([0, 0], [0.02, 0], [0, 0.02], [0.02, 0.02], [0.01, 0.01])]
    for i in corners:
        m.add_marker(m.state.x[i])
    return m, np.arange(n0, len(m.marker_positions()))


def test_second_utterance_posture_is_aligned_and_reached():
    # the "new utterance" starts in an activated posture of the same tissue, seen with the head moved
    probe, base = _block_with_base_markers()
    static_solve(probe, {"TOP_L": 0.08, "BOT_L": 0.0}, load_steps=2)
    shape = probe.marker_positions() / MM
    head = _rot(0.05)
    seen = (shape - shape.mean(0)) @ head.T + shape.mean(0) + [2.0, 1.0, -1.0]
    model, _ = _block_with_base_markers()
    res = reach_posture(model, seen, ["TOP_L", "BOT_L"], duration=0.3, alpha=1e-4, beta=1e-4, rigid_subset=base)
    # the rigid part undoes the head motion (up to the shape change the fit cannot tell from it)
    err = np.arccos(np.clip((np.trace(res.rotation @ head) - 1) / 2, -1, 1))
    assert err < 0.08  # rad; the layer next to the clamp still bends a little with the tissue
    assert res.rigid_residual > 0.2  # a shape change remains after the rigid fit ...
    assert res.final_error < 0.5 * res.rigid_residual  # ... and the muscles take the model most of the way
    assert res.result.activations[-1, res.result.controls.index("TOP_L")] > 0.02  # the bundle that made the shape
