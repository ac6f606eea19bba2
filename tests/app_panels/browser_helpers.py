"""What the headless-Chromium tests of the panels share: the browser, its flags, waiting for a condition
and for the page to draw quietly."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def wait(page: Any, predicate: Callable[[], Any], timeout: float = 20.0) -> bool:
    """Polls ``predicate`` every 50 ms of the page's clock until it holds or ``timeout`` s pass."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        page.wait_for_timeout(50)
    return bool(predicate())


def idle(page: Any, frames: int = 5, limit: float = 0.25, timeout: float = 20.0) -> None:
    """Returns once ``frames`` animation frames in a row each took under ``limit`` s (or at ``timeout``)."""
    ok, end = 0, time.monotonic() + timeout
    while ok < frames and time.monotonic() < end:
        t = time.monotonic()
        page.evaluate("() => new Promise(r => requestAnimationFrame(() => r()))")
        ok = ok + 1 if time.monotonic() - t < limit else 0
