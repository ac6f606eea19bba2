"""Modelling tab: the browser view of :mod:`workbench.modelling` (build, see, edit and compare fibres).

The headless work (building the editable model, fibre edits as recorded commands, picking distances,
fibre-set files, comparisons) lives in :mod:`workbench.modelling`; this module only draws it and turns
GUI events into its calls. Long work (meshing, edits, static solves) runs in the panel's worker thread;
GUI callbacks only submit and return.

What the tab shows: the mesh (surface, wireframe or hidden), every bundle's fibres in its group's colour
(one palette, with a legend), each bundle visible or not (isolate, show all), the selected fibre dark
and thick with its control points, its bundle, length and element count. The slices of the image board
are hidden while a model is shown (a choice of the View fold). Shift+click near a fibre picks it (plain
clicks stay with the segmentation view); the transform gizmo drags the selected control point or the
whole fibre, and membership follows during the drag (a preview); releasing the gizmo records one
command. *Mirror to the other side* copies the selected ``_L`` fibre onto its ``_R`` partner (or back)
about the mid-sagittal plane. *Compare* runs the activation with the unedited and the edited fibres and
shows the unedited equilibrium as a wireframe over the edited one, its surface coloured by the per-node
difference.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from workbench.app.panels.base import PanelActions, set_quiet
from workbench.errors import InputError, WorkbenchError
from workbench.fem.mesh import Mesh
from workbench.meshing.quality import QualityRow
from workbench.modelling import EditableModel, build_model, from_tongue_model, group_of, ray_fibre_distances
from workbench.modelling.compare import Comparison
from workbench.types import FloatArray, IntArray

log = logging.getLogger(__name__)

#: RGB colour of each muscle group (both sides share it): the one palette of fibres, members and legend.
GROUP_COLORS: dict[str, tuple[int, int, int]] = {
    "GGP": (230, 25, 75),
    "GGM": (245, 130, 48),
    "GGA": (255, 225, 25),
    "STY": (60, 180, 75),
    "GH": (70, 240, 240),
    "MH": (0, 130, 200),
    "HG": (145, 30, 180),
    "VERT": (240, 50, 230),
    "TRANS": (210, 245, 60),
    "IL": (0, 128, 128),
    "SL": (170, 110, 40),
}
OTHER_COLOR = (200, 200, 200)
SELECTED_COLOR = (20, 20, 20)
POINT_COLOR = (255, 255, 255)
MESH_COLOR = (235, 170, 150)
BEFORE_COLOR = (40, 40, 160)
QUALITY_NAMES = {"tet4": "tetrahedra", "pyr5": "pyramids", "wedge6": "wedges", "hex8": "hexahedra"}
SOURCES = ("current segmentation", "surface file", "built-in generic model")
MESH_STYLES = ("surface", "wireframe", "hidden")
SLICE_CHOICES = ("hidden while modelling", "shown")
DRAG_MODES = ("control point", "whole fibre")


def bundle_color(bundle: str) -> tuple[int, int, int]:
    """The palette colour of a bundle's group."""
    return GROUP_COLORS.get(group_of(bundle), OTHER_COLOR)


def legend_html(names: list[str], hidden: set[str]) -> str:
    """A legend of the bundle groups present: a colour swatch, the group and its sides (hidden ones struck)."""
    groups: dict[str, list[str]] = {}
    for n in names:
        groups.setdefault(group_of(n), []).append(n)
    rows = []
    for g, members in groups.items():
        r, gr, b = bundle_color(g)
        sides = " ".join(f"<s>{m}</s>" if m in hidden else m for m in members)
        rows.append(
            f'<div style="display:flex;align-items:center;gap:6px;font-size:0.8em">'
            f'<span style="display:inline-block;width:14px;height:10px;background:rgb({r},{gr},{b})"></span>'
            f"<b>{g}</b>&nbsp;{sides}</div>"
        )
    return "".join(rows) or "<i>no bundles</i>"


def quality_markdown(rows: list[QualityRow]) -> str:
    """The quality table (thesis Table 3.1 layout) as markdown: JR for hex/wedge/pyramid, AR for tets."""
    lines = ["| element | count | mean | worst | measure | inverted |", "|---|---:|---:|---:|---|---:|"]
    for r in rows:
        meas = "AR" if r.cell_type == "tet4" else "JR"
        mean = "-" if r.count == 0 else f"{r.mean:.3f}"
        worst = "-" if r.count == 0 else f"{r.minimum:.3f}"
        lines.append(
            f"| {QUALITY_NAMES.get(r.cell_type, r.cell_type)} | {r.count} | {mean} | {worst} | {meas} "
            f"| {r.inverted} |"
        )
    lines.append(f"| **total** | **{sum(r.count for r in rows)}** | | | | |")
    return "\n".join(lines)


def difference_colors(values: np.ndarray, top: float | None = None) -> np.ndarray:
    """(k, 3) uint8 colours of values (k,) mm: white at 0 to red at ``top`` (default the maximum)."""
    v = np.asarray(values, dtype=np.float64)
    t = float(top if top is not None else (v.max() if len(v) else 0.0))
    s = np.clip(v / t, 0.0, 1.0) if t > 0 else np.zeros_like(v)
    out = np.empty((len(v), 3))
    out[:, 0] = 255.0
    out[:, 1] = 255.0 * (1.0 - s)
    out[:, 2] = 255.0 * (1.0 - s)
    return out.astype(np.uint8)


class ModellingPanel(PanelActions):
    """The "Model" tab of the browser workbench (see the module docstring).

    After :meth:`install`, ``model`` holds the :class:`~workbench.modelling.EditableModel` (None before a
    build), ``selected`` the picked fibre ``(bundle, index)`` and ``point`` its selected control point.
    Methods returning a Future run in the worker thread.
    """

    ACTION = "modelling action"

    TAB = "Model"

    def __init__(self) -> None:
        self.app: Any = None
        self.model: EditableModel | None = None
        self.selected: tuple[str, int] | None = None
        self.point = 0
        self.hidden: set[str] = set()
        self.nodes_mm: FloatArray | None = None  #: currently shown node positions (deformed or rest), mm
        self.comparison: Comparison | None = None
        self._surface: tuple[FloatArray, IntArray, str] | None = None
        #: extra ``SubjectOptions`` fields for the subject pipeline (e.g. fewer lattice levels)
        self.subject_options: dict[str, Any] = {}
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="modelling")
        self._lock = threading.RLock()
        self._solve_gen = 0
        self._nodes: dict[str, Any] = {}
        self.gizmo: Any = None
        self._drag: dict[str, Any] = {}
        self.drags: list[tuple[str, str, int, int, FloatArray]] = []  #: recorded drags (kind, bundle, i, point, pos)
        self.last_error: str | None = None
        #: Shift+clicks received: (ray origin (3,), ray direction (3,), picked fibre or None).
        self.clicks: list[tuple[FloatArray, FloatArray, tuple[str, int] | None]] = []

    # --- GUI ---------------------------------------------------------------------------------------
    def install(self, app: Any, tabs: Any) -> ModellingPanel:
        """Add the Model tab to ``tabs`` (a viser tab group) of ``app`` (a WorkbenchApp)."""
        import viser

        self.app = app
        gui = app.server.gui
        with tabs.add_tab(self.TAB, icon=viser.Icon.CUBE):
            with gui.add_folder("Build"):
                self.source = gui.add_dropdown("Surface", SOURCES, initial_value=SOURCES[0],
                                               hint="what to build the FE model of")
                self.surface_path = gui.add_text("Surface file", initial_value="", hint="STL, PLY or OBJ, mm")
                self.element_size = gui.add_number("Element size (mm)", 5.0, min=0.5, max=50.0, step=0.5,
                                                   hint="edge of the hexahedral grid")
                self.build_button = gui.add_button("Build FE model")
                self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
                self.status = gui.add_markdown("No FE model yet.")
                self.build_button.on_click(lambda ev: self._guard(self.build_from_gui, ev.client))
            with gui.add_folder("Mesh quality", expand_by_default=False):
                self.quality = gui.add_markdown("-")
            with gui.add_folder("View"):
                self.mesh_style = gui.add_dropdown("Mesh", MESH_STYLES, initial_value=MESH_STYLES[0])
                self.mesh_style.on_update(lambda ev: self._style())
                self.slices = gui.add_dropdown("Image slices", SLICE_CHOICES, initial_value=SLICE_CHOICES[0])
                self.slices.on_update(lambda ev: self._style())
                self.legend = gui.add_html(legend_html([], set()))
                self.visibility_bundle = gui.add_dropdown("Bundle", ("(none)",), initial_value="(none)")
                self.bundle_visible = gui.add_checkbox("Visible", True)
                self.visibility_bundle.on_update(lambda ev: self._sync_visibility_box())
                self.bundle_visible.on_update(lambda ev: self._guard(self._visibility_from_gui, ev.client))
                self.isolate_button = gui.add_button("Isolate bundle")
                self.show_all_button = gui.add_button("Show all bundles")
                self.isolate_button.on_click(
                    lambda ev: self._guard(lambda: self.isolate(self.visibility_bundle.value), ev.client))
                self.show_all_button.on_click(lambda ev: self._guard(self.show_all, ev.client))
            with gui.add_folder("Fibres"):
                self.fibre_bundle = gui.add_dropdown("Bundle ", ("(none)",), initial_value="(none)")
                self.fibre_index = gui.add_number("Fibre", 0, min=0, step=1)
                self.point_index = gui.add_number("Control point", 0, min=0, step=1)
                self.fibre_bundle.on_update(lambda ev: self._select_from_gui())
                self.fibre_index.on_update(lambda ev: self._select_from_gui())
                self.point_index.on_update(lambda ev: self._point_from_gui())
                self.drag_mode = gui.add_dropdown("Drag", DRAG_MODES, initial_value=DRAG_MODES[0],
                                                  hint="what the gizmo moves")
                self.drag_mode.on_update(lambda ev: self._place_gizmo())
                self.selection = gui.add_markdown("Shift+click near a fibre to pick it.")
                self.mirror_button = gui.add_button("Mirror to the other side")
                self.undo_button = gui.add_button("Undo edit")
                self.redo_button = gui.add_button("Redo edit")
                self.mirror_button.on_click(lambda ev: self._guard(self.mirror_selected, ev.client))
                self.undo_button.on_click(lambda ev: self._guard(self.undo, ev.client))
                self.redo_button.on_click(lambda ev: self._guard(self.redo, ev.client))
                self.message = gui.add_markdown("")
                with gui.add_folder("Edit by numbers", expand_by_default=False):
                    self.offset = gui.add_vector3("Offset (mm)", (0.0, 0.0, 2.0), step=0.5)
                    self.move_button = gui.add_button("Move fibre by offset")
                    self.bundle_button = gui.add_button("Move bundle by offset")
                    self.add_button = gui.add_button("Add copy at offset")
                    self.delete_button = gui.add_button("Delete fibre")
                    self.insert_point_button = gui.add_button("Insert point after")
                    self.delete_point_button = gui.add_button("Delete point")
                    self.move_button.on_click(lambda ev: self._guard(self.move_selected, ev.client))
                    self.bundle_button.on_click(lambda ev: self._guard(self.move_selected_bundle, ev.client))
                    self.add_button.on_click(lambda ev: self._guard(self.add_copy_of_selected, ev.client))
                    self.delete_button.on_click(lambda ev: self._guard(self.delete_selected, ev.client))
                    self.insert_point_button.on_click(lambda ev: self._guard(self.insert_point, ev.client))
                    self.delete_point_button.on_click(lambda ev: self._guard(self.delete_point, ev.client))
                self.membership_text = gui.add_markdown("")
                self.fibre_file = gui.add_text("Fibre-set file", initial_value="",
                                               hint=".json (workbench) or ArtiSynth Fibers.mac")
                self.load_button = gui.add_button("Load fibre set")
                self.save_button = gui.add_button("Save fibres and session")
                self.load_button.on_click(
                    lambda ev: self._guard(lambda: self.load_fibres(self.fibre_file.value), ev.client))
                self.save_button.on_click(lambda ev: self._guard(self.save, ev.client))
            with gui.add_folder("Activation"):
                self.muscle = gui.add_dropdown("Muscle", ("(none)",), initial_value="(none)")
                self.activation = gui.add_slider("Activation", 0.0, 1.0, 0.05, 0.0)
                self.compare_box = gui.add_checkbox("Compare with unedited fibres", False,
                                                    hint="solve twice: before and after the edits")
                self.activation.on_update(lambda ev: self._guard(self.solve_from_gui, ev.client))
                self.muscle.on_update(lambda ev: self._guard(self.solve_from_gui, ev.client))
                self.compare_box.on_update(lambda ev: self._guard(self.solve_from_gui, ev.client))
                self.deform_text = gui.add_markdown("")
        app.server.scene.on_click(modifier="shift")(self._on_shift_click)
        return self

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    def _report(self, fut: Future, client: Any) -> None:
        if fut.cancelled():
            return
        exc = fut.exception()
        if exc is not None:
            if not isinstance(exc, WorkbenchError):
                log.error("modelling task failed", exc_info=exc)
            self._notify(client, "Not done", str(exc), error=True)

    def _run(self, fn: Callable[[], Any]) -> Future:
        return self._pool.submit(fn)

    def model_dir(self) -> Path:
        """Folder of the saved mesh, muscle set and fibre session (in the app's work folder)."""
        d = Path(getattr(self.app, "work_dir", None) or ".") / "model"
        d.mkdir(parents=True, exist_ok=True)
        return d

    def _need_model(self, what: str = "fibre") -> EditableModel:
        if self.model is None:
            raise InputError("build the FE model first", what)
        return self.model

    # --- building ------------------------------------------------------------------------------------
    def set_surface(self, vertices: np.ndarray, faces: np.ndarray, name: str = "surface") -> None:
        """Use this surface (mm) for the next build instead of the segmentation's."""
        self._surface = (np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), name)

    def current_surface(self) -> tuple[FloatArray, IntArray, str]:
        """The surface to mesh: one given by :meth:`set_surface`, the surface file, or the segmentation's."""
        if self._surface is not None and self.source.value == "current segmentation":
            return self._surface
        if self.source.value == "surface file":
            from workbench.imaging.io import read_surface

            path = Path(self.surface_path.value).expanduser()
            if not path.is_file():
                raise InputError("no such surface file", str(path))
            v, f = read_surface(path)
            return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64), path.name
        state = getattr(self.app, "state", None)
        frame = getattr(state, "frame", None)
        seg = getattr(state, "model", None)
        if frame is None or seg is None:
            raise InputError(
                "no segmentation surface yet: segment an image or choose a surface file", "surface"
            )
        return (
            np.asarray(frame.vertices, dtype=np.float64),
            np.asarray(seg.faces, dtype=np.int64),
            "segmentation",
        )

    def build_from_gui(self) -> Future:
        if self.source.value == "built-in generic model":
            return self.build_generic()
        v, f, name = self.current_surface()
        return self.build(v, f, float(self.element_size.value), name)

    def build_generic(self) -> Future:
        """Show the built-in generic tongue itself as the editable model (no meshing)."""

        def make(progress: Callable[[float, str], None], mesh_path: str) -> EditableModel:
            from workbench.meshing.subject import load_generic

            progress(0.3, "generic model")
            return from_tongue_model(load_generic("builtin"), mesh_path=mesh_path)

        return self._build_with(make, "the generic model", None)

    def build(self, vertices: np.ndarray, faces: np.ndarray, element_size: float, name: str = "surface") -> Future:
        """Mesh the surface in the worker thread (progress bar), then show the model; Future -> EditableModel."""
        v = np.asarray(vertices, dtype=np.float64).copy()
        f = np.asarray(faces, dtype=np.int64).copy()

        def make(progress: Callable[[float, str], None], mesh_path: str) -> EditableModel:
            return build_model(v, f, element_size, subject_options=self.subject_options, mesh_path=mesh_path,
                               progress=progress)

        return self._build_with(make, name, element_size)

    def _build_with(self, make: Callable[[Callable[[float, str], None], str], EditableModel], name: str,
                    element_size: float | None) -> Future:
        self.progress.value = 0.0
        self.progress.visible = True
        self.build_button.disabled = True
        self.status.content = f"Building {name} ..."

        def progress(frac: float, msg: str) -> None:
            self.progress.value = float(np.clip(100.0 * frac, 0.0, 100.0))
            self.status.content = f"{name}: {msg}"

        def work() -> EditableModel:
            try:
                from workbench.meshing.export import save_mesh_npz

                mesh_path = self.model_dir() / "mesh.npz"
                model = make(progress, str(mesh_path))
                save_mesh_npz(model.mesh, mesh_path)
                self._install_model(model)
                n = model.mesh
                reg = model.stats.get("registration_surface_distance_mean")
                extra = "" if reg is None else f"; registered generic surface {reg:.2f} mm mean from the target"
                size = "" if element_size is None else f" at {element_size:g} mm"
                self.status.content = (
                    f"**{name}**: {n.n_elements} elements, {n.n_nodes} nodes{size}; "
                    f"{len(model.fixed_nodes)} attached nodes{extra}"
                )
                return model
            except Exception:
                self.status.content = "Build failed."
                raise
            finally:
                self.progress.visible = False
                self.build_button.disabled = False

        return self._run(work)

    def _install_model(self, model: EditableModel) -> None:
        with self._lock:
            self.model = model
            self.selected = None
            self.point = 0
            self.hidden = set()
            self.comparison = None
            self.nodes_mm = model.mesh.nodes.copy()
            self._solve_gen += 1
        self._show_model()

    # --- display -----------------------------------------------------------------------------------
    def _show_model(self) -> None:
        model = self.model
        if model is None:
            return
        scene = self.app.server.scene
        self.quality.content = quality_markdown(model.quality)
        names = tuple(model.bundle_names)
        self.fibre_bundle.options = names
        self.visibility_bundle.options = names
        self.muscle.options = ("(none)",) + tuple(model.controls())
        self._quiet(self.muscle, "(none)")
        self._quiet(self.activation, 0.0)
        with self.app.server.atomic():
            for key in list(self._nodes):
                self._nodes.pop(key).remove()
            self._remove_gizmo()
            self._nodes["mesh"] = scene.add_mesh_simple(
                "/model/mesh",
                model.mesh.nodes.astype(np.float32),
                model.boundary,
                color=MESH_COLOR,
                opacity=0.35,
                side="double",
                flat_shading=True,
                cast_shadow=False,
                receive_shadow=False,
            )
        self._quiet(self.fibre_bundle, names[0])
        self._quiet(self.visibility_bundle, names[0])
        self._quiet(self.fibre_index, 0)
        self._style()
        self._refresh_fibres()
        self.deform_text.content = "At rest."

    def _quiet(self, handle: Any, value: Any) -> None:
        """Set a GUI value without running its callbacks."""
        set_quiet(handle, value)

    def _style(self) -> None:
        """Mesh as surface / wireframe / hidden; the image board hidden while a model is shown (if chosen)."""
        mesh = self._nodes.get("mesh")
        if mesh is not None:
            style = self.mesh_style.value
            mesh.visible = style != "hidden"
            mesh.wireframe = style == "wireframe"
            mesh.opacity = 0.6 if style == "wireframe" else 0.35
        self.set_board_visible(self.model is None or self.slices.value == "shown")

    def _board_handles(self) -> list[Any]:
        """The scene nodes of the image board (its 2D panes and the 3D pane), where the app has them."""
        panes = getattr(self.app, "panes", None)
        out: list[Any] = []
        for node in (getattr(panes, "panes", None) or {}).values():
            out.extend(h for h in (getattr(node, k, None) for k in ("image", "contour", "marks")) if h is not None)
        view3d = getattr(panes, "view3d", None)
        frame = getattr(view3d, "frame", None)
        if frame is not None:
            out.append(frame)
        cursor = getattr(panes, "cursor_lines", None)
        if cursor is not None:
            out.append(cursor)
        return out

    def set_board_visible(self, visible: bool) -> None:
        """Show or hide the image board's slices (a view setting; nothing of the segmentation changes)."""
        for h in self._board_handles():
            try:
                h.visible = bool(visible)
            except Exception:  # a node the board replaced meanwhile
                log.debug("board node gone", exc_info=True)

    def _displacement_at(self, points: np.ndarray) -> np.ndarray | None:
        """Displacement (k, 3) mm of the nearest node of each point, None at rest."""
        model = self.model
        if model is None or self.nodes_mm is None:
            return None
        disp = self.nodes_mm - model.mesh.nodes
        if not np.any(disp):
            return None
        from scipy.spatial import cKDTree

        return np.asarray(disp[cKDTree(model.mesh.nodes).query(points)[1]])

    def visible_bundles(self) -> list[str]:
        model = self.model
        return [] if model is None else [n for n in model.bundle_names if n not in self.hidden]

    def _refresh_fibres(self, preview: dict[str, Any] | None = None) -> None:
        """Fibre lines of the visible bundles (palette), the selected fibre and its points, member centroids.

        preview: ``{"fibre": (m, 3) points, "elements": {bundle: elements}}`` drawn instead of the
        editor's state while a gizmo drag is under way.
        """
        model = self.model
        if model is None:
            return
        muscles = model.editor.muscles
        elements = dict(model.editor.membership.elements)
        if preview is not None:
            elements.update(preview.get("elements", {}))
        shown = set(self.visible_bundles())
        segs, cols = [], []
        sel_pts: np.ndarray | None = None
        for b in muscles.bundles:
            for i, f in enumerate(b.fibres):
                if self.selected == (b.name, i):
                    sel_pts = preview["fibre"] if preview is not None and "fibre" in preview else f
                    continue
                if b.name not in shown:
                    continue
                segs.append(np.stack([f[:-1], f[1:]], axis=1))
                cols.append(np.tile(np.asarray(bundle_color(b.name), np.uint8), (len(f) - 1, 2, 1)))
        if segs:
            allp = np.concatenate(segs)
            disp = self._displacement_at(allp.reshape(-1, 3))
            if disp is not None:
                allp = allp + disp.reshape(allp.shape)
        nodes = self.nodes_mm if self.nodes_mm is not None else model.mesh.nodes
        cent = _centroids(nodes, model.mesh)
        pts, pcols = [], []
        for name, el in elements.items():
            if len(el) and name in shown:
                pts.append(cent[el])
                pcols.append(np.tile(np.asarray(bundle_color(name), np.uint8), (len(el), 1)))
        scene = self.app.server.scene
        with self.app.server.atomic():
            for key in ("fibres", "members", "selected", "points"):
                if key in self._nodes:
                    self._nodes.pop(key).remove()
            if segs:
                self._nodes["fibres"] = scene.add_line_segments(
                    "/model/fibres", allp.astype(np.float32), np.concatenate(cols), thickness=3.0,
                    thickness_units="screen")
            if pts:
                self._nodes["members"] = scene.add_point_cloud(
                    "/model/members", np.concatenate(pts).astype(np.float32), np.concatenate(pcols),
                    point_size=0.15 * model.element_size, point_shape="circle", precision="float32")
            if sel_pts is not None:
                seg = np.stack([sel_pts[:-1], sel_pts[1:]], axis=1).astype(np.float32)
                self._nodes["selected"] = scene.add_line_segments(
                    "/model/selected", seg, np.tile(np.asarray(SELECTED_COLOR, np.uint8), (len(seg), 2, 1)),
                    thickness=7.0, thickness_units="screen")
                pc = np.tile(np.asarray(POINT_COLOR, np.uint8), (len(sel_pts), 1))
                pc[min(self.point, len(sel_pts) - 1)] = SELECTED_COLOR
                self._nodes["points"] = scene.add_point_cloud(
                    "/model/points", np.asarray(sel_pts, np.float32), pc, point_size=0.12 * model.element_size,
                    point_shape="circle", precision="float32")
        self.legend.content = legend_html(list(model.bundle_names), self.hidden)
        self._refresh_selection_text(preview)
        self._show_crossings(shown, preview)

    def _show_crossings(self, shown: set[str], preview: dict[str, Any] | None = None) -> None:
        """The visible bundles' fibres (the dragged one as previewed) crossing the 2D panes' slices."""
        panes = getattr(self.app, "panes", None)
        if panes is None or not hasattr(panes, "set_fibres") or self.model is None:
            return
        segs, cols = [], []
        for b in self.model.editor.muscles.bundles:
            if b.name not in shown:
                continue
            for i, f in enumerate(b.fibres):
                if preview is not None and "fibre" in preview and self.selected == (b.name, i):
                    f = preview["fibre"]
                if len(f) < 2:
                    continue
                segs.append(np.stack([f[:-1], f[1:]], axis=1))
                cols.append(np.tile(np.asarray(bundle_color(b.name), np.uint8), (len(f) - 1, 1)))
        panes.set_fibres(np.concatenate(segs) if segs else None, np.concatenate(cols) if cols else None)

    def _refresh_selection_text(self, preview: dict[str, Any] | None = None) -> None:
        model = self.model
        if model is None:
            return
        counts = model.membership_counts()
        if preview is not None:
            counts.update({k: int(len(v)) for k, v in preview.get("elements", {}).items()})
        if self.selected is None:
            self.selection.content = "Shift+click near a fibre to pick it."
        else:
            b, i = self.selected
            n = len(model.editor.muscles.bundle(b).fibres)
            self.selection.content = (
                f"**{b}** fibre {i} of {n} · length {model.fibre_length(b, i):.1f} mm · "
                f"{len(model.fibre_elements(b, i))} of the bundle's {counts[b]} elements nearest it · "
                f"point {self.point}"
            )
        rows = ["| bundle | fibres | elements |", "|---|---:|---:|"]
        for bun in model.editor.muscles.bundles:
            rows.append(f"| {bun.name} | {len(bun.fibres)} | {counts[bun.name]} |")
        undo = "undo available" if model.editor.can_undo else "nothing to undo"
        self.membership_text.content = f"{undo}\n\n" + "\n".join(rows)

    # --- bundle visibility -------------------------------------------------------------------------
    def _check_bundle(self, bundle: str) -> None:
        model = self._need_model("bundle")
        if bundle not in model.bundle_names:
            raise InputError(f"no bundle {bundle!r}", "bundle")

    def set_visible(self, bundle: str, visible: bool) -> None:
        """Show or hide one bundle's fibres and member elements."""
        self._check_bundle(bundle)
        if visible:
            self.hidden.discard(bundle)
        else:
            self.hidden.add(bundle)
        self._sync_visibility_box()
        self._refresh_fibres()

    def isolate(self, bundle: str) -> None:
        """Show only ``bundle``."""
        self._check_bundle(bundle)
        assert self.model is not None
        self.hidden = set(self.model.bundle_names) - {bundle}
        self._sync_visibility_box()
        self._refresh_fibres()

    def show_all(self) -> None:
        self._need_model("bundle")
        self.hidden = set()
        self._sync_visibility_box()
        self._refresh_fibres()

    def _visibility_from_gui(self) -> None:
        if self.model is not None and self.visibility_bundle.value in self.model.bundle_names:
            self.set_visible(self.visibility_bundle.value, bool(self.bundle_visible.value))

    def _sync_visibility_box(self) -> None:
        self._quiet(self.bundle_visible, self.visibility_bundle.value not in self.hidden)

    # --- picking -----------------------------------------------------------------------------------
    def pick(self, ray_origin: np.ndarray, ray_direction: np.ndarray) -> tuple[str, int] | None:
        """Select the visible fibre nearest to a ray if within max(3 mm, element size); returns it or None."""
        model = self._need_model("pick")
        shown = set(self.visible_bundles())
        cands = [c for c in ray_fibre_distances(ray_origin, ray_direction, model.editor.muscles) if c[1] in shown]
        if not cands or cands[0][0] > max(3.0, model.element_size):
            return None
        _, b, i = cands[0]
        from workbench.modelling.picking import ray_point_distances

        f = model.editor.muscles.bundle(b).fibres[i]
        self.point = int(np.argmin(ray_point_distances(ray_origin, ray_direction, f)))
        self.select(b, i, self.point)
        return b, i

    def select(self, bundle: str, index: int, point: int = 0) -> None:
        """Make fibre ``index`` of ``bundle`` (and its control point ``point``) the selected one."""
        model = self._need_model()
        n = len(model.editor.muscles.bundle(bundle).fibres)
        if not 0 <= int(index) < n:
            raise InputError(f"bundle {bundle} has {n} fibres; no fibre {index}", "fibre")
        m = len(model.editor.muscles.bundle(bundle).fibres[int(index)])
        if not 0 <= int(point) < m:
            raise InputError(f"fibre {index} of {bundle} has {m} control points; no point {point}", "point")
        self.selected = (bundle, int(index))
        self.point = int(point)
        self._quiet(self.fibre_bundle, bundle)
        self._quiet(self.fibre_index, int(index))
        self._quiet(self.point_index, int(point))
        self._refresh_fibres()
        self._place_gizmo()

    def _select_from_gui(self) -> None:
        if self.model is None or self.fibre_bundle.value not in self.model.bundle_names:
            return
        try:
            self.select(self.fibre_bundle.value, int(self.fibre_index.value), 0)
        except WorkbenchError as exc:
            self._notify(None, "No such fibre", str(exc), error=True)

    def _point_from_gui(self) -> None:
        if self.selected is None:
            return
        try:
            self.select(*self.selected, int(self.point_index.value))
        except WorkbenchError as exc:
            self._notify(None, "No such point", str(exc), error=True)

    def _on_shift_click(self, event: Any) -> None:
        if self.model is None:
            return
        o = np.asarray(event.ray_origin, dtype=np.float64)
        d = np.asarray(event.ray_direction, dtype=np.float64)
        try:
            hit = self.pick(o, d)
        except WorkbenchError as exc:
            self._notify(event.client, "Not picked", str(exc), error=True)
            return
        finally:
            self.clicks.append((o, d, self.selected))
        if hit is None:
            self._notify(event.client, "No fibre there", "Shift+click closer to a fibre.")

    # --- the gizmo ---------------------------------------------------------------------------------
    def gizmo_anchor(self) -> FloatArray | None:
        """Where the gizmo sits: the selected control point, or the selected fibre's centre (mm)."""
        if self.model is None or self.selected is None:
            return None
        f = self.model.editor.muscles.bundle(self.selected[0]).fibres[self.selected[1]]
        if self.drag_mode.value == "whole fibre":
            return np.asarray(f.mean(axis=0))
        return np.asarray(f[min(self.point, len(f) - 1)])

    def _remove_gizmo(self) -> None:
        if self.gizmo is not None:
            self.gizmo.remove()
            self.gizmo = None
        self._drag = {}

    def _place_gizmo(self) -> None:
        """Transform controls at the anchor of the selection (translation only)."""
        anchor = self.gizmo_anchor()
        if anchor is None or self.model is None:
            self._remove_gizmo()
            return
        if self.gizmo is None:
            self.gizmo = self.app.server.scene.add_transform_controls(
                "/model/gizmo", scale=max(8.0, 2.5 * self.model.element_size), disable_rotations=True,
                depth_test=False, position=tuple(float(x) for x in anchor))
            self.gizmo.on_update(self._on_gizmo)
        else:
            self.gizmo.position = tuple(float(x) for x in anchor)
        self._drag = {}

    def _on_gizmo(self, event: Any) -> None:
        """viser's transform-controls event: phase ``start``, ``update`` (while dragging) or ``end``."""
        phase = getattr(event, "phase", "update")
        if phase == "start":
            self._drag_start()
        elif phase == "end":
            self._guard(self._drag_end, getattr(event, "client", None))
        else:
            self._drag_move()

    def _drag_start(self) -> None:
        anchor = self.gizmo_anchor()
        if anchor is not None and self.selected is not None:
            self._drag = {"anchor": anchor, "selected": self.selected, "point": self.point,
                          "mode": self.drag_mode.value, "busy": False, "pending": None}

    def _dragged_fibre(self, position: np.ndarray) -> FloatArray | None:
        model, d = self.model, self._drag
        if model is None or not d:
            return None
        b, i = d["selected"]
        f = model.editor.muscles.bundle(b).fibres[i].copy()
        if d["mode"] == "whole fibre":
            return np.asarray(f + (position - d["anchor"]))
        f[d["point"]] = position
        return np.asarray(f)

    def _drag_move(self) -> None:
        """While dragging: the fibre follows the gizmo and membership is previewed (newest position wins)."""
        if self.gizmo is None:
            return
        if not self._drag:
            self._drag_start()
        if not self._drag:
            return
        self._drag["pending"] = np.asarray(self.gizmo.position, dtype=np.float64)
        if not self._drag["busy"]:
            self._drag["busy"] = True
            self._run(self._preview_latest)

    def _preview_latest(self) -> None:
        d = self._drag
        model = self.model
        try:
            while d and d.get("pending") is not None and model is not None:
                pos = d["pending"]
                d["pending"] = None
                fibre = self._dragged_fibre(pos)
                if fibre is None:
                    return
                self._refresh_fibres({"fibre": fibre, "elements": self.preview_membership(fibre)})
        except WorkbenchError:
            log.debug("drag preview refused", exc_info=True)
        finally:
            if d:
                d["busy"] = False

    def preview_membership(self, fibre: np.ndarray) -> dict[str, IntArray]:
        """Membership of every bundle if the selected fibre had the points ``fibre`` (m, 3) (not recorded)."""
        from workbench.muscles.fibres import with_fibres

        model = self._need_model()
        assert self.selected is not None
        b, i = self.selected
        bundle = model.editor.muscles.bundle(b)
        fibres = list(bundle.fibres)
        fibres[i] = np.asarray(fibre, dtype=np.float64)
        muscles = model.editor.muscles.with_bundle(with_fibres(bundle, fibres))
        field = model.editor.membership.field
        if field is None:
            from workbench.muscles.fibres import membership

            return membership(model.mesh, muscles).elements
        return field.updated(muscles, [b]).result().elements

    def _drag_end(self) -> Future | None:
        """The gizmo was released: record one command for the whole drag."""
        d, gizmo = self._drag, self.gizmo
        self._drag = {}
        if not d or gizmo is None:
            return None
        pos = np.asarray(gizmo.position, dtype=np.float64)
        if np.allclose(pos, d["anchor"]):
            return None
        b, i = d["selected"]
        if d["mode"] == "whole fibre":
            fut = self.edit("move_fibre", bundle=b, index=i, offset=(pos - d["anchor"]).tolist())
        else:
            fut = self.edit("move_point", bundle=b, index=i, point=int(d["point"]), position=pos.tolist())
        self.drags.append((d["mode"], b, i, int(d["point"]), pos))
        return fut

    def drag_to(self, position: np.ndarray) -> Future | None:
        """What a gizmo drag to ``position`` (3,) mm does (the same command), for scripts."""
        if self.gizmo is None:
            raise InputError("pick a fibre first (Shift+click near it)", "fibre")
        self._drag_start()
        self.gizmo.position = tuple(float(x) for x in position)
        return self._drag_end()

    # --- edits -------------------------------------------------------------------------------------
    def _need_selection(self) -> tuple[str, int]:
        self._need_model()
        if self.selected is None:
            raise InputError("pick a fibre first (Shift+click near it)", "fibre")
        return self.selected

    def edit(self, name: str, **args: Any) -> Future:
        """Apply a FibreEditor command in the worker thread; the view follows. Future -> its result."""
        model = self._need_model()

        def work() -> Any:
            try:
                out = model.editor.apply(name, **args)
            except WorkbenchError as exc:
                self.say(str(exc), error=True)
                self._after_edit(model)
                raise
            self.say(f"{name.replace('_', ' ')} done")
            self._after_edit(model)
            return out

        return self._run(work)

    def _after_edit(self, model: EditableModel) -> None:
        if model is not self.model:
            return
        if self.selected is not None:
            b, i = self.selected
            fibres = model.editor.muscles.bundle(b).fibres
            if i >= len(fibres):
                self.selected = None
            else:
                self.point = min(self.point, len(fibres[i]) - 1)
        with self._lock:
            self.nodes_mm = model.mesh.nodes.copy()
            self.comparison = None
            self._solve_gen += 1
        if "mesh" in self._nodes:
            self._nodes["mesh"].vertices = model.mesh.nodes.astype(np.float32)
        self._clear_compare()
        self._quiet(self.activation, 0.0)
        self.deform_text.content = "At rest (fibres changed)."
        self._refresh_fibres()
        self._place_gizmo()

    def move_selected(self, offset: tuple[float, float, float] | None = None) -> Future:
        b, i = self._need_selection()
        off = [float(x) for x in (offset if offset is not None else self.offset.value)]
        return self.edit("move_fibre", bundle=b, index=i, offset=off)

    def move_selected_bundle(self, offset: tuple[float, float, float] | None = None) -> Future:
        b, _ = self._need_selection()
        off = [float(x) for x in (offset if offset is not None else self.offset.value)]
        return self.edit("move_bundle", bundle=b, offset=off)

    def add_copy_of_selected(self, offset: tuple[float, float, float] | None = None) -> Future:
        """Add a new fibre to the selected fibre's bundle: a copy of it moved by ``offset`` mm."""
        b, i = self._need_selection()
        assert self.model is not None
        off = np.asarray(offset if offset is not None else self.offset.value, dtype=np.float64)
        pts = (self.model.editor.muscles.bundle(b).fibres[i] + off).tolist()
        fut = self.edit("add_fibre", bundle=b, points=pts)
        fut.add_done_callback(lambda f: None if f.exception() else self.select(b, int(f.result())))
        return fut

    def delete_selected(self) -> Future:
        b, i = self._need_selection()
        return self.edit("delete_fibre", bundle=b, index=i)

    def insert_point(self) -> Future:
        """Insert a control point halfway between the selected point and the next (or the previous)."""
        b, i = self._need_selection()
        assert self.model is not None
        f = self.model.editor.muscles.bundle(b).fibres[i]
        k = min(self.point, len(f) - 2)
        mid = (0.5 * (f[k] + f[k + 1])).tolist()
        fut = self.edit("add_point", bundle=b, index=i, at=k + 1, position=mid)
        fut.add_done_callback(lambda r: None if r.exception() else self.select(b, i, k + 1))
        return fut

    def delete_point(self) -> Future:
        b, i = self._need_selection()
        return self.edit("delete_point", bundle=b, index=i, point=int(self.point))

    def mirror_selected(self) -> Future:
        """Copy the selected fibre onto its partner of the other side, reflected in the mid-sagittal plane."""
        b, i = self._need_selection()
        assert self.model is not None
        from workbench.errors import CommandError

        try:
            other, target = self.model.editor.partner_fibre(b, i, self.model.mid_x)
        except CommandError as exc:
            raise InputError(str(exc), "mirror") from None
        return self.edit("mirror_fibre", bundle=b, index=i, plane_x=self.model.mid_x, target=target)

    def _history(self, which: str) -> Future:
        model = self._need_model()

        def work() -> bool:
            done = model.editor.undo() if which == "undo" else model.editor.redo()
            self._after_edit(model)
            return bool(done)

        return self._run(work)

    def undo(self) -> Future:
        return self._history("undo")

    def redo(self) -> Future:
        return self._history("redo")

    def save(self) -> tuple[Path, Path]:
        """Write the muscle set (JSON) and the fibre-editing session to the app's work folder."""
        model = self._need_model("save")
        d = self.model_dir()
        a = model.editor.muscles.save(d / "muscles.json")
        s = d / "fibre-session.json"
        model.editor.save_session(s)
        self._notify(None, "Saved", f"{a} and {s}")
        return a, s

    def load_fibres(self, path: str) -> Future:
        """Replace the model's fibres by a fibre-set file (.json or ArtiSynth .mac); refused if it does not fit."""
        model = self._need_model("fibres")
        from workbench.modelling.fibre_files import load_fibre_set

        p = Path(path).expanduser()

        def work() -> EditableModel:
            new = model.with_muscles(load_fibre_set(p, like=model.editor.muscles))
            self._install_model(new)
            self.say(f"loaded {p.name}")
            return new

        return self._run(work)

    # --- activation --------------------------------------------------------------------------------
    def solve_from_gui(self) -> Future | None:
        name = self.muscle.value
        if self.model is None or name == "(none)":
            return None
        return self.activate(name, float(self.activation.value), compare=bool(self.compare_box.value))

    def activate(self, muscle: str, activation: float, compare: bool = False) -> Future:
        """Static deformation under one muscle (or group) at ``activation``; the newest request wins.

        compare: also solve with the unedited fibres, and show that equilibrium as a wireframe with the
        per-node difference as colours. Future -> node positions (n, 3) mm, or None when superseded.
        """
        model = self._need_model("activation")
        model.activations({muscle: activation})
        with self._lock:
            self._solve_gen += 1
            gen = self._solve_gen
        self.deform_text.content = f"Solving {muscle} at {activation:.2f} ..."

        def work() -> FloatArray | None:
            if gen != self._solve_gen:
                return None
            res: Comparison | None = None
            if compare:
                from workbench.modelling.compare import compare_edits

                res = compare_edits(model, {muscle: activation})
                x = res.after
            else:
                x = model.deform({muscle: activation})
            with self._lock:
                if gen != self._solve_gen or model is not self.model:
                    return None
                self.nodes_mm = x
                self.comparison = res
            disp = np.linalg.norm(x - model.mesh.nodes, axis=1)
            mean_d = (x - model.mesh.nodes).mean(axis=0)
            if "mesh" in self._nodes:
                self._nodes["mesh"].vertices = x.astype(np.float32)
            self._refresh_fibres()
            text = (
                f"**{muscle}** at {activation:.2f}: max displacement {disp.max():.2f} mm; mean "
                f"({mean_d[0]:+.2f}, {mean_d[1]:+.2f}, {mean_d[2]:+.2f}) mm (x right, y anterior, z up)"
            )
            if res is not None:
                self._show_compare(res)
                f = res.figures()
                tb, ta = (np.linalg.norm(f[k]) for k in ("tip_displacement_before_mm", "tip_displacement_after_mm"))
                db, da = (np.linalg.norm(f[k]) for k in ("dorsum_displacement_before_mm",
                                                         "dorsum_displacement_after_mm"))
                text += (
                    f"\n\n**Compared with the unedited fibres** (blue wireframe): surface difference max "
                    f"{f['surface_difference_max_mm']:.2f} mm, mean {f['surface_difference_mean_mm']:.2f} mm; "
                    f"tip moved {tb:.2f} -> {ta:.2f} mm, dorsum {db:.2f} -> {da:.2f} mm"
                )
            else:
                self._clear_compare()
            self.deform_text.content = text
            return x

        return self._run(work)

    def _clear_compare(self) -> None:
        for key in ("before", "difference"):
            if key in self._nodes:
                self._nodes.pop(key).remove()

    def _show_compare(self, res: Comparison) -> None:
        scene = self.app.server.scene
        model = self.model
        if model is None:
            return
        s = res.surface_nodes
        with self.app.server.atomic():
            self._clear_compare()
            self._nodes["before"] = scene.add_mesh_simple(
                "/model/before", res.before.astype(np.float32), res.boundary, color=BEFORE_COLOR, wireframe=True,
                opacity=0.7, side="double", cast_shadow=False, receive_shadow=False)
            self._nodes["difference"] = scene.add_point_cloud(
                "/model/difference", res.after[s].astype(np.float32), difference_colors(res.difference[s]),
                point_size=0.12 * model.element_size, point_shape="circle", precision="float32")


def _centroids(nodes: np.ndarray, mesh: Mesh) -> FloatArray:
    from workbench.fem.mesh import CELL_TYPES

    parts = [nodes[mesh.cells[t]].mean(axis=1) for t in CELL_TYPES if t in mesh.cells]
    return np.vstack(parts) if parts else np.zeros((0, 3))
