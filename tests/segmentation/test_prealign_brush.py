"""Rigid mutual-information prealignment and the click brush (a spring that moves a patch)."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.errors import CommandError, InputError
from workbench.imaging.volume import Volume
from workbench.segmentation import EngineParams, SegmentationModel, SourceModel
from workbench.segmentation.prealign import rigid_prealign
from workbench.segmentation.synthetic import _rotation, blob_subject

pytest.importorskip("SimpleITK")

AXES = (12.0, 9.0, 7.0)
ANGLES = (0.0, 0.05, 0.15)  # rad
CENTRE = (2.0, -1.5, 1.0)  # mm


@pytest.fixture(scope="module")
def rotated_pair():
    """A source blob and a target rotated by ~9 degrees, shifted, and imaged with another contrast."""
    src = blob_subject((48, 48, 40), 1.0, AXES, seed=0)
    tgt = blob_subject((48, 48, 40), 1.0, AXES, CENTRE, ANGLES, seed=1)
    img = np.asarray(tgt.image.data)
    # a monotone but non-linear intensity map (another scanner): correlation suffers, mutual information not
    other = Volume((3.0 * img ** 2 + 0.1).astype(np.float32), tgt.image.affine, {})
    return src, tgt, other


def test_rigid_prealign_recovers_a_known_rotation_under_another_contrast(rotated_pair):
    src, tgt, other = rotated_pair
    m = rigid_prealign(src.image, src.vertices, src.faces, other, shrink=(2, 1))
    rot_true = _rotation(ANGLES)  # source frame -> target frame, about the origin, then + CENTRE
    r = m[:3, :3]
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-9) and np.linalg.det(r) > 0
    angle_err = np.degrees(np.arccos(np.clip((np.trace(r.T @ rot_true) - 1.0) / 2.0, -1.0, 1.0)))
    assert angle_err < 4.0  # of a 9.1 degree rotation (a near-symmetric blob: the roll is shallow)
    x = src.vertices @ r.T + m[:3, 3]
    start = np.linalg.norm(src.vertices - tgt.vertices, axis=1).mean()
    err = np.linalg.norm(x - tgt.vertices, axis=1).mean()
    assert err < 0.75 and err < 0.25 * start  # mm, on a 1 mm grid
    again = rigid_prealign(src.image, src.vertices, src.faces, other, shrink=(2, 1))
    assert np.array_equal(m, again)  # deterministic (one thread, fixed sampling seed)


def test_rigid_prealign_command_replaces_the_pose_and_undoes(rotated_pair):
    src, tgt, other = rotated_pair
    m = SegmentationModel(SourceModel(src.image, src.vertices, src.faces), other,
                          EngineParams(clusters=40, radius_mm=4.0, profile_length=20, search_range=3))
    before = m.vertices
    n_commands = len(m.commands)
    out = np.asarray(m.apply("prealign", method="rigid")).reshape(3, 4)
    assert np.allclose(m.vertices, src.vertices @ out[:, :3].T + out[:, 3])
    assert np.linalg.norm(m.vertices - tgt.vertices, axis=1).mean() < 1.2  # coarse levels of a 1 mm grid
    m.undo()
    assert np.array_equal(m.vertices, before)
    with pytest.raises(CommandError, match="method"):
        m.apply("prealign", method="affine")
    assert np.array_equal(m.vertices, before) and len(m.commands) == n_commands + 2  # prealign, undo


def test_rigid_prealign_rejects_a_surface_outside_its_image(rotated_pair):
    src, _, other = rotated_pair
    with pytest.raises(InputError, match="encloses no voxel"):
        rigid_prealign(src.image, src.vertices + 500.0, src.faces, other)


def test_brush_weights_match_the_hand_computed_falloff():
    x = np.array([[0.0, 0, 0], [5.0, 0, 0], [0, 8.0, 0], [10.0, 0, 0], [20.0, 0, 0]])
    pulls = [(0, np.array([0.0, 0.0, 2.0]), 0.5, 100.0)]
    d = SegmentationModel._brush(x, pulls, 10.0)
    pull = np.array([0.0, 0.0, 1.0])  # k (point - x_v)
    assert np.allclose(d[0], 0.0)  # the spring's own vertex is pulled by the spring itself
    assert np.allclose(d[1], (1 - 0.25) ** 2 * pull)
    assert np.allclose(d[2], (1 - 0.64) ** 2 * pull)
    assert np.allclose(d[3:], 0.0)
    # two brushes over one vertex: weights 0.5625 each sum past 1, so the pulls are averaged
    two = [(0, np.array([0.0, 0.0, 2.0]), 1.0, 1.0), (3, np.array([10.0, 0.0, -2.0]), 1.0, 1.0)]
    d2 = SegmentationModel._brush(x, two, 10.0)
    assert np.allclose(d2[1], (0.5625 * np.array([0, 0, 2.0]) + 0.5625 * np.array([0, 0, -2.0])) / 1.125)


def _flat(src, **kw):
    flat = Volume(np.zeros(src.image.shape, dtype=np.float32), src.image.affine)
    p = EngineParams(**{"clusters": 40, "radius_mm": 4.0, "profile_length": 20, "search_range": 3, **kw})
    return SegmentationModel(SourceModel(flat, src.vertices, src.faces), flat, p)


def test_a_brushed_click_moves_its_patch_and_leaves_the_far_side():
    src = blob_subject((48, 48, 40), 1.0, AXES, seed=0, neighbour=False)
    moved, gap, far_moved = {}, {}, {}
    for brush in (0.0, 10.0):
        m = _flat(src, spring_stiffness=0.5, spring_brush_mm=brush)
        m.set_mode("deform")
        x = m.vertices
        v = int(np.argmax(x[:, 0]))  # the tip of the long axis
        point = x[v] + np.array([3.0, 0.0, 0.0])
        m.add_spring(point)
        m.step(30)
        near = (np.linalg.norm(x - x[v], axis=1) < 6.0) & (np.arange(len(x)) != v)
        moved[brush] = float((m.vertices[near, 0] - x[near, 0]).mean())
        gap[brush] = float(np.linalg.norm(m.vertices[m.springs[0].vertex] - point))
        far = np.linalg.norm(x - x[v], axis=1) > 20.0
        far_moved[brush] = float(np.abs(m.vertices[far] - x[far]).max())
    assert moved[10.0] > 1.5 * moved[0.0] and moved[10.0] > 1.5  # mm of the 3 mm click
    assert gap[10.0] < 0.5 * gap[0.0] and gap[0.0] < 2.0  # the patch follows: the shape resists less
    assert all(far_moved[b] < 0.3 * moved[b] for b in moved)  # the far side stays (the motion is local)


def test_brush_zero_keeps_old_state_hashes():
    src = blob_subject((48, 48, 40), 1.0, AXES, seed=0, neighbour=False)
    a = _flat(src)
    b = _flat(src, spring_brush_mm=0.0)
    c = _flat(src, spring_brush_mm=5.0)
    assert a.state_sha256() == b.state_sha256() != c.state_sha256()
    with pytest.raises(InputError, match="spring_brush_mm"):
        EngineParams(spring_brush_mm=-1.0)


def test_spring_hysteresis_keeps_the_pulled_vertex_until_another_is_clearly_nearer():
    src = blob_subject((48, 48, 40), 1.0, AXES, seed=0, neighbour=False)
    m = _flat(src)
    x = m.vertices
    cur = 0
    other = int(np.argsort(np.linalg.norm(x - x[cur], axis=1))[1])  # its nearest neighbour
    e = x[other] - x[cur]
    gap = float(np.linalg.norm(e))
    # a point on the segment, 0.4 x gap from the other vertex: distances 0.6 gap (cur) and 0.4 gap (other)
    point = x[cur] + 0.6 * e
    d = np.linalg.norm(x - point, axis=1)
    assert int(np.argmin(d)) == other and np.isclose(d[cur] - d[other], 0.2 * gap)
    assert m._spring_vertex(point, cur, 0.0) == other  # the thesis: always the nearest
    assert m._spring_vertex(point, cur, 0.1 * gap) == other  # margin below 0.2 gap: switches
    assert m._spring_vertex(point, cur, 0.3 * gap) == cur  # within the margin: keeps it
    assert m._spring_vertex(point, -1, 0.3 * gap) == other  # no vertex yet: the nearest
    # and the iteration uses it: a spring last attached to cur keeps it within the margin, else moves on
    from workbench.segmentation.engine import Spring

    for margin, expected in ((0.3 * gap, cur), (0.1 * gap, other)):
        mm = _flat(src, spring_hysteresis_mm=margin)
        sid = mm.add_spring(point)
        s = mm._springs[sid]
        assert s.vertex == other
        mm._springs[sid] = Spring(s.id, s.point, cur, s.stiffness)
        mm.step(1)
        assert mm.springs[0].vertex == expected, margin


def test_spring_hysteresis_zero_keeps_old_state_hashes_and_rejects_negative():
    src = blob_subject((48, 48, 40), 1.0, AXES, seed=0, neighbour=False)
    a, b, c = _flat(src), _flat(src, spring_hysteresis_mm=0.0), _flat(src, spring_hysteresis_mm=1.0)
    assert a.state_sha256() == b.state_sha256() != c.state_sha256()
    with pytest.raises(InputError, match="spring_hysteresis_mm"):
        EngineParams(spring_hysteresis_mm=-0.5)
