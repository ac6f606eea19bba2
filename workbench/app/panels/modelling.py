"""Modelling tab: a subject FE tongue model from the current surface, its quality, fibre editing, activation.

:func:`build_model` (headless) meshes a closed surface (mm) with mixed elements
(:func:`workbench.meshing.mixed.mesh_surface`) and carries the built-in generic model's muscle fibres and
attachments onto it, by one of two methods:

* ``"registered"``: the subject pipeline :func:`workbench.meshing.subject.build_subject_model` (FE
  registration of the generic tongue with repair, queue-rule muscle transfer, fitted capture radii);
* ``"bbox"`` (fast): the generic tongue is mapped onto the surface by the affine map between the two
  bounding boxes (axis by axis, both RAS+), its fibres become point polylines of a
  :class:`~workbench.muscles.fibres.MuscleSet` and its mandible and hyoid attachment nodes go to the
  nearest nodes of the new mesh. Fibre edits are the recorded commands of a
:class:`~workbench.muscles.editing.FibreEditor` (undo / redo, membership recomputed after each).
:meth:`EditableModel.deform` builds the FE model (SI: nodes in metres, Mooney-Rivlin tongue, one Blemker
continuum bundle per muscle bundle with the editor's per-element directions, attachment nodes fixed) and
returns the static equilibrium under the given activations, in mm.

:class:`ModellingPanel` is the browser view of it. Long work (meshing, edits, static solves) runs in the
panel's worker thread; GUI callbacks only submit and return. Shift+click near a fibre picks it (plain
clicks stay with the segmentation view).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from workbench.app.panels.base import PanelActions
from workbench.errors import InputError, WorkbenchError
from workbench.fem.mesh import Mesh
from workbench.meshing.quality import QualityRow
from workbench.muscles.editing import FibreEditor
from workbench.muscles.fibres import MuscleSet
from workbench.types import FloatArray, IntArray

log = logging.getLogger(__name__)

Progress = Callable[[float, str], None]

#: RGB colour of each muscle group (both sides share it).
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
MESH_COLOR = (235, 170, 150)
QUALITY_NAMES = {"tet4": "tetrahedra", "pyr5": "pyramids", "wedge6": "wedges", "hex8": "hexahedra"}


def group_of(bundle: str) -> str:
    """``"GGP_L"`` -> ``"GGP"``."""
    return bundle.rsplit("_", 1)[0] if bundle.endswith(("_L", "_R")) else bundle


def bundle_color(bundle: str) -> tuple[int, int, int]:
    return GROUP_COLORS.get(group_of(bundle), OTHER_COLOR)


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


def boundary_triangles(mesh: Mesh) -> IntArray:
    """(m, 3) int outer boundary triangles of ``mesh`` (quads split)."""
    from workbench.meshing.registration import boundary_triangles as tris

    return tris(mesh)


def _point_ray(p: np.ndarray, o: np.ndarray, d: np.ndarray) -> FloatArray:
    """Distance from points (k, 3) to the ray o + t d, t >= 0 (d unit)."""
    q = p - o
    t = np.maximum(q @ d, 0.0)
    return np.asarray(np.linalg.norm(q - t[:, None] * d[None, :], axis=1))


def _point_segments(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> FloatArray:
    """Distance from the point o (3,) to segments a (k, 3) -> b (k, 3)."""
    u = b - a
    s = np.clip(np.einsum("ki,ki->k", o - a, u) / np.maximum(np.einsum("ki,ki->k", u, u), 1e-300), 0.0, 1.0)
    return np.asarray(np.linalg.norm(a + s[:, None] * u - o, axis=1))


def ray_segment_distances(
    origin: np.ndarray, direction: np.ndarray, a: np.ndarray, b: np.ndarray
) -> FloatArray:
    """Exact shortest distance (k,) between the ray origin + t direction (t >= 0) and segments a -> b (k, 3).

    The squared distance is convex in (segment parameter s, ray parameter t): the unconstrained minimum
    is used where it is feasible, otherwise the least of the three boundary minima (s = 0, s = 1, t = 0).
    """
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n == 0:
        raise InputError("the ray direction must be a non-zero vector", "ray")
    d = d / n
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    u = b - a
    w = a - o
    aa = np.einsum("ki,ki->k", u, u)
    bb = u @ d
    dd = np.einsum("ki,ki->k", u, w)
    ee = w @ d
    den = aa - bb * bb
    ok = den > 1e-12 * np.maximum(aa, 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(ok, (bb * ee - dd) / den, -1.0)
        t = np.where(ok, (aa * ee - bb * dd) / den, -1.0)
    inner = ok & (s >= 0) & (s <= 1) & (t >= 0)
    best = np.minimum(np.minimum(_point_ray(a, o, d), _point_ray(b, o, d)), _point_segments(o, a, b))
    p = a + np.clip(s, 0, 1)[:, None] * u
    q = o + np.maximum(t, 0)[:, None] * d[None, :]
    return np.where(inner, np.linalg.norm(p - q, axis=1), best)


def ray_fibre_distances(
    origin: np.ndarray, direction: np.ndarray, muscles: MuscleSet
) -> list[tuple[float, str, int]]:
    """Distance (mesh unit) from a ray to every fibre polyline, nearest first: ``[(distance, bundle, index)]``.

    origin, direction: (3,) (direction need not be unit length; only t >= 0 counts).
    """
    out: list[tuple[float, str, int]] = []
    for b in muscles.bundles:
        for i, f in enumerate(b.fibres):
            out.append((float(ray_segment_distances(origin, direction, f[:-1], f[1:]).min()), b.name, i))
    out.sort(key=lambda x: x[0])
    return out


@dataclass
class EditableModel:
    """A subject FE tongue model (mm) with editable fibres.

    Attributes
    ----------
    mesh: the mixed-element mesh, mm.
    quality: its quality table rows.
    editor: the fibre editor (muscle set on ``mesh``, mm; undoable commands).
    fixed_nodes: (k,) int nodes held in place (mandible and hyoid attachments).
    element_size: hexahedral grid size, mm.
    boundary: (t, 3) int outer boundary triangles (indices into ``mesh.nodes``).
    """

    mesh: Mesh
    quality: list[QualityRow]
    editor: FibreEditor
    fixed_nodes: IntArray
    element_size: float
    boundary: IntArray
    stats: dict[str, float] = field(default_factory=dict)
    subject: Any = None  #: the ``workbench.meshing.subject.SubjectModel`` when built by registration
    _fe: Any = field(default=None, repr=False)
    _fe_muscles: Any = field(default=None, repr=False)

    @property
    def bundle_names(self) -> list[str]:
        return self.editor.muscles.names

    def controls(self) -> list[str]:
        """Activation choices: muscle groups (both sides, e.g. ``GGP``), then the single bundles."""
        names = self.bundle_names
        groups = sorted({group_of(n) for n in names if group_of(n) != n})
        return groups + names

    def _bundles_of(self, control: str) -> list[str]:
        names = self.bundle_names
        if control in names:
            return [control]
        members = [n for n in names if group_of(n) == control]
        if not members:
            raise InputError(f"no muscle or group {control!r}; known: {', '.join(self.controls())}", "muscle")
        return members

    def fe_model(self) -> Any:
        """The FE model (SI) for the current fibres (rebuilt after an edit; state at rest when rebuilt)."""
        from workbench.fem import FEModel, MooneyRivlin

        if self._fe is not None and self._fe_muscles is self.editor.muscles:
            return self._fe
        mem = self.editor.membership
        fe = FEModel(
            Mesh(self.mesh.nodes * 1e-3, self.mesh.cells), MooneyRivlin(c10=1037.0, c20=486.0), density=1040.0
        )
        used = np.zeros(self.mesh.n_nodes, dtype=bool)
        for conn in self.mesh.cells.values():
            used[conn.ravel()] = True
        fe.fix_nodes(np.union1d(self.fixed_nodes, np.flatnonzero(~used)))  # loose nodes are held too
        for name in self.bundle_names:
            el = mem.elements[name]
            if len(el):
                fe.add_bundle(name, el, mem.directions[name])
        self._fe, self._fe_muscles = fe, self.editor.muscles
        return fe

    def deform(self, activations: dict[str, float], load_steps: int = 2) -> FloatArray:
        """Static equilibrium under ``{muscle or group: activation in [0, 1]}``: node positions (n, 3) mm.

        Starts from the previous equilibrium; on a ConvergenceError the FE state is unchanged.
        """
        from workbench.fem import static_solve

        acts: dict[str, float] = {}
        for name, a in activations.items():
            a = float(a)
            if not np.isfinite(a) or a < 0 or a > 1:
                raise InputError(f"activation of {name} must be in [0, 1], got {a}", "activation")
            for b in self._bundles_of(name):
                acts[b] = max(acts.get(b, 0.0), a)
        fe = self.fe_model()
        empty = {b for b in acts if len(self.editor.membership.elements[b]) == 0}
        controls = {b: a for b, a in acts.items() if b not in empty}
        for b in fe.control_names:
            controls.setdefault(b, 0.0)
        static_solve(fe, controls, load_steps=load_steps)
        return np.asarray(fe.state.x, dtype=np.float64) * 1e3

    def membership_counts(self) -> dict[str, int]:
        return {k: int(len(v)) for k, v in self.editor.membership.elements.items()}


def _generic_in_mm() -> tuple[Any, FloatArray, IntArray]:
    from workbench.anatomy.generic import default_model

    g = default_model()
    nodes = g.mesh.nodes * 1e3
    used = np.unique(np.concatenate([c.ravel() for c in g.mesh.cells.values()]))
    return g, nodes, used


def build_model(
    vertices: np.ndarray,
    faces: np.ndarray,
    element_size: float,
    *,
    method: str = "bbox",
    capture_radius: float | None = None,
    subject_options: dict[str, Any] | None = None,
    mesh_path: str | None = None,
    progress: Progress | None = None,
) -> EditableModel:
    """Mesh a closed surface and carry the generic model's fibres and attachments onto it.

    Parameters
    ----------
    vertices: (n, 3) float surface vertices, mm (RAS+); faces: (m, 3) int, closed.
    element_size: hexahedral grid size, mm (> 0).
    method: ``"registered"`` (FE registration of the generic model) or ``"bbox"`` (fast bounding-box map).
    capture_radius: ``"bbox"`` fibre capture radius, mm (default 0.6 x max(element size, generic spacing)).
    subject_options: further ``workbench.meshing.subject.SubjectOptions`` fields for ``"registered"``.
    mesh_path: where the caller keeps the mesh (recorded in fibre-editing sessions for replay).
    progress: optional ``progress(fraction, message)``.
    """
    from workbench.meshing.mixed import mesh_surface
    from workbench.muscles.fibres import from_node_bundles
    from workbench.muscles.transfer import transfer_attachments

    report = progress or (lambda f, m: None)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
        raise InputError(f"surface vertices must be (n >= 4, 3), got {v.shape}", "surface")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4 or f.min() < 0 or f.max() >= len(v):
        raise InputError("surface faces must be (m >= 4, 3) indices into the vertices", "surface")
    size = float(element_size)
    if not np.isfinite(size) or size <= 0:
        raise InputError(f"element size must be > 0 mm, got {element_size}", "element_size")
    extent = float(np.ptp(v, axis=0).min())
    if size > 0.5 * extent:
        raise InputError(
            f"element size {size:g} mm is too coarse for a surface {extent:.1f} mm thin", "element_size"
        )
    if method == "registered":
        return _registered(v, f, size, subject_options or {}, mesh_path, report)
    if method != "bbox":
        raise InputError(f"unknown method {method!r}; use 'registered' or 'bbox'", "method")
    res = mesh_surface(v, f, size, progress=lambda fr, msg: report(0.85 * fr, f"meshing: {msg}"))
    report(0.87, "carrying the generic muscles over")
    g, gnodes, used = _generic_in_mm()
    glo, ghi = gnodes[used].min(axis=0), gnodes[used].max(axis=0)
    slo, shi = v.min(axis=0), v.max(axis=0)
    mapped = slo + (gnodes - glo) * (shi - slo) / (ghi - glo)
    spacing = float(np.cbrt(np.prod(shi - slo) / max(g.mesh.n_elements, 1)))
    radius = float(capture_radius) if capture_radius is not None else 0.6 * max(size, spacing)
    muscles = from_node_bundles(g.bundles, mapped, radius)
    editor = FibreEditor(res.mesh, muscles, mesh_path)
    _ = editor.membership
    report(0.95, "attachments")
    att = [g.attachments[k] for k in ("mandible", "hyoid") if k in g.attachments]
    fixed = (
        transfer_attachments(mapped, np.unique(np.concatenate(att)), res.mesh) if att else np.zeros(0, int)
    )
    tris = boundary_triangles(res.mesh)
    report(1.0, "done")
    return EditableModel(
        res.mesh, res.quality, editor, np.asarray(fixed, dtype=np.int64), size, tris, dict(res.stats)
    )


def _registered(
    v: FloatArray, f: IntArray, size: float, options: dict[str, Any], mesh_path: str | None, report: Progress
) -> EditableModel:
    from workbench.meshing.subject import SubjectOptions, build_subject_model, load_generic
    from workbench.muscles.fibres import FibreBundle

    sm = build_subject_model(
        v,
        f,
        load_generic(),
        SubjectOptions(element_size=size, **options),
        progress=lambda fr, msg: report(0.95 * fr, msg),
    )
    mesh = sm.mesh_mm
    muscles = MuscleSet(
        tuple(
            FibreBundle(b.name, tuple(fb * 1e3 for fb in b.fibres), b.radius * 1e3, b.max_force)
            for b in sm.muscles.bundles
        )
    )
    editor = FibreEditor(mesh, muscles, mesh_path)
    _ = editor.membership
    att = [sm.model.attachments[k] for k in ("mandible", "hyoid") if k in sm.model.attachments]
    fixed = np.unique(np.concatenate(att)) if att else np.zeros(0, dtype=np.int64)
    stats = dict(sm.report.mesh_stats)
    stats.update({f"registration_{k}": float(x) for k, x in sm.report.registration.items()})
    report(1.0, "done")
    return EditableModel(
        mesh,
        list(sm.report.quality),
        editor,
        fixed.astype(np.int64),
        size,
        boundary_triangles(mesh),
        stats,
        sm,
    )


def subject_pipeline_available() -> bool:
    """True when ``workbench.meshing.subject`` (FE registration + muscle transfer) can be imported."""
    try:
        import workbench.meshing.subject  # noqa: F401
    except Exception:
        return False
    return True


METHODS = {"registered generic model": "registered", "bounding-box map (fast)": "bbox"}


class ModellingPanel(PanelActions):
    """The "Model" tab of the browser workbench (see the module docstring).

    After :meth:`install`, ``model`` holds the :class:`EditableModel` (None before a build) and
    ``selected`` the picked fibre ``(bundle, index)``. Methods returning a Future run in the worker thread.
    """

    ACTION = "modelling action"

    TAB = "Model"

    def __init__(self) -> None:
        self.app: Any = None
        self.model: EditableModel | None = None
        self.selected: tuple[str, int] | None = None
        self.nodes_mm: FloatArray | None = None  #: currently shown node positions (deformed or rest), mm
        self._surface: tuple[FloatArray, IntArray, str] | None = None
        #: extra ``SubjectOptions`` fields for the "registered" method (e.g. fewer lattice levels)
        self.subject_options: dict[str, Any] = {}
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="modelling")
        self._lock = threading.RLock()
        self._solve_gen = 0
        self._nodes: dict[str, Any] = {}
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
                self.source = gui.add_dropdown(
                    "Surface", ("current segmentation", "surface file"), initial_value="current segmentation"
                )
                self.surface_path = gui.add_text("Surface file", initial_value="")
                self.element_size = gui.add_number("Element size (mm)", 5.0, min=0.5, max=50.0, step=0.5)
                methods = tuple(METHODS) if subject_pipeline_available() else tuple(METHODS)[1:]
                self.method = gui.add_dropdown("Muscles from", methods, initial_value=methods[0])
                self.build_button = gui.add_button("Build FE model")
                self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
                self.status = gui.add_markdown("No FE model yet.")
                self.build_button.on_click(lambda ev: self._guard(self.build_from_gui, ev.client))
            with gui.add_folder("Mesh quality", expand_by_default=False):
                self.quality = gui.add_markdown("-")
            with gui.add_folder("Fibres"):
                self.show_mesh = gui.add_checkbox("Show mesh", True)
                self.show_mesh.on_update(lambda ev: self._style())
                self.fibre_bundle = gui.add_dropdown("Bundle", ("(none)",), initial_value="(none)")
                self.fibre_index = gui.add_number("Fibre", 0, min=0, step=1)
                self.fibre_bundle.on_update(lambda ev: self._select_from_gui())
                self.fibre_index.on_update(lambda ev: self._select_from_gui())
                self.selection = gui.add_markdown("Shift+click near a fibre to pick it.")
                self.offset = gui.add_vector3("Offset (mm)", (0.0, 0.0, 2.0), step=0.5)
                self.move_button = gui.add_button("Move fibre by offset")
                self.add_button = gui.add_button("Add copy at offset")
                self.delete_button = gui.add_button("Delete fibre")
                self.undo_button = gui.add_button("Undo edit")
                self.redo_button = gui.add_button("Redo edit")
                self.move_button.on_click(lambda ev: self._guard(self.move_selected, ev.client))
                self.add_button.on_click(lambda ev: self._guard(self.add_copy_of_selected, ev.client))
                self.delete_button.on_click(lambda ev: self._guard(self.delete_selected, ev.client))
                self.undo_button.on_click(lambda ev: self._guard(self.undo, ev.client))
                self.redo_button.on_click(lambda ev: self._guard(self.redo, ev.client))
                self.membership_text = gui.add_markdown("")
                self.save_button = gui.add_button("Save fibres and session")
                self.save_button.on_click(lambda ev: self._guard(self.save, ev.client))
            with gui.add_folder("Activation"):
                self.muscle = gui.add_dropdown("Muscle", ("(none)",), initial_value="(none)")
                self.activation = gui.add_slider("Activation", 0.0, 1.0, 0.05, 0.0)
                self.activation.on_update(lambda ev: self._guard(self.solve_from_gui, ev.client))
                self.muscle.on_update(lambda ev: self._guard(self.solve_from_gui, ev.client))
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
        v, f, name = self.current_surface()
        return self.build(v, f, float(self.element_size.value), name, METHODS[self.method.value])

    def build(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        element_size: float,
        name: str = "surface",
        method: str = "bbox",
    ) -> Future:
        """Mesh the surface in the worker thread (progress bar), then show the model; Future -> EditableModel."""
        v = np.asarray(vertices, dtype=np.float64).copy()
        f = np.asarray(faces, dtype=np.int64).copy()
        self.progress.value = 0.0
        self.progress.visible = True
        self.build_button.disabled = True
        self.status.content = f"Meshing {name} at {element_size:g} mm ..."

        def progress(frac: float, msg: str) -> None:
            self.progress.value = float(np.clip(100.0 * frac, 0.0, 100.0))
            self.status.content = f"{name}: {msg}"

        def work() -> EditableModel:
            try:
                from workbench.meshing.export import save_mesh_npz

                mesh_path = self.model_dir() / "mesh.npz"
                model = build_model(
                    v,
                    f,
                    element_size,
                    method=method,
                    subject_options=self.subject_options,
                    mesh_path=str(mesh_path),
                    progress=progress,
                )
                save_mesh_npz(model.mesh, mesh_path)
                with self._lock:
                    self.model = model
                    self.selected = None
                    self.nodes_mm = model.mesh.nodes.copy()
                    self._solve_gen += 1
                self._show_model()
                n = model.mesh
                reg = model.stats.get("registration_surface_distance_mean")
                extra = (
                    "" if reg is None else f"; registered generic surface {reg:.2f} mm mean from the target"
                )
                self.status.content = (
                    f"**{name}**: {n.n_elements} elements, {n.n_nodes} nodes at "
                    f"{element_size:g} mm; {len(model.fixed_nodes)} attached nodes{extra}"
                )
                return model
            except Exception:
                self.status.content = "Build failed."
                raise
            finally:
                self.progress.visible = False
                self.build_button.disabled = False

        return self._run(work)

    # --- display -----------------------------------------------------------------------------------
    def _show_model(self) -> None:
        model = self.model
        if model is None:
            return
        scene = self.app.server.scene
        self.quality.content = quality_markdown(model.quality)
        names = tuple(model.bundle_names)
        self.fibre_bundle.options = names
        self.muscle.options = ("(none)",) + tuple(model.controls())
        self._quiet(self.muscle, "(none)")
        self._quiet(self.activation, 0.0)
        nodes = model.mesh.nodes
        with self.app.server.atomic():
            for h in self._nodes.values():
                h.remove()
            self._nodes.clear()
            self._nodes["mesh"] = scene.add_mesh_simple(
                "/model/mesh",
                nodes.astype(np.float32),
                model.boundary,
                color=MESH_COLOR,
                opacity=0.35,
                side="double",
                flat_shading=True,
                cast_shadow=False,
                receive_shadow=False,
                visible=bool(self.show_mesh.value),
            )
        self._quiet(self.fibre_bundle, names[0])
        self._quiet(self.fibre_index, 0)
        self._refresh_fibres()
        self.deform_text.content = "At rest."

    def _quiet(self, handle: Any, value: Any) -> None:
        """Set a GUI value without running its callbacks."""
        impl = handle._impl
        cbs = impl.update_cb
        impl.update_cb = []
        try:
            handle.value = value
        finally:
            impl.update_cb = cbs

    def _style(self) -> None:
        if "mesh" in self._nodes:
            self._nodes["mesh"].visible = bool(self.show_mesh.value)

    def _fibre_displacement(self) -> FloatArray | None:
        """Per fibre point, the displacement of its nearest node (None at rest)."""
        model = self.model
        if model is None or self.nodes_mm is None:
            return None
        disp = self.nodes_mm - model.mesh.nodes
        if not np.any(disp):
            return None
        return disp

    def _refresh_fibres(self) -> None:
        """Fibre lines (coloured by bundle, selected one dark) and member element centroids."""
        model = self.model
        if model is None:
            return
        from scipy.spatial import cKDTree

        muscles = model.editor.muscles
        mem = model.editor.membership
        disp = self._fibre_displacement()
        tree = cKDTree(model.mesh.nodes) if disp is not None else None
        segs, cols = [], []
        for b in muscles.bundles:
            for i, f in enumerate(b.fibres):
                p = f if tree is None or disp is None else f + disp[tree.query(f)[1]]
                segs.append(np.stack([p[:-1], p[1:]], axis=1))
                col = SELECTED_COLOR if self.selected == (b.name, i) else bundle_color(b.name)
                cols.append(np.tile(np.asarray(col, np.uint8), (len(p) - 1, 2, 1)))
        nodes = self.nodes_mm if self.nodes_mm is not None else model.mesh.nodes
        cent = _centroids(nodes, model.mesh)
        pts, pcols = [], []
        for name, el in mem.elements.items():
            if len(el):
                pts.append(cent[el])
                pcols.append(np.tile(np.asarray(bundle_color(name), np.uint8), (len(el), 1)))
        scene = self.app.server.scene
        with self.app.server.atomic():
            for key in ("fibres", "members"):
                if key in self._nodes:
                    self._nodes.pop(key).remove()
            if segs:
                self._nodes["fibres"] = scene.add_line_segments(
                    "/model/fibres",
                    np.concatenate(segs).astype(np.float32),
                    np.concatenate(cols),
                    thickness=3.0,
                    thickness_units="screen",
                )
            if pts:
                self._nodes["members"] = scene.add_point_cloud(
                    "/model/members",
                    np.concatenate(pts).astype(np.float32),
                    np.concatenate(pcols),
                    point_size=0.15 * model.element_size,
                    point_shape="circle",
                    precision="float32",
                )
        self._refresh_selection_text()

    def _refresh_selection_text(self) -> None:
        model = self.model
        if model is None:
            return
        counts = model.membership_counts()
        if self.selected is None:
            self.selection.content = "Shift+click near a fibre to pick it."
        else:
            b, i = self.selected
            self.selection.content = (
                f"**Selected** {b} fibre {i} of {len(model.editor.muscles.bundle(b).fibres)}"
                f" · {counts[b]} elements"
            )
        rows = ["| bundle | fibres | elements |", "|---|---:|---:|"]
        for bun in model.editor.muscles.bundles:
            rows.append(f"| {bun.name} | {len(bun.fibres)} | {counts[bun.name]} |")
        undo = "undo available" if model.editor.can_undo else "nothing to undo"
        self.membership_text.content = f"{undo}\n\n" + "\n".join(rows)

    # --- picking -----------------------------------------------------------------------------------
    def pick(self, ray_origin: np.ndarray, ray_direction: np.ndarray) -> tuple[str, int] | None:
        """Select the fibre nearest to a ray if within max(3 mm, element size); returns it or None."""
        model = self.model
        if model is None:
            raise InputError("build the FE model first", "pick")
        cands = ray_fibre_distances(ray_origin, ray_direction, model.editor.muscles)
        if not cands or cands[0][0] > max(3.0, model.element_size):
            return None
        _, b, i = cands[0]
        self.select(b, i)
        return b, i

    def select(self, bundle: str, index: int) -> None:
        """Make fibre ``index`` of ``bundle`` the selected one (InputError if there is none)."""
        model = self.model
        if model is None:
            raise InputError("build the FE model first", "fibre")
        n = len(model.editor.muscles.bundle(bundle).fibres)
        if not 0 <= int(index) < n:
            raise InputError(f"bundle {bundle} has {n} fibres; no fibre {index}", "fibre")
        self.selected = (bundle, int(index))
        self._quiet(self.fibre_bundle, bundle)
        self._quiet(self.fibre_index, int(index))
        self._refresh_fibres()

    def _select_from_gui(self) -> None:
        if self.model is None or self.fibre_bundle.value not in self.model.bundle_names:
            return
        try:
            self.select(self.fibre_bundle.value, int(self.fibre_index.value))
        except WorkbenchError as exc:
            self._notify(None, "No such fibre", str(exc), error=True)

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

    # --- edits -------------------------------------------------------------------------------------
    def _need_selection(self) -> tuple[str, int]:
        if self.model is None:
            raise InputError("build the FE model first", "fibre")
        if self.selected is None:
            raise InputError("pick a fibre first (Shift+click near it)", "fibre")
        return self.selected

    def edit(self, name: str, **args: Any) -> Future:
        """Apply a FibreEditor command in the worker thread; the view follows. Future -> its result."""
        model = self.model
        if model is None:
            raise InputError("build the FE model first", "fibre")

        def work() -> Any:
            out = model.editor.apply(name, **args)
            self._after_edit(model)
            return out

        return self._run(work)

    def _after_edit(self, model: EditableModel) -> None:
        if model is not self.model:
            return
        if self.selected is not None:
            b, i = self.selected
            if i >= len(model.editor.muscles.bundle(b).fibres):
                self.selected = None
        with self._lock:
            self.nodes_mm = model.mesh.nodes.copy()
            self._solve_gen += 1
        if "mesh" in self._nodes:
            self._nodes["mesh"].vertices = model.mesh.nodes.astype(np.float32)
        self._quiet(self.activation, 0.0)
        self.deform_text.content = "At rest (fibres changed)."
        self._refresh_fibres()

    def move_selected(self, offset: tuple[float, float, float] | None = None) -> Future:
        b, i = self._need_selection()
        off = [float(x) for x in (offset if offset is not None else self.offset.value)]
        return self.edit("move_fibre", bundle=b, index=i, offset=off)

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

    def _history(self, which: str) -> Future:
        model = self.model
        if model is None:
            raise InputError("build the FE model first", "fibre")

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
        model = self.model
        if model is None:
            raise InputError("build the FE model first", "save")
        d = self.model_dir()
        a = model.editor.muscles.save(d / "muscles.json")
        s = d / "fibre-session.json"
        model.editor.save_session(s)
        self._notify(None, "Saved", f"{a} and {s}")
        return a, s

    # --- activation --------------------------------------------------------------------------------
    def solve_from_gui(self) -> Future | None:
        name = self.muscle.value
        if self.model is None or name == "(none)":
            return None
        return self.activate(name, float(self.activation.value))

    def activate(self, muscle: str, activation: float) -> Future:
        """Static deformation under one muscle (or group) at ``activation``; the newest request wins.

        Future -> node positions (n, 3) mm, or None when a newer request superseded this one.
        """
        model = self.model
        if model is None:
            raise InputError("build the FE model first", "activation")
        with self._lock:
            self._solve_gen += 1
            gen = self._solve_gen
        self.deform_text.content = f"Solving {muscle} at {activation:.2f} ..."

        def work() -> FloatArray | None:
            if gen != self._solve_gen:
                return None
            x = model.deform({muscle: activation})
            with self._lock:
                if gen != self._solve_gen or model is not self.model:
                    return None
                self.nodes_mm = x
            disp = np.linalg.norm(x - model.mesh.nodes, axis=1)
            mean_d = (x - model.mesh.nodes).mean(axis=0)
            if "mesh" in self._nodes:
                self._nodes["mesh"].vertices = x.astype(np.float32)
            self._refresh_fibres()
            self.deform_text.content = (
                f"**{muscle}** at {activation:.2f}: max displacement {disp.max():.2f} mm; mean "
                f"({mean_d[0]:+.2f}, {mean_d[1]:+.2f}, {mean_d[2]:+.2f}) mm (x right, y anterior, z up)"
            )
            return x

        return self._run(work)


def _centroids(nodes: np.ndarray, mesh: Mesh) -> FloatArray:
    from workbench.fem.mesh import CELL_TYPES

    parts = [nodes[mesh.cells[t]].mean(axis=1) for t in CELL_TYPES if t in mesh.cells]
    return np.vstack(parts) if parts else np.zeros((0, 3))
