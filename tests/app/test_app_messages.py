"""What each kind of update sends to the browsers, counted at the server (messages and bytes, no timing).

A software-rendered browser spends its time drawing and decoding what it gets: an update must carry only
what changed. These tests tap the server's outgoing messages (:class:`workbench.app.wsprobe.MessageTap`).
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest
from app_helpers import make_app
from app_helpers import wait as _wait

from workbench.app.panes import PANES_2D
from workbench.app.wsprobe import MessageTap

MESH = "/board/view3d/mesh"
CONTOURS = {"/board/contours"}  # the three panes' contours, one node


@pytest.fixture
def app(blob_files, tmp_path):
    a = make_app(blob_files, tmp_path)
    yield a
    a.stop()


def _moved_frame(app, shift_mm: float):
    f = app.state.frame
    return dataclasses.replace(f, vertices=f.vertices + shift_mm, iteration=f.iteration + 1)


def test_a_surface_update_sends_the_mesh_and_contours_and_no_slice_image(app):
    assert app.flush(5.0)
    n = app.state.frame.vertices.shape[0]
    with MessageTap(app.server) as tap:
        app._push_mesh(_moved_frame(app, 0.3))
    # one vertex array for the 3D pane and one update of the panes' contours: nothing else changed
    assert tap.names() <= {MESH, *CONTOURS}, tap.messages
    assert MESH in tap.names()
    assert not tap.images()
    assert sum(m.name == MESH for m in tap.scene()) == 1
    assert sum(m.name in CONTOURS for m in tap.scene()) <= 2  # points (and visibility)
    assert all(m.props in (("vertices",), ("points",), ("visible",)) for m in tap.scene())
    # the bytes are the vertices (float32) and the contours' points, with little overhead
    contour_bytes = sum(m.nbytes for m in tap.messages if m.name in CONTOURS)
    mesh_bytes = sum(m.nbytes for m in tap.messages if m.name == MESH)
    assert 12 * n <= mesh_bytes <= 12 * n + 512
    assert sum(m.nbytes for m in tap.scene()) == mesh_bytes + contour_bytes


def test_the_same_surface_again_sends_nothing(app):
    frame = _moved_frame(app, 0.2)
    app._push_mesh(frame)
    with MessageTap(app.server) as tap:
        app._push_mesh(frame)
    assert tap.scene() == []


def test_a_gesture_preview_sends_its_mark_alone_then_the_surface_but_no_slice_image(app):
    """The gesture's mark is sent at once and alone (the browser draws it in its next frame); the surface
    (the engine's, or a provisional one while the engine is busy) follows after the hold; no slice image."""
    app.set_tool("Boundary point")
    c = app.panes.cursor
    v = app.state.frame.vertices
    # a boundary click near the surface on the axial slice through the cursor
    near = v[int(np.argmin(np.abs(v[:, 2] - c[2])))]
    release = threading.Event()
    busy = app.state.call(lambda m: release.wait(10.0))  # the engine is in the middle of something
    try:
        with MessageTap(app.server) as tap:
            ev = app.click_at("axial", np.array([near[0] + 1.0, near[1], c[2]]))
            assert ev.error is None, ev.error
            assert ev.shown is not None
            preview = tap.scene()
            # the provisional surface follows while the engine is still busy
            assert _wait(lambda: MESH in tap.names())
            assert ev.future is not None and not ev.future.done()
            later = tap.scene()[len(preview):]
    finally:
        release.set()
    busy.result(10.0)
    ev.future.result(10.0)
    names = {m.name for m in preview}
    assert names and all(n.startswith("/board/axial/marks") for n in names), names
    assert MESH in {m.name for m in later}
    assert not [m for m in tap.scene() if m.type == "ImageMessage" or "_data" in m.props]


def test_a_further_mark_of_a_kind_sends_its_points_and_never_new_colours(app):
    """The browser makes a point cloud's material (and compiles its shader) anew whenever its colours change:
    a further boundary click on a slice changes the points of the clouds already drawn, never their
    colours (a colour not drawn before gets a cloud of its own)."""
    app.set_tool("Boundary point")
    c = app.panes.cursor
    v = app.state.frame.vertices
    near = v[np.argsort(np.abs(v[:, 2] - c[2]))[:2]]
    first = app.click_at("axial", np.array([near[0][0] + 1.0, near[0][1], c[2]]))
    assert first.error is None, first.error
    first.future.result(10.0)
    assert app.flush(5.0)
    before = dict(app.panes.panes["axial"].marks)
    assert before
    names = {h.name for h in before.values()}
    with MessageTap(app.server) as tap:
        ev = app.click_at("axial", np.array([near[1][0] - 1.0, near[1][1], c[2]]))
        assert ev.error is None, ev.error
        ev.future.result(10.0)
        assert app.flush(5.0)
    marks = [m for m in tap.scene() if m.name.startswith("/board/axial/marks")]
    assert [m for m in marks if m.name in names], tap.messages
    assert not [m for m in marks if m.name in names and "colors" in m.props], marks
    # the clouds drawn before are still there, and both points are drawn
    after = app.panes.panes["axial"].marks
    assert all(after[col] is h for col, h in before.items())
    assert all(np.asarray(h.colors).shape == (3,) for h in after.values())
    assert sum(len(p) for p in app.panes.marks_drawn("axial").values()) >= 2


def test_scrolling_one_pane_resends_only_that_panes_slice(app):
    before = {p: app.panes.panes[p].shown.copy() for p in PANES_2D}
    with MessageTap(app.server) as tap:
        app.step_slice(1, "axial")
    sent = {m.name for m in tap.images()}
    assert not np.array_equal(app.panes.panes["axial"].shown, before["axial"])
    # the axial image and its plane in the 3D pane change; the sagittal and coronal slices are unchanged
    # and are not sent again
    assert "/board/axial/image" in sent
    assert "/board/view3d/axial/plane" in sent
    assert not sent & {"/board/sagittal/image", "/board/coronal/image", "/board/view3d/sagittal/plane",
                        "/board/view3d/coronal/plane"}
