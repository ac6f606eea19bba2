"""Model tab without a browser: build from a surface, quality, picking, fibre edits with undo, activation."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.app.panels.modelling import quality_markdown
from workbench.errors import InputError
from workbench.modelling import build_model, ray_fibre_distances
from workbench.muscles.fibres import FibreBundle, MuscleSet

from .conftest import AXES, COARSE, ellipsoid_surface


def _centroids(mesh) -> np.ndarray:
    return np.vstack([mesh.nodes[c].mean(axis=1) for t, c in mesh.cells.items()])


def _dist_to_polyline(points: np.ndarray, line: np.ndarray, samples: int = 400) -> np.ndarray:
    """Brute force: distance from each point to a densely sampled polyline."""
    s = np.linspace(0.0, 1.0, samples)[None, :, None]
    dense = (line[:-1, None] * (1 - s) + line[1:, None] * s).reshape(-1, 3)
    return np.min(np.linalg.norm(points[:, None] - dense[None], axis=2), axis=1)


def test_build_gives_a_valid_mesh_of_the_surface_volume_and_its_quality_table(built):
    app, panels, model = built
    from workbench.fem.quality import jacobian_ratio

    mesh = model.mesh
    assert mesh.n_elements > 100
    assert np.all(jacobian_ratio(mesh) > 0)  # every element valid
    # volume enclosed by the boundary triangles (divergence theorem) vs the ellipsoid's 4/3 pi abc
    x = mesh.nodes[model.boundary]
    vol = abs(np.einsum("ij,ij->i", x[:, 0], np.cross(x[:, 1], x[:, 2])).sum()) / 6.0
    assert vol == pytest.approx(4.0 / 3.0 * np.pi * np.prod(AXES), rel=0.06)
    assert sum(r.count for r in model.quality) == mesh.n_elements
    assert all(r.inverted == 0 for r in model.quality)
    text = panels.modelling.quality.content
    assert f"**{mesh.n_elements}**" in text and "tetrahedra" in text
    # the scene shows the boundary and the fibres; the progress bar is gone and the button back
    assert panels.modelling._nodes["mesh"].faces.shape == model.boundary.shape
    assert not panels.modelling.progress.visible and not panels.modelling.build_button.disabled
    # muscles: every bundle with a fibre and attachments on the lower side of the tongue
    assert set(model.bundle_names) >= {"GGP_L", "GGP_R", "HG_L", "SL"}
    # the registered generic surface lies close to the target (mean distance well under an element)
    assert model.subject is not None
    # attachment nodes: the subject mesh nodes nearest to the registered generic attachment nodes
    from scipy.spatial import cKDTree

    from workbench.meshing.subject import load_generic

    att = np.concatenate([load_generic().attachments[k] for k in ("mandible", "hyoid")])
    reg_points = model.subject.registered.nodes[att]
    d, _ = cKDTree(reg_points).query(mesh.nodes[model.fixed_nodes])
    assert len(model.fixed_nodes) > 5 and np.all(d < COARSE)
    assert model.stats["registration_surface_distance_mean"] < 0.5 * COARSE
    assert "registered generic surface" in panels.modelling.status.content


def test_the_generic_model_as_a_source_and_the_view_controls(tmp_path):
    from .conftest import make_app

    app, panels = make_app(tmp_path)
    m = panels.modelling
    try:
        m.source.value = "built-in generic model"
        model = m.build_from_gui().result(120)
        assert model.mesh.n_elements == 504 and len(model.bundle_names) == 21
        # every bundle drawn in its group's palette colour; the legend names every group once
        assert "GGP" in m.legend.content and m.legend.content.count("<b>") == 11
        # isolate: only that bundle's fibres and members are drawn; show all brings every one back
        m.select("HG_R", 0)  # the selected fibre is drawn apart
        sel = len(model.editor.muscles.bundle("HG_R").fibres[0]) - 1
        m.isolate("HG_L")
        n_hg = sum(len(f) - 1 for f in model.editor.muscles.bundle("HG_L").fibres)
        assert m._nodes["fibres"].points.shape[0] == n_hg
        assert m._nodes["members"].points.shape[0] == model.membership_counts()["HG_L"]
        assert "<s>GGP_L</s>" in m.legend.content
        m.show_all()
        total = sum(len(f) - 1 for b in model.editor.muscles.bundles for f in b.fibres)
        assert m._nodes["fibres"].points.shape[0] + m._nodes["selected"].points.shape[0] == total
        assert m._nodes["selected"].points.shape[0] == sel
        m.set_visible("SL", False)
        sl = sum(len(f) - 1 for f in model.editor.muscles.bundle("SL").fibres)
        assert m._nodes["fibres"].points.shape[0] == total - sel - sl
        with pytest.raises(InputError):
            m.isolate("NOPE")
        # mesh styles
        m.mesh_style.value = "wireframe"
        assert m._nodes["mesh"].wireframe and m._nodes["mesh"].visible
        m.mesh_style.value = "hidden"
        assert not m._nodes["mesh"].visible
        # the selected fibre: drawn apart with its control points; bundle, length and elements shown
        m.select("GGP_L", 1, 2)
        f = model.editor.muscles.bundle("GGP_L").fibres[1]
        assert m._nodes["selected"].points.shape[0] == len(f) - 1 and m._nodes["points"].points.shape[0] == len(f)
        length = float(np.linalg.norm(np.diff(f, axis=0), axis=1).sum())
        assert f"length {length:.1f} mm" in m.selection.content and "GGP_L" in m.selection.content
        assert np.allclose(m.gizmo.position, f[2])
    finally:
        panels.close()
        app.stop()


def test_ray_fibre_distance_hand_values():
    ms = MuscleSet((FibreBundle("A", (np.array([[0.0, 0, 0], [10.0, 0, 0]]),), 1.0, 1.0),
                    FibreBundle("B", (np.array([[0.0, 8, 0], [10.0, 8, 0]]),), 1.0, 1.0)))
    d = ray_fibre_distances(np.array([5.0, 3.0, 100.0]), np.array([0.0, 0.0, -2.0]), ms)
    assert d[0][1:] == ("A", 0) and d[0][0] == pytest.approx(3.0)
    assert d[1][1:] == ("B", 0) and d[1][0] == pytest.approx(5.0)
    # a fibre behind the ray origin is measured from the origin
    d = ray_fibre_distances(np.array([5.0, 0.0, -100.0]), np.array([0.0, 0.0, -1.0]), ms)
    assert d[0][0] == pytest.approx(100.0)
    with pytest.raises(InputError):
        ray_fibre_distances(np.zeros(3), np.zeros(3), ms)


def test_pick_selects_the_fibre_under_a_vertical_ray(built):
    app, panels, model = built
    m = panels.modelling
    fib = model.editor.muscles.bundle("GGM_R").fibres[0]
    target = 0.5 * (fib[0] + fib[1])
    hit = m.pick(target + [0.0, 0.0, 300.0], np.array([0.0, 0.0, -1.0]))
    assert hit is not None
    # the picked fibre is the one nearest to the ray (brute force over all fibres, in the xy plane)
    best = min(((float(_dist_to_polyline(np.array([[target[0], target[1], 0.0]]),
                                          f * [1.0, 1.0, 0.0])[0]), b.name, i)
                for b in model.editor.muscles.bundles for i, f in enumerate(b.fibres)))
    assert best[0] == pytest.approx(0.0, abs=1e-2)
    picked = model.editor.muscles.bundle(hit[0]).fibres[hit[1]]
    assert _dist_to_polyline(np.array([[target[0], target[1], 0.0]]), picked * [1.0, 1.0, 0.0])[0] < 1e-2
    assert m.selected == hit and m.fibre_bundle.value == hit[0] and m.fibre_index.value == hit[1]
    # far away from every fibre: nothing picked, the selection stays
    assert m.pick(np.array([500.0, 500.0, 300.0]), np.array([0.0, 0.0, -1.0])) is None
    assert m.selected == hit


def test_moving_a_fibre_moves_its_membership_and_undo_redo_restore_it(built):
    app, panels, model = built
    m = panels.modelling
    m.select("GGP_L", 0)
    ed = model.editor
    before = ed.membership.elements["GGP_L"].copy()
    old = ed.muscles.bundle("GGP_L").fibres[0].copy()
    m.offset.value = (0.0, 0.0, 6.0)
    m.move_selected().result(30)
    after = ed.membership.elements["GGP_L"].copy()
    moved = ed.muscles.bundle("GGP_L").fibres[0]
    assert np.allclose(moved, old + [0.0, 0.0, 6.0])
    assert not np.array_equal(before, after)
    # every member is within the capture radius of one of the bundle's fibres (brute force)
    cent = _centroids(model.mesh)
    radius = ed.muscles.bundle("GGP_L").radius
    d = np.min([_dist_to_polyline(cent[after], f) for f in ed.muscles.bundle("GGP_L").fibres], axis=0)
    assert np.all(d <= radius + 1e-9)
    # elements that only the old fibre captured have left the bundle
    gone = set(before.tolist()) - set(after.tolist())
    assert gone and all(_dist_to_polyline(cent[[e]], moved)[0] > radius - 1e-9 or e in after for e in gone)
    assert ed.can_undo and "undo available" in m.membership_text.content
    m.undo().result(30)
    assert np.array_equal(ed.membership.elements["GGP_L"], before)
    m.redo().result(30)
    assert np.array_equal(ed.membership.elements["GGP_L"], after)
    m.undo().result(30)


def test_add_and_delete_fibres_through_the_editor(built):
    app, panels, model = built
    m = panels.modelling
    ed = model.editor
    n0 = len(ed.muscles.bundle("HG_R").fibres)
    m.select("HG_R", 0)
    m.add_copy_of_selected((0.0, 3.0, 0.0)).result(30)
    assert len(ed.muscles.bundle("HG_R").fibres) == n0 + 1
    assert np.allclose(ed.muscles.bundle("HG_R").fibres[-1], ed.muscles.bundle("HG_R").fibres[0] + [0, 3, 0])
    m._pool.submit(lambda: None).result(10)  # the selection callback ran
    assert m.selected == ("HG_R", n0)
    m.delete_selected().result(30)
    assert len(ed.muscles.bundle("HG_R").fibres) == n0 and m.selected is None
    with pytest.raises(InputError):
        m.delete_selected()
    with pytest.raises(InputError):
        m.select("HG_R", 99)


def test_activation_deforms_the_mesh_with_attachments_held(built):
    app, panels, model = built
    m = panels.modelling
    rest = model.mesh.nodes.copy()
    x = m.activate("GGP", 0.3).result(120)
    assert x is not None and x.shape == rest.shape
    disp = x - rest
    assert np.abs(disp[model.fixed_nodes]).max() < 1e-9  # attachment nodes fixed
    assert np.linalg.norm(disp, axis=1).max() > 1.0  # mm: it moved visibly
    assert disp[:, 1].mean() > 0  # GGP pulls the tongue body forward (+y anterior), as in the generic model
    assert np.allclose(m._nodes["mesh"].vertices, x.astype(np.float32))
    assert "GGP" in m.deform_text.content
    # the GUI path: dropdown + slider submit the same solve
    m.muscle.value = "GGP"
    m.activation.value = 0.0
    m._pool.submit(lambda: None).result(120)
    assert np.abs(m.nodes_mm - rest).max() < 1e-6  # back at rest
    with pytest.raises(InputError):
        model.deform({"GGP": 1.5})
    with pytest.raises(InputError):
        model.deform({"NOPE": 0.1})


def test_bad_inputs_are_reported_and_leave_the_model(built, tmp_path):
    app, panels, model = built
    m = panels.modelling
    v, f = ellipsoid_surface()
    with pytest.raises(InputError):
        build_model(v, f, 30.0)  # coarser than the surface is thin
    with pytest.raises(InputError):
        build_model(v, f, -1.0)
    with pytest.raises(InputError):
        build_model(v[:, :2], f, 5.0)
    m.source.value = "surface file"
    m.surface_path.value = str(tmp_path / "missing.ply")
    assert m._guard(m.build_from_gui) is None
    assert "no such surface file" in (m.last_error or "")
    m.source.value = "current segmentation"
    assert m.model is model


def test_quality_markdown_layout():
    from workbench.meshing.quality import QualityRow

    text = quality_markdown([QualityRow("tet4", 3, 2.5, 4.0, 0), QualityRow("hex8", 0, np.nan, np.nan, 0)])
    assert "| tetrahedra | 3 | 2.500 | 4.000 | AR | 0 |" in text
    assert "| hexahedra | 0 | - | - | JR | 0 |" in text and "**3**" in text


def test_without_a_segmentation_the_current_surface_is_refused(tmp_path):
    from .conftest import make_app

    app, panels = make_app(tmp_path)
    try:
        with pytest.raises(InputError):
            panels.modelling.current_surface()
        assert COARSE > 0
    finally:
        panels.close()
        app.stop()


def test_saved_fibre_session_replays_to_the_same_muscle_set(built):
    from workbench.muscles.fibres import MuscleSet as MS
    from workbench.sessions import replay

    app, panels, model = built
    m = panels.modelling
    m.select("VERT_L", 0)
    m.move_selected((1.0, 0.0, 0.0)).result(30)
    muscles_path, session_path = m.save()
    again = replay(session_path)
    assert again.state_sha256() == model.editor.state_sha256()
    assert MS.load(muscles_path).to_json() == model.editor.muscles.to_json()
    m.undo().result(30)


def test_fibre_sets_load_into_the_tab_and_a_misfit_is_refused(tmp_path):
    from workbench.muscles.fibres import with_fibres

    from .conftest import make_app

    app, panels = make_app(tmp_path)
    m = panels.modelling
    try:
        m.source.value = "built-in generic model"
        model = m.build_from_gui().result(120)
        b = model.muscles.bundle("GGA_R")
        moved = model.muscles.with_bundle(with_fibres(b, [f + [0.0, 2.0, 0.0] for f in b.fibres]))
        good = moved.save(tmp_path / "moved.json")
        new = m.load_fibres(str(good)).result(60)
        assert m.model is new and new.muscles.to_json() == moved.to_json()
        assert not new.editor.can_undo  # a loaded set starts a new editing session
        far = moved.with_bundle(with_fibres(b, [f + [0.0, 0.0, 90.0] for f in b.fibres]))
        bad = far.save(tmp_path / "far.json")
        assert m._guard(lambda: m.load_fibres(str(bad))) is not None
        m._pool.submit(lambda: None).result(30)
        assert "fibre 0 of GGA_R does not fit" in (m.last_error or "")
        assert m.model is new  # refused: the model is unchanged
    finally:
        panels.close()
        app.stop()


def _crossings_by_hand(fibre: np.ndarray, axis: int, position: float) -> list[np.ndarray]:
    """Where a polyline crosses the plane x[axis] = position, segment by segment."""
    out = []
    for p, q in zip(fibre[:-1], fibre[1:]):
        a, b = p[axis] - position, q[axis] - position
        if a * b < 0:
            out.append(p + a / (a - b) * (q - p))
    return out


def test_the_2d_panes_show_where_the_fibres_cross_their_slices(built):
    """The panes hold the crossing points of the visible bundles' fibres with their slices, in the bundles'
    colours; a moved fibre's crossings move with it and a hidden bundle's go."""
    from workbench.app.panels.modelling import bundle_color

    app, panels, model = built
    m = panels.modelling
    m.show_all()
    bundle = model.editor.muscles.bundle("GGP_L")
    fibre = bundle.fibres[0].copy()
    z = float(np.median(fibre[:, 2])) + 0.123  # between the fibres' points
    app.panes.cursor[:] = [0.0, 0.0, z]  # the axial slice through the fibre
    m._refresh_fibres()
    pts, cols = app.panes.fibre_crossings("axial")
    colour = np.asarray(bundle_color("GGP_L"))
    expected = _crossings_by_hand(fibre, 2, z)
    assert expected
    for e in expected:
        d = np.linalg.norm(pts - e, axis=1)
        assert d.min() < 1e-9 and np.array_equal(cols[np.argmin(d)], colour)
    # hiding the bundle removes exactly its crossings
    own = sum(len(_crossings_by_hand(f, 2, z)) for f in bundle.fibres)
    m.set_visible("GGP_L", False)
    assert len(app.panes.fibre_crossings("axial")[0]) == len(pts) - own
    m.show_all()
    m.select("GGP_L", 0)
    m.offset.value = (4.0, 0.0, 0.0)
    m.move_selected().result(30)
    moved, _ = app.panes.fibre_crossings("axial")
    for e in expected:
        assert np.linalg.norm(moved - (e + [4.0, 0.0, 0.0]), axis=1).min() < 1e-9
    m.undo().result(30)
