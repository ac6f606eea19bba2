"""The browser workbench without a browser: GUI values set from Python run the same callbacks a click would."""

from __future__ import annotations

import time

import numpy as np
import pytest
from app_helpers import make_app

from workbench.app import slicing
from workbench.errors import InputError
from workbench.imaging.slices import extract_slice
from workbench.imaging.window import apply_window


def press(button) -> None:
    button.value = True  # runs the button's callbacks synchronously, as a click does


@pytest.fixture
def app(blob_files, tmp_path):
    a = make_app(blob_files, tmp_path)
    yield a
    a.stop()


def _wait(pred, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return bool(pred())


def _ray_down_to(point):
    """A click ray from far above straight down onto the axial slice at ``point``."""
    return np.asarray(point) + np.array([0.0, 0.0, 300.0]), np.array([0.0, 0.0, -1.0])


def test_three_slices_show_the_windowed_volume_and_follow_sliders(app):
    vol = app.state.target
    assert set(app._slices) == {"axial", "coronal", "sagittal"}
    # window / level: the image equals the imaging package's slice through the slider point, windowed
    app.level.value = 0.5
    app.width.value = 0.4
    p = app._slice_point()
    for axis, node in app._slices.items():
        s = extract_slice(vol, axis, p)
        expect = np.clip(apply_window(s.image, 0.5, 0.4) * 255.0, 0, 255)
        got = node.front.image[:, :, 0].astype(np.float64)
        assert np.max(np.abs(got - expect)) <= 1.0
        assert np.array_equal(node.back.image, node.front.image[:, ::-1])
    # moving the axial slider moves the axial plane (and only it) to that z
    z0 = app._slices["coronal"].front.position
    lo, hi, step = slicing.slider_range(vol, "axial")
    app.slice_sliders["axial"].value = lo + 5 * step
    assert app._slices["axial"].front.position[2] == pytest.approx(lo + 5 * step)
    assert np.allclose(app._slices["coronal"].front.position, z0)
    s = extract_slice(vol, "axial", app._slice_point())
    assert app._slices["axial"].plane.shape == s.shape


def test_click_adds_a_spring_at_the_voxel_under_it(app):
    vol = app.state.target
    z = float(app.slice_sliders["axial"].value)
    want_voxel = np.array([30, 20, int(round(vol.world_to_voxel(np.array([[0, 0, z]]))[0, 2]))])
    point = vol.voxel_to_world(want_voxel[None].astype(float))[0] + np.array(
        [0.3, -0.2, 0.0]
    )  # inside that voxel
    ev = app.handle_click(*_ray_down_to(point))
    assert ev.error is None and ev.axis == "axial"
    assert ev.hit.voxel == tuple(want_voxel)
    sid = ev.future.result(10.0)
    frame = app.state.frame
    (spring,) = [s for s in frame.springs if s.id == sid]
    assert np.allclose(spring.point, vol.voxel_to_world(want_voxel[None].astype(float))[0])
    assert _wait(lambda: app._springs_points is not None and app._springs_points.points.shape[0] == 2)
    frame = app._frame
    # the marker: two copies just off both sides of the axial plane, around the spring point
    marks = app._springs_points.points.astype(np.float64)
    assert np.allclose(marks.mean(axis=0), spring.point, atol=1e-5)
    assert (
        np.allclose(marks[:, :2], np.asarray(spring.point)[:2], atol=1e-5)
        and abs(marks[0, 2] - marks[1, 2]) > 0
    )
    # the spring line ends at the spring's current vertex
    assert np.allclose(app._springs_lines.points[0, 1], frame.vertices[spring.vertex], atol=1e-4)
    assert app.spring_list.value.startswith(f"#{sid} ")


def test_click_off_the_slices_notifies_and_changes_nothing(app):
    before = app.state.frame
    ev = app.handle_click(np.array([500.0, 500.0, 500.0]), np.array([1.0, 0.0, 0.0]))
    assert ev.hit is None and ev.error and ev.future is None
    assert app.state.frame.springs == before.springs
    with pytest.raises(InputError, match="outside the image volume"):
        app.state.locate_click(np.array([0.0, 0.0, 999.0]))


def test_undo_redo_buttons_and_remove_spring(app):
    vol = app.state.target
    pts = [
        vol.voxel_to_world(np.array([[24.0, 24.0, 20.0]]))[0],
        vol.voxel_to_world(np.array([[10.0, 30.0, 20.0]]))[0],
    ]
    app.slice_sliders["axial"].value = float(pts[0][2])
    for p in pts:
        app.handle_click(*_ray_down_to(p)).future.result(10.0)
    assert len(app.state.frame.springs) == 2
    press(app.undo_button)
    assert _wait(lambda: len(app.state.frame.springs) == 1)
    press(app.redo_button)
    assert _wait(lambda: len(app.state.frame.springs) == 2)
    # select the first spring in the list and remove it
    first = app.spring_list.options[0]
    app.spring_list.value = first
    sid = int(first[1:].split()[0])
    press(app.remove_spring_button)
    assert _wait(lambda: [s.id for s in app.state.frame.springs] == [2] and sid == 1)
    # undo with nothing more to redo is refused by the engine, state unchanged
    fut = app.state.redo()
    with pytest.raises(Exception, match="nothing to redo"):
        fut.result(10.0)
    assert [s.id for s in app.state.frame.springs] == [2]


def test_contours_are_the_mesh_cross_sections(app):
    import trimesh

    it = app.state.step_once().result(10.0)
    assert app.wait_shown(it)
    frame = app._frame
    mesh = trimesh.Trimesh(frame.vertices, app._faces, process=False)
    for axis, node in app._slices.items():
        pts = node.contour.points.astype(np.float64)
        n = pts.shape[0] // 2
        front = pts[:n] - 0.05 * np.linalg.norm(node.plane.col_step) * node.plane.normal
        ref = trimesh.intersections.mesh_plane(mesh, node.plane.normal, node.plane.origin)
        length = np.linalg.norm(front[:, 1] - front[:, 0], axis=1).sum()
        ref_length = np.linalg.norm(ref[:, 1] - ref[:, 0], axis=1).sum()
        assert length == pytest.approx(ref_length, rel=1e-5), axis
        assert np.allclose((front - node.plane.origin) @ node.plane.normal, 0.0, atol=1e-4)


def test_live_loop_pushes_latest_vertices_at_most_60_per_second(app):
    app.state.start()
    time.sleep(1.2)
    app.state.pause()
    time.sleep(0.1)
    assert app.flush()
    log = list(app.push_log)
    assert len(log) >= 5
    times = np.array([t for t, _ in log])
    # at most ~60 pushes in any one-second window
    assert max(np.sum((times >= t) & (times < t + 1.0)) for t in times) <= 62
    # the mesh in the browser scene is the newest frame
    assert np.allclose(app._mesh.vertices, app.state.frame.vertices.astype(np.float32))
    assert log[-1][1] == app.state.frame.iteration


def test_layout_shows_one_slice_and_hides_the_others(app):
    app.layout.value = "coronal"
    vis = {a: n.front.visible for a, n in app._slices.items()}
    assert vis == {"axial": False, "coronal": True, "sagittal": False}
    assert app.pick(np.array([0.0, 0.0, 300.0]), np.array([0.0, 0.0, -1.0])) is None  # axial hidden
    hit = app.pick(np.array([0.0, 300.0, 0.0]), np.array([0.0, -1.0, 0.0]))
    assert hit is not None and hit[0] == "coronal"
    app.layout.value = "3D"
    assert all(n.front.visible for n in app._slices.values())


def test_metrics_match_an_independent_computation(app):
    from workbench.segmentation import metrics as m

    app.state.step_once().result(10.0)
    got = app.state.metrics()
    frame = app.state.frame
    truth = app.state.truth
    lab = m.rasterize(frame.vertices, app._faces, truth.labels)
    assert got.dice == pytest.approx(m.dice(lab.data, truth.labels.data))
    # modified Hausdorff distance between the vertex sets, by brute force
    d = np.linalg.norm(frame.vertices[:, None, :] - truth.vertices[None, :, :], axis=2)
    assert got.mhd == pytest.approx(max(d.min(axis=1).mean(), d.min(axis=0).mean()))
    assert 0.0 < got.dice < 1.0 and got.mhd > 0
    assert len(got.history["mean_displacement"]) == frame.iteration
    # the convergence plot shows the per-iteration mean displacement (the max is larger: not it)
    app.state.step_once().result(10.0)
    app._push_metrics(app.state.frame.iteration)
    xs, ys = app.convergence_plot.data
    mean = [h["mean_displacement"] for h in app.state.model.history]
    assert np.allclose(ys, mean) and np.allclose(xs, np.arange(1, len(mean) + 1))
    assert not np.allclose(ys, [h["max_displacement"] for h in app.state.model.history])


def test_gui_session_replays_headlessly_bit_for_bit(app, tmp_path):
    from workbench.sessions.replay import replay

    vol = app.state.target
    # parameters and mode through the GUI
    app.param_inputs["spring_stiffness"].value = 0.7
    press(app.params_button)
    app.state.step_once().result(10.0)
    app.state.step_once().result(10.0)
    app.mode.value = "deform"
    app.mode_clusters.value = 40
    press(app.mode_button)
    app.state.start()
    time.sleep(0.3)
    p = vol.voxel_to_world(np.array([[33.0, 24.0, 20.0]]))[0]
    app.slice_sliders["axial"].value = float(p[2])
    app.handle_click(*_ray_down_to(p)).future.result(10.0)
    time.sleep(0.3)
    press(app.undo_button)
    time.sleep(0.2)
    app.handle_click(*_ray_down_to(p)).future.result(10.0)
    time.sleep(0.3)
    app.state.pause()
    app.session_path.value = str(tmp_path / "gui-session.json")
    press(app.save_button)
    final = app.state.call(lambda m: m.vertices).result(10.0)
    assert app.state.params.spring_stiffness == 0.7 and app.state.frame.mode == "deform"
    replayed = replay(tmp_path / "gui-session.json")
    assert replayed.iteration == app.state.model.iteration
    assert np.array_equal(replayed.vertices, final)
    # loading the session (replay) in the app shows the same surface
    press(app.load_session_button)
    assert np.array_equal(app.state.frame.vertices, final)


def test_bad_gui_input_gives_a_notification_not_a_crash(app):
    model = app.state.model
    app.target_path.value = "/nonexistent/volume.nii.gz"
    press(app.load_path_button)  # must not raise
    assert app.state.model is model
    app.param_inputs["alpha_i"].value = 5.0  # out of range: the engine rejects it
    fut = app.apply_params()
    with pytest.raises(Exception, match="alpha_i"):
        fut.result(10.0)
    assert app.state.params.alpha_i == 1.0


def test_export_surface_and_label_map(app, tmp_path):
    from workbench.imaging.io import read_surface, read_volume

    app.state.step_once().result(10.0)
    app.surface_path.value = str(tmp_path / "out.ply")
    app.labels_path.value = str(tmp_path / "out.nii.gz")
    press(app.export_surface_button)
    press(app.export_labels_button)
    v, f = read_surface(tmp_path / "out.ply")
    assert np.allclose(v, app.state.frame.vertices, atol=1e-4)
    lab = read_volume(tmp_path / "out.nii.gz")
    assert lab.shape == app.state.target.shape
    inside = np.asarray(lab.data) > 0
    # the label map's volume equals the surface's enclosed volume within a voxel shell
    import trimesh

    vol_mm3 = trimesh.Trimesh(app.state.frame.vertices, app._faces).volume
    assert inside.sum() * np.prod(app.state.target.spacing) == pytest.approx(vol_mm3, rel=0.1)


def test_drag_spring_in_initialisation_mode(app):
    vol = app.state.target
    p = vol.voxel_to_world(np.array([[30.0, 24.0, 20.0]]))[0]
    app.slice_sliders["axial"].value = float(p[2])
    app.drag.value = True
    ev = app.handle_click(*_ray_down_to(p))
    ev.future.result(10.0)
    drag = app.state.frame.drag
    assert drag is not None and np.allclose(drag.point, p) and app.state.frame.springs == ()
    p2 = vol.voxel_to_world(np.array([[32.0, 24.0, 20.0]]))[0]
    app.handle_click(*_ray_down_to(p2)).future.result(10.0)
    assert np.allclose(app.state.frame.drag.point, p2) and app.state.frame.drag.vertex == drag.vertex
    press(app.release_drag)
    assert _wait(lambda: app.state.frame.drag is None)


def test_auto_align_button_runs_the_similarity_prealignment(app):
    pytest.importorskip("SimpleITK")
    from workbench.segmentation.metrics import mhd

    tgt = app.state.truth
    model = app.state.model
    before = mhd(model.vertices, tgt.vertices, model.faces, tgt.faces)
    n = len(model.commands)
    press(app.align_button)
    assert _wait(lambda: len(model.commands) > n, 30.0)
    assert model.commands[-1].name == "prealign" and model.commands[-1].args["method"] == "similarity"
    assert _wait(lambda: np.array_equal(app.state.frame.vertices, model.vertices))  # the view shows the pose
    after = mhd(model.vertices, tgt.vertices, model.faces, tgt.faces)
    assert after < 0.6 * before  # the blob pair's shift, rotation and scale are mostly taken out


def test_autosave_log_replays_to_the_last_command(app):
    from workbench.sessions.replay import replay

    vol = app.state.target
    app.state.start()
    time.sleep(0.3)
    p = vol.voxel_to_world(np.array([[33.0, 24.0, 20.0]]))[0]
    app.slice_sliders["axial"].value = float(p[2])
    app.handle_click(*_ray_down_to(p)).future.result(10.0)
    time.sleep(0.3)
    app.state.pause()
    time.sleep(0.1)
    app.state.command("set_params", spring_stiffness=0.6)  # the last command, while paused
    path = app.state.autosave_path
    assert path is not None and path.suffix == ".jsonl"
    live = app.state.call(lambda m: (m.vertices, m.iteration)).result(10.0)
    replayed = replay(path)  # no final record yet: replays up to the last command
    assert replayed.iteration == live[1]
    assert np.array_equal(replayed.vertices, live[0])
    assert [s.id for s in replayed.springs] == [s.id for s in app.state.frame.springs]


@pytest.fixture(scope="module")
def blob_cohort(tmp_path_factory):
    """A cohort of blobs as files with a cohort.json: three "female" subjects and a larger "male" one."""
    import json

    from workbench.imaging.io import write_surface, write_volume
    from workbench.segmentation.synthetic import blob_subject

    d = tmp_path_factory.mktemp("cohort")
    subjects = []
    for i, axes in enumerate([(12.0, 9.0, 8.0), (13.0, 9.0, 7.5), (11.0, 9.5, 8.0), (15.0, 11.0, 10.0)]):
        sid = f"F0{i + 1}" if i < 3 else "M01"
        (d / sid).mkdir()
        s = blob_subject((48, 48, 40), 1.0, axes, seed=i)
        write_volume(s.image, d / sid / "image.nii.gz")
        write_volume(s.labels, d / sid / "labels.nii.gz")
        write_surface(s.vertices, s.faces, d / sid / "tongue.ply")
        (d / sid / "subject.json").write_text("{}")
        subjects.append({"id": sid, "group": "female" if sid[0] == "F" else "male", "image": f"{sid}/image.nii.gz",
                         "labels": f"{sid}/labels.nii.gz", "surface": f"{sid}/tongue.ply",
                         "description": f"{sid}/subject.json"})
    (d / "cohort.json").write_text(json.dumps({"format": "workbench.cohort", "version": 1, "seed": 0,
                                               "subjects": subjects}))
    return d


def test_load_example_with_a_shape_prior_from_the_other_subjects(blob_cohort, tmp_path):
    from workbench.app.state import WorkbenchState
    from workbench.app.view import PRIOR_BLEND_DEFAULT, WorkbenchApp
    from workbench.sessions.replay import replay

    app = WorkbenchApp(WorkbenchState(), port=0, cohort_dir=blob_cohort, work_dir=tmp_path)
    try:
        assert app.example_prior.value is True  # on by default when a cohort is offered
        app.load_example("F03", "F01", prior=True)
        model = app.state.model
        prior = model.source.prior
        # source + the two subjects (both groups) that are neither source nor target: 3 shapes, 2 modes;
        # the template sized by the source's group (F01 and F02, not the larger M01)
        assert prior is not None and prior.modes.shape[0] == 2
        from workbench.imaging.io import read_surface
        from workbench.segmentation.shape_prior import build_prior
        others = [read_surface(blob_cohort / sid / "tongue.ply") for sid in ("F02", "M01")]
        grouped = build_prior(model.source.vertices, model.source.faces, others, size_from=[True, False])
        everyone = build_prior(model.source.vertices, model.source.faces, others)
        assert prior.size_factor == pytest.approx(grouped.size_factor, rel=1e-12)
        assert everyone.size_factor > 1.05 * grouped.size_factor
        assert model.params.prior_blend == PRIOR_BLEND_DEFAULT
        # the protocol's measured settings, not the thesis defaults
        from workbench.segmentation.protocol import PROTOCOL_ENGINE
        for name, value in PROTOCOL_ENGINE.items():
            assert getattr(model.params, name) == value, name
        assert model.params.profile_length == 20 and model.params.similarity == "region"
        assert "prior_blend" in app.param_inputs
        # the outlier rule is shown; it refuses image steps past the best shift with a message, the model
        # keeps its parameters, and with the rule off the longer step is accepted
        assert app.param_inputs["prior_outlier_mm"].value == PROTOCOL_ENGINE["prior_outlier_mm"] > 0
        app.param_inputs["alpha_e"].value = 1.5
        with pytest.raises(Exception, match="alpha_e <= 1"):
            app.apply_params().result(10.0)
        assert app.state.params.alpha_e == PROTOCOL_ENGINE["alpha_e"]
        app.param_inputs["prior_outlier_mm"].value = 0.0
        app.apply_params().result(10.0)
        assert app.state.params.alpha_e == 1.5 and app.state.params.prior_outlier_mm == 0.0
        model.apply("set_params", alpha_e=PROTOCOL_ENGINE["alpha_e"],
                    prior_outlier_mm=PROTOCOL_ENGINE["prior_outlier_mm"])
        # and an appearance model: the mean profiles of the source's and that subject's images
        assert model.params.appearance == "model" and prior.appearance is not None
        assert prior.appearance.subjects == 3 and prior.appearance.length == model.params.profile_length
        saved = list((tmp_path / "priors").glob("prior-*.npz"))
        assert len(saved) == 1
        model.apply("set_mode", mode="deform")
        model.apply("run", iterations=5)
        path = tmp_path / "s.json"
        model.save_session(path)
        back = replay(path)  # the prior is read back from the work folder; bit for bit
        assert back.source.prior.sha256() == prior.sha256()
        assert back.params.prior_outlier_mm > 0 and np.array_equal(back.vertices, model.vertices)
        # without the prior: thesis defaults (but springs with hysteresis), no prior
        app.load_example("F03", "F01", prior=False)
        assert app.state.model.source.prior is None and app.state.model.params.prior_blend == 0.0
        assert app.state.model.params.appearance == "source"
        from workbench.app.state import SPRING_HYSTERESIS_MM
        from workbench.segmentation import EngineParams
        assert app.state.model.params == EngineParams(spring_hysteresis_mm=SPRING_HYSTERESIS_MM)
        assert app.param_inputs["spring_hysteresis_mm"].value == SPRING_HYSTERESIS_MM
    finally:
        app.stop()
