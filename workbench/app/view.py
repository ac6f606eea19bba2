"""The viser browser workbench: the four-pane board, the live surface and its contours, the tabs.

:class:`WorkbenchApp` is a view over :class:`~workbench.app.state.WorkbenchState`. GUI callbacks only
call the state's methods (which issue the engine's recorded commands); the engine's loop thread hands
vertex arrays to a :class:`~workbench.app.publisher.LatestPublisher` that pushes them to the browser at
most ~60 times a second. Its parts, each in its own module:

- the board (axial, sagittal, coronal side by side, and a 3D pane): :class:`~workbench.app.panes.BoardPanes`;
- the camera straight on to it, and the mouse wheel as slice steps: :class:`~workbench.app.camera.BoardCamera`;
- gestures and their immediate preview: :class:`~workbench.app.picking.GestureInput`;
- one panel per tab (``workbench.app.panels``): Load, Segment, View, Metrics, Session, then the
  modelling, acoustics and runs tabs.

Anatomy coordinates are world RAS+ millimetres. Keys: Page Up/Down and the arrow keys step the slice of
the pane clicked last (the mouse wheel too); B, C and T pick the tools; R resets the view; Ctrl+Z undoes,
Ctrl+Y or Ctrl+Shift+Z redoes.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import viser

from workbench.app import loading
from workbench.app.camera import BoardCamera
from workbench.app.panels.base import set_quiet
from workbench.app.panels.display import DisplayPanel
from workbench.app.panels.load import LoadPanel
from workbench.app.panels.metrics import MetricsPanel
from workbench.app.panels.segment import SegmentPanel
from workbench.app.panels.session import SessionPanel
from workbench.app.panes import (
    DRAG_COLOR,
    INSIDE_COLOR,
    OUTSIDE_COLOR,
    SELECTED_COLOR,
    SPRING_COLOR,
    BoardPanes,
    Mark,
)
from workbench.app.picking import ClickEvent, GestureInput
from workbench.app.publisher import LatestPublisher
from workbench.app.state import Frame, WorkbenchState
from workbench.errors import WorkbenchError
from workbench.types import FloatArray

log = logging.getLogger(__name__)

#: highest rate (1/s) of surface updates sent to the browser while the user works
LIVE_PUSH_HZ = 60.0
#: ... and while *Segment* runs its automatic stages: the progress bar says how far it is, and a browser
#: that draws fewer frames leaves the processor to the engine when both share one machine
SEGMENT_PUSH_HZ = 2.0
T = TypeVar("T")


def engine_has(command: str) -> bool:
    """Whether the segmentation engine offers a recorded command of that name."""
    from workbench.segmentation import SegmentationModel

    return command in SegmentationModel.COMMANDS


@dataclass(frozen=True)
class _Provisional:
    """A gesture's provisional surface waiting in the publisher: its mark and the vertices (n, 3) mm."""

    mark: Mark
    vertices: FloatArray


class WorkbenchApp:
    """The browser workbench on one viser server.

    Parameters
    ----------
    state: the headless state to show (a new one if None).
    host, port: where to serve (127.0.0.1 by default; port 0 picks a free one).
    cohort_dir: folder of a generated cohort offered as examples (``cohort.json``), optional.
    work_dir: folder for saved sessions and exports (a temporary folder if None).
    api_client: a ``workbench_server.client.Client`` of the REST backend; long runs (acoustics) go through it.
    """

    def __init__(
        self,
        state: WorkbenchState | None = None,
        host: str = "127.0.0.1",
        port: int = 8080,
        cohort_dir: str | Path | None = None,
        work_dir: str | Path | None = None,
        api_client: Any = None,
    ) -> None:
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.gui.configure_theme(control_width="large", show_share_button=False)
        self.server.scene.configure_environment_map(hdri=None)
        self.server.scene.configure_default_lights(True, cast_shadow=False)
        self.server.scene.set_up_direction("+z")
        self.server.initial_camera.near = 1.0
        self.server.initial_camera.far = 20000.0
        if work_dir is None:
            import tempfile

            work_dir = tempfile.mkdtemp(prefix="workbench-app-")
        self.work_dir = Path(work_dir)
        self.work_dir.mkdir(parents=True, exist_ok=True)
        self.state = state if state is not None else WorkbenchState(autosave_dir=self.work_dir / "autosave")
        if self.state.autosave_dir is None:
            self.state.autosave_dir = self.work_dir / "autosave"
        self.cohort_dir = Path(cohort_dir) if cohort_dir is not None else None
        self.api_client = api_client
        self.examples: list[loading.Example] = (
            loading.cohort_examples(self.cohort_dir) if self.cohort_dir is not None else []
        )

        #: held while the board's scene nodes change (publisher thread, GUI callbacks, gesture previews)
        self.view_lock = threading.RLock()
        self.panes = BoardPanes(self.server)
        self.panes.on_image = self._pane_image_created
        self.camera = BoardCamera(self.server, lambda: self.panes.geometry, self._on_wheel)
        self.gestures = GestureInput(self)
        self._faces: np.ndarray | None = None
        self._vertices: FloatArray | None = None
        #: the newest frame drawn on the board
        self.shown_frame: Frame | None = None
        self._selected_spring: int | None = None
        #: the 2D pane the keys and the wheel scroll: the one clicked last
        self.active_pane = "axial"
        #: (monotonic time, iteration) of every mesh push to the browser (bounded).
        self.push_log: deque[tuple[float, int]] = deque(maxlen=10000)
        #: (monotonic time, gesture ids) of every push: when each gesture was first drawn by the engine.
        self.shown_gestures: deque[tuple[float, tuple[int, ...]]] = deque(maxlen=10000)
        #: monotonic s until which the panel's refresh after a command waits (a gesture's mark is drawn
        #: first, see :meth:`show_mark_now`), and the state events kept for then
        self._gui_hold_until = 0.0
        self._gui_pending: list[str] = []
        self._gui_timer: threading.Timer | None = None
        self._gui_lock = threading.Lock()
        self._gui_stopped = False

        self._build_gui()
        self._publisher: LatestPublisher[Frame | _Provisional] = LatestPublisher(
            self._push_mesh, max_rate_hz=LIVE_PUSH_HZ, name="mesh-publisher"
        )
        self._metrics_publisher: LatestPublisher[int] = LatestPublisher(
            lambda it: self._push_metrics(), max_rate_hz=1.0, name="metrics-publisher"
        )
        self.state.on_update(self._offer)
        self.state.on_event(self._on_event)
        scene = self.server.scene
        scene.on_click()(lambda ev: self._on_scene_click(ev, None))
        scene.on_click(modifier="shift")(lambda ev: self._on_scene_click(ev, "shift"))
        scene.on_click(modifier="cmd/ctrl")(lambda ev: self._on_scene_click(ev, "cmd/ctrl"))
        if self.state.target is not None:
            self.show_target()
        if self.state.model is not None:
            self._on_event("model")

    # --- lifecycle ---------------------------------------------------------------------------------
    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{host}:{self.port}"

    def stop(self) -> None:
        """Stop the engine loop, the publishers and the server."""
        panels = getattr(self, "panels", None)
        if panels is not None:
            panels.close()
        with self._gui_lock:  # a panel refresh kept for after a gesture's hold is not needed any more
            if self._gui_timer is not None:
                self._gui_timer.cancel()
            self._gui_timer, self._gui_pending = None, []
            self._gui_stopped = True
        self.state.close()
        self._publisher.close()
        self._metrics_publisher.close()
        self.server.stop()

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until the newest vertex array was pushed (for tests)."""
        return self._publisher.flush(timeout)

    def wait_shown(self, iteration: int, timeout: float = 10.0) -> bool:
        """Wait until a frame of at least ``iteration`` was pushed to the browser."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            f = self.shown_frame
            if f is not None and f.iteration >= iteration and self._publisher.flush(0.0):
                return True
            time.sleep(0.005)
        return False

    # --- GUI ---------------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        tabs = gui.add_tab_group()
        #: The app's tab group: further panels add their tabs here (``tabs.add_tab(...)``).
        self.tabs = tabs
        with tabs.add_tab("Load", icon=viser.Icon.FOLDER):
            self.load_panel = LoadPanel(self).build(gui)
        with tabs.add_tab("Segment", icon=viser.Icon.PLAYER_PLAY):
            self.segment_panel = SegmentPanel(self).build(gui)
        with tabs.add_tab("View", icon=viser.Icon.EYE):
            self.display_panel = DisplayPanel(self).build(gui)
        with tabs.add_tab("Metrics", icon=viser.Icon.CHART_LINE):
            self.metrics_panel = MetricsPanel(self).build(gui)
        with tabs.add_tab("Session", icon=viser.Icon.DEVICE_FLOPPY):
            self.session_panel = SessionPanel(self).build(gui)
        # FE modelling, acoustics and backend runs (workbench.app.panels)
        from workbench.app.panels import install_panels

        self.panels = install_panels(self, tabs)
        self.status = gui.add_markdown("No image loaded.")
        self._add_keys()

    def _add_keys(self) -> None:
        gui = self.server.gui
        seg = self.segment_panel

        def run(fn: Callable[[], object]) -> Callable[[viser.CommandEvent], None]:
            def cb(ev: viser.CommandEvent) -> None:
                self.guarded(fn, ev.client)

            return cb

        def tool(name: str) -> Callable[[viser.CommandEvent], None]:
            return run(lambda: seg.set_tool(name))

        keys: list[tuple[str, Any, Any, Callable[[viser.CommandEvent], None]]] = [
            ("Undo", "Z", "cmd/ctrl", run(self.state.undo)),
            ("Redo", "Y", "cmd/ctrl", run(self.state.redo)),
            ("Redo ", "Z", "cmd/ctrl+shift", run(self.state.redo)),
            ("Next slice", "pageup", None, run(lambda: self.step_slice(1))),
            ("Previous slice", "pagedown", None, run(lambda: self.step_slice(-1))),
            ("Next slice ", "arrowup", None, run(lambda: self.step_slice(1))),
            ("Previous slice ", "arrowdown", None, run(lambda: self.step_slice(-1))),
            ("Tool: boundary point", "B", None, tool("Boundary point")),
            ("Tool: cursor", "C", None, tool("Cursor")),
            ("Tool: move whole template", "T", None, tool("Move whole template")),
        ]
        keys.append(("Reset view", "R", None, lambda ev: self.camera.snap(ev.client)))
        self.commands: dict[str, viser.CommandHandle] = {}
        for label, key, mod, fn in keys:
            h = gui.add_command(label, hotkey=key, modifier=mod)
            h.on_trigger(fn)
            self.commands[label] = h

    @property
    def tool(self) -> str:
        """The editing tool: what a plain click on a 2D pane does."""
        return str(self.segment_panel.tool.value)

    def set_tool(self, tool: str) -> None:
        self.segment_panel.set_tool(tool)

    @property
    def clicks(self) -> list[ClickEvent]:
        """Every gesture the server received, in order."""
        return self.gestures.clicks

    @property
    def _mesh(self) -> viser.MeshHandle | None:
        v3 = self.panes.view3d
        return None if v3 is None else v3.mesh

    # --- error reporting ---------------------------------------------------------------------------
    def notify(self, client: viser.ClientHandle | None, title: str, body: str, error: bool = False) -> None:
        """Show a notification to one client (all clients if None)."""
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for c in targets:
            try:
                c.add_notification(title, body, auto_close_seconds=6.0, color="red" if error else "blue",
                                   with_close_button=True)
            except Exception:
                log.exception("notification failed")

    def guarded(self, fn: Callable[[], T], client: viser.ClientHandle | None = None) -> T | None:
        """Run an action that belongs to no panel (keys, the wheel); a workbench error becomes a notification
        and the state stays unchanged."""
        try:
            out = fn()
        except WorkbenchError as exc:
            self.notify(client, "Not done", str(exc), error=True)
            return None
        except Exception as exc:
            log.exception("GUI action failed")
            self.notify(client, "Error", f"{type(exc).__name__}: {exc}", error=True)
            return None
        if isinstance(out, Future):
            out.add_done_callback(lambda f: self.segment_panel._report(f, client))
        return out

    set_quiet = staticmethod(set_quiet)

    _set_quiet = set_quiet

    @staticmethod
    def set_if_changed(handle: Any, attr: str, value: Any) -> None:
        """Assign a GUI property only when it changes (every assignment is sent to the browser, which
        redraws the panel)."""
        if getattr(handle, attr) != value:
            setattr(handle, attr, value)

    # --- state events ------------------------------------------------------------------------------
    def _on_event(self, kind: str) -> None:
        if kind in ("command", "run") and self._hold_gui(kind):
            return
        if kind == "target":
            self.show_target()
        elif kind == "model":
            self._show_model()
        self._refresh_status()
        if kind in ("command", "model"):
            self._refresh_springs()
            f = self.state.frame
            if f is not None:
                self.segment_panel.show_mode(f.mode)

    def _hold_gui(self, kind: str) -> bool:
        """While a gesture's mark is on its way to the browser, keep a state event's panel refresh for
        when the hold ends (the browser would otherwise handle the panel's updates before drawing the
        mark). True if ``kind`` was kept."""
        with self._gui_lock:
            if self._gui_stopped:
                return True  # the server has stopped: no panel to refresh
            left = self._gui_hold_until - time.monotonic()
            if left <= 0:
                return False
            if kind not in self._gui_pending:
                self._gui_pending.append(kind)
            if self._gui_timer is None:
                self._gui_timer = threading.Timer(left, self._release_gui)
                self._gui_timer.daemon = True
                self._gui_timer.start()
            return True

    def _release_gui(self) -> None:
        """The hold ended: run the kept state events' refreshes (each kind once, in order)."""
        with self._gui_lock:
            kinds, self._gui_pending, self._gui_timer = self._gui_pending, [], None
        for kind in kinds:
            try:
                self._on_event(kind)
            except Exception:
                log.exception("panel refresh after %s failed", kind)

    def _refresh_status(self) -> None:
        st = self.state
        parts = []
        if st.target is not None:
            parts.append(f"**Target** {st.target_name or 'image'} {st.target.shape}")
        if st.source is not None:
            parts.append(f"**Source** {st.source_name or 'model'}")
        f = st.frame
        if st.model is not None and f is not None:
            mode = {"init": "initialisation", "deform": "deformation"}.get(f.mode, f.mode)
            parts.append(
                f"**Iteration** {f.iteration} · {mode} mode · "
                f"{'running' if st.running else 'paused'} · {len(f.gesture_ids)} gesture(s) · "
                f"tool: {self.tool}"
            )
        self.set_if_changed(self.status, "content", "  \n".join(parts) if parts else "No image loaded.")
        self.load_panel.refresh()

    # --- the board ---------------------------------------------------------------------------------
    def show_target(self) -> None:
        """Lay the board out for the loaded target (and draw the surface on it if there is one)."""
        vol = self.state.target
        if vol is None:
            return
        cine_run = getattr(getattr(self, "panels", None), "cine_run", None)
        if cine_run is not None:
            cine_run.release_board()  # the loaded image takes the board back from a shown pipeline run
        d = self.display_panel
        d.show_volume()
        self.panes.level, self.panes.width = float(d.level.value), float(d.width.value)
        with self.view_lock:
            self.panes.show_volume(vol, radiological=bool(d.radiological.value))
            if self._vertices is not None and self._faces is not None and self.state.model is not None:
                self.panes.set_surface(self._vertices, self._faces)
        self._cursor_moved()
        self.camera.set_initial()

    def _pane_image_created(self, pane: str, image: viser.ImageHandle) -> None:
        """A 2D pane's image node was (re)created: its drags are gestures, window/level or cursor moves."""
        image.on_drag("left")(lambda ev: self.gestures.on_pane_drag(pane, ev))
        image.on_drag("right")(lambda ev: self.display_panel.on_wl_drag(ev))

    def set_cursor(self, point: np.ndarray) -> FloatArray:
        """Move the linked cursor to ``point`` (3,) mm: every pane's slice goes through it."""
        if self.state.target is None:
            raise WorkbenchError("no image loaded: load a target first (Load tab)")
        with self.view_lock:
            p = self.panes.set_cursor(point)
        self._cursor_moved()
        return p

    def step_slice(self, steps: int, pane: str | None = None) -> FloatArray:
        """Scroll a 2D pane (the one clicked last by default) by ``steps`` slices; the cursor keeps its
        other two coordinates."""
        if self.state.target is None:
            raise WorkbenchError("no image loaded: load a target first (Load tab)")
        with self.view_lock:
            p = self.panes.step_slice(pane or self.active_pane, steps)
        self._cursor_moved()
        return p

    def _on_wheel(self, client: viser.ClientHandle, notches: int) -> None:
        """A wheel turn over the board (see :mod:`workbench.app.camera`): step the active pane."""
        if self.state.target is not None:
            self.guarded(lambda: self.step_slice(notches), client)

    def _cursor_moved(self) -> None:
        """After the cursor moved: sliders, status line, the marks on the new slices."""
        if self.state.target is None:
            return
        self.display_panel.cursor_moved(self.panes.cursor)
        with self.view_lock:
            self._update_spring_nodes()

    def set_window(self, level: float, width: float) -> None:
        """Re-window every slice (grey values)."""
        self.panes.level, self.panes.width = float(level), float(width)
        with self.view_lock:
            self.panes.restyle()

    def restyle(self) -> None:
        d = self.display_panel
        with self.view_lock:
            self.panes.set_style(bool(d.show_contours.value), float(d.mesh_opacity.value))

    # --- mesh --------------------------------------------------------------------------------------
    def _show_model(self) -> None:
        model = self.state.model
        frame = self.state.frame
        if model is None or frame is None:
            return
        self._faces = np.asarray(model.faces, dtype=np.int64)
        self._vertices = frame.vertices
        self.shown_frame = frame
        with self.view_lock, self.server.atomic():
            if self.panes.geometry is not None:
                self.panes.set_surface(self._vertices, self._faces)
            self._update_spring_nodes()
        self.segment_panel.build_params(self.state.params)
        self.metrics_panel.reset()
        self.segment_panel.show_mode(frame.mode)

    def _offer(self, frame: Frame) -> None:
        """Engine thread: hand the newest frame to the publishers (returns at once). While a previewed
        gesture waits for the engine, frames computed without it are not drawn over the preview (the
        gesture's end offers the state's frame again, :meth:`redraw_frame`)."""
        hz = SEGMENT_PUSH_HZ if self.segment_panel.segmenting else LIVE_PUSH_HZ
        if self._publisher.max_rate_hz != hz:
            self._publisher.max_rate_hz = hz
        if time.monotonic() >= self.gestures.hold_until:
            self._publisher.offer(frame)
        self._metrics_publisher.offer(frame.iteration)

    def redraw_frame(self) -> None:
        """Draw the state's newest frame again (after a gesture's preview)."""
        f = self.state.frame
        if f is not None:
            self._publisher.offer(f)

    def show_mark_now(self, mark: Mark, hold_s: float = 0.0) -> None:
        """Send a gesture's mark to the browser at once, alone (see :meth:`BoardPanes.preview_mark`), and
        send no surface update nor the panel's refresh after the gesture's command for ``hold_s`` seconds
        after it, so that the browser draws the mark first."""
        if hold_s > 0:
            until = time.monotonic() + hold_s
            self._publisher.hold_until(until)
            with self._gui_lock:
                self._gui_hold_until = until
        with self.view_lock:
            self.panes.preview_mark(mark)
        self.server.flush()

    def offer_preview(self, mark: Mark, vertices: FloatArray | None) -> None:
        """Hand a gesture's provisional surface (n, 3) mm to the publisher: drawn with the gesture's mark
        when the publisher's hold ends, unless the engine's frame replaced it before (None: nothing)."""
        if vertices is not None:
            self._publisher.offer(_Provisional(mark, np.asarray(vertices, dtype=np.float64)))

    def _push_mesh(self, frame: Frame | _Provisional) -> None:
        """Publisher thread: send vertices, contours and the marks to the browser (a frame of the
        engine's, or a gesture's provisional surface)."""
        if isinstance(frame, _Provisional):
            if time.monotonic() < self.gestures.hold_until:  # the gesture still waits for the engine
                with self.view_lock:
                    self.panes.preview(frame.mark, frame.vertices)
            return
        if time.monotonic() < self.gestures.hold_until:
            return  # a previewed gesture waits for the engine; redraw_frame follows
        with self.view_lock:
            if self._vertices is None or frame.vertices.shape != self._vertices.shape:
                return
            self._vertices = frame.vertices
            self.shown_frame = frame
            with self.server.atomic():
                self.panes.update_surface(self._vertices)
                self._update_spring_nodes()
        now = time.monotonic()
        self.push_log.append((now, frame.iteration))
        self.shown_gestures.append((now, frame.gesture_ids))

    def _push_metrics(self) -> None:
        if self.state.model is None:
            return
        self._refresh_status()
        self.metrics_panel.refresh()

    # --- gestures (boundary points, drags, side points) --------------------------------------------
    def _update_spring_nodes(self) -> None:
        """The marks on each pane's slice: boundary points, the template's drag spring, side marks."""
        frame = self.shown_frame
        if frame is None:
            self.panes.update_marks([])
            return
        sel = self._selected_spring
        marks: list[Mark] = []
        for s in frame.springs:
            marks.append((np.asarray(s.point, dtype=np.float64), SELECTED_COLOR if int(s.id) == sel else SPRING_COLOR))
        if frame.drag is not None:
            marks.append((np.asarray(frame.drag.point, dtype=np.float64), DRAG_COLOR))
        for d in frame.drags:
            marks.append((np.asarray(d.end, dtype=np.float64), SELECTED_COLOR if int(d.id) == sel else DRAG_COLOR))
        for sp in frame.sides:
            col = SELECTED_COLOR if int(sp.id) == sel else (OUTSIDE_COLOR if sp.side == "outside" else INSIDE_COLOR)
            marks.append((np.asarray(sp.point, dtype=np.float64), col))
        self.panes.update_marks(marks)

    @staticmethod
    def _spring_label(s: Any) -> str:
        if hasattr(s, "end"):
            kind, p = "drag to", np.asarray(s.end, dtype=np.float64)
        elif hasattr(s, "side"):
            kind, p = f"{s.side} at", np.asarray(s.point, dtype=np.float64)
        else:
            kind, p = "boundary point at", np.asarray(s.point, dtype=np.float64)
        return f"#{int(s.id)} {kind} ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm -> vertex {int(s.vertex)}"

    def _refresh_springs(self) -> None:
        frame = self.state.frame
        gestures = [*frame.springs, *frame.drags, *frame.sides] if frame is not None else []
        labels = tuple(self._spring_label(s) for s in gestures) or ("(none)",)
        lst = self.segment_panel.spring_list
        cur = lst.value
        self.set_if_changed(lst, "options", labels)
        new = cur if cur in labels else labels[-1]
        if lst.value != new:
            self.set_quiet(lst, new)
        self._select_spring()

    def _select_spring(self) -> None:
        label = self.segment_panel.spring_list.value
        self._selected_spring = int(label[1:].split()[0]) if label.startswith("#") else None
        with self.view_lock:
            self._update_spring_nodes()

    def remove_selected_spring(self) -> Future:
        if self._selected_spring is None:
            raise WorkbenchError("no gesture selected: pick one in the Gestures list first")
        command = "remove_gesture" if engine_has("remove_gesture") else "remove_spring"
        return self.state.submit(command, id=self._selected_spring)

    def _on_scene_click(self, event: viser.SceneClickEvent, modifier: str | None) -> None:
        self.gestures.handle_click(np.asarray(event.ray_origin), np.asarray(event.ray_direction), event.client,
                                   modifier)

    # shortcuts for scripts and tests: the gesture input's and the panels' actions
    def handle_click(self, ray_origin: np.ndarray, ray_direction: np.ndarray,
                     client: viser.ClientHandle | None = None, modifier: str | None = None) -> ClickEvent:
        return self.gestures.handle_click(ray_origin, ray_direction, client, modifier)

    def click_at(self, pane: str, point: np.ndarray, client: viser.ClientHandle | None = None,
                 modifier: str | None = None) -> ClickEvent:
        return self.gestures.click_at(pane, point, client, modifier)

    def drag_at(self, pane: str, start: np.ndarray, end: np.ndarray,
                client: viser.ClientHandle | None = None) -> ClickEvent:
        return self.gestures.drag_at(pane, start, end, client)

    def board_ray(self, pane: str, point: np.ndarray) -> tuple[FloatArray, FloatArray]:
        return self.gestures.board_ray(pane, point)

    def snap_camera(self, client: viser.ClientHandle | None) -> None:
        self.camera.snap(client)

    def load_example(self, target_id: str, source_id: str, build: bool = True, prior: bool = False) -> None:
        self.load_panel.load_example(target_id, source_id, build, prior)

    def load_target_path(self, path: str) -> None:
        self.load_panel.load_target_path(path)
