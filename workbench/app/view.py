"""The viser browser workbench: slices, live mesh and contours, springs, controls, metrics, sessions.

:class:`WorkbenchApp` is a view over :class:`~workbench.app.state.WorkbenchState`. GUI callbacks only
call the state's methods (which issue the engine's recorded commands); the engine's loop thread hands
vertex arrays to a :class:`~workbench.app.publisher.LatestPublisher` that pushes them to the browser at
most ~60 times a second. Coordinates in the scene are world RAS+ millimetres.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np
import viser

from workbench.app import geometry as geo
from workbench.app import loading, slicing
from workbench.app.publisher import LatestPublisher
from workbench.app.state import ClickResult, Frame, WorkbenchState
from workbench.errors import WorkbenchError
from workbench.types import FloatArray

log = logging.getLogger(__name__)

MESH_COLOR = (235, 120, 90)
CONTOUR_COLOR = (255, 230, 40)
SPRING_COLOR = (60, 220, 255)
SELECTED_COLOR = (255, 60, 200)
DRAG_COLOR = (120, 255, 120)
#: Parameters shown in the GUI, when the engine's EngineParams has them.
PARAM_FIELDS = ("clusters", "radius_mm", "search_range", "alpha_i", "alpha_e", "spring_stiffness", "spring_brush_mm",
                "spring_hysteresis_mm", "prior_blend", "prior_outlier_mm")
#: prior_blend set when a model is built with a cohort shape prior (see ``load_example``)
PRIOR_BLEND_DEFAULT = 0.5
LAYOUTS = ("3D", "axial", "coronal", "sagittal")


def cohort_prior_params() -> Any:
    """EngineParams of a model built with a cohort shape prior: the evaluation protocol's settings
    (``PROTOCOL_ENGINE``: the region measure, 150 clusters, L = 20, the appearance model, springs that move
    a 20 mm patch and keep their vertex within 1 mm), the ones the README's before/after-click figures
    were measured with."""
    from workbench.segmentation.protocol import protocol_params

    return protocol_params().updated(prior_blend=PRIOR_BLEND_DEFAULT, appearance="model")


@dataclasses.dataclass
class ClickEvent:
    """A click the server received (kept for tests and the benchmark)."""

    time: float
    axis: str
    hit: ClickResult | None
    error: str | None
    future: Future | None


@dataclasses.dataclass
class _SliceNodes:
    front: Any
    back: Any
    contour: Any
    plane: geo.SlicePlane
    image: FloatArray


class WorkbenchApp:
    """The browser workbench on one viser server.

    Parameters
    ----------
    state: the headless state to show (a new one if None).
    host, port: where to serve (127.0.0.1 by default; port 0 picks a free one).
    cohort_dir: folder of a generated cohort offered as examples (``cohort.json``), optional.
    work_dir: folder for saved sessions and exports (a temporary folder if None).
    api_client: a ``server.client.Client`` of the REST backend; long runs (acoustics) go through it.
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

        self._lock = threading.RLock()
        self._slices: dict[str, _SliceNodes] = {}
        self._mesh: Any = None
        self._faces: np.ndarray | None = None
        self._vertices: FloatArray | None = None
        self._frame: Frame | None = None
        self._springs_points: Any = None
        self._springs_lines: Any = None
        self._drag_marker: Any = None
        self._selected_spring: int | None = None
        self.clicks: list[ClickEvent] = []
        #: (monotonic time, iteration) of every mesh push to the browser (bounded).
        self.push_log: deque[tuple[float, int]] = deque(maxlen=10000)
        self._metric_log: list[tuple[int, float, float]] = []

        self._build_gui()
        self._publisher: LatestPublisher[Frame] = LatestPublisher(
            self._push_mesh, max_rate_hz=60.0, name="mesh-publisher"
        )
        self._metrics_publisher: LatestPublisher[int] = LatestPublisher(
            self._push_metrics, max_rate_hz=1.0, name="metrics-publisher"
        )
        self.state.on_update(self._offer)
        self.state.on_event(self._on_event)
        self.server.scene.on_click()(self._on_scene_click)
        if self.state.target is not None:
            self._show_target()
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
            f = self._frame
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
            self._build_load_tab()
        with tabs.add_tab("Segment", icon=viser.Icon.PLAYER_PLAY):
            self._build_segment_tab()
        with tabs.add_tab("View", icon=viser.Icon.EYE):
            self._build_view_tab()
        with tabs.add_tab("Metrics", icon=viser.Icon.CHART_LINE):
            self._build_metrics_tab()
        with tabs.add_tab("Session", icon=viser.Icon.DEVICE_FLOPPY):
            self._build_session_tab()
        # FE modelling, acoustics and backend runs (workbench.app.panels)
        from workbench.app.panels import install_panels

        self.panels = install_panels(self, tabs)
        self.status = gui.add_markdown("No image loaded.")
        undo_cmd = gui.add_command("Undo", hotkey="Z", modifier="cmd/ctrl")
        redo_cmd = gui.add_command("Redo", hotkey="Y", modifier="cmd/ctrl")
        redo_cmd2 = gui.add_command("Redo ", hotkey="Z", modifier="cmd/ctrl+shift")
        undo_cmd.on_trigger(lambda ev: self._guarded(self.state.undo, ev.client))
        redo_cmd.on_trigger(lambda ev: self._guarded(self.state.redo, ev.client))
        redo_cmd2.on_trigger(lambda ev: self._guarded(self.state.redo, ev.client))

    def _build_load_tab(self) -> None:
        gui = self.server.gui
        ids = [e.id for e in self.examples] or ["(no cohort)"]
        gui.add_markdown("**Example from the cohort**")
        self.example_target = gui.add_dropdown("Target subject", ids, initial_value=ids[-1])
        self.example_source = gui.add_dropdown("Source model", ids, initial_value=ids[0])
        self.example_prior = gui.add_checkbox(
            "Shape prior from the other subjects", initial_value=bool(self.examples),
            hint="statistics of the other cohort subjects' expert surfaces (never the target's) fill in where "
                 "the image shows no boundary; built once per source (about 2 s per subject), then cached",
        )
        self.load_example_button = gui.add_button("Load example", disabled=not self.examples)
        self.load_example_button.on_click(
            lambda ev: self._guarded(
                lambda: self.load_example(self.example_target.value, self.example_source.value,
                                          prior=bool(self.example_prior.value)),
                ev.client,
                busy="loading the example and building the model",
            )
        )
        gui.add_markdown("**Target image**")
        self.target_path = gui.add_text("Path", initial_value="")
        self.load_path_button = gui.add_button("Load target from path")
        self.load_path_button.on_click(
            lambda ev: self._guarded(
                lambda: self.load_target_path(self.target_path.value), ev.client, busy="reading the image"
            )
        )
        self.upload_target = gui.add_upload_button("Upload target (NIfTI, NRRD, DICOM zip)")
        self.upload_target.on_upload(
            lambda ev: self._guarded(
                lambda: self.load_target_upload(
                    self.upload_target.value.name, self.upload_target.value.content
                ),
                ev.client,
            )
        )
        gui.add_markdown("**Source model** (image + surface)")
        self.source_image_path = gui.add_text("Source image", initial_value="")
        self.source_surface_path = gui.add_text("Source surface", initial_value="")
        self.load_source_button = gui.add_button("Load source from paths")
        self.load_source_button.on_click(
            lambda ev: self._guarded(
                lambda: self.load_source_paths(self.source_image_path.value, self.source_surface_path.value),
                ev.client,
                busy="reading and remeshing the source model",
            )
        )
        self.upload_source_image = gui.add_upload_button("Upload source image")
        self.upload_source_surface = gui.add_upload_button("Upload source surface (STL, PLY, OBJ)")
        self._pending_source_image: Any = None
        self.upload_source_image.on_upload(
            lambda ev: self._guarded(
                lambda: self._source_image_uploaded(
                    self.upload_source_image.value.name, self.upload_source_image.value.content
                ),
                ev.client,
            )
        )
        self.upload_source_surface.on_upload(
            lambda ev: self._guarded(
                lambda: self._source_surface_uploaded(
                    self.upload_source_surface.value.name, self.upload_source_surface.value.content
                ),
                ev.client,
            )
        )

    def _build_segment_tab(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Run"):
            self.start_button = gui.add_button("Start", icon=viser.Icon.PLAYER_PLAY)
            self.pause_button = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.step_button = gui.add_button("Step", icon=viser.Icon.PLAYER_TRACK_NEXT)
            self.start_button.on_click(lambda ev: self._guarded(self.state.start, ev.client))
            self.pause_button.on_click(lambda ev: self._guarded(self.state.pause, ev.client))
            self.step_button.on_click(lambda ev: self._guarded(self.state.step_once, ev.client))
        with gui.add_folder("Mode"):
            self.mode = gui.add_dropdown("Mode", ("init", "deform"), initial_value="init")
            self.mode_clusters = gui.add_number("Clusters", 300, min=1, max=5000, step=1)
            self.mode_button = gui.add_button("Switch mode")
            self.mode_button.on_click(
                lambda ev: self._guarded(
                    lambda: self.state.submit(
                        "set_mode", mode=self.mode.value, clusters=int(self.mode_clusters.value)
                    ),
                    ev.client,
                )
            )
            self.align_button = gui.add_button(
                "Auto-align (mutual information)",
                hint="rigid + uniform scale registration of the source image onto the target around the tongue",
            )
            self.align_button.on_click(
                lambda ev: self._guarded(
                    lambda: self.state.submit("prealign", method="similarity"), ev.client, busy="Aligning the source"
                )
            )
            self.drag = gui.add_checkbox("Clicks move the drag spring", False, hint="initialisation mode")
            self.release_drag = gui.add_button("Release drag spring")
            self.release_drag.on_click(
                lambda ev: self._guarded(lambda: self.state.submit("set_drag", point=None), ev.client)
            )
        self.params_folder = gui.add_folder("Parameters")
        with self.params_folder:
            self.param_inputs: dict[str, Any] = {}
            self.param_folder_hint = gui.add_markdown("Parameters appear when a model is built.")
            self.params_button = gui.add_button("Apply parameters")
            self.params_button.on_click(lambda ev: self._guarded(self.apply_params, ev.client))
        with gui.add_folder("Springs"):
            self.undo_button = gui.add_button("Undo", icon=viser.Icon.ARROW_BACK_UP)
            self.redo_button = gui.add_button("Redo", icon=viser.Icon.ARROW_FORWARD_UP)
            self.undo_button.on_click(lambda ev: self._guarded(self.state.undo, ev.client))
            self.redo_button.on_click(lambda ev: self._guarded(self.state.redo, ev.client))
            self.spring_list = gui.add_dropdown("Springs", ("(none)",), initial_value="(none)")
            self.spring_list.on_update(lambda ev: self._select_spring())
            self.remove_spring_button = gui.add_button("Remove selected spring", icon=viser.Icon.TRASH)
            self.remove_spring_button.on_click(
                lambda ev: self._guarded(self.remove_selected_spring, ev.client)
            )

    def _build_view_tab(self) -> None:
        gui = self.server.gui
        self.layout = gui.add_dropdown("Layout", LAYOUTS, initial_value="3D")
        self.layout.on_update(lambda ev: self._apply_layout(ev.client))
        self.slice_sliders: dict[str, Any] = {}
        for axis in geo.AXES:
            s = gui.add_slider(f"{axis.capitalize()} (mm)", 0.0, 1.0, 0.01, 0.5, disabled=True)
            s.on_update(self._slice_callback(axis))
            self.slice_sliders[axis] = s
        self.level = gui.add_slider("Level", 0.0, 1.0, 0.001, 0.5, disabled=True)
        self.width = gui.add_slider("Window", 0.001, 1.0, 0.001, 1.0, disabled=True)
        self.level.on_update(lambda ev: self._render_all_slices())
        self.width.on_update(lambda ev: self._render_all_slices())
        self.show_mesh = gui.add_checkbox("Show mesh", True)
        self.mesh_opacity = gui.add_slider("Mesh opacity", 0.1, 1.0, 0.05, 0.6)
        self.show_contours = gui.add_checkbox("Show contours", True)
        self.show_mesh.on_update(lambda ev: self._mesh_style())
        self.mesh_opacity.on_update(lambda ev: self._mesh_style())
        self.show_contours.on_update(lambda ev: self._contour_style())

    def _slice_callback(self, axis: str) -> Any:
        def cb(_: Any) -> None:
            self._render_slice(axis)

        return cb

    def _build_metrics_tab(self) -> None:
        gui = self.server.gui
        self.metrics_text = gui.add_markdown("No model yet.")
        x = np.array([0.0, 1.0])
        self.convergence_plot = gui.add_uplot(
            (x, np.array([np.nan, np.nan])),
            ({"label": "iteration"}, {"label": "mean displacement (mm)", "stroke": "#1c7ed6", "width": 2}),
            title="Convergence",
            aspect=1.6,
            scales={"x": {"time": False}},
        )
        self.accuracy_plot = gui.add_uplot(
            (x, np.array([np.nan, np.nan]), np.array([np.nan, np.nan])),
            (
                {"label": "iteration"},
                {"label": "Dice", "stroke": "#2f9e44", "width": 2, "scale": "dice"},
                {"label": "MHD (mm)", "stroke": "#e8590c", "width": 2, "scale": "mm"},
            ),
            title="Against ground truth",
            aspect=1.6,
            scales={"x": {"time": False}, "dice": {"auto": False, "range": (0.0, 1.0)}, "mm": {"auto": True}},
            axes=({}, {"scale": "dice"}, {"scale": "mm", "side": 1}),
        )

    def _build_session_tab(self) -> None:
        gui = self.server.gui
        self.session_path = gui.add_text("Session file", initial_value=str(self.work_dir / "session.json"))
        self.save_button = gui.add_button("Save session", icon=viser.Icon.DEVICE_FLOPPY)
        self.load_session_button = gui.add_button("Load session (replay)")
        self.save_button.on_click(lambda ev: self._guarded(self.save_session, ev.client))
        self.load_session_button.on_click(lambda ev: self._guarded(self.load_session, ev.client))
        self.surface_path = gui.add_text("Surface file", initial_value=str(self.work_dir / "tongue.stl"))
        self.labels_path = gui.add_text("Label map file", initial_value=str(self.work_dir / "labels.nii.gz"))
        self.export_surface_button = gui.add_button("Export surface")
        self.export_labels_button = gui.add_button("Export label map")
        self.export_surface_button.on_click(lambda ev: self._guarded(self.export_surface, ev.client))
        self.export_labels_button.on_click(lambda ev: self._guarded(self.export_labels, ev.client))

    # --- error reporting ---------------------------------------------------------------------------
    def notify(self, client: Any, title: str, body: str, error: bool = False) -> None:
        """Show a notification to one client (all clients if None)."""
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for c in targets:
            try:
                c.add_notification(
                    title,
                    body,
                    auto_close_seconds=6.0,
                    color="red" if error else "blue",
                    with_close_button=True,
                )
            except Exception:
                log.exception("notification failed")

    def _guarded(self, fn: Any, client: Any = None, busy: str | None = None) -> Any:
        """Run a GUI action; workbench errors become a notification (state unchanged), not a crash.

        ``busy``: text of a "working" notification shown to the client while the action runs.
        """
        note = None
        if busy is not None and client is not None:
            try:
                note = client.add_notification("Working", busy, loading=True, with_close_button=False)
            except Exception:
                note = None
        try:
            out = fn()
        except WorkbenchError as exc:
            self.notify(client, "Not done", str(exc), error=True)
            return None
        except Exception as exc:
            log.exception("GUI action failed")
            self.notify(client, "Error", f"{type(exc).__name__}: {exc}", error=True)
            return None
        finally:
            if note is not None:
                note.remove()
        if isinstance(out, Future):
            out.add_done_callback(lambda f: self._report_future(f, client))
        return out

    def _report_future(self, fut: Future, client: Any) -> None:
        exc = fut.exception()
        if exc is not None:
            self.notify(client, "Command rejected", str(exc), error=True)

    # --- loading -----------------------------------------------------------------------------------
    def _example(self, ident: str) -> loading.Example:
        for e in self.examples:
            if e.id == ident:
                return e
        raise WorkbenchError(f"no cohort subject {ident!r}")

    def load_example(self, target_id: str, source_id: str, build: bool = True, prior: bool = False) -> None:
        """Load a cohort subject as the target (with its ground truth) and another as the source.

        prior: give the source a statistical shape prior and an appearance model from the cohort's other
        subjects (never the target), the template sized by the source's group, as the evaluation protocol
        does, and build the model with :func:`cohort_prior_params` (the protocol's settings,
        ``prior_blend`` = PRIOR_BLEND_DEFAULT, ``appearance="model"``).
        """
        if target_id == source_id:
            raise WorkbenchError("choose a source model from another subject than the target")
        t, s = self._example(target_id), self._example(source_id)
        volume, truth = loading.load_example_target(t)
        source = loading.source_from_example(s)
        shapes = 0
        if prior:
            from workbench.segmentation.appearance import profile_settings

            settings = profile_settings(cohort_prior_params(), float(np.min(volume.spacing)))
            shapes = loading.attach_cohort_prior(source, self.examples, {t.id, s.id}, self.work_dir / "priors",
                                                 settings, size_group=s.group)
        self.state.set_target(volume, name=t.id, truth=truth, origin={"path": str(t.image)})
        self.state.set_source(source, name=s.id)
        if build:
            self.state.build_model(cohort_prior_params() if shapes else None)
        if prior:
            self.notify(None, "Shape prior", f"{shapes} shapes of the cohort (target left out), sized as the "
                        f"{s.group} group" if shapes else "no other subjects in the cohort: no prior")

    def load_target_path(self, path: str) -> None:
        """Load the target image from a file or DICOM folder (sessions refer to that path)."""
        p = Path(path).expanduser()
        volume = loading.read_volume_path(p)
        self.state.set_target(volume, name=p.name, origin={"path": str(p.resolve())})
        self._maybe_build()

    def load_target_upload(self, name: str, content: bytes) -> None:
        """Load an uploaded target; a NIfTI copy is kept in the work folder for sessions."""
        volume = loading.volume_from_upload(name, content)
        kept = loading.keep_volume(volume, self.work_dir / "uploads", "target-" + name)
        self.state.set_target(volume, name=name, origin={"path": str(kept)})
        self._maybe_build()

    def load_source_paths(self, image: str, surface: str) -> None:
        """Load the source model from an image path and a surface path."""
        self.state.set_source(loading.source_from_paths(image, surface), name=Path(image).name)
        self._maybe_build()

    def _source_image_uploaded(self, name: str, content: bytes) -> None:
        volume = loading.volume_from_upload(name, content)
        self._pending_source_image = loading.keep_volume(volume, self.work_dir / "uploads", "source-" + name)
        self.notify(None, "Source image loaded", f"{name}: now upload the source surface.")

    def _source_surface_uploaded(self, name: str, content: bytes) -> None:
        if self._pending_source_image is None:
            raise WorkbenchError("upload the source image before its surface")
        v, f = loading.surface_from_upload(name, content)
        kept = loading.keep_surface(v, f, self.work_dir / "uploads", "source-" + name)
        self.state.set_source(loading.source_from_paths(self._pending_source_image, kept), name=name)
        self._maybe_build()

    def _maybe_build(self) -> None:
        if self.state.target is not None and self.state.source is not None:
            self.state.build_model()

    # --- state events ------------------------------------------------------------------------------
    def _on_event(self, kind: str) -> None:
        if kind == "target":
            self._show_target()
        elif kind == "model":
            self._show_model()
        self._refresh_status()
        if kind in ("command", "model"):
            self._refresh_springs()

    def _refresh_status(self) -> None:
        st = self.state
        parts = []
        if st.target is not None:
            parts.append(f"**Target** {st.target_name or 'image'} {st.target.shape}")
        if st.source is not None:
            parts.append(f"**Source** {st.source_name or 'model'}")
        f = st.frame
        if st.model is not None and f is not None:
            parts.append(
                f"**Iteration** {f.iteration} · mode {f.mode} · "
                f"{'running' if st.running else 'paused'} · {len(f.springs)} spring(s)"
            )
        self.status.content = "  \n".join(parts) if parts else "No image loaded."

    # --- slices ------------------------------------------------------------------------------------
    def _show_target(self) -> None:
        vol = self.state.target
        if vol is None:
            return
        lo, hi = slicing.intensity_range(vol)
        level, width = slicing.default_window(vol)
        with self.server.atomic():
            step = (hi - lo) / 1000.0
            self.level.min, self.level.max, self.level.step = lo, hi, step
            self.width.min, self.width.max, self.width.step = step, hi - lo, step
            self.level.disabled = self.width.disabled = False
        self._set_quiet(self.level, float(np.clip(level, lo, hi)))
        self._set_quiet(self.width, float(np.clip(width, step, hi - lo)))
        centre = slicing.center_point(vol)
        for axis in geo.AXES:
            a, b, st = slicing.slider_range(vol, axis)
            s = self.slice_sliders[axis]
            s.min, s.max, s.step = a, b, st
            s.disabled = False
            k = geo.AXIS_INDEX[axis]
            n = int(round((centre[k] - a) / st))
            self._set_quiet(s, a + n * st)
        for node in self._slices.values():
            for h in (node.front, node.back, node.contour):
                h.remove()
        self._slices.clear()
        self._render_all_slices()
        self._set_initial_camera()

    def _set_quiet(self, handle: Any, value: Any) -> None:
        """Set a GUI value without running its callbacks (they run once afterwards, on purpose)."""
        cbs = handle._impl.update_cb
        handle._impl.update_cb = []
        try:
            handle.value = value
        finally:
            handle._impl.update_cb = cbs

    def _slice_point(self) -> FloatArray:
        p = np.zeros(3)
        for axis in geo.AXES:
            p[geo.AXIS_INDEX[axis]] = float(self.slice_sliders[axis].value)
        return p

    def _render_all_slices(self) -> None:
        for axis in geo.AXES:
            self._render_slice(axis)

    def _render_slice(self, axis: str) -> None:
        vol = self.state.target
        if vol is None:
            return
        view = slicing.extract(vol, axis, self._slice_point())
        rgb = geo.window_to_rgb(view.image, float(self.level.value), float(self.width.value))
        plane = view.plane
        w, h = plane.size
        with self._lock, self.server.atomic():
            node = self._slices.get(axis)
            if node is None or node.plane.shape != plane.shape:
                if node is not None:
                    for hd in (node.front, node.back, node.contour):
                        hd.remove()
                front = self.server.scene.add_image(
                    f"/slices/{axis}/front",
                    rgb,
                    w,
                    h,
                    format="jpeg",
                    jpeg_quality=90,
                    cast_shadow=False,
                    receive_shadow=False,
                )
                back = self.server.scene.add_image(
                    f"/slices/{axis}/back",
                    geo.mirror_for_back(rgb),
                    w,
                    h,
                    format="jpeg",
                    jpeg_quality=90,
                    cast_shadow=False,
                    receive_shadow=False,
                )
                contour = self.server.scene.add_line_segments(
                    f"/contours/{axis}",
                    np.zeros((1, 2, 3), np.float32),
                    CONTOUR_COLOR,
                    thickness=4.0,
                    thickness_units="screen",
                    visible=False,
                )
                node = _SliceNodes(front, back, contour, plane, view.image)
                self._slices[axis] = node
            else:
                node.front.image = rgb
                node.back.image = geo.mirror_for_back(rgb)
            node.plane = plane
            node.image = view.image
            c = plane.center
            node.front.wxyz = geo.rotation_to_wxyz(plane.rotation())
            node.back.wxyz = geo.rotation_to_wxyz(plane.rotation(back=True))
            node.front.position = c
            node.back.position = c
            self._update_contour(axis)
        self._apply_layout_visibility()

    def _set_initial_camera(self) -> None:
        vol = self.state.target
        if vol is None:
            return
        lo, hi = vol.bounds()
        c = 0.5 * (lo + hi)
        ext = float(np.linalg.norm(hi - lo))
        direction = np.array([0.55, 1.0, 0.6])
        direction /= np.linalg.norm(direction)
        pos = c + 0.75 * ext * direction
        cam = self.server.initial_camera
        cam.position = tuple(pos)
        cam.look_at = tuple(c)
        cam.up = (0.0, 0.0, 1.0)
        for client in self.server.get_clients().values():
            self._camera_3d(client)

    def _camera_3d(self, client: Any) -> None:
        cam = self.server.initial_camera
        with client.atomic():
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = cam.position
            client.camera.look_at = cam.look_at

    # --- layout ------------------------------------------------------------------------------------
    def _apply_layout(self, client: Any = None) -> None:
        self._apply_layout_visibility()
        self._mesh_style()
        clients = list(self.server.get_clients().values())
        for c in clients:
            self.snap_camera(c, self.layout.value)

    def snap_camera(self, client: Any, layout: str) -> None:
        """Point one client's camera straight at a slice ("axial", ...) or back to the 3D view."""
        if self.state.target is None:
            return
        if layout == "3D" or layout not in self._slices:
            self._camera_3d(client)
            return
        plane = self._slices[layout].plane
        w, h = plane.size
        fov = float(client.camera.fov) if client.camera is not None else np.pi / 6
        aspect = float(client.camera.aspect) if client.camera is not None else 1.0
        extent = max(h, w / max(aspect, 1e-3))
        pose = geo.snapped_camera(layout, plane.center, extent, fov=fov)
        with client.atomic():
            client.camera.up_direction = tuple(pose["up"])
            client.camera.position = tuple(pose["position"])
            client.camera.look_at = tuple(pose["look_at"])

    def _apply_layout_visibility(self) -> None:
        layout = self.layout.value
        for axis, node in self._slices.items():
            vis = layout == "3D" or layout == axis
            node.front.visible = vis
            node.back.visible = vis
            node.contour.visible = vis and self.show_contours.value and node.contour.points.shape[0] > 1

    # --- mesh --------------------------------------------------------------------------------------
    def _show_model(self) -> None:
        model = self.state.model
        if model is None:
            return
        frame = self.state.frame
        if frame is None:
            return
        self._faces = np.asarray(model.faces, dtype=np.int64)
        self._vertices = frame.vertices
        self._frame = frame
        with self._lock, self.server.atomic():
            if self._mesh is not None:
                self._mesh.remove()
            self._mesh = self.server.scene.add_mesh_simple(
                "/mesh",
                self._vertices.astype(np.float32),
                self._faces,
                color=MESH_COLOR,
                opacity=float(self.mesh_opacity.value),
                side="double",
                cast_shadow=False,
                receive_shadow=False,
                visible=bool(self.show_mesh.value) and self.layout.value == "3D",
            )
            for axis in self._slices:
                self._update_contour(axis)
            self._update_spring_nodes()
        self._build_param_inputs()
        self._metric_log.clear()
        self._set_quiet(self.mode, frame.mode if frame.mode in ("init", "deform") else "init")

    def _mesh_style(self) -> None:
        """The 3D mesh shows in the 3D layout only; the 2D layouts show its contour on the slice."""
        if self._mesh is not None:
            self._mesh.visible = bool(self.show_mesh.value) and self.layout.value == "3D"
            self._mesh.opacity = float(self.mesh_opacity.value)

    def _contour_style(self) -> None:
        self._apply_layout_visibility()

    def _offer(self, frame: Frame) -> None:
        """Engine thread: hand the newest frame to the publishers (returns at once)."""
        self._publisher.offer(frame)
        self._metrics_publisher.offer(frame.iteration)

    def _push_mesh(self, frame: Frame) -> None:
        """Publisher thread: send vertices, contours and spring lines to the browser."""
        with self._lock:
            if self._mesh is None or frame.vertices.shape[0] != self._mesh.vertices.shape[0]:
                return
            self._vertices = frame.vertices
            self._frame = frame
            with self.server.atomic():
                self._mesh.vertices = self._vertices.astype(np.float32)
                for axis in self._slices:
                    self._update_contour(axis)
                self._update_spring_nodes()
        self.push_log.append((time.monotonic(), frame.iteration))

    def _update_contour(self, axis: str) -> None:
        node = self._slices.get(axis)
        if node is None or self._vertices is None or self._faces is None:
            return
        seg = geo.plane_section(self._vertices, self._faces, node.plane.origin, node.plane.normal)
        if seg.shape[0] == 0:
            node.contour.visible = False
            return
        eps = 0.05 * float(np.linalg.norm(node.plane.col_step))
        off = eps * node.plane.normal
        pts = np.concatenate([seg + off, seg - off]).astype(np.float32)
        node.contour.points = pts
        node.contour.colors = np.array(CONTOUR_COLOR, np.uint8)  # uniform: per-vertex colours render paler
        layout = self.layout.value
        node.contour.visible = bool(self.show_contours.value) and (layout == "3D" or layout == axis)

    # --- springs -----------------------------------------------------------------------------------
    def _springs(self) -> list[Any]:
        frame = self.state.frame
        return list(frame.springs) if frame is not None else []

    def _update_spring_nodes(self) -> None:
        """Spring markers and lines to their vertices (and the drag spring) from the shown frame."""
        frame = self._frame
        v = self._vertices
        if frame is None or v is None:
            return
        pts_l, ends_l, cols_l, mark_l, mcol_l = [], [], [], [], []
        items = [(s.point, s.vertex, int(s.id)) for s in frame.springs]
        if frame.drag is not None:
            items.append((frame.drag.point, frame.drag.vertex, -1))
        for point, vertex, sid in items:
            p = np.asarray(point, dtype=np.float64)
            col = DRAG_COLOR if sid < 0 else SELECTED_COLOR if sid == self._selected_spring else SPRING_COLOR
            pts_l.append(p)
            ends_l.append(v[int(vertex)])
            cols_l.append(col)
            marks = self._marker_points(p, sid if sid >= 0 else None)
            mark_l += marks
            mcol_l += [col] * len(marks)
        if not pts_l:
            for h in (self._springs_points, self._springs_lines):
                if h is not None:
                    h.visible = False
            return
        lines = np.stack([np.asarray(pts_l, np.float32), np.asarray(ends_l, dtype=np.float32)], axis=1)
        line_colors = np.repeat(np.asarray(cols_l, dtype=np.uint8)[:, None, :], 2, axis=1)
        pts = np.asarray(mark_l, dtype=np.float32)
        colors = np.asarray(mcol_l, dtype=np.uint8)
        scene = self.server.scene
        size = 2.0 * float(self.state.target.spacing.min()) if self.state.target is not None else 2.0
        if self._springs_points is None:
            self._springs_points = scene.add_point_cloud(
                "/springs/points", pts, colors, point_size=size, point_shape="circle", precision="float32"
            )
            self._springs_lines = scene.add_line_segments(
                "/springs/lines", lines, line_colors, thickness=2.0, thickness_units="screen"
            )
        else:
            self._springs_points.points = pts
            self._springs_points.colors = colors
            self._springs_lines.points = lines
            self._springs_lines.colors = line_colors
        self._springs_points.visible = True
        self._springs_lines.visible = True

    def _marker_points(self, point: np.ndarray, sid: int | None) -> list[np.ndarray]:
        """Copies of a marker just off both sides of its slice plane (all three planes if unknown), so
        the slice image does not hide it from either side."""
        eps = 0.6 * float(self.state.target.spacing.min()) if self.state.target is not None else 0.5
        known = self.state.spring_axes
        axes = [known[sid]] if sid is not None and sid in known else list(geo.AXES)
        out = []
        for a in axes:
            n = np.zeros(3)
            n[geo.AXIS_INDEX[a]] = eps
            out += [point + n, point - n]
        return out

    def _spring_label(self, s: Any) -> str:
        p = np.asarray(s.point, dtype=np.float64)
        return f"#{int(s.id)} at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm -> vertex {int(s.vertex)}"

    def _refresh_springs(self) -> None:
        springs = self._springs()
        labels = tuple(self._spring_label(s) for s in springs) or ("(none)",)
        cur = self.spring_list.value
        self.spring_list.options = labels
        if cur in labels:
            self._set_quiet(self.spring_list, cur)  # type: ignore[arg-type]
        else:
            self._set_quiet(self.spring_list, labels[-1])  # type: ignore[arg-type]
        self._select_spring()

    def _select_spring(self) -> None:
        label = self.spring_list.value
        self._selected_spring = int(label[1:].split()[0]) if label.startswith("#") else None
        with self._lock:
            self._update_spring_nodes()

    def remove_selected_spring(self) -> Future | None:
        if self._selected_spring is None:
            raise WorkbenchError("no spring selected")
        return self.state.submit("remove_spring", id=self._selected_spring)

    # --- clicks ------------------------------------------------------------------------------------
    def pick(self, ray_origin: np.ndarray, ray_direction: np.ndarray) -> tuple[str, FloatArray] | None:
        """The nearest visible slice a ray hits: (axis, world point (3,) mm), or None."""
        best: tuple[float, str, FloatArray] | None = None
        for axis, node in self._slices.items():
            if not node.front.visible:
                continue
            hit = node.plane.intersect_ray(ray_origin, ray_direction)
            if hit is not None and (best is None or hit[0] < best[0]):
                best = (hit[0], axis, hit[1])
        return None if best is None else (best[1], best[2])

    def handle_click(
        self, ray_origin: np.ndarray, ray_direction: np.ndarray, client: Any = None
    ) -> ClickEvent:
        """A click ray from the browser: spring (or drag target) at the voxel it hits on a slice."""
        t = time.monotonic()
        hit = self.pick(ray_origin, ray_direction)
        if hit is None:
            ev = ClickEvent(t, "", None, "the click is not on a slice of the image volume", None)
            self.notify(client, "Click outside the volume", "Click on one of the slices to add a spring.")
        else:
            axis, point = hit
            try:
                f = self.state.frame
                drag = bool(self.drag.value) and f is not None and f.mode == "init"
                res, fut = self.state.click(point, axis, drag=drag)
                fut.add_done_callback(lambda f: self._report_future(f, client))
                ev = ClickEvent(t, axis, res, None, fut)
            except WorkbenchError as exc:
                ev = ClickEvent(t, axis, None, str(exc), None)
                self.notify(client, "Click not used", str(exc), error=True)
        self.clicks.append(ev)
        return ev

    def _on_scene_click(self, event: Any) -> None:
        self.handle_click(np.asarray(event.ray_origin), np.asarray(event.ray_direction), event.client)

    # --- parameters --------------------------------------------------------------------------------
    def _build_param_inputs(self) -> None:
        params = self.state.params
        if params is None or self.param_inputs:
            if params is not None:
                for name, h in self.param_inputs.items():
                    h.value = getattr(params, name)
            return
        names = [f.name for f in dataclasses.fields(params)] if dataclasses.is_dataclass(params) else []
        gui = self.server.gui
        base = float(self.param_folder_hint.order)
        with self.params_folder:
            for name in PARAM_FIELDS:
                value = getattr(params, name, None) if name in names else None
                if value is None or isinstance(value, bool):
                    continue
                order = base + 0.001 * (len(self.param_inputs) + 1)
                if isinstance(value, int):
                    h = gui.add_number(name, int(value), step=1, order=order)
                else:
                    h = gui.add_number(name, float(value), step=0.01, order=order)
                self.param_inputs[name] = h
        self.param_folder_hint.visible = False

    def apply_params(self) -> Future | None:
        """Send the parameter inputs as one ``set_params`` command."""
        if not self.param_inputs:
            raise WorkbenchError("no model yet")
        fields = {}
        for name, h in self.param_inputs.items():
            old = getattr(self.state.params, name)
            new = type(old)(h.value)
            if new != old:
                fields[name] = new
        if not fields:
            return None
        return self.state.submit("set_params", **fields)

    # --- metrics -----------------------------------------------------------------------------------
    def _push_metrics(self, iteration: int) -> None:
        if self.state.model is None:
            return
        try:
            m = self.state.metrics()
        except Exception:
            log.exception("metrics failed")
            return
        self._refresh_status()
        lines = [f"**Iteration** {m.iteration}"]
        if m.dice is not None:
            lines.append(f"**Dice** {m.dice:.3f}")
        if m.mhd is not None:
            lines.append(f"**MHD** {m.mhd:.2f} mm (between vertex sets)")
        if m.dice is None and m.mhd is None:
            lines.append("No ground truth for this image.")
        self.metrics_text.content = "  \n".join(lines)
        disp = m.history.get("mean_displacement", [])
        if len(disp) >= 2:
            y = np.asarray(disp, dtype=np.float64)
            self.convergence_plot.data = (np.arange(1, y.size + 1, dtype=np.float64), y)
        if m.dice is not None or m.mhd is not None:
            self._metric_log.append(
                (m.iteration, np.nan if m.dice is None else m.dice, np.nan if m.mhd is None else m.mhd)
            )
            if len(self._metric_log) >= 2:
                a = np.asarray(self._metric_log, dtype=np.float64)
                self.accuracy_plot.data = (a[:, 0], a[:, 1], a[:, 2])

    # --- sessions and exports ----------------------------------------------------------------------
    def save_session(self) -> Path:
        p = self.state.save_session(self.session_path.value)
        self.notify(None, "Session saved", str(p))
        return p

    def load_session(self) -> None:
        self.state.load_session(self.session_path.value)
        self.notify(None, "Session replayed", self.session_path.value)

    def export_surface(self) -> Path:
        p = self.state.export_surface(self.surface_path.value)
        self.notify(None, "Surface exported", str(p))
        return p

    def export_labels(self) -> Path:
        p = self.state.export_labels(self.labels_path.value)
        self.notify(None, "Label map exported", str(p))
        return p
