"""A new user's session in the browser, with the simulated expert's gestures as real mouse events.

:func:`run_expert_session` drives a :class:`~workbench.app.browser.BrowserPage` showing a
:class:`~workbench.app.view.WorkbenchApp` with a target that has a ground truth: it presses *Segment*,
waits for it to end, then makes up to ``budget`` gestures chosen by the simulated expert
(:class:`~workbench.segmentation.oracle.Oracle`) on the 2D panes: it moves the linked cursor with the
*Cursor* tool (key C) in another pane so the expert's slice is shown, picks the *Boundary point* tool
(key B) and clicks the boundary, or drags from the contour to it. It pauses, saves the session from the
Session tab, and measures what the figures need. Used by the browser test and the screenshot command.
"""

from __future__ import annotations

import dataclasses
import logging
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from workbench.app import geometry as geo
from workbench.app.browser import HIDE_NOTIFICATIONS, BrowserPage
from workbench.app.panes import PANES_2D
from workbench.types import FloatArray

log = logging.getLogger(__name__)

#: a surface has settled when its distance to the gesture's point is within this (mm) of its value once
#: the loop has paused again after the gesture (it runs until converged, or SETTLE_ITERATIONS), watched for
#: at most SETTLE_WATCH_S seconds
SETTLE_MM = 0.2
SETTLE_WATCH_S = 10.0


@dataclass
class Gesture:
    """One gesture of the session: kind ("point" | "drag"), pane, the expert's point (3,) mm, the
    voxel the server got, the expected voxel; times in s: ``latency_s`` from the mouse event (the page's
    pointer-up) to the first visible update (the end of the page's first animation frame after the
    gesture's preview reached it); ``server_latency_s`` from the mouse event until the server had sent the
    preview; ``engine_s`` from the mouse event until the server had sent the first surface the engine
    computed with the gesture; ``settle_s`` from the mouse event until the surface settled; ``message_s``
    from the mouse event until the page handled the first message after the preview was sent (the rest of
    ``latency_s`` is the page drawing)."""

    kind: str
    pane: str
    point: tuple[float, float, float]
    voxel: tuple[int, int, int] | None
    expected_voxel: tuple[int, int, int]
    latency_s: float | None
    server_latency_s: float | None
    settle_s: float | None
    engine_s: float | None = None
    message_s: float | None = None


@dataclass
class SessionFigures:
    """What the session measured (Dice in [0, 1], MHD in mm, times in s)."""

    dice_start: float
    mhd_start: float
    dice_before: float
    mhd_before: float
    dice_after: float = float("nan")
    mhd_after: float = float("nan")
    segment_s: float = float("nan")
    wall_s: float = float("nan")
    progress_seen: list[float] = field(default_factory=list)
    gestures: list[Gesture] = field(default_factory=list)
    session_path: Path | None = None
    final_vertices: FloatArray | None = None

    @property
    def latency_median_s(self) -> float:
        vals = [g.latency_s for g in self.gestures if g.latency_s is not None]
        return float(statistics.median(vals)) if vals else float("nan")

    @property
    def server_latency_median_s(self) -> float:
        vals = [g.server_latency_s for g in self.gestures if g.server_latency_s is not None]
        return float(statistics.median(vals)) if vals else float("nan")

    @property
    def message_median_s(self) -> float:
        vals = [g.message_s for g in self.gestures if g.message_s is not None]
        return float(statistics.median(vals)) if vals else float("nan")

    @property
    def engine_median_s(self) -> float:
        vals = [g.engine_s for g in self.gestures if g.engine_s is not None]
        return float(statistics.median(vals)) if vals else float("nan")

    @property
    def settle_median_s(self) -> float:
        vals = [g.settle_s for g in self.gestures if g.settle_s is not None]
        return float(statistics.median(vals)) if vals else float("nan")

    def as_dict(self) -> dict[str, Any]:
        """The figures as plain numbers (JSON), times in s, with the medians."""
        out: dict[str, Any] = {k: getattr(self, k) for k in (
            "dice_start", "mhd_start", "dice_before", "mhd_before", "dice_after", "mhd_after", "segment_s",
            "wall_s")}
        out.update(latency_median_s=self.latency_median_s, server_latency_median_s=self.server_latency_median_s,
                   engine_median_s=self.engine_median_s, message_median_s=self.message_median_s,
                   settle_median_s=self.settle_median_s,
                   gestures=[dataclasses.asdict(g) for g in self.gestures])
        return out

    def summary(self) -> str:
        return (f"Dice {self.dice_start:.3f} at the start, {self.dice_before:.3f} after Segment, "
                f"{self.dice_after:.3f} after {len(self.gestures)} gestures; MHD {self.mhd_start:.2f} -> "
                f"{self.mhd_before:.2f} -> {self.mhd_after:.2f} mm; Segment {self.segment_s:.1f} s; whole "
                f"session {self.wall_s:.1f} s; mouse event -> first visible update median "
                f"{1e3 * self.latency_median_s:.0f} ms (preview sent by the server after "
                f"{1e3 * self.server_latency_median_s:.0f} ms, handled by the page after "
                f"{1e3 * self.message_median_s:.0f} ms, the engine's first surface sent after "
                f"{1e3 * self.engine_median_s:.0f} ms); surface settled median {self.settle_median_s:.2f} s")


def _metrics(app: Any) -> tuple[float, float]:
    m = app.state.metrics()
    return float(m.dice if m.dice is not None else np.nan), float(m.mhd if m.mhd is not None else np.nan)


def _settle_time(bp: BrowserPage, app: Any, point: np.ndarray, since: float, window: float = SETTLE_WATCH_S
                 ) -> float:
    """Seconds from ``since`` (monotonic s: the mouse event) until the shown surface's distance to
    ``point`` (3,) mm, the gesture's target, came within SETTLE_MM of its final distance: the one shown
    once the loop has paused again and its last frame was pushed (or after a ``window`` s watch)."""
    samples: list[tuple[float, float]] = []
    end = time.monotonic() + window
    while True:
        done = not app.state.running and app.flush(0.0)
        f = app.shown_frame
        if f is not None:
            samples.append((time.monotonic(), float(np.min(np.linalg.norm(f.vertices - point, axis=1)))))
        if done or time.monotonic() >= end:
            break
        bp.page.wait_for_timeout(30)
    final = samples[-1][1]
    return next(t for t, gap in samples if gap <= final + SETTLE_MM) - since


def _first_shown(app: Any, sid: int, t0: float, timeout: float = 5.0) -> float | None:
    """Seconds from ``t0`` to the first push to the browser that draws gesture ``sid`` (None: none within
    ``timeout``)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for t, ids in list(app.shown_gestures):
            if t >= t0 and sid in ids:
                return t - t0
        time.sleep(0.002)
    return None


def show_slice_of(bp: BrowserPage, app: Any, pane: str, point: np.ndarray) -> None:
    """Make ``pane`` show the slice through ``point`` as an expert does: with the Cursor tool (key C), a
    click at that point in another pane moves the linked cursor; then back to Boundary point (key B)."""
    k = geo.AXIS_INDEX[pane]
    if abs(float(app.panes.cursor[k]) - float(point[k])) < 1e-6:
        return
    other = next(p for p in PANES_2D if p != pane)
    bp.page.keyboard.press("c")
    assert bp.wait_for(lambda: app.tool == "Cursor", 5.0), "key C did not pick the Cursor tool"
    n = len(app.clicks)
    bp.click_world(app.panes.board_point(other, point))
    assert bp.wait_for(lambda: len(app.clicks) > n, 5.0), "the cursor click never reached the server"
    assert abs(float(app.panes.cursor[k]) - float(point[k])) < 1e-6, "the linked cursor missed the slice"
    bp.page.keyboard.press("b")
    assert bp.wait_for(lambda: app.tool == "Boundary point", 5.0), "key B did not pick the tool"


def run_expert_session(bp: BrowserPage, app: Any, truth_vertices: np.ndarray, truth_faces: np.ndarray,
                       budget: int = 10, save_path: Path | None = None, drag_every: int = 3,
                       shot: Callable[[str], None] | None = None, segment_timeout: float = 240.0,
                       look: str = "drawn") -> SessionFigures:
    """The whole session from opening the page to the saved session file (see the module docstring).

    drag_every: every n-th gesture is a drag from the nearest contour point to the expert's point
    (0 = clicks only). shot(name): called with "before" (after Segment) and "after" (after the gestures)
    for screenshots; its time is not counted in the wall time. look: how the expert waits to see the slice
    before each gesture: "drawn" (until the page has drawn the last message it got, :meth:`BrowserPage.wait_drawn`)
    or "idle" (until three animation frames in a row take < 0.1 s, or 5 s passed: the first version, which
    a software renderer on a loaded machine rarely satisfies, so it mostly waited the 5 s).
    """
    if look not in ("drawn", "idle"):
        raise ValueError(f"look must be 'drawn' or 'idle', not {look!r}")
    from workbench.segmentation.oracle import Oracle

    t_start = time.monotonic()
    paused = 0.0
    if not bp.hide_notifications:
        bp.hide_notifications = True  # the session clicks the canvas: notifications stay off the page
        bp.page.add_init_script(HIDE_NOTIFICATIONS)
    bp.open()
    log.info("page open after %.1f s", time.monotonic() - t_start)
    page = bp.page
    state = app.state
    d0, m0 = _metrics(app)
    page.get_by_role("tab", name="Segment").click()
    t_seg = time.monotonic()
    page.get_by_role("button", name="Segment", exact=True).click()
    assert bp.wait_for(lambda: app.segment_panel.segmenting, 10.0), "Segment did not start"
    seen: list[float] = []
    end = time.monotonic() + segment_timeout
    while app.segment_panel.segmenting and time.monotonic() < end:
        seen.append(app.segment_panel.progress_state[1])
        page.wait_for_timeout(200)
    assert not app.segment_panel.segmenting, "Segment did not finish in time"
    segment_s = time.monotonic() - t_seg
    log.info("Segment done in %.1f s", segment_s)
    assert app.segment_panel.last_error is None, app.segment_panel.last_error
    page.wait_for_timeout(500)
    d1, m1 = _metrics(app)
    figures = SessionFigures(d0, m0, d1, m1, segment_s=segment_s, progress_seen=seen)
    if shot is not None:
        t = time.monotonic()
        shot("before")
        paused += time.monotonic() - t

    assert state.target is not None
    oracle = Oracle(np.asarray(truth_vertices), np.asarray(truth_faces), state.target, budget=budget)
    for i in range(budget):
        c = oracle.next_click(state.frame.vertices)
        if c is None:
            break
        point = np.asarray(c.point, dtype=np.float64)
        pane = c.axis
        show_slice_of(bp, app, pane, point)
        # as a person does, look at the slice before clicking: the page has drawn it (or 5 s passed)
        if look == "drawn":
            bp.wait_drawn(timeout=5.0)
        else:
            bp.wait_idle(frames=3, limit=0.1, timeout=5.0)
        expected = state.locate_click(point, pane).voxel
        n = len(app.clicks)
        contour = app.panes.contour(pane).reshape(-1, 3)
        drag = drag_every > 0 and (i + 1) % drag_every == 0 and contour.shape[0] > 0
        t0, t0_wall = time.monotonic(), time.time()
        if drag:
            start = contour[int(np.argmin(np.linalg.norm(contour - point, axis=1)))]
            bp.drag_world(app.panes.board_point(pane, start), app.panes.board_point(pane, point))
        else:
            bp.click_world(app.panes.board_point(pane, point))
        assert bp.wait_for(lambda n=n: len(app.clicks) > n, 5.0), "the gesture never reached the server"
        ev = app.clicks[-1]
        assert ev.error is None, ev.error
        assert ev.future is not None
        result = ev.future.result(10.0)
        # times of the mouse event and of the first visible update, as the page recorded them (wall clock)
        wall_minus_mono = time.time() - time.monotonic()
        mouse = visible = message = None
        if ev.shown_wall is not None:
            # the page's own records since just before the gesture (a short answer to each poll)
            since = t0_wall - 1.0
            assert bp.wait_for(lambda ev=ev, since=since: bp.first_visible(ev.shown_wall, bp.probe(since)) is not None, 5.0,
                               poll_ms=20), "the page never drew the gesture's preview"
            rec = bp.probe(since)
            mouse = bp.last_pointer("pointerup", ev.shown_wall, rec)
            visible = bp.first_visible(ev.shown_wall, rec)
            message = bp.first_message(ev.shown_wall, rec)
        latency = None if mouse is None or visible is None else visible - mouse
        server_latency = None if mouse is None or ev.shown_wall is None else ev.shown_wall - mouse
        engine = _first_shown(app, int(result), t0) if isinstance(result, int) else None
        engine_s = None if engine is None or mouse is None else t0 + engine + wall_minus_mono - mouse
        t_mouse = t0 if mouse is None else mouse - wall_minus_mono
        settle = _settle_time(bp, app, point, t_mouse)
        log.info("gesture %d (%s on %s): first visible update %s s after the mouse event (preview sent %s s, "
                 "engine %s s), settled %s s", i + 1, "drag" if drag else "click", pane, latency, server_latency,
                 engine_s, settle)
        figures.gestures.append(Gesture("drag" if drag else "point", pane,
                                        (float(point[0]), float(point[1]), float(point[2])),
                                        ev.hit.voxel if ev.hit is not None else None, expected, latency,
                                        server_latency, settle, engine_s,
                                        None if message is None or mouse is None else message - mouse))
    page.wait_for_timeout(500)
    figures.dice_after, figures.mhd_after = _metrics(app)
    if shot is not None:
        t = time.monotonic()
        shot("after")
        paused += time.monotonic() - t

    # pause (Advanced fold) and save from the Session tab, as a user would
    page.get_by_text("Advanced", exact=True).click()
    page.get_by_role("button", name="Pause").click()
    assert bp.wait_for(lambda: not state.running, 5.0), "Pause did not stop the loop"
    page.get_by_role("tab", name="Session").click()
    if save_path is not None:
        field_ = page.locator("xpath=//*[text()='Session file']/following::input[1]")
        field_.fill(str(save_path))
        field_.press("Tab")
        assert bp.wait_for(lambda: app.session_panel.session_path.value == str(save_path), 5.0)
    session = Path(app.session_panel.session_path.value)
    if session.exists():
        session.unlink()
    page.get_by_role("button", name="Save session").click()
    assert bp.wait_for(session.exists, 15.0), "the session was not saved"
    figures.session_path = session
    figures.final_vertices = state.call(lambda m: m.vertices.copy()).result(10.0)
    figures.wall_s = time.monotonic() - t_start - paused
    return figures
