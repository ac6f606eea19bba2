"""Headless Chromium: the generic FE model in the Model tab, pick a fibre with Shift+click, move it, screenshot."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from workbench.app import geometry as geo

from .browser_helpers import CHROMIUM, open_page
from .browser_helpers import idle as _idle
from .browser_helpers import wait as _wait
from .conftest import ellipsoid_surface, make_app

pytestmark = pytest.mark.browser

#: the screenshot is written into the test's own folder; the README's pictures come from an explicit command
FIGURE_NAME = "model_panel.png"


def test_build_pick_and_move_a_fibre_in_the_browser(tmp_path):
    if not (os.path.exists(CHROMIUM) or shutil.which("chromium")):
        pytest.skip("chromium is not installed")
    pytest.importorskip("playwright.sync_api")
    app, panels = make_app(tmp_path / "app")
    m = panels.modelling
    v, f = ellipsoid_surface()
    m.set_surface(v, f, "ellipsoid")
    pw, ctx, page, client = open_page(app, tmp_path / "chromium",
                                      on_failure=lambda: (panels.close(), app.stop()))
    try:

        page.get_by_role("tab", name="Model").click()
        m.source.value = "built-in generic model"
        page.get_by_role("button", name="Build FE model").click()
        assert _wait(page, lambda: m.model is not None and "mesh" in m._nodes and not m.build_button.disabled, 60)
        model = m.model
        # look at the model from the front-left, above
        centre = model.mesh.nodes.mean(axis=0)
        with client.atomic():
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = tuple(centre + [-60.0, 75.0, 60.0])
            client.camera.look_at = tuple(centre)
        want = -np.array([-90.0, 110.0, 90.0]) / np.linalg.norm([-90.0, 110.0, 90.0])

        def facing() -> bool:  # the browser reported the new pose (OpenCV: camera +z is forward)
            return float(geo.wxyz_to_rotation(np.asarray(client.camera.wxyz))[:, 2] @ want) > 0.9999

        assert _wait(page, facing, 10)
        last, still = None, 0
        while still < 4:  # the browser's camera has stopped moving
            page.wait_for_timeout(100)
            pose = (tuple(client.camera.position), tuple(client.camera.wxyz))
            still = still + 1 if pose == last else 0
            last = pose
        _idle(page)

        # Shift+click on the middle of a fibre, projected through the browser's camera
        box = page.locator("canvas").first.bounding_box()
        cam = client.camera

        def to_px(p: np.ndarray) -> np.ndarray:
            px = geo.project_points(p[None], np.asarray(cam.position), np.asarray(cam.wxyz), float(cam.fov),
                                    float(cam.aspect), box["width"], box["height"])[0]
            return px + np.array([box["x"], box["y"]])

        fib = model.editor.muscles.bundle("GGP_R").fibres[0]
        target = 0.5 * (fib[0] + fib[1])
        x, y = to_px(target)
        assert box["x"] < x < box["x"] + 0.6 * box["width"] and box["y"] < y < box["y"] + box["height"]
        page.keyboard.down("Shift")
        page.mouse.click(float(x), float(y))
        page.keyboard.up("Shift")
        assert _wait(page, lambda: len(m.clicks) > 0, 10), m.last_error
        assert m.selected is not None
        b, i = m.selected
        picked = model.editor.muscles.bundle(b).fibres[i]
        # the ray the browser sent passes near the clicked point, and the picked fibre is the nearest one
        # to that ray (brute force over densely sampled fibres)
        o, d, _ = m.clicks[-1]
        d = d / np.linalg.norm(d)

        def ray_dist(p: np.ndarray) -> np.ndarray:
            q = p - o
            return np.linalg.norm(q - np.outer(q @ d, d), axis=1)

        assert ray_dist(target[None])[0] < 2.0  # mm
        dense = {(bb.name, k): np.concatenate([np.linspace(fb[j], fb[j + 1], 60) for j in range(len(fb) - 1)])
                 for bb in model.editor.muscles.bundles for k, fb in enumerate(bb.fibres)}
        nearest = min(dense, key=lambda key: ray_dist(dense[key]).min())
        assert ray_dist(dense[(b, i)]).min() == pytest.approx(ray_dist(dense[nearest]).min(), abs=0.05)

        # move it with the button; membership follows
        before = {k: v.copy() for k, v in model.editor.membership.elements.items()}
        m.offset.value = (0.0, 0.0, 8.0)
        page.get_by_text("Edit by numbers").click()  # the fold of the typed edits
        page.get_by_role("button", name="Move fibre by offset").click()
        assert _wait(page, lambda: model.editor.can_undo, 20), m.last_error
        m._pool.submit(lambda: None).result(30)
        moved = model.editor.muscles.bundle(b).fibres[i]
        assert np.allclose(moved, picked + [0.0, 0.0, 8.0])
        after = model.editor.membership.elements
        assert any(not np.array_equal(before[k], after[k]) for k in before)

        # activate GGP and take the picture
        page.get_by_role("tab", name="Model").click()
        m.muscle.value = "GGP"
        m.activation.value = 0.3
        m._pool.submit(lambda: None).result(120)
        assert np.linalg.norm(m.nodes_mm - model.mesh.nodes, axis=1).max() > 1.0
        # notifications out of the picture (hidden, not clicked: one may close itself meanwhile)
        page.evaluate("() => document.querySelectorAll('[role=alert], .mantine-Notification-root, "
                      ".mantine-Notifications-root').forEach(e => { e.style.display = 'none'; })")
        page.get_by_text("max displacement").first.scroll_into_view_if_needed()
        _idle(page)
        page.wait_for_timeout(300)
        figure = tmp_path / FIGURE_NAME
        page.screenshot(path=str(figure))
        assert figure.stat().st_size < 300_000

        # acoustics: the synthesized vowel reaches the page as a playable <audio> element
        page.get_by_role("tab", name="Acoustics").click()
        a = panels.acoustics
        a.choice.value = "/i/"
        a.duration.value = 0.3
        res = a.synthesize(via_backend=False).result(60)
        js = "() => { const a = document.querySelector(\"audio[src^='data:audio/wav']\"); "
        assert _wait(page, lambda: page.evaluate(js + "return a ? a.readyState : -1; }") >= 1, 10)
        # the browser decoded the WAV: its duration is the synthesized one
        duration = page.evaluate(js + "return a.duration; }")
        assert duration == pytest.approx(res.audio.size / res.fs, abs=0.01)
    finally:
        ctx.close()
        pw.stop()
        panels.close()
        app.stop()
