"""Headless Chromium: drag one control point of a GGP fibre by real mouse events on the transform gizmo,
mirror it to the other side with the button, undo with the button; the membership after each step is
the one computed headlessly from the same fibres, and the saved session replays bit for bit."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from workbench.app import geometry as geo

from .browser_helpers import CHROMIUM, open_page
from .browser_helpers import idle as _idle
from .browser_helpers import wait as _wait
from .conftest import make_app

pytestmark = pytest.mark.browser


def _headless_membership_matches(editor) -> None:
    from workbench.muscles.fibres import membership

    full = membership(editor.mesh, editor.muscles)
    for name in editor.muscles.names:
        assert np.array_equal(editor.membership.elements[name], full.elements[name]), name


def test_drag_a_control_point_on_the_gizmo_mirror_and_undo(tmp_path):
    if not (os.path.exists(CHROMIUM) or shutil.which("chromium")):
        pytest.skip("chromium is not installed")
    pytest.importorskip("playwright.sync_api")
    from workbench.muscles.editing import mirror_points
    from workbench.sessions import replay

    app, panels = make_app(tmp_path / "app")
    m = panels.modelling
    pw, ctx, page, client = open_page(app, tmp_path / "chromium",
                                      on_failure=lambda: (panels.close(), app.stop()))
    try:
        page.get_by_role("tab", name="Model").click()
        m.source.value = "built-in generic model"
        page.get_by_role("button", name="Build FE model").click()
        assert _wait(page, lambda: m.model is not None and not m.build_button.disabled, 120), m.last_error
        model = m.model
        ed = model.editor
        # pick control point 3 of GGP_L fibre 1 through the panel's fields
        m.fibre_bundle.value = "GGP_L"
        m.fibre_index.value = 1
        m.point_index.value = 3
        assert m.selected == ("GGP_L", 1) and m.point == 3
        start = ed.muscles.bundle("GGP_L").fibres[1].copy()
        before = {k: v.copy() for k, v in ed.membership.elements.items()}
        anchor = np.asarray(m.gizmo.position, dtype=np.float64)
        assert np.allclose(anchor, start[3])
        # look at it from the subject's left (along +x), z up: the gizmo's z arrow points up the screen
        with client.atomic():
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = tuple(anchor + [-150.0, 0.0, 0.0])
            client.camera.look_at = tuple(anchor)
        assert _wait(page, lambda: float(geo.wxyz_to_rotation(np.asarray(client.camera.wxyz))[:, 2] @ [1, 0, 0])
                     > 0.9999, 10)
        last, still = None, 0
        while still < 4:
            page.wait_for_timeout(100)
            pose = (tuple(client.camera.position), tuple(client.camera.wxyz))
            still = still + 1 if pose == last else 0
            last = pose
        _idle(page)
        box = page.locator("canvas").first.bounding_box()
        cam = client.camera

        def to_px(p: np.ndarray) -> np.ndarray:
            px = geo.project_points(np.asarray(p)[None], np.asarray(cam.position), np.asarray(cam.wxyz),
                                    float(cam.fov), float(cam.aspect), box["width"], box["height"])[0]
            return px + np.array([box["x"], box["y"]])

        scale = max(8.0, 2.5 * model.element_size)
        grab = to_px(anchor + [0.0, 0.0, 0.7 * scale])  # on the z arrow's shaft
        mm_per_px = scale / np.linalg.norm(to_px(anchor + [0.0, 0.0, scale]) - to_px(anchor))
        page.mouse.move(float(grab[0]), float(grab[1]))
        page.wait_for_timeout(200)
        page.mouse.down()
        for k in range(1, 11):  # 60 px up, in steps, as a hand does
            page.mouse.move(float(grab[0]), float(grab[1] - 6 * k))
            page.wait_for_timeout(40)
        page.mouse.up()
        assert _wait(page, lambda: len(m.drags) == 1 and ed.can_undo, 20), m.last_error
        m._pool.submit(lambda: None).result(30)
        moved = ed.muscles.bundle("GGP_L").fibres[1]
        dz = moved[3, 2] - start[3, 2]
        # only point 3 moved, along z only (the z arrow), by about the mouse's 60 px
        assert np.allclose(moved[3, :2], start[3, :2], atol=1e-6)
        assert dz == pytest.approx(60 * mm_per_px, rel=0.35)
        assert np.array_equal(np.delete(moved, 3, 0), np.delete(start, 3, 0))
        assert np.allclose(m.drags[0][4], moved[3])
        _headless_membership_matches(ed)
        assert not np.array_equal(before["GGP_L"], ed.membership.elements["GGP_L"])
        assert np.array_equal(before["GGP_R"], ed.membership.elements["GGP_R"])
        # mirror to the other side with the button: GGP_R's partner fibre is the reflection in x = mid
        page.get_by_role("button", name="Mirror to the other side").click()
        assert _wait(page, lambda: len(ed.undo_labels()[0]) == 2, 20), m.last_error
        m._pool.submit(lambda: None).result(30)
        _, j = ed.partner_fibre("GGP_L", 1, model.mid_x)
        assert np.allclose(ed.muscles.bundle("GGP_R").fibres[j], mirror_points(moved, model.mid_x))
        _headless_membership_matches(ed)
        counts = model.membership_counts()
        assert abs(counts["GGP_L"] - counts["GGP_R"]) <= 1  # the symmetric tongue, both sides edited alike
        # undo the mirror with the button: GGP_R as it was, GGP_L still dragged
        page.get_by_role("button", name="Undo edit").click()
        assert _wait(page, lambda: len(ed.undo_labels()[0]) == 1, 20), m.last_error
        m._pool.submit(lambda: None).result(30)
        assert np.array_equal(ed.membership.elements["GGP_R"], before["GGP_R"])
        assert np.array_equal(ed.muscles.bundle("GGP_L").fibres[1], moved)
        # the session saved now replays headlessly to the same muscle set and membership, bit for bit
        _, session = m.save()
        again = replay(session)
        assert again.state_sha256() == ed.state_sha256()
        assert again.muscles.to_json() == ed.muscles.to_json()
    finally:
        ctx.close()
        pw.stop()
        panels.close()
        app.stop()
