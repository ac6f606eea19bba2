"""Initial posture for a second utterance: rigid alignment recovers head motion, muscles reach the shape."""

from __future__ import annotations

import numpy as np
import pytest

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


def test_second_utterance_posture_on_the_coupled_tongue_jaw_hyoid_model():
    """The coupled model: the new utterance starts with the jaw opened and the tongue moved (a forward run
    of a jaw opener and GGP), seen with the head turned and shifted. The head-fixed points (upper incisor on
    the maxilla, the TMJs) give back the head motion exactly; the muscles then take the tongue markers and
    the tracked lower incisor and hyoid most of the way to the seen posture, with the opener active."""
    from workbench.fem.solvers import forward_simulate
    from workbench.inverse.run import _fresh_model, movable_nodes
    from workbench.inverse.synthetic import default_markers

    def coupled():
        fe, hd = _fresh_model("coupled")
        x = fe.state.x / MM
        left = np.flatnonzero((x[:, 0] < -1.0) & movable_nodes(fe))
        for i in default_markers(x, left, 12):
            fe.add_marker(fe.state.x[i])
        return fe, hd

    bones, heads = ["lower_incisor", "hyoidRef"], ["upper_incisor", "ltmj", "rtmj"]
    probe, hp = coupled()
    forward_simulate(probe, {"GGP": 0.1, "AD": 0.08}, 0.2, h=0.01)
    lm = hp.landmark_positions(probe)
    shape = np.concatenate([probe.marker_positions() / MM, np.array([lm[b] for b in bones]) / MM])
    skull = np.array([lm[b] for b in heads]) / MM
    head = _rot(0.04) @ np.array([[1, 0, 0], [0, np.cos(0.03), -np.sin(0.03)], [0, np.sin(0.03), np.cos(0.03)]])
    c, shift = skull.mean(0), np.array([1.5, -1.0, 2.0])

    def seen(p):
        return (p - c) @ head.T + c + shift

    model, hd = coupled()
    rest = hd.landmark_positions(model)
    body = [(hd.body_names[int(hd.landmark_refs[b][1][0])], rest[b]) for b in bones]
    res = reach_posture(model, seen(shape), ["GGP", "STY", "AD", "AT"], duration=0.3, alpha=1e-4, beta=1e-4,
                        body_points=body, reference=(np.array([rest[b] for b in heads]) / MM, seen(skull)),
                        reuse_columns=True)
    assert np.abs(res.rotation @ head - np.eye(3)).max() < 1e-6  # the skull points do not deform (the TMJs move 2e-6 mm)
    assert np.allclose(res.rotation @ (c + shift) + res.translation, c, atol=1e-5)
    model_start = np.concatenate([coupled()[0].marker_positions() / MM, np.array([rest[b] for b in bones]) / MM])
    start = np.linalg.norm(model_start - shape, axis=1)  # the seen posture with the head motion undone
    assert res.rigid_residual == pytest.approx(float(np.sqrt(np.mean(start ** 2))), rel=1e-6)
    assert res.rigid_residual > 2.0  # mm: the jaw opened and the hyoid moved forward
    assert res.final_error < 0.1 * float(start.mean())  # mean over markers and bone points
    end = res.result.marker_positions[-1]
    for k in (-2, -1):  # the lower incisor and the hyoid each close three quarters of their gap at least
        assert np.linalg.norm(end[k] - shape[k]) < 0.25 * np.linalg.norm(model_start[k] - shape[k])
    a = dict(zip(res.result.controls, res.result.activations[-1]))
    assert a["AD"] > 0.02 and a["AD"] > 3 * a["AT"]  # the opener, not the closer, opens the jaw
    assert a["GGP"] > 0.02 and a["STY"] < 0.02  # GGP moved the tongue, not its antagonist STY
