"""The browser workbench without a browser: GUI values set from Python run the same callbacks a click would."""

from __future__ import annotations

import time

import numpy as np
import pytest
from app_helpers import make_app, press
from app_helpers import wait as _wait


@pytest.fixture
def app(blob_files, tmp_path):
    a = make_app(blob_files, tmp_path)
    yield a
    a.stop()


def _click_axial(app, point):
    """A click on the axial pane at ``point`` (its slice moved there first), as the browser sends it."""
    app.set_cursor(point)
    return app.handle_click(*app.board_ray("axial", point))


def test_undo_redo_buttons_and_remove_spring(app):
    vol = app.state.target
    pts = [
        vol.voxel_to_world(np.array([[24.0, 24.0, 20.0]]))[0],
        vol.voxel_to_world(np.array([[10.0, 30.0, 20.0]]))[0],
    ]
    for p in pts:
        _click_axial(app, p).future.result(10.0)
    assert len(app.state.frame.springs) == 2
    press(app.segment_panel.undo_button)
    assert _wait(lambda: len(app.state.frame.springs) == 1)
    press(app.segment_panel.redo_button)
    assert _wait(lambda: len(app.state.frame.springs) == 2)
    # select the first spring in the list and remove it (the list follows the commands; right after a
    # gesture, the panel's refresh waits a moment for the gesture's mark to be drawn first)
    assert _wait(lambda: len(app.segment_panel.spring_list.options) == 2)
    first = app.segment_panel.spring_list.options[0]
    app.segment_panel.spring_list.value = first
    sid = int(first[1:].split()[0])
    press(app.segment_panel.remove_spring_button)
    assert _wait(lambda: [s.id for s in app.state.frame.springs] == [2] and sid == 1)
    # undo with nothing more to redo is refused by the engine, state unchanged
    fut = app.state.redo()
    with pytest.raises(Exception, match="nothing to redo"):
        fut.result(10.0)
    assert [s.id for s in app.state.frame.springs] == [2]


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
    # the mesh in the browser scene (the 3D pane) is the newest frame
    assert np.allclose(app._mesh.vertices, app.panes._local3d(app.state.frame.vertices), atol=1e-4)
    assert log[-1][1] == app.state.frame.iteration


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
    app._push_metrics()
    xs, ys = app.metrics_panel.convergence_plot.data
    mean = [h["mean_displacement"] for h in app.state.model.history]
    assert np.allclose(ys, mean) and np.allclose(xs, np.arange(1, len(mean) + 1))
    assert not np.allclose(ys, [h["max_displacement"] for h in app.state.model.history])


def test_bad_gui_input_gives_a_notification_not_a_crash(app):
    model = app.state.model
    app.load_panel.target_path.value = "/nonexistent/volume.nii.gz"
    press(app.load_panel.load_path_button)  # must not raise
    assert app.state.model is model
    app.segment_panel.param_inputs["alpha_i"].value = 5.0  # out of range: the engine rejects it, the panel says why
    assert _wait(lambda: "alpha_i" in (app.segment_panel.last_error or ""))
    assert app.state.params.alpha_i == 1.0


def test_export_surface_and_label_map(app, tmp_path):
    from workbench.imaging.io import read_surface, read_volume

    app.state.step_once().result(10.0)
    app.session_panel.surface_path.value = str(tmp_path / "out.ply")
    app.session_panel.labels_path.value = str(tmp_path / "out.nii.gz")
    press(app.session_panel.export_surface_button)
    press(app.session_panel.export_labels_button)
    v, f = read_surface(tmp_path / "out.ply")
    assert np.allclose(v, app.state.frame.vertices, atol=1e-4)
    lab = read_volume(tmp_path / "out.nii.gz")
    assert lab.shape == app.state.target.shape
    inside = np.asarray(lab.data) > 0
    # the label map's volume equals the surface's enclosed volume within a voxel shell
    import trimesh

    vol_mm3 = trimesh.Trimesh(app.state.frame.vertices, app._faces).volume
    assert inside.sum() * np.prod(app.state.target.spacing) == pytest.approx(vol_mm3, rel=0.1)


def test_auto_align_button_runs_the_similarity_prealignment(app):
    pytest.importorskip("SimpleITK")
    from workbench.segmentation.metrics import mhd

    tgt = app.state.truth
    model = app.state.model
    before = mhd(model.vertices, tgt.vertices, model.faces, tgt.faces)
    n = len(model.commands)
    press(app.segment_panel.align_button)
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
    _click_axial(app, p).future.result(10.0)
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
    from workbench.app.panels.load import PRIOR_BLEND_DEFAULT
    from workbench.app.state import WorkbenchState
    from workbench.app.view import WorkbenchApp
    from workbench.sessions.replay import replay

    app = WorkbenchApp(WorkbenchState(), port=0, cohort_dir=blob_cohort, work_dir=tmp_path)
    try:
        assert app.load_panel.example_prior.value is True  # on by default when a cohort is offered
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
        assert "prior_blend" in app.segment_panel.param_inputs
        # the outlier rule is shown; it refuses image steps past the best shift with a message, the model
        # keeps its parameters, and with the rule off the longer step is accepted
        assert app.segment_panel.param_inputs["prior_outlier_mm"].value == PROTOCOL_ENGINE["prior_outlier_mm"] > 0
        app.segment_panel.param_inputs["alpha_e"].value = 1.5
        assert _wait(lambda: "alpha_e <= 1" in (app.segment_panel.last_error or ""))
        assert app.state.params.alpha_e == PROTOCOL_ENGINE["alpha_e"]
        assert _wait(lambda: app.segment_panel.param_inputs["alpha_e"].value == PROTOCOL_ENGINE["alpha_e"])
        app.segment_panel.param_inputs["prior_outlier_mm"].value = 0.0
        assert _wait(lambda: app.state.params.prior_outlier_mm == 0.0)
        app.segment_panel.param_inputs["alpha_e"].value = 1.5
        assert _wait(lambda: app.state.params.alpha_e == 1.5)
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
        # without the prior: the validated preset without its prior settings
        app.load_example("F03", "F01", prior=False)
        assert app.state.model.source.prior is None and app.state.model.params.prior_fallback == "template"
        assert app.state.model.params.appearance == "source"
        from workbench.segmentation.params import VALIDATED_ENGINE, preset_params
        assert app.state.model.params == preset_params("validated", prior=False)
        assert app.segment_panel.param_inputs["spring_hysteresis_mm"].value == VALIDATED_ENGINE["spring_hysteresis_mm"]
    finally:
        app.stop()
