"""Building an :class:`~workbench.modelling.editable.EditableModel`.

One build path: a closed surface goes through the subject pipeline
:func:`workbench.meshing.subject.build_subject_model` (mixed-element meshing, FE registration of the
generic tongue with repair and, for a left-right symmetric generic tongue, mirror averaging; queue-rule
muscle transfer; capture radii fitted to the transferred bundles), the same as ``workbench mesh subject``.
:func:`from_subject` makes the editable model of such a subject model (also one saved by that command),
:func:`from_tongue_model` that of a model description (the built-in generic model, an ArtiSynth import).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from workbench.errors import InputError
from workbench.fem.mesh import Mesh
from workbench.modelling.editable import EditableModel
from workbench.muscles.editing import FibreEditor
from workbench.muscles.fibres import FibreBundle, MuscleSet
from workbench.types import FloatArray, IntArray

Progress = Callable[[float, str], None]

#: the attachments held in place in an editable model (the styloid points are loose nodes, held too)
HELD = ("mandible", "hyoid")


def boundary_triangles(mesh: Mesh) -> IntArray:
    """(m, 3) int outer boundary triangles of ``mesh`` (quads split)."""
    from workbench.meshing.registration import boundary_triangles as tris

    return np.asarray(tris(mesh), dtype=np.int64)


def _check_surface(vertices: np.ndarray, faces: np.ndarray, element_size: float) -> tuple[FloatArray, IntArray, float]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or not np.all(np.isfinite(v)):
        raise InputError(f"surface vertices must be (n >= 4, 3) finite numbers, got {v.shape}", "surface")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4 or f.min() < 0 or f.max() >= len(v):
        raise InputError("surface faces must be (m >= 4, 3) indices into the vertices", "surface")
    size = float(element_size)
    if not np.isfinite(size) or size <= 0:
        raise InputError(f"element size must be > 0 mm, got {element_size}", "element_size")
    extent = float(np.ptp(v, axis=0).min())
    if size > 0.5 * extent:
        raise InputError(f"element size {size:g} mm is too coarse for a surface {extent:.1f} mm thin", "element_size")
    return v, f, size


def build_model(
    vertices: np.ndarray,
    faces: np.ndarray,
    element_size: float,
    *,
    subject_options: dict[str, Any] | None = None,
    mesh_path: str | None = None,
    progress: Progress | None = None,
    generic: Any = None,
) -> EditableModel:
    """Mesh a closed surface and carry the generic model's fibres and attachments onto it.

    Parameters
    ----------
    vertices: (n, 3) float surface vertices, mm (RAS+); faces: (m, 3) int, closed.
    element_size: hexahedral grid size, mm (> 0).
    subject_options: further ``workbench.meshing.subject.SubjectOptions`` fields.
    mesh_path: where the caller keeps the mesh (recorded in fibre-editing sessions for replay).
    progress: optional ``progress(fraction, message)``.
    generic: the generic model (default: the built-in one).
    """
    from workbench.meshing.subject import SubjectOptions, build_subject_model, load_generic

    v, f, size = _check_surface(vertices, faces, element_size)
    report = progress or (lambda fr, msg: None)
    try:
        opts = SubjectOptions(element_size=size, **(subject_options or {}))
    except TypeError as exc:
        raise InputError(f"bad subject option: {exc}", "subject_options") from None
    sm = build_subject_model(v, f, generic if generic is not None else load_generic(), opts,
                             progress=lambda fr, msg: report(0.95 * fr, msg))
    model = from_subject(sm, mesh_path=mesh_path, plane_x=0.5 * float(v[:, 0].min() + v[:, 0].max()))
    report(1.0, "done")
    return model


def from_subject(sm: Any, *, mesh_path: str | None = None, plane_x: float | None = None) -> EditableModel:
    """The editable model of a ``workbench.meshing.subject.SubjectModel`` (fibres in mm, fitted radii)."""
    mesh = sm.mesh_mm
    muscles = MuscleSet(tuple(
        FibreBundle(b.name, tuple(fb * 1e3 for fb in b.fibres), b.radius * 1e3, b.max_force)
        for b in sm.muscles.bundles
    ))
    editor = FibreEditor(mesh, muscles, mesh_path)
    _ = editor.membership
    att = [sm.model.attachments[k] for k in HELD if k in sm.model.attachments]
    fixed = np.unique(np.concatenate(att)) if att else np.zeros(0, dtype=np.int64)
    stats = dict(sm.report.mesh_stats)
    stats.update({f"registration_{k}": float(x) for k, x in sm.report.registration.items()})
    size = float(sm.metadata.get("options", {}).get("element_size", 0.0)) or _typical_size(mesh)
    return EditableModel(mesh, list(sm.report.quality), editor, fixed.astype(np.int64), size,
                         boundary_triangles(mesh), stats, sm, dict(sm.model.material), plane_x)


def _typical_size(mesh: Mesh) -> float:
    from workbench.meshing.quality import element_volumes

    return float(np.cbrt(np.mean(element_volumes(mesh))))


def from_tongue_model(model: Any, *, mesh_path: str | None = None) -> EditableModel:
    """The editable model of a ``workbench.anatomy.model.TongueJawModel`` (SI) on its own mesh.

    Its fibres become point polylines (mm); each bundle's capture radius is the one whose membership
    best matches the model's own element set (:func:`workbench.muscles.fibres.fit_radius`).
    """
    from dataclasses import replace

    from workbench.meshing.quality import quality_table
    from workbench.muscles.fibres import fit_radius, from_node_bundles

    mesh = Mesh(np.asarray(model.mesh.nodes, dtype=np.float64) * 1e3, model.mesh.cells)
    point_set = from_node_bundles(model.bundles, mesh.nodes, radius=1.0)
    bundles = []
    for b, fb in zip(model.bundles, point_set.bundles):
        r = fit_radius(mesh, fb, b.elements) if len(b.elements) else fb.radius
        bundles.append(replace(fb, radius=float(r)))
    editor = FibreEditor(mesh, MuscleSet(tuple(bundles)), mesh_path)
    _ = editor.membership
    att = [model.attachments[k] for k in HELD if k in model.attachments]
    fixed = np.unique(np.concatenate(att)) if att else np.zeros(0, dtype=np.int64)
    return EditableModel(mesh, quality_table(mesh), editor, fixed.astype(np.int64), _typical_size(mesh),
                         boundary_triangles(mesh), {}, None, dict(model.material))


def load_editable(spec: str) -> EditableModel:
    """An editable model by name: ``builtin`` (the generic model), ``artisynth:PATH`` (an ArtiSynth
    import), a subject model folder (``workbench mesh subject --out``) or a model folder
    (``workbench model builtin --out``, ``workbench import artisynth --out``)."""
    from workbench.meshing.subject import SubjectModel, load_generic

    if spec in ("builtin", "generic", "default") or spec.startswith("artisynth:"):
        return from_tongue_model(load_generic("builtin" if not spec.startswith("artisynth:") else spec))
    p = Path(spec)
    if (p / "subject.json").is_file():
        return from_subject(SubjectModel.load(p))
    if (p / "model.json").is_file():
        from workbench.anatomy.model import TongueJawModel

        return from_tongue_model(TongueJawModel.load(p))
    raise InputError("not a model: give 'builtin', 'artisynth:PATH', a subject folder or a model folder", spec)
