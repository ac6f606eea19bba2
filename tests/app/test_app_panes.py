"""The four-pane board without a browser: pane geometry, slices, contours, cursor, picking, gestures."""

from __future__ import annotations

import time

import numpy as np
import pytest
from app_helpers import make_app, press
from app_helpers import wait as _wait

from workbench.app import geometry as geo
from workbench.app import slicing
from workbench.app.panes import BOARD_NORMAL, PANES_2D, SPRING_COLOR, BoardGeometry, edge_letters, screen_axes
from workbench.imaging.slices import extract_slice
from workbench.imaging.window import apply_window


@pytest.fixture
def app(blob_files, tmp_path):
    a = make_app(blob_files, tmp_path)
    yield a
    a.stop()


def test_screen_axes_follow_the_radiological_convention():
    # RAS+: +x is the subject's right. Radiological: the right on the screen's left
    assert edge_letters("axial") == {"left": "R", "right": "L", "top": "A", "bottom": "P"}
    assert edge_letters("coronal") == {"left": "R", "right": "L", "top": "S", "bottom": "I"}
    assert edge_letters("sagittal") == {"left": "A", "right": "P", "top": "S", "bottom": "I"}
    assert edge_letters("axial", radiological=False)["left"] == "L"
    for pane in PANES_2D:
        r, u = screen_axes(pane)
        assert r @ u == 0 and abs(np.cross(r, u)[geo.AXIS_INDEX[pane]]) == 1  # in the slice plane


def test_board_maps_world_to_panes_and_back(app):
    g = app.panes.geometry
    vol = app.state.target
    rng = np.random.default_rng(1)
    lo, hi = vol.bounds()
    pts = lo + rng.uniform(0, 1, (50, 3)) * (hi - lo)
    for pane in PANES_2D:
        uv = g.world_to_pane(pane, pts)
        back = g.pane_to_world(pane, uv, pts[0])
        k = geo.AXIS_INDEX[pane]
        keep = [i for i in range(3) if i != k]
        assert np.allclose(back[:, keep], pts[:, keep]) and np.allclose(back[:, k], pts[0, k])
        # each point lands in its own pane's cell, and the board point is picked back by a ray
        assert all(g.pane_at(q) == pane for q in uv)
        scene = g.board_to_scene(uv)
        assert np.allclose(g.scene_to_board(scene), uv)
        hit = g.intersect_ray(scene[0] + 300 * BOARD_NORMAL, -BOARD_NORMAL)
        assert np.allclose(hit, uv[0])
    # the four cells do not overlap and the 3D cell is the bottom right
    c = {p: g.cell_centre(p) for p in ("axial", "sagittal", "coronal", "3D")}
    assert c["axial"][0] < c["sagittal"][0] and c["axial"][1] > c["coronal"][1]
    assert c["3D"][0] > 0 and c["3D"][1] < 0
    assert min(np.abs(a - b).max() for a in c.values() for b in c.values() if a is not b) >= g.cell


def test_camera_pose_looks_straight_at_the_board():
    g = BoardGeometry(np.zeros(3), 100.0, 3.0, np.array([0.0, -200.0, 0.0]))
    pose = g.camera_pose(np.pi / 4, 1.6)
    fwd = pose["look_at"] - pose["position"]
    assert np.allclose(fwd / np.linalg.norm(fwd), -BOARD_NORMAL)
    # the whole board fits the left 66 % of the canvas: project its corners
    from scipy.spatial.transform import Rotation

    z = -BOARD_NORMAL
    y = -pose["up"]
    x = np.cross(y, z)
    wxyz = Rotation.from_matrix(np.column_stack([x, y, z])).as_quat()[[3, 0, 1, 2]]
    w, h = g.size
    corners = g.board_to_scene(np.array([[-w / 2, -h / 2], [w / 2, h / 2]]))
    px = geo.project_points(corners, pose["position"], wxyz, np.pi / 4, 1.6, 1600, 1000)
    assert px[:, 0].min() >= 0 and px[:, 0].max() <= 0.67 * 1600
    assert px[:, 1].min() >= 0 and px[:, 1].max() <= 1000


def test_panes_show_the_windowed_slice_through_the_cursor_at_native_size(app):
    vol = app.state.target
    app.display_panel.level.value = 0.5
    app.display_panel.width.value = 0.4
    p = vol.voxel_to_world(np.array([[20.0, 28.0, 15.0]]))[0]
    app.set_cursor(p)
    g = app.panes.geometry
    for pane, node in app.panes.panes.items():
        s = extract_slice(vol, pane, p)
        expect = np.clip(apply_window(s.image, 0.5, 0.4) * 255.0, 0, 255)
        got = node.shown[:, :, 0].astype(np.float64)
        # same pixels (one per voxel), turned: each shown pixel is the slice pixel at its world point
        assert got.size == expect.size
        rows, cols = got.shape
        w, h = node.image.render_width, node.image.render_height
        r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
        # shown pixel (r, c): row 0 at the bottom, col 0 at the left of the image rectangle
        centre = g.world_to_pane(pane, node.view.plane.center)
        uv = np.stack([centre[0] - w / 2 + (c + 0.5) * w / cols, centre[1] - h / 2 + (r + 0.5) * h / rows], -1)
        world = g.pane_to_world(pane, uv.reshape(-1, 2), p)
        sr, sc = s.shape
        pr, pc = geo.SlicePlane(pane, s.origin, s.col_step, s.row_step, s.shape).world_to_pixel(world)
        ir, ic = np.rint(pr).astype(int), np.rint(pc).astype(int)
        assert ir.min() >= 0 and ir.max() < sr and ic.min() >= 0 and ic.max() < sc
        assert np.max(np.abs(got.reshape(-1) - expect[ir, ic])) <= 1.0, pane
        # the slice passes through the cursor
        assert node.view.plane.origin[geo.AXIS_INDEX[pane]] == pytest.approx(p[geo.AXIS_INDEX[pane]])


def test_contours_are_the_surface_cut_by_each_slice_and_lie_on_it(app):
    import trimesh

    it = app.state.step_once().result(10.0)
    assert app.wait_shown(it)
    v = app.shown_frame.vertices
    mesh = trimesh.Trimesh(v, app._faces, process=False)
    g = app.panes.geometry
    for pane, node in app.panes.panes.items():
        k = geo.AXIS_INDEX[pane]
        normal = np.zeros(3)
        normal[k] = 1.0
        seg = app.panes.contour(pane)
        ref = trimesh.intersections.mesh_plane(mesh, normal, node.view.plane.origin)
        length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1).sum()
        assert length == pytest.approx(np.linalg.norm(ref[:, 1] - ref[:, 0], axis=1).sum(), rel=1e-6)
        assert np.allclose(seg[..., k], app.panes.cursor[k])  # on the slice plane
        # on the mesh: every contour point is on a triangle of the surface
        _, dist, _ = trimesh.proximity.closest_point(mesh, seg.reshape(-1, 3))
        assert dist.max() < 1e-6
        # and drawn in the pane at their projections
        drawn = g.scene_to_board(app.panes.drawn_contour(pane))
        assert np.allclose(drawn, g.world_to_pane(pane, seg), atol=1e-3)


def test_linked_cursor_click_moves_the_other_panes_and_keeps_the_point(app):
    vol = app.state.target
    app.set_tool("Cursor")
    p = vol.voxel_to_world(np.array([[30.0, 18.0, 22.0]]))[0]
    before = app.panes.cursor.copy()
    springs = app.state.frame.springs
    ev = app.handle_click(*app.board_ray("axial", p))
    # the axial pane's click keeps its slice (the cursor's z), takes x and y from the point
    assert ev.kind == "cursor" and ev.error is None and ev.hit.voxel[:2] == (30, 18)
    c = app.panes.cursor
    assert c[0] == pytest.approx(p[0]) and c[1] == pytest.approx(p[1]) and c[2] == pytest.approx(before[2])
    # the coronal and sagittal slices now pass through the point; the axial one did not move
    assert app.panes.panes["coronal"].view.plane.origin[1] == pytest.approx(p[1])
    assert app.panes.panes["sagittal"].view.plane.origin[0] == pytest.approx(p[0])
    assert app.display_panel.slice_sliders["sagittal"].value == pytest.approx(p[0])
    assert app.state.frame.springs == springs  # a cursor click is not a gesture
    # scrolling: keys step the pane clicked last by one voxel layer; other panes keep the point
    _, _, step = slicing.slider_range(vol, "axial")
    app.step_slice(2)
    assert app.panes.cursor[2] == pytest.approx(before[2] + 2 * step)
    assert app.panes.cursor[0] == pytest.approx(p[0]) and app.panes.cursor[1] == pytest.approx(p[1])
    assert "voxel (30, 18, " in app.display_panel.cursor_text.content


def _drawn_marks(app, pane: str) -> np.ndarray:
    """(k, 3) scene points of every mark a pane shows now, whatever its colour."""
    drawn = list(app.panes.marks_drawn(pane).values())
    return np.concatenate(drawn) if drawn else np.zeros((0, 3))


def test_a_boundary_click_is_a_recorded_spring_at_the_voxel_under_it(app):
    vol = app.state.target
    assert app.tool == "Boundary point"
    p = vol.voxel_to_world(np.array([[30.0, 20.0, 20.0]]))[0]
    app.set_cursor(p)
    ev = app.handle_click(*app.board_ray("axial", p + np.array([0.3, -0.2, 0.0])))
    assert ev.kind == "point" and ev.hit.voxel == (30, 20, 20)
    sid = ev.future.result(10.0)
    assert app.state.model.commands[-1].name == "add_spring"
    (spring,) = [s for s in app.state.frame.springs if s.id == sid]
    assert np.allclose(spring.point, p)
    # drawn in the axial pane (its slice) at the point's place, not in panes whose slice misses it
    assert _wait(lambda: len(_drawn_marks(app, "axial")) > 0)
    marks = app.panes.geometry.scene_to_board(_drawn_marks(app, "axial"))
    gap = np.linalg.norm(marks - app.panes.geometry.world_to_pane("axial", p), axis=1)
    assert gap.min() < 1e-3, (marks, app.panes.geometry.world_to_pane("axial", p))
    assert _wait(lambda: app.segment_panel.spring_list.value.startswith(f"#{sid} "))


def test_off_the_images_and_wrong_tool_uses_are_refused_in_the_panel(app):
    before = app.state.frame.springs
    g = app.panes.geometry
    ev = app.handle_click(g.board_to_scene(g.cell_centre("3D")) + 300 * BOARD_NORMAL, -BOARD_NORMAL)
    assert ev.hit is None and ev.error and "slice panes" in app.segment_panel.message.content
    app.state.command("set_mode", mode="deform")
    app.set_tool("Move whole template")
    p = app.panes.cursor.copy()
    ev = app.handle_click(*app.board_ray("axial", p))
    assert ev.future is None and "initialisation mode" in ev.error
    assert "initialisation mode" in app.segment_panel.message.content
    assert app.state.frame.springs == before and app.state.frame.drag is None


def test_template_drag_is_a_tool_picked_on_purpose(app):
    vol = app.state.target
    p = vol.voxel_to_world(np.array([[30.0, 24.0, 20.0]]))[0]
    app.set_cursor(p)
    ev = app.handle_click(*app.board_ray("axial", p))  # the default tool: a boundary point, not the drag
    ev.future.result(10.0)
    assert app.state.frame.drag is None and len(app.state.frame.springs) == 1
    app.set_tool("Move whole template")
    ev = app.handle_click(*app.board_ray("axial", p))
    ev.future.result(10.0)
    drag = app.state.frame.drag
    assert ev.kind == "template" and drag is not None and np.allclose(drag.point, p)
    press(app.segment_panel.release_drag)
    assert _wait(lambda: app.state.frame.drag is None)


def test_mode_change_takes_effect_when_chosen(app):
    from workbench.app.panels.segment import MODES

    app.segment_panel.mode.value = MODES["deform"]
    assert _wait(lambda: app.state.frame.mode == "deform")
    assert app.state.model.commands[-1].name == "set_mode"
    app.segment_panel.mode.value = MODES["init"]
    assert _wait(lambda: app.state.frame.mode == "init")


def test_segment_runs_the_whole_sequence_with_progress_and_ends_ready_for_gestures(app, blob_files):
    from workbench.app.panels.segment import SEGMENT_PREALIGN

    seg = app.segment_panel
    app.set_tool("Cursor")
    press(seg.segment_button)
    seen = []
    end = time.monotonic() + 120
    while (seg.segmenting or not seen) and time.monotonic() < end:
        seen.append(seg.progress_state[1])
        time.sleep(0.05)
    assert not seg.segmenting and seg.last_error is None
    names = [c.name for c in app.state.model.commands]
    i = names.index("prealign")
    assert names[i:i + 5] == ["prealign", "set_mode", "converge", "set_mode", "converge"]
    args = [c.args for c in app.state.model.commands[i:i + 5]]
    assert args[0]["method"] == SEGMENT_PREALIGN and args[1]["mode"] == "init" and args[3]["mode"] == "deform"
    assert app.state.frame.mode == "deform" and app.tool == "Boundary point" and not app.state.running
    # a gesture now runs the loop until the surface settles (at most SETTLE_ITERATIONS), then it pauses
    from workbench.app.panels.segment import SETTLE_ITERATIONS

    it0 = app.state.frame.iteration
    # a boundary point on the true surface, in the axial slice through the cursor
    truth = blob_files["target_subject"].vertices
    p = app.panes.cursor.copy()
    near = truth[np.argsort(np.abs(truth[:, 2] - p[2]))[:50]]
    p[:2] = near[np.argmax(near[:, 0]), :2]
    app.handle_click(*app.board_ray("axial", p)).future.result(10.0)
    assert _wait(lambda: app.state.frame.iteration > it0, 10.0)
    assert _wait(lambda: not app.state.running, 60.0)
    assert it0 < app.state.model.iteration <= it0 + SETTLE_ITERATIONS
    assert seg.progress_state == ("done", 1.0) and max(seen) <= 1.0 and any(0 < s < 1 for s in seen)
    assert "Segmented" in seg.message.content
    # the whole surface is closer to the truth than the template was
    m = app.state.metrics()
    assert m.dice > 0.8


def test_parameters_are_in_words_with_units_help_and_shown_once(app):
    from workbench.app.panels.segment import PARAMS

    labels = [h.label for h in app.segment_panel.param_inputs.values()]
    assert len(labels) == len(set(labels)) == len(app.segment_panel.param_inputs)
    assert all("_" not in lab for lab in labels)
    assert all(h.hint for h in app.segment_panel.param_inputs.values())
    assert sum(1 for lab in labels if "patches" in lab.lower() or "cluster" in lab.lower()) == 1
    assert any(s.main for s in PARAMS) and any(not s.main for s in PARAMS)
    # a change takes effect at once, as a recorded command; a refused one says why and shows the old value
    app.segment_panel.param_inputs["spring_stiffness"].value = 0.7
    assert _wait(lambda: app.state.params.spring_stiffness == 0.7)
    assert app.state.model.commands[-1].name == "set_params"
    app.segment_panel.param_inputs["alpha_i"].value = 5.0
    assert _wait(lambda: "alpha_i" in (app.segment_panel.last_error or ""))
    assert app.state.params.alpha_i == 1.0
    assert _wait(lambda: app.segment_panel.param_inputs["alpha_i"].value == 1.0)


def test_load_tab_shows_what_is_loaded(app):
    text = app.load_panel.loaded_text.content
    assert "target.nii.gz" in text and "(48, 48, 40)" in text and "642 vertices" in text
    assert "with ground truth" in text and "built" in text
    app.load_panel.target_path.value = "/nonexistent/volume.nii.gz"
    press(app.load_panel.load_path_button)
    assert "Not done" in app.load_panel.message.content or "Error" in app.load_panel.message.content


def test_window_presets_and_drag(app):
    vol = app.state.target
    app.display_panel.wl_preset.value = "Full range"
    lo, hi = float(np.min(vol.data)), float(np.max(vol.data))
    assert app.display_panel.level.value == pytest.approx(0.5 * (lo + hi), rel=1e-3)
    assert app.display_panel.width.value == pytest.approx(hi - lo, rel=1e-3)
    shown = app.panes.panes["axial"].shown.copy()
    app.display_panel.wl_preset.value = "High contrast (20-80 %)"
    level, width = slicing.percentile_window(vol, 20, 80)
    assert app.display_panel.level.value == pytest.approx(level, rel=1e-3) and app.display_panel.width.value == pytest.approx(width, rel=1e-3)
    assert not np.array_equal(shown, app.panes.panes["axial"].shown)

    class Drag:  # a right-button drag as viser reports it: screen positions in [0, 1]
        def __init__(self, phase, x, y):
            self.phase, self.end_screen_pos = phase, (x, y)

    w0, l0 = app.display_panel.width.value, app.display_panel.level.value
    app.display_panel.on_wl_drag(Drag("start", 0.5, 0.5))
    app.display_panel.on_wl_drag(Drag("end", 0.6, 0.45))
    assert app.display_panel.width.value > w0 and app.display_panel.level.value > l0


def test_gui_session_with_gestures_replays_headlessly_bit_for_bit(app, tmp_path):
    from workbench.app.panels.segment import MODES
    from workbench.sessions.replay import replay

    vol = app.state.target
    app.segment_panel.param_inputs["spring_stiffness"].value = 0.7
    app.state.step_once().result(10.0)
    app.segment_panel.mode.value = MODES["deform"]
    assert _wait(lambda: app.state.frame.mode == "deform")
    app.state.start()
    time.sleep(0.3)
    p = vol.voxel_to_world(np.array([[33.0, 24.0, 20.0]]))[0]
    app.set_cursor(p)
    app.handle_click(*app.board_ray("axial", p)).future.result(10.0)
    time.sleep(0.3)
    contour = app.panes.contour("axial").reshape(-1, 3)
    start = contour[0]
    app.drag_at("axial", start, start + np.array([3.0, 1.0, 0.0])).future.result(10.0)
    app.handle_click(*app.board_ray("axial", p + np.array([6.0, 0.0, 0.0])), modifier="shift").future.result(10.0)
    time.sleep(0.3)
    press(app.segment_panel.undo_button)
    time.sleep(0.2)
    press(app.segment_panel.redo_button)
    time.sleep(0.3)
    app.state.pause()
    app.session_panel.session_path.value = str(tmp_path / "gui-session.json")
    press(app.session_panel.save_button)
    final = app.state.call(lambda m: m.vertices).result(10.0)
    replayed = replay(tmp_path / "gui-session.json")
    assert replayed.iteration == app.state.model.iteration
    assert np.array_equal(replayed.vertices, final)


def test_drag_and_modifier_clicks_are_the_engines_gestures(app):
    from workbench.app.view import engine_has

    if not (engine_has("add_drag") and engine_has("add_side")):
        pytest.skip("the engine has no add_drag / add_side commands")
    app.state.command("set_mode", mode="deform")
    seg = app.panes.contour("axial").reshape(-1, 3)
    start = seg[int(np.argmax(seg[:, 0]))]
    end = start + np.array([3.0, 0.0, 0.0])
    ev = app.drag_at("axial", start, end)
    gid = ev.future.result(10.0)
    cmd = app.state.model.commands[-1]
    assert cmd.name == "add_drag" and np.allclose(cmd.args["start"], start)
    assert np.allclose(cmd.args["end"], app.state.locate_click(end).point)
    assert [int(d.id) for d in app.state.frame.drags] == [gid]
    p = app.panes.cursor.copy()
    for modifier, side in (("shift", "outside"), ("cmd/ctrl", "inside")):
        ev = app.handle_click(*app.board_ray("axial", p), modifier=modifier)
        assert ev.kind == side
        ev.future.result(10.0)
        cmd = app.state.model.commands[-1]
        assert cmd.name == "add_side" and cmd.args["side"] == side
    assert [s.side for s in app.state.frame.sides] == ["outside", "inside"]
    # each one is undoable, and listed with the others
    assert _wait(lambda: len(app.segment_panel.spring_list.options) == 3)
    app.state.undo().result(10.0)
    assert [s.side for s in app.state.frame.sides] == ["outside"]


def test_provisional_vertices_move_the_nearest_vertex_onto_the_click_and_fall_off_by_a_gaussian():
    from workbench.app.picking import provisional_vertices

    # five vertices on the x axis at 0, 2, 5, 11 and 30 mm; a click at (0, 0, 3): the vertex at 0 is the
    # nearest, it moves by the whole shift, the others by exp(-d^2 / (2 sigma^2)), sigma = 5 mm, none past 10 mm
    v = np.array([[0.0, 0, 0], [2.0, 0, 0], [5.0, 0, 0], [11.0, 0, 0], [30.0, 0, 0]])
    shift = np.array([0.0, 0.0, 3.0])
    out = provisional_vertices(v, np.array([0.0, 0.0, 3.0]), shift, 10.0)
    assert np.allclose(out[0], [0.0, 0.0, 3.0])
    assert out[1, 2] == pytest.approx(3.0 * np.exp(-0.5 * (2.0 / 5.0) ** 2))
    assert out[2, 2] == pytest.approx(3.0 * np.exp(-0.5))
    assert np.array_equal(out[3:], v[3:]) and np.array_equal(out[:, :2], v[:, :2])
    with pytest.raises(ValueError, match="radius"):
        provisional_vertices(v, v[0], shift, 0.0)


def test_a_gesture_is_drawn_before_the_engine_takes_it(app):
    """The engine's loop thread is held busy: the click's mark is on the pane at once all the same, the
    provisional contour follows (after the hold that lets the browser draw the mark first) while the engine
    is still busy, and the engine's own surface replaces the preview when the command has run."""
    import threading

    vol = app.state.target
    p = vol.voxel_to_world(np.array([[33.0, 24.0, 20.0]]))[0]
    app.set_cursor(p)
    contour_before = app.panes.contour("axial")
    release = threading.Event()
    busy = app.state.call(lambda m: release.wait(10.0))  # the engine is in the middle of something
    try:
        ev = app.handle_click(*app.board_ray("axial", p))
        assert ev.shown is not None and ev.shown - ev.time < 0.05 and not ev.future.done()
        shown = app.panes.marks_drawn("axial")
        assert SPRING_COLOR in shown
        drawn = app.panes.geometry.scene_to_board(shown[SPRING_COLOR])
        assert np.allclose(drawn[-1], app.panes.geometry.world_to_pane("axial", p), atol=1e-3)
        # the provisional surface: its nearest vertex is on the click, so the contour changed near it
        assert _wait(lambda: not np.array_equal(app.panes.contour("axial"), contour_before))
        assert not ev.future.done()
        assert SPRING_COLOR in app.panes.marks_drawn("axial")  # drawn with the provisional surface too
    finally:
        release.set()
    busy.result(10.0)
    sid = ev.future.result(10.0)
    assert _wait(lambda: app.shown_frame is not None and sid in app.shown_frame.gesture_ids)
    assert np.array_equal(app.panes._vertices, app.shown_frame.vertices)  # the engine's surface again


def test_wheel_notches_from_the_camera_distance():
    from workbench.app.camera import WHEEL_DOLLY_FACTOR, wheel_notches

    d = 215.0
    assert wheel_notches(d, d) == 0 and wheel_notches(d, d * 1.004) == 0
    assert wheel_notches(d, d * WHEEL_DOLLY_FACTOR) == 1  # closer: wheel up, next slice
    assert wheel_notches(d, d / WHEEL_DOLLY_FACTOR**3) == -3
    with pytest.raises(ValueError):
        wheel_notches(0.0, d)


def test_switching_panes_keeps_the_working_point(app):
    vol = app.state.target
    app.set_tool("Cursor")
    p = vol.voxel_to_world(np.array([[30.0, 18.0, 22.0]]))[0]
    app.handle_click(*app.board_ray("axial", p))
    point = app.panes.cursor.copy()
    # a boundary point in the sagittal pane (through the cursor) and a key step there keep the other two
    # coordinates; the axial pane still shows the point's slice
    app.set_tool("Boundary point")
    q = point + np.array([0.0, 4.0, 2.0])
    ev = app.handle_click(*app.board_ray("sagittal", q))
    assert ev.error is None and app.active_pane == "sagittal"
    assert np.allclose(app.panes.cursor, point)
    app.step_slice(1)
    _, _, step = slicing.slider_range(vol, "sagittal")
    assert app.panes.cursor[0] == pytest.approx(point[0] + step)
    assert np.allclose(app.panes.cursor[1:], point[1:])
    assert app.panes.panes["axial"].view.plane.origin[2] == pytest.approx(point[2])


def test_refused_actions_say_why_in_their_panel(app, tmp_path):
    load, session = app.load_panel, app.session_panel
    load.target_path.value = "   "
    press(load.load_path_button)
    assert "type the path" in load.message.content and app.state.target is not None
    session.session_path.value = str(tmp_path / "missing.json")
    model = app.state.model
    press(session.load_session_button)
    assert "no session file" in session.message.content and app.state.model is model
    session.session_path.value = str(tmp_path / "s.json")
    press(session.save_button)
    assert "Session saved" in session.message.content and (tmp_path / "s.json").is_file()
