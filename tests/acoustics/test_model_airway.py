"""The built-in airway fitted to the generic tongue-jaw model and skinned to its nodes and bodies."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from workbench.acoustics.airway import (
    Airway,
    airway_for_model,
    area_function_from_airway,
    attach_airway,
    centre_line,
)
from workbench.acoustics.skin import rigid_transform


@pytest.fixture(scope="module")
def setup():
    from workbench.anatomy.generic import default_model

    model = default_model()
    airway = airway_for_model(model)
    return model, airway, attach_airway(model, airway)


def test_airway_fits_the_generic_model(setup):
    model, airway, _ = setup
    af, _, _ = area_function_from_airway(airway, n_planes=20, n_points=40, iterations=4)
    assert af.length == pytest.approx(0.17, rel=0.02)
    hyoid = model.landmarks["hyoidRef"][1]
    incisor = model.landmarks["upper_incisor"][1]
    assert airway.glottis[2] < hyoid[2] - 0.01  # larynx below the hyoid
    assert airway.lips[1] > incisor[1]  # lips in front of the incisors
    d, _ = cKDTree(model.mesh.nodes).query(centre_line(airway, n_points=40, iterations=4))
    assert d.min() > 0.002  # the centre line stays in the air, clear of the tongue


def test_skin_weights_and_rigid_motion(setup):
    model, airway, skin = setup
    tot = skin.point_weights.sum(axis=1) + skin.frame_weights.sum(axis=1)
    np.testing.assert_allclose(tot, 1.0, atol=1e-9)
    assert skin.frames.shape[0] == len(model.bodies) + 1  # bodies + pharyngeal wall
    motion = rigid_transform([0.05, -0.1, 0.2], [0.003, 0.0, -0.002])
    nodes = model.mesh.nodes @ motion[:3, :3].T + motion[:3, 3]
    frames = np.repeat(motion[None], skin.frames.shape[0], axis=0)
    out = skin.deform(points=nodes, frames=frames, blend="dual_quaternion")
    np.testing.assert_allclose(out, airway.vertices @ motion[:3, :3].T + motion[:3, 3], atol=1e-9)


def test_jaw_opening_widens_the_mouth(setup):
    model, airway, skin = setup
    pivot = np.array(model.landmarks["rtmj"][1]) * [0, 1, 1]
    rot = rigid_transform([np.radians(-8), 0, 0], [0, 0, 0])[:3, :3]
    jaw = np.eye(4)
    jaw[:3, :3], jaw[:3, 3] = rot, pivot - rot @ pivot
    frames = np.repeat(np.eye(4)[None], skin.frames.shape[0], axis=0)
    frames[[b.name for b in model.bodies].index("mandible")] = jaw
    nodes = model.mesh.nodes @ rot.T + jaw[:3, 3]  # tongue carried by the jaw
    moved = skin.deform(points=nodes, frames=frames, blend="dual_quaternion")
    lips = 0.5 * (airway.lips + rot @ airway.lips + jaw[:3, 3])
    before, _, _ = area_function_from_airway(airway, n_planes=12, n_points=40, iterations=4)
    after, _, _ = area_function_from_airway(Airway(moved, airway.faces, airway.glottis, lips), n_planes=12,
                                            n_points=40, iterations=4)
    assert np.mean(after.areas[-3:]) > 1.3 * np.mean(before.areas[-3:])  # oral cavity opens
