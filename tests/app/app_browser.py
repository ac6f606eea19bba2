"""Headless-Chromium harness for the browser tests of the app (Playwright sync API, Debian chromium)."""

from __future__ import annotations

import io
import time
from typing import Any

import numpy as np

from workbench.app import geometry as geo

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1280, "height": 800}


class BrowserPage:
    """One Chromium page showing one :class:`~workbench.app.view.WorkbenchApp`."""

    def __init__(self, context: Any, app: Any) -> None:
        self.app = app
        self.page = context.new_page()
        self.client: Any = None

    def close(self) -> None:
        self.page.close()

    def open(self, timeout: float = 30.0) -> BrowserPage:
        known = set(self.app.server.get_clients())
        self.page.goto(self.app.url)
        self.page.wait_for_selector("canvas", state="visible", timeout=timeout * 1000)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            new = [c for cid, c in self.app.server.get_clients().items() if cid not in known]
            if new:
                self.client = new[-1]
                break
            self.page.wait_for_timeout(50)
        assert self.client is not None, "the page never connected to the viser server"
        while time.monotonic() < end:
            try:
                if self.client.camera is not None and self.client.camera.fov > 0:
                    break
            except Exception:
                pass
            self.page.wait_for_timeout(50)
        self.wait_idle()
        return self

    def wait_idle(self, frames: int = 5, limit: float = 0.25, timeout: float = 20.0) -> None:
        """Wait until the page draws ``frames`` animation frames in a row, each faster than ``limit`` s."""
        ok = 0
        end = time.monotonic() + timeout
        while ok < frames and time.monotonic() < end:
            t = time.monotonic()
            self.page.evaluate("() => new Promise(r => requestAnimationFrame(() => r()))")
            ok = ok + 1 if time.monotonic() - t < limit else 0

    def canvas_box(self) -> dict[str, float]:
        return self.page.locator("canvas").first.bounding_box()

    def to_pixels(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) world mm -> (n, 2) page pixels through the client's current camera."""
        cam = self.client.camera
        box = self.canvas_box()
        px = geo.project_points(
            np.asarray(points, dtype=np.float64),
            np.asarray(cam.position),
            np.asarray(cam.wxyz),
            float(cam.fov),
            float(cam.aspect),
            box["width"],
            box["height"],
        )
        return px + np.array([box["x"], box["y"]])

    def click_world(self, point: np.ndarray) -> tuple[float, float]:
        x, y = self.to_pixels(np.asarray(point)[None])[0]
        self.page.mouse.click(float(x), float(y))
        return float(x), float(y)

    def wait_for(self, predicate: Any, timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            self.page.wait_for_timeout(50)
        return bool(predicate())

    def screenshot(self, path: str | None = None) -> np.ndarray:
        """The page as an (h, w, 3) uint8 array (also written to ``path`` if given)."""
        from PIL import Image

        png = self.page.screenshot(path=path)
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
