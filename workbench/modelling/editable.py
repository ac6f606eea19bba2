"""The editable model: a subject FE tongue model (mm) whose muscle fibres are edited by recorded commands.

:class:`EditableModel` holds the mixed-element mesh (mm), its quality table, a
:class:`~workbench.muscles.editing.FibreEditor` (the muscle set on the mesh, undoable commands, element
membership kept up to date), the nodes held by the mandible and hyoid attachments and the tissue
material of the model it was built from. :meth:`EditableModel.deform` builds the FE model (SI: nodes in
metres, Mooney-Rivlin tongue, one Blemker continuum bundle per muscle bundle with the editor's
per-element directions, attachment nodes fixed) and returns the static equilibrium, in mm.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from workbench.errors import InputError
from workbench.fem.mesh import Mesh
from workbench.meshing.quality import QualityRow
from workbench.muscles.editing import FibreEditor
from workbench.muscles.fibres import MuscleSet
from workbench.types import FloatArray, IntArray


def group_of(bundle: str) -> str:
    """``"GGP_L"`` -> ``"GGP"``; a midline bundle (``"SL"``) is its own group."""
    return bundle.rsplit("_", 1)[0] if bundle.endswith(("_L", "_R")) else bundle


def default_material() -> dict[str, float]:
    """The tongue tissue of the workbench's models (``workbench.anatomy.model.DEFAULT_MATERIAL``)."""
    from workbench.anatomy.model import DEFAULT_MATERIAL

    return dict(DEFAULT_MATERIAL)


def element_nodes_mask(mesh: Mesh) -> np.ndarray:
    """(n,) bool: nodes used by some element (the others, such as styloid points, are loose)."""
    used = np.zeros(mesh.n_nodes, dtype=bool)
    for conn in mesh.cells.values():
        used[conn.ravel()] = True
    return used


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
    stats: figures of the build (meshing, registration), by name.
    subject: the ``workbench.meshing.subject.SubjectModel`` when built by the subject pipeline.
    material: tissue parameters (``c10``, ``c20`` Pa, ``kappa`` Pa, ``density`` kg/m^3, ``bulk_log``,
        ``activation_stiffening``), as in ``workbench.anatomy.model.TongueJawModel.material``.
    plane_x: x (mm) of the mid-sagittal plane, about which ``_L`` edits mirror to ``_R``.
    """

    mesh: Mesh
    quality: list[QualityRow]
    editor: FibreEditor
    fixed_nodes: IntArray
    element_size: float
    boundary: IntArray
    stats: dict[str, float] = field(default_factory=dict)
    subject: Any = None
    material: dict[str, float] = field(default_factory=default_material)
    plane_x: float | None = None
    _fe: Any = field(default=None, repr=False)
    _fe_muscles: Any = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.plane_x is None:
            x = self.mesh.nodes[element_nodes_mask(self.mesh), 0]
            self.plane_x = 0.5 * float(x.min() + x.max())

    @property
    def mid_x(self) -> float:
        """x (mm) of the mid-sagittal plane."""
        assert self.plane_x is not None
        return float(self.plane_x)

    @property
    def bundle_names(self) -> list[str]:
        return self.editor.muscles.names

    @property
    def muscles(self) -> MuscleSet:
        """The current muscle set (mm)."""
        return self.editor.muscles

    def controls(self) -> list[str]:
        """Activation choices: muscle groups (both sides, e.g. ``GGP``), then the single bundles."""
        names = self.bundle_names
        groups = sorted({group_of(n) for n in names if group_of(n) != n})
        return groups + names

    def bundles_of(self, control: str) -> list[str]:
        """The bundles a control drives: itself, or both sides of a group (InputError if unknown)."""
        names = self.bundle_names
        if control in names:
            return [control]
        members = [n for n in names if group_of(n) == control]
        if not members:
            raise InputError(f"no muscle or group {control!r}; known: {', '.join(self.controls())}", "muscle")
        return members

    def with_muscles(self, muscles: MuscleSet) -> EditableModel:
        """The same mesh, attachments and material with another muscle set (a fresh editor, at rest)."""
        from workbench.modelling.fibre_files import check_fits

        if sorted(muscles.names) != sorted(self.bundle_names):
            missing = sorted(set(self.bundle_names) - set(muscles.names))
            extra = sorted(set(muscles.names) - set(self.bundle_names))
            raise InputError(f"the fibre set's bundles differ from the model's (missing {missing}, unknown {extra})",
                             "fibres")
        check_fits(self.mesh, muscles, self.bundle_names)
        editor = FibreEditor(self.mesh, muscles, self.editor.mesh_path)
        return EditableModel(self.mesh, self.quality, editor, self.fixed_nodes, self.element_size, self.boundary,
                             dict(self.stats), self.subject, dict(self.material), self.plane_x)

    def fe_model(self) -> Any:
        """The FE model (SI) for the current fibres (rebuilt after an edit; state at rest when rebuilt)."""
        from workbench.fem import FEModel, MooneyRivlin

        if self._fe is not None and self._fe_muscles is self.editor.muscles:
            return self._fe
        mat = self.material
        mr = MooneyRivlin(c10=float(mat["c10"]), c20=float(mat["c20"]), kappa=mat.get("kappa"),
                          bulk="log" if mat.get("bulk_log", 1.0) else "quadratic",
                          stiffening=float(mat.get("activation_stiffening", 9.0)))
        mem = self.editor.membership
        fe = FEModel(Mesh(self.mesh.nodes * 1e-3, self.mesh.cells), mr, density=float(mat.get("density", 1040.0)))
        fe.fix_nodes(np.union1d(self.fixed_nodes, np.flatnonzero(~element_nodes_mask(self.mesh))))
        for name in self.bundle_names:
            el = mem.elements[name]
            if len(el):
                fe.add_bundle(name, el, mem.directions[name])
        self._fe, self._fe_muscles = fe, self.editor.muscles
        return fe

    def activations(self, activations: dict[str, float]) -> dict[str, float]:
        """Per-bundle activations from ``{muscle or group: activation in [0, 1]}`` (InputError if not)."""
        acts: dict[str, float] = {}
        for name, a in activations.items():
            a = float(a)
            if not np.isfinite(a) or a < 0 or a > 1:
                raise InputError(f"activation of {name} must be in [0, 1], got {a}", "activation")
            for b in self.bundles_of(name):
                acts[b] = max(acts.get(b, 0.0), a)
        return acts

    def deform(self, activations: dict[str, float], load_steps: int = 2) -> FloatArray:
        """Static equilibrium under ``{muscle or group: activation in [0, 1]}``: node positions (n, 3) mm.

        Starts from the previous equilibrium; on a ConvergenceError the FE state is unchanged.
        """
        from workbench.fem import static_solve

        acts = self.activations(activations)
        fe = self.fe_model()
        controls = {b: a for b, a in acts.items() if len(self.editor.membership.elements[b])}
        for b in fe.control_names:
            controls.setdefault(b, 0.0)
        static_solve(fe, controls, load_steps=load_steps)
        return np.asarray(fe.state.x, dtype=np.float64) * 1e3

    def membership_counts(self) -> dict[str, int]:
        """Number of member elements of each bundle."""
        return {k: int(len(v)) for k, v in self.editor.membership.elements.items()}

    def fibre_length(self, bundle: str, index: int) -> float:
        """Length (mm) of fibre ``index`` of ``bundle`` along its polyline."""
        f = self.editor.muscles.bundle(bundle).fibres[index]
        return float(np.linalg.norm(np.diff(f, axis=0), axis=1).sum())

    def fibre_elements(self, bundle: str, index: int) -> IntArray:
        """Member elements of ``bundle`` whose nearest fibre of the bundle is fibre ``index``."""
        from workbench.muscles.fibres import point_segment_distance

        b = self.editor.muscles.bundle(bundle)
        el = self.editor.membership.elements[bundle]
        if len(el) == 0:
            return el
        field_ = self.editor.membership.field
        cent = field_.centroids[el] if field_ is not None else None
        if cent is None:
            from workbench.muscles.transfer import element_centroids

            cent = element_centroids(self.mesh)[el]
        best = np.full(len(el), np.inf)
        owner = np.zeros(len(el), dtype=np.int64)
        for i, f in enumerate(b.fibres):
            d, _ = point_segment_distance(cent, f[:-1], f[1:])
            better = d < best
            best[better], owner[better] = d[better], i
        return np.asarray(el[owner == index])
