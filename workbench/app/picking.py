"""Gestures on the 2D panes: what a click or a drag at a board point does, and its preview.

With the *Boundary point* tool a click is a boundary point (``add_spring``); a press on the contour dragged
to the true boundary is a drag (``add_drag``); Shift+click marks a point outside the tongue, Ctrl+click
inside (``add_side``). With the *Cursor* tool a click or a drag moves the linked cursor; with *Move whole
template*, a click sets the drag spring (``set_drag``, initialisation mode only).

Each gesture is drawn the moment it arrives, before the engine's loop thread has taken it (that thread may
be in the middle of an iteration): first its mark alone, sent at once (a few hundred bytes the browser
draws in its next frame); then, :data:`SURFACE_DEFER_S` later, the surface: the engine's own if its
command has run by then, else a provisional local change of the surface (:func:`provisional_vertices`)
in the contours and the 3D pane, which the engine's surface replaces with the first frame computed after
the gesture's command (see ``WorkbenchApp._push_mesh``). Holding the surface back that long lets the
browser draw the mark before it handles the heavier contours and mesh, and the engine's surface, when it
is quick, is sent alone instead of after a provisional one.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from concurrent.futures import Future
from typing import TYPE_CHECKING

import numpy as np
import viser

from workbench.app.panes import BOARD_NORMAL, DRAG_COLOR, INSIDE_COLOR, OUTSIDE_COLOR, SPRING_COLOR
from workbench.app.state import ClickResult
from workbench.errors import WorkbenchError
from workbench.types import FloatArray

if TYPE_CHECKING:
    from workbench.app.view import WorkbenchApp

log = logging.getLogger(__name__)

#: radius (mm) of the provisional change a click or drag makes when the model's brush is 0 (vertex alone)
PREVIEW_RADIUS_MM = 10.0
#: while a previewed gesture waits for the engine, older frames are not drawn over it, for at most (s)
PREVIEW_HOLD_S = 1.0
#: after a gesture's mark was sent, no surface (provisional or the engine's) is sent for this long (s): the
#: browser draws the mark first (with software WebGL a frame takes 20-80 ms, and the frame the click itself
#: started is still being drawn when the mark arrives)
SURFACE_DEFER_S = 0.08
#: colour of each gesture's mark
KIND_COLOR = {"point": SPRING_COLOR, "drag": DRAG_COLOR, "template": DRAG_COLOR, "outside": OUTSIDE_COLOR,
              "inside": INSIDE_COLOR}


@dataclasses.dataclass
class ClickEvent:
    """A gesture the server received (kept for tests and the benchmarks).

    time: monotonic s when it arrived; axis: the pane; kind: "point", "drag", "outside", "inside",
    "cursor", "template" ("none": not on a pane); hit: the voxel; error: why it was refused; future: the
    engine command's result; shown / shown_wall: monotonic and wall-clock (``time.time``) s when its
    preview was sent to the browser (None: no preview).
    """

    time: float
    axis: str
    hit: ClickResult | None
    error: str | None
    future: Future | None
    kind: str = "point"
    shown: float | None = None
    shown_wall: float | None = None


def provisional_vertices(vertices: np.ndarray, anchor: np.ndarray, shift: np.ndarray, radius_mm: float
                         ) -> FloatArray:
    """A local move of the surface toward a gesture, drawn until the engine's own answer arrives.

    vertices (n, 3) mm; anchor (3,) mm: the vertex nearest to it moves by ``shift`` (3,) mm, the others by
    ``shift`` times a Gaussian of their distance to that vertex (sigma = radius_mm / 2), none beyond
    ``radius_mm``. Returns the moved copy (n, 3).
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must be (n, 3), not {v.shape}")
    if radius_mm <= 0:
        raise ValueError("radius_mm must be positive")
    a = np.asarray(anchor, dtype=np.float64).reshape(3)
    i = int(np.argmin(np.einsum("ij,ij->i", v - a, v - a)))
    d = np.linalg.norm(v - v[i], axis=1)
    sigma = 0.5 * radius_mm
    w = np.where(d <= radius_mm, np.exp(-0.5 * (d / sigma) ** 2), 0.0)
    return v + w[:, None] * np.asarray(shift, dtype=np.float64).reshape(1, 3)


class GestureInput:
    """Turns click rays and pane drags into the state's gesture commands (see the module docstring)."""

    def __init__(self, app: WorkbenchApp) -> None:
        self.app = app
        self.clicks: list[ClickEvent] = []
        self._drags: dict[int, tuple[str, FloatArray]] = {}
        #: monotonic s until which frames older than the previewed gesture are not drawn (0: none waiting)
        self.hold_until = 0.0

    # --- picking -----------------------------------------------------------------------------------
    def pick(self, ray_origin: np.ndarray, ray_direction: np.ndarray) -> tuple[str, FloatArray] | None:
        """The 2D pane a click ray hits and the anatomy point (3,) mm under it, or None."""
        return self.app.panes.pick(ray_origin, ray_direction)

    def board_ray(self, pane: str, point: np.ndarray) -> tuple[FloatArray, FloatArray]:
        """A ray (origin, direction) from in front of the board onto anatomy ``point`` in ``pane``
        (scripts and tests click with it as the browser would)."""
        b = self.app.panes.board_point(pane, point)
        return b + 500.0 * BOARD_NORMAL, -BOARD_NORMAL

    # --- preview -----------------------------------------------------------------------------------
    def _preview(self, ev: ClickEvent, mark_at: np.ndarray, anchor: np.ndarray | None = None,
                 shift: np.ndarray | None = None) -> None:
        """Draw the gesture now: its mark at ``mark_at``, sent alone at once; and, with ``anchor`` and
        ``shift``, the provisional surface (:func:`provisional_vertices`), handed to the view's publisher,
        which sends it :data:`SURFACE_DEFER_S` later unless the engine's surface has replaced it by then."""
        app = self.app
        mark = (np.asarray(mark_at, dtype=np.float64), KIND_COLOR[ev.kind])
        try:
            with app.view_lock:
                self.hold_until = time.monotonic() + PREVIEW_HOLD_S
                app.show_mark_now(mark, hold_s=SURFACE_DEFER_S)
                ev.shown, ev.shown_wall = time.monotonic(), time.time()
                frame = app.shown_frame
                moved = None
                if anchor is not None and shift is not None and frame is not None:
                    params = app.state.params
                    brush = float(getattr(params, "spring_brush_mm", 0.0) or 0.0)
                    moved = provisional_vertices(frame.vertices, anchor, shift, brush if brush > 0 else
                                                 PREVIEW_RADIUS_MM)
                app.offer_preview(mark, moved)
        except Exception:  # a preview must never stop the gesture itself
            log.exception("gesture preview failed")

    def _settled(self, fut: Future, client: viser.ClientHandle | None) -> None:
        """The gesture's command ran (or was refused): the engine's frame replaces the preview."""
        self.hold_until = 0.0
        self.app.redraw_frame()
        self.app.segment_panel._report(fut, client)

    # --- gestures ----------------------------------------------------------------------------------
    def handle_click(self, ray_origin: np.ndarray, ray_direction: np.ndarray,
                     client: viser.ClientHandle | None = None, modifier: str | None = None) -> ClickEvent:
        """A click ray from the browser, ``modifier`` None, "shift" or "cmd/ctrl": what it does depends on
        the tool and the modifier (see the module's docstring)."""
        t = time.monotonic()
        hit = self.pick(ray_origin, ray_direction)
        if hit is None:
            msg = "the click is not on an image in one of the three slice panes"
            ev = ClickEvent(t, "", None, msg, None, "none")
            self.app.segment_panel.say(msg + ".", error=True)
            self.app.notify(client, "Click outside the slices", "Click on the axial, sagittal or coronal image.")
            self.clicks.append(ev)
            return ev
        pane, point = hit
        return self.click_at(pane, point, client, modifier, t)

    def click_at(self, pane: str, point: np.ndarray, client: viser.ClientHandle | None = None,
                 modifier: str | None = None, t: float | None = None) -> ClickEvent:
        """The gesture of a click at anatomy ``point`` (3,) mm on a 2D ``pane``."""
        app = self.app
        t = time.monotonic() if t is None else t
        app.active_pane = pane
        kind = {"shift": "outside", "cmd/ctrl": "inside"}.get(modifier or "", "")
        if not kind:
            kind = {"Cursor": "cursor", "Move whole template": "template"}.get(app.tool, "point")
        ev = ClickEvent(t, pane, None, None, None, kind)
        try:
            if kind == "cursor":
                app.set_cursor(point)
                ev.hit = app.state.locate_click(point, pane)
            else:
                state = app.state
                if kind == "template":
                    f = state.frame
                    if f is None or f.mode != "init":
                        raise WorkbenchError("moving the whole template works in the initialisation mode; "
                                             "choose it under Advanced > Mode, or pick the Boundary point tool")
                hit = state.locate_click(point, pane)
                if kind == "point" and state.frame is not None:
                    v = state.frame.vertices
                    near = v[int(np.argmin(np.linalg.norm(v - hit.point, axis=1)))]
                    self._preview(ev, hit.point, near, hit.point - near)
                else:
                    self._preview(ev, hit.point)
                if kind == "template":
                    res, fut = state.click(point, pane, drag=True)
                elif kind in ("outside", "inside"):
                    res, fut = state.side(point, kind, pane)
                else:
                    res, fut = state.click(point, pane)
                ev.hit, ev.future = res, fut
                fut.add_done_callback(lambda f: self._settled(f, client))
        except WorkbenchError as exc:
            self._refused(ev, exc, client, "Click not used")
        self.clicks.append(ev)
        return ev

    def on_pane_drag(self, pane: str, ev: viser.SceneNodeDragEvent) -> None:
        """Left-button drag on a 2D pane: a drag gesture (Boundary point tool) or a cursor move."""
        app = self.app
        g = app.panes.geometry
        if g is None:
            return
        end = g.pane_to_world(pane, g.scene_to_board(np.asarray(ev.end_position)), app.panes.cursor)
        if app.tool == "Cursor":
            app.guarded(lambda: app.set_cursor(end), ev.client)
            return
        if ev.phase == "start":
            start = g.pane_to_world(pane, g.scene_to_board(np.asarray(ev.start_position)), app.panes.cursor)
            self._drags[ev.client_id] = (pane, start)
            return
        if ev.phase != "end":
            return
        begun = self._drags.pop(ev.client_id, None)
        if begun is None or app.tool != "Boundary point":
            return
        self.drag_at(begun[0], begun[1], end, ev.client)

    def drag_at(self, pane: str, start: np.ndarray, end: np.ndarray,
                client: viser.ClientHandle | None = None) -> ClickEvent:
        """The drag gesture on a 2D pane: from ``start`` (on the contour) to ``end`` (the true boundary),
        anatomy mm (3,)."""
        app = self.app
        ev = ClickEvent(time.monotonic(), pane, None, None, None, "drag")
        app.active_pane = pane
        try:
            state = app.state
            hit = state.locate_click(end, pane)
            state.locate_click(start, pane)
            s = np.asarray(start, dtype=np.float64).reshape(3)
            self._preview(ev, hit.point, s, hit.point - s)
            ev.hit, ev.future = state.drag(start, end, pane)
            ev.future.add_done_callback(lambda f: self._settled(f, client))
        except WorkbenchError as exc:
            self._refused(ev, exc, client, "Drag not used")
        self.clicks.append(ev)
        return ev

    def _refused(self, ev: ClickEvent, exc: WorkbenchError, client: viser.ClientHandle | None, title: str) -> None:
        """A gesture the state refused: its preview taken back, the reason in the Segment panel and a
        notification."""
        ev.error = str(exc)
        if ev.shown is not None:
            self.hold_until = 0.0
            self.app.redraw_frame()
        self.app.segment_panel.say(str(exc), error=True)
        self.app.notify(client, title, str(exc), error=True)
