"""Subject-specific FE tongue models (thesis 3.1): from a segmented tongue surface to a simulatable model.

Pipeline (:func:`build_subject_model`), every geometric step in millimetres:

1. target: the segmented surface (mm); dense surfaces (marching-cube output) are resampled to a smooth
   surface of about ``resample_mm`` vertex spacing (signed distance on a grid, zero level set), so the
   closest-point queries of the registration stay cheap. The deviation is reported.
2. FEmesh: :func:`workbench.meshing.mixed.mesh_surface` of the target at the chosen element size.
3. FEreg: the generic tongue (its elements only; nodes outside every element, such as the styloid points,
   follow the similarity alignment) registered to the target with
   :func:`workbench.meshing.registration.register_mesh`, one lattice iteration per call, coarse to fine;
   after each iteration a node move that would leave an element with a scaled Jacobian below
   ``min_quality`` is shortened (so every Jacobian stays positive), then
   :func:`~workbench.meshing.registration.repair_mesh` restores JR >= 1/30 with at most 50 steps of at
   most 0.1 mm, moving only the nodes within two rings of the elements that need it.
4. Muscles: bundles of FEreg transferred to FEmesh by the queue rule with the interdigitation matrix
   (:func:`workbench.muscles.transfer.transfer_bundles`), and by the fixed-distance rule for comparison;
   fibres copied as point polylines (:class:`~workbench.muscles.fibres.MuscleSet`) and snapped to FEmesh
   nodes for point-to-point fibres; attachments to the nearest FEmesh nodes; exciters (bundles, sides,
   functional segments) carried over element by element from FEreg.
5. Bones, jaw muscles, TMJ and landmarks of the generic model follow the similarity alignment.

The result is a :class:`SubjectModel`: a :class:`~workbench.anatomy.model.TongueJawModel` in SI units
(the one conversion mm -> m happens in :func:`assemble`), the registered generic mesh (mm), the muscle set
(m) and the report. It is saved as a folder (``subject.json`` with ``"format": "workbench.subject_model"``,
``"version": 1``; ``model/``, ``registered.npz``, ``muscles.json``) and built into an FE model with
:meth:`SubjectModel.build` (continuum bundles or point-to-point fibres, attachments fixed or coupled).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from workbench.anatomy.model import RigidBodySpec, TMJSpec, TongueJawModel
from workbench.errors import FormatError, InputError
from workbench.fem.mesh import Mesh
from workbench.meshing.mixed import MeshingResult, MeshTopology, mesh_surface, node_neighbours
from workbench.meshing.quality import (
    QualityRow,
    corner_jacobians,
    format_quality_table,
    jacobian_ratio,
)
from workbench.meshing.registration import (
    apply_transform,
    register_mesh,
    repair_mesh,
    symmetric_surface_distance,
)
from workbench.muscles.bundles import Bundle, Exciter, ExciterTarget
from workbench.muscles.fibres import MuscleSet, fit_radius, from_node_bundles, membership
from workbench.muscles.transfer import (
    TransferResult,
    element_centroids,
    transfer_attachments,
    transfer_bundles,
)
from workbench.outputs import write_atomic
from workbench.types import FloatArray, IntArray, StrPath

log = logging.getLogger(__name__)

FORMAT = "workbench.subject_model"
VERSION = 1
MM = 1e-3  #: metres per millimetre (the one conversion of the pipeline)

Progress = Callable[[float, str], None]


@dataclass(frozen=True)
class SubjectOptions:
    """Parameters of :func:`build_subject_model` (lengths in mm).

    element_size: FEmesh element size. min_fill: meshing's cell removal threshold; None (default) picks
        it from the element size (:func:`default_min_fill`: 0.5 up to 6 mm, where it gives tetrahedra
        of the thesis' quality, 0.3 above, where 0.5 leaves too few cells for a faithful response).
    lattice_divisions: registration lattice spacings as fractions 1/d of the target's extent, coarse to fine.
    iterations: closest-point iterations per lattice. smoothness: membrane weight of the registration.
    min_quality: smallest scaled Jacobian a registration move may leave (> 0 keeps every Jacobian positive).
    resample_mm: vertex spacing of the resampled target; surfaces with at most ``max_target_faces``
        faces are used as they are.
    fixed_distance: threshold of the fixed-distance comparison rule (default: the element size).
    mirror_average: when the generic tongue is left-right symmetric, register it to the target and to the
        target's mirror image and average the two (see :func:`register_generic`); twice the registration
        time, and a symmetric target gets symmetric bundles and fibres.
    """

    element_size: float = 5.0
    min_fill: float | None = None
    lattice_divisions: tuple[float, ...] = (2.0, 4.0, 8.0, 16.0)
    iterations: int = 4
    smoothness: float = 0.05
    min_quality: float = 0.3
    resample_mm: float = 1.5
    max_target_faces: int = 20000
    fixed_distance: float | None = None
    mirror_average: bool = True

    def check(self) -> None:
        if not (np.isfinite(self.element_size) and self.element_size > 0):
            raise InputError(f"element size must be positive, got {self.element_size}", "element_size")
        if not self.lattice_divisions or any(d <= 0 for d in self.lattice_divisions):
            raise InputError("lattice divisions must be positive numbers", "lattice_divisions")
        if self.iterations < 1:
            raise InputError(f"iterations must be >= 1, got {self.iterations}", "iterations")
        if not 0.0 < self.min_quality < 1.0:
            raise InputError(f"min_quality must be in (0, 1), got {self.min_quality}", "min_quality")
        if not self.resample_mm > 0:
            raise InputError(f"resample spacing must be positive, got {self.resample_mm}", "resample_mm")
        if self.fixed_distance is not None and not self.fixed_distance > 0:
            raise InputError(f"fixed distance must be positive, got {self.fixed_distance}", "fixed_distance")


FINE_ELEMENT_MM = 6.0
"""Largest element size (mm) meshed with the stricter cell removal threshold of :func:`default_min_fill`."""


def default_min_fill(element_size: float) -> float:
    """Cell removal threshold (inside fraction, 0..1) for an element size in mm.

    0.5 up to :data:`FINE_ELEMENT_MM`: boundary cells less than half inside are dropped and the surface is
    reached by the conforming tetrahedra, which keeps their mean aspect ratio at the thesis' 2.34-2.47 (Table
    3.1) at 5 mm. 0.3 for coarser meshes, whose few cells must keep the tongue's volume."""
    return 0.5 if element_size <= FINE_ELEMENT_MM else 0.3


# ----------------------------------------------------------------------------------------------- target
def resample_surface(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> tuple[FloatArray, IntArray]:
    """A smooth closed surface through the zero level of the signed distance to a closed surface.

    Parameters
    ----------
    vertices: (n, 3) float, mm; faces: (m, 3) int, closed. spacing: grid step (mm), about the new vertex spacing.

    Returns
    -------
    (vertices (k, 3) float mm, faces (l, 3) int), watertight with outward normals.
    """
    import trimesh
    from skimage.measure import marching_cubes

    from workbench.geometry import inside_grid

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tm = trimesh.Trimesh(v, f, process=False)
    n_samples = int(min(2_000_000, max(len(v), tm.area / (0.25 * spacing) ** 2)))
    pts = np.vstack([v, tm.sample(n_samples, seed=0)]) if n_samples > len(v) else v
    lo = v.min(axis=0) - 2 * spacing
    shape = tuple(int(s) + 1 for s in np.ceil((v.max(axis=0) + 2 * spacing - lo) / spacing))
    step = np.full(3, float(spacing))
    inside = inside_grid(v, f, lo, step, shape)  # type: ignore[arg-type]
    grid = lo + step * np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).reshape(-1, 3)
    cap = 3.0 * spacing
    d, _ = cKDTree(pts).query(grid, distance_upper_bound=cap)
    d = np.minimum(d, cap).reshape(shape)
    sdf = np.where(inside, d, -d)
    mv, mf, _, _ = marching_cubes(sdf, 0.0, spacing=(float(spacing),) * 3)
    out = trimesh.Trimesh(mv + lo, mf, process=True)
    if out.volume < 0:
        out.invert()
    return np.asarray(out.vertices, dtype=np.float64), np.asarray(out.faces, dtype=np.int64)


def prepare_target(vertices: np.ndarray, faces: np.ndarray, options: SubjectOptions) -> tuple[FloatArray, IntArray, float]:
    """The registration target and its mean deviation from the input surface (mm; 0 if used as is)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
        raise InputError("the surface must be (n, 3) vertices and (m, 3) triangles", "surface")
    if not np.all(np.isfinite(v)) or f.min() < 0 or f.max() >= len(v):
        raise InputError("the surface has non-finite vertices or faces outside its vertices", "surface")
    if len(f) <= options.max_target_faces:
        return v, f, 0.0
    rv, rf = resample_surface(v, f, options.resample_mm)
    from workbench.geometry import SurfaceLocator

    sub = rv[:: max(1, len(rv) // 2000)]
    _, dev, _ = SurfaceLocator(v, f).closest(sub)
    return rv, rf, float(np.mean(dev))


# ----------------------------------------------------------------------------------------------- FEreg
@dataclass
class GuardedRegistration:
    """FEreg and the figures of its registration (mm)."""

    mesh: Mesh  #: registered generic tongue (elements of the generic model, nodes in elements only)
    similarity: FloatArray  #: (4, 4) total similarity alignment, generic mm -> target mm
    surface_distance_mean: float
    surface_distance_max: float
    distance_before_repair: float
    repair_steps: int
    repair_motion_max: float  #: largest node motion of the repair, mm
    min_jacobian_ratio: float
    mean_jacobian_ratio: float
    min_corner_jacobian: float
    shortened_moves: int  #: node moves shortened so no element inverts
    history: list[dict[str, float]] = field(default_factory=list)


def _bad_elements(mesh: Mesh, jr_min: float) -> IntArray:
    """Global indices of elements with a non-positive corner Jacobian or (non-tet) JR < jr_min."""
    out, start = [], 0
    for t, conn in mesh.cells.items():
        bad = corner_jacobians(mesh.nodes, conn, t).min(axis=1) <= 0
        if t != "tet4":
            bad |= jacobian_ratio(mesh.nodes, conn, t) < jr_min
        out.append(np.flatnonzero(bad) + start)
        start += len(conn)
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


def _elastic_passes(
    mesh: Mesh,
    topo: MeshTopology,
    tv: FloatArray,
    tf: IntArray,
    options: SubjectOptions,
    landmarks: tuple[np.ndarray, np.ndarray] | None,
    report: Progress,
) -> tuple[Mesh, FloatArray, int, list[dict[str, float]]]:
    """The coarse-to-fine registration iterations, every move shortened to keep the elements valid.

    Returns (registered mesh, total similarity (4, 4), shortened moves, per-iteration history)."""
    extent = float(np.max(tv.max(axis=0) - tv.min(axis=0)))
    movable = np.ones(mesh.n_nodes, dtype=bool)
    current = mesh
    total = np.eye(4)
    shortened = 0
    history: list[dict[str, float]] = []
    n_steps = len(options.lattice_divisions) * options.iterations
    k = 0
    for level, div in enumerate(options.lattice_divisions):
        spacing = extent / div
        for it in range(options.iterations):
            res = register_mesh(current, tv, tf, landmarks=landmarks if k == 0 else None, spacings=(spacing,),
                                iterations=1, smoothness=options.smoothness, repair=False)
            start = apply_transform(res.similarity, current.nodes)
            total = res.similarity @ total
            moved = topo.move_valid(start, res.mesh.nodes, movable, min_quality=options.min_quality)
            short = np.linalg.norm(moved - res.mesh.nodes, axis=1) > 1e-9 * extent
            shortened += int(short.sum())
            current = current.with_nodes(moved)
            k += 1
            history.append({"level": level, "spacing": spacing, "iteration": it,
                            "mean_distance": res.surface_distance_mean, "shortened": float(short.sum())})
            report(k / n_steps, f"registration: lattice {spacing:.1f} mm, iteration {it + 1}")
    return current, total, shortened, history


def canonical_surface(vertices: np.ndarray, faces: np.ndarray, scale: float = 1.0) -> tuple[FloatArray, IntArray]:
    """The same triangle surface with its vertices sorted by position (x, y, z, rounded to 1e-9 ``scale``)
    and its faces rotated to start at their smallest vertex and sorted: two listings of one surface (for
    example a symmetric surface and its mirror image) become the same arrays."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    q = np.round(v / (1e-9 * scale))
    order = np.lexsort((q[:, 2], q[:, 1], q[:, 0]))
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    g = inv[f]
    start = np.argmin(g, axis=1)
    g = np.take_along_axis(g, (start[:, None] + np.arange(3)[None]) % 3, axis=1)
    g = g[np.lexsort((g[:, 2], g[:, 1], g[:, 0]))]
    return v[order], g


def _mirror_matrix(plane_x: float) -> FloatArray:
    """(4, 4) reflection in the plane x = ``plane_x``."""
    m = np.eye(4)
    m[0, 0], m[0, 3] = -1.0, 2.0 * plane_x
    return m


def _nearest_similarity(t: np.ndarray) -> FloatArray:
    """(4, 4) the similarity (scale x rotation, translation) nearest an affine map (polar factor)."""
    u, _, vt = np.linalg.svd(t[:3, :3])
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    out = np.eye(4)
    out[:3, :3] = np.cbrt(abs(np.linalg.det(t[:3, :3]))) * r
    out[:3, 3] = t[:3, 3]
    return out


@dataclass(frozen=True)
class MirrorAverage:
    """Mirror averaging of the registration: ``partner`` (n,) the mirror twin of each generic node about
    x = ``generic_plane_x``; the target is mirrored about x = ``target_plane_x``."""

    partner: IntArray
    generic_plane_x: float
    target_plane_x: float


def register_generic(
    mesh: Mesh,
    target_vertices: np.ndarray,
    target_faces: np.ndarray,
    options: SubjectOptions,
    *,
    landmarks: tuple[np.ndarray, np.ndarray] | None = None,
    progress: Progress | None = None,
    mirror: MirrorAverage | None = None,
) -> GuardedRegistration:
    """Register ``mesh`` (mm, every node in an element) to the target surface, keeping elements valid.

    With ``mirror`` (a left-right symmetric generic mesh), the registration runs twice: on the target and
    on its mirror image; the second result is mirrored back with its nodes exchanged for their twins,
    and the node positions (and the similarity) of the two are averaged. The registration's own
    left-right bias cancels, so a symmetric target gets an exactly symmetric FEreg.
    """
    import trimesh

    report = progress or (lambda frac, msg: None)
    tv = np.asarray(target_vertices, dtype=np.float64)
    tf = np.asarray(target_faces, dtype=np.int64)
    extent = float(np.max(tv.max(axis=0) - tv.min(axis=0)))
    if mirror is not None:
        # the same listing for the target and its mirror image when they are the same surface
        tv, tf = canonical_surface(tv, tf, extent)
    order = None
    if mirror is not None:
        from workbench.meshing.mixed import mirror_order

        order = mirror_order(mesh.nodes, mirror.generic_plane_x, extent)
    topo = MeshTopology(mesh.n_nodes, mesh.cells, order=order)
    share = 0.9 if mirror is None else 0.45
    current, total, shortened, history = _elastic_passes(
        mesh, topo, tv, tf, options, landmarks, lambda fr, msg: report(share * fr, msg))
    if mirror is not None:
        from workbench.meshing.symmetry import mirror_points

        mt, mf = canonical_surface(mirror_points(tv, mirror.target_plane_x), tf[:, ::-1], extent)
        ml = None
        if landmarks is not None:
            ml = (mirror_points(np.asarray(landmarks[0], dtype=np.float64), mirror.generic_plane_x),
                  mirror_points(np.asarray(landmarks[1], dtype=np.float64), mirror.target_plane_x))
        other, total2, short2, hist2 = _elastic_passes(
            mesh, topo, mt, mf, options, ml,
            lambda fr, msg: report(0.45 + 0.45 * fr, f"mirrored {msg}"))
        back = mirror_points(other.nodes[mirror.partner], mirror.target_plane_x)
        mean = 0.5 * (current.nodes + back)
        if min(float(corner_jacobians(mean, c, t).min()) for t, c in mesh.cells.items()) <= 0:
            # the mean of two valid meshes may fold somewhere: go there only as far as stays valid
            mean = topo.move_valid(current.nodes, mean, np.ones(mesh.n_nodes, dtype=bool), min_quality=1e-3)
        current = current.with_nodes(mean)
        t2 = _mirror_matrix(mirror.target_plane_x) @ total2 @ _mirror_matrix(mirror.generic_plane_x)
        total = _nearest_similarity(0.5 * (total + t2))
        shortened += short2
        history += [{**h, "mirrored": 1.0} for h in hist2]
    target = trimesh.Trimesh(tv, tf, process=False)
    before, _ = symmetric_surface_distance(current, target)
    # repair where needed: nodes within two rings of the elements below JR 1/30 (or inverted)
    jr_min = 1.0 / 30.0
    bad = _bad_elements(current, jr_min)
    steps, motion = 0, 0.0
    if len(bad):
        report(0.92, f"repair of {len(bad)} elements")
        conn_all = [c for c in current.cells.values()]
        rows = np.concatenate([np.repeat(np.arange(len(c)), c.shape[1]) + sum(len(x) for x in conn_all[:i])
                               for i, c in enumerate(conn_all)])
        nodes_of = np.concatenate([c.ravel() for c in conn_all])
        free = np.zeros(current.n_nodes, dtype=bool)
        free[nodes_of[np.isin(rows, bad)]] = True
        rings = node_neighbours(current.n_nodes, current.cells)
        for _ in range(2):
            idx = np.flatnonzero(free)
            free[np.concatenate([rings[i] for i in idx])] = True
        repaired, steps = repair_mesh(current, fixed=~free)
        motion = float(np.linalg.norm(repaired.nodes - current.nodes, axis=1).max())
        current = repaired
    dmean, dmax = symmetric_surface_distance(current, target)
    jr = np.concatenate([jacobian_ratio(current.nodes, c, t) for t, c in current.cells.items() if t != "tet4"])
    jmin = min(float(corner_jacobians(current.nodes, c, t).min()) for t, c in current.cells.items())
    report(1.0, "registration done")
    return GuardedRegistration(current, total, dmean, dmax, before, steps, motion, float(jr.min()), float(jr.mean()),
                               jmin, shortened, history)


# ----------------------------------------------------------------------------------------------- transfer
def _element_node_rows(mesh: Mesh) -> list[np.ndarray]:
    return [row for c in mesh.cells.values() for row in c]


def _snap_fibres(fibres: list[FloatArray], tree: cKDTree) -> list[IntArray]:
    """Node polylines: every fibre point to its nearest node, repeated nodes merged; < 2 nodes dropped."""
    out = []
    for f in fibres:
        idx = tree.query(f)[1]
        keep = np.concatenate([[True], idx[1:] != idx[:-1]])
        idx = idx[keep]
        if len(idx) >= 2:
            out.append(idx.astype(np.int64))
    return out


def _carry_exciters(
    generic: TongueJawModel,
    reg_cent: FloatArray,
    new_bundles: dict[str, Bundle],
    new_nodes: FloatArray,
    new_cent: FloatArray,
) -> tuple[Exciter, ...]:
    """Exciters of the generic model on the subject's bundles.

    An exciter target that drives part of a bundle (a functional segment) keeps the subject elements whose
    nearest element of the same bundle in FEreg belongs to that part; fibre segments follow the element
    nearest to their midpoint. Jaw-muscle targets are copied.
    """
    gen = {b.name: b for b in generic.bundles}
    owner: dict[str, IntArray] = {}  # bundle -> for each new element position, the nearest generic position
    seg_owner: dict[str, IntArray] = {}  # bundle -> for each new fibre segment, the new element position
    for name, nb in new_bundles.items():
        gb = gen[name]
        if len(nb.elements) and len(gb.elements):
            owner[name] = cKDTree(reg_cent[gb.elements]).query(new_cent[nb.elements])[1]
        else:
            owner[name] = np.zeros(len(nb.elements), dtype=np.int64)
        segs = nb.segments()
        if len(segs) and len(nb.elements):
            mids = new_nodes[segs].mean(axis=1)
            seg_owner[name] = cKDTree(new_cent[nb.elements]).query(mids)[1]
        else:
            seg_owner[name] = np.zeros(len(segs), dtype=np.int64)
    out = []
    for ex in generic.exciters:
        targets = []
        for t in ex.targets:
            if t.name not in new_bundles:
                targets.append(t)  # a jaw muscle
                continue
            if t.elements is None:
                targets.append(ExciterTarget(t.name, None, None, t.weight))
                continue
            pos = np.flatnonzero(np.isin(owner[t.name], t.elements))
            seg = np.flatnonzero(np.isin(seg_owner[t.name], pos))
            if len(pos):
                targets.append(ExciterTarget(t.name, pos, seg, t.weight))
        if targets:
            out.append(Exciter(ex.name, tuple(targets), ex.kind, ex.description))
    return tuple(out)


def _compact(mesh: Mesh) -> tuple[Mesh, IntArray, IntArray]:
    """The mesh restricted to nodes used by elements; (mesh, used node ids, loose node ids)."""
    used = np.zeros(mesh.n_nodes, dtype=bool)
    for c in mesh.cells.values():
        used[c.ravel()] = True
    remap = -np.ones(mesh.n_nodes, dtype=np.int64)
    remap[used] = np.arange(int(used.sum()))
    cells = {t: remap[c] for t, c in mesh.cells.items()}
    return Mesh(mesh.nodes[used], cells), np.flatnonzero(used), np.flatnonzero(~used)


def compact_mesh(mesh: Mesh) -> tuple[Mesh, IntArray, IntArray]:
    """The mesh restricted to nodes used by elements; (mesh, used node ids, loose node ids)."""
    return _compact(mesh)


def _map_body(b: RigidBodySpec, sim_m: np.ndarray, scale: float) -> RigidBodySpec:
    """A rigid body moved by the similarity ``sim_m`` (metres): mass x s^3, inertia x s^5."""
    r = sim_m[:3, :3] / scale
    return RigidBodySpec(b.name, apply_transform(sim_m, b.vertices), b.faces, b.mass * scale**3, apply_transform(sim_m, b.com[None])[0],
                         scale**5 * r @ b.inertia @ r.T, b.fixed)


# ----------------------------------------------------------------------------------------------- model
@dataclass
class SubjectReport:
    """Figures of one pipeline run (lengths in mm, times in s)."""

    quality: list[QualityRow]
    mesh_stats: dict[str, float]
    registration: dict[str, float]
    transfer: dict[str, dict[str, float]]
    attachments: dict[str, dict[str, float]]
    timings: dict[str, float]
    target: dict[str, float]

    def to_json(self) -> dict[str, Any]:
        return {
            "quality": [r.__dict__ for r in self.quality],
            "mesh_stats": self.mesh_stats,
            "registration": self.registration,
            "transfer": self.transfer,
            "attachments": self.attachments,
            "timings": self.timings,
            "target": self.target,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> SubjectReport:
        return cls([QualityRow(**r) for r in d["quality"]], d["mesh_stats"], d["registration"], d["transfer"],
                   d["attachments"], d["timings"], d.get("target", {}))

    def format(self) -> str:
        """Plain-text report: quality table, registration, transfer checks."""
        r, lines = self.registration, []
        lines.append("FEmesh quality (thesis Table 3.1 form)")
        lines.append(format_quality_table(self.quality))
        lines.append("")
        lines.append("FEreg registration")
        lines.append(f"  surface distance: mean {r['surface_distance_mean']:.3f} mm, max {r['surface_distance_max']:.3f} mm "
                     f"(before repair: mean {r['distance_before_repair']:.3f} mm)")
        lines.append(f"  repair: {int(r['repair_steps'])} steps (max node motion {r['repair_motion_max']:.3f} mm); "
                     f"min JR {r['min_jacobian_ratio']:.3f}, mean JR {r['mean_jacobian_ratio']:.3f}, "
                     f"min corner Jacobian {r['min_corner_jacobian']:.3g} mm^3")
        lines.append(f"  moves shortened to keep every Jacobian positive: {int(r['shortened_moves'])}")
        if self.target.get("resampled"):
            lines.append(f"  target resampled to {int(self.target['vertices'])} vertices "
                         f"(mean deviation {self.target['deviation_mm']:.3f} mm)")
        lines.append("")
        lines.append("Muscle transfer          overlaps  holes  unassigned")
        for rule, t in self.transfer.items():
            label = "queue rule" if rule == "queue" else f"fixed distance {t['fixed_distance']:.1f} mm"
            lines.append(f"  {label:<22} {int(t['overlaps']):>8} {int(t['holes']):>6} {int(t['unassigned']):>11}")
        lines.append("")
        lines.append("Attachments (nearest nodes)")
        for body, a in self.attachments.items():
            lines.append(f"  {body:<9} {int(a['nodes']):>4} nodes, {int(a['wrong_side'])} nearer another bone, "
                         f"max distance to FEreg attachment {a['max_distance_mm']:.2f} mm")
        return "\n".join(lines)


@dataclass(frozen=True, eq=False)
class SubjectModel:
    """A subject-specific tongue model.

    model: :class:`TongueJawModel` in SI (metres) on FEmesh, nodes in elements first, then the loose
        points of the generic model (styloid) as extra nodes.
    registered: FEreg, the registered generic mesh (mm).
    muscles: fibres as point polylines (m) with capture radii fitted to the transferred bundles.
    report: :class:`SubjectReport`.
    metadata: provenance (surface path, generic source, options).
    """

    model: TongueJawModel
    registered: Mesh
    muscles: MuscleSet
    report: SubjectReport
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def mesh_mm(self) -> Mesh:
        """FEmesh in mm (with the loose extra nodes)."""
        return self.model.mesh.with_nodes(self.model.mesh.nodes / MM)

    def build(self, *, muscles: str = "continuum", bones: str = "fixed") -> tuple[object, Any]:
        """The FE model (``workbench.fem.FEModel``) and its handles (see :func:`workbench.anatomy.build.build_fe`).

        ``muscles="continuum"``: Blemker bundles with per-element directions from the fibres;
        ``"fibres"``: point-to-point forces along the fibres' node polylines. ``bones="fixed"``: attachment
        nodes fixed (thesis forward tests); ``"coupled"``: mandible and hyoid rigid bodies.
        """
        from workbench.anatomy.build import build_fe

        usable = tuple(b for b in self.model.bundles if len(b.elements) and b.n_fibres)
        model = self.model if len(usable) == len(self.model.bundles) else _without_bundles(self.model, usable)
        return build_fe(model, bones=bones, muscles=muscles)

    def with_muscles(self, muscles: MuscleSet) -> SubjectModel:
        """The model with bundles recomputed from edited fibres (membership by the queue rule)."""
        mesh = self.model.mesh
        mem = membership(mesh, muscles)
        tree = cKDTree(mesh.nodes)
        bundles = []
        for fb in muscles.bundles:
            bundles.append(Bundle(fb.name, mem.elements[fb.name], tuple(_snap_fibres(list(fb.fibres), tree)),
                                  fb.max_force))
        from workbench.muscles.segments import build_exciters, functional_segments, segment_fibres

        conn = _element_node_rows(mesh)
        cent = element_centroids(mesh)
        segs = functional_segments(bundles, mesh.nodes, cent, self.model.attachments.get("mandible"))
        seg_f: dict[str, dict[str, np.ndarray]] = {}
        for b in bundles:
            parts = {s: p[b.name] for s, p in segs.items() if b.name in p}
            for s, pos in parts.items():
                seg_f.setdefault(s, {})[b.name] = segment_fibres(b, conn, pos, parts, mesh.nodes, cent)
        exciters = build_exciters(bundles, self.model.active_jaw_muscles, segs, seg_f)
        model = replace(self.model, bundles=tuple(bundles), exciters=tuple(exciters))
        return replace(self, model=model, muscles=muscles)

    # -------------------------------------------------------------------------------- files
    def save(self, directory: StrPath) -> Path:
        """Write the model folder (``subject.json``, ``model/``, ``registered.npz``, ``muscles.json``)."""
        from workbench.meshing.export import save_mesh_npz

        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        self.model.save(out / "model")
        save_mesh_npz(self.registered, out / "registered.npz")
        self.muscles.save(out / "muscles.json")
        doc = {"format": FORMAT, "version": VERSION, "units": {"model": "SI (m)", "registered": "mm",
                                                              "muscles": "m", "report": "mm, s"},
               "report": self.report.to_json(), "metadata": self.metadata}
        write_atomic(out / "subject.json", json.dumps(doc, indent=1).encode())
        return out

    @classmethod
    def load(cls, directory: StrPath) -> SubjectModel:
        from workbench.meshing.export import load_mesh

        d = Path(directory)
        j = d / "subject.json"
        if not j.is_file():
            raise FormatError("not a subject model folder (no subject.json)", d)
        try:
            doc = json.loads(j.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise FormatError(f"cannot parse: {exc}", j) from None
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise FormatError(f"format must be {FORMAT!r}", j)
        if doc.get("version") != VERSION:
            raise FormatError(f"version {doc.get('version')!r} is not supported (expected {VERSION})", j)
        try:
            report = SubjectReport.from_json(doc["report"])
        except (KeyError, TypeError) as exc:
            raise FormatError(f"malformed report: {exc}", j) from None
        return cls(TongueJawModel.load(d / "model"), load_mesh(d / "registered.npz"), MuscleSet.load(d / "muscles.json"),
                   report, doc.get("metadata", {}))

    def export(self, directory: StrPath, stem: str = "subject") -> dict[str, Path]:
        """VTU (mm, bundles as cell data) and FEBio ``.feb`` (m, bundles as element sets) of FEmesh."""
        from workbench.meshing.export import write_feb, write_vtu

        out = Path(directory)
        mesh = self.mesh_mm
        data = bundle_cell_data(mesh, self.model.bundles)
        jr = np.concatenate([jacobian_ratio(mesh.nodes, c, t) for t, c in mesh.cells.items()])
        data["jacobian_ratio"] = jr
        vtu = write_vtu(mesh, out / f"{stem}.vtu", data)
        mat = self.model.material
        feb = write_feb(self.model.mesh, out / f"{stem}.feb",
                        element_sets={b.name: b.elements for b in self.model.bundles if len(b.elements)},
                        node_sets={k: v for k, v in self.model.attachments.items() if len(v)},
                        material={k: v for k, v in mat.items() if k in ("c10", "c01", "c11", "c20", "c02", "kappa",
                                                                         "bulk_log", "density")},
                        title=f"subject model {self.model.name}")
        return {"vtu": vtu, "feb": feb}


def bundle_cell_data(mesh: Mesh, bundles: tuple[Bundle, ...] | list[Bundle]) -> dict[str, np.ndarray]:
    """Cell data: ``bundle_<name>`` (0/1 per element), ``bundle`` (index of the first bundle or -1) and
    ``bundle_count`` (number of bundles per element)."""
    n = mesh.n_elements
    first = -np.ones(n, dtype=np.int64)
    count = np.zeros(n, dtype=np.int64)
    out: dict[str, np.ndarray] = {}
    for i, b in enumerate(bundles):
        m = np.zeros(n, dtype=np.int64)
        m[b.elements] = 1
        out[f"bundle_{b.name}"] = m
        first[(first < 0) & (m > 0)] = i
        count += m
    out["bundle"] = first
    out["bundle_count"] = count
    return out


def _without_bundles(model: TongueJawModel, keep: tuple[Bundle, ...]) -> TongueJawModel:
    names = {b.name for b in keep}
    exc = []
    for e in model.exciters:
        t = tuple(x for x in e.targets if x.name in names or x.name not in {b.name for b in model.bundles})
        if t:
            exc.append(Exciter(e.name, t, e.kind, e.description))
    return replace(model, bundles=keep, exciters=tuple(exc))


def load_generic(spec: str = "builtin") -> TongueJawModel:
    """``"builtin"`` (the built-in generic model) or ``"artisynth:PATH"`` (ArtiSynth import)."""
    if spec == "builtin":
        from workbench.anatomy.generic import default_model

        return default_model()
    if spec.startswith("artisynth:"):
        from workbench.anatomy.artisynth import import_artisynth

        return import_artisynth(spec.split(":", 1)[1])
    raise InputError(f"unknown generic model {spec!r}; use 'builtin' or 'artisynth:PATH'", "--generic")


def build_subject_model(
    vertices: np.ndarray,
    faces: np.ndarray,
    generic: TongueJawModel,
    options: SubjectOptions | None = None,
    *,
    name: str = "subject",
    landmarks: tuple[np.ndarray, np.ndarray] | None = None,
    progress: Progress | None = None,
) -> SubjectModel:
    """The whole pipeline (see the module docstring).

    Parameters
    ----------
    vertices: (n, 3) float, closed segmented tongue surface, mm, RAS+; faces: (m, 3) int.
    generic: the generic model (SI, RAS+), e.g. :func:`load_generic`.
    options: :class:`SubjectOptions`.
    landmarks: optional (generic points (k, 3) mm, subject points (k, 3) mm) for the initial alignment.
    progress: ``progress(fraction 0..1, message)``, called from the calling thread with non-decreasing
        fractions; an exception raised by it aborts the run (nothing is written).

    Returns
    -------
    :class:`SubjectModel`; its ``report`` holds the quality table, registration and transfer figures.
    """
    opt = options or SubjectOptions()
    opt.check()
    report = progress or (lambda frac, msg: None)
    timings: dict[str, float] = {}

    def stage(lo: float, hi: float) -> Progress:
        return lambda frac, msg: report(lo + (hi - lo) * frac, msg)

    t0 = time.perf_counter()
    report(0.0, "target surface")
    tv, tf, deviation = prepare_target(vertices, faces, opt)
    timings["target"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    fill = default_min_fill(opt.element_size) if opt.min_fill is None else opt.min_fill
    meshed: MeshingResult = mesh_surface(tv, tf, opt.element_size, min_fill=fill, progress=stage(0.02, 0.2))
    timings["meshing"] = time.perf_counter() - t0
    femesh = meshed.mesh

    # generic tongue in mm, without the loose points
    gen_mm = generic.mesh.with_nodes(generic.mesh.nodes / MM)
    tongue, used, loose = _compact(gen_mm)
    t0 = time.perf_counter()
    mirror = None
    if opt.mirror_average:
        from workbench.meshing.symmetry import mirror_partners

        g_plane = 0.5 * float(tongue.nodes[:, 0].min() + tongue.nodes[:, 0].max())
        size = float(np.cbrt(np.prod(np.ptp(tongue.nodes, axis=0)) / max(tongue.n_elements, 1)))
        partner = mirror_partners(tongue.nodes, g_plane, tol=1e-3 * size)
        if partner is not None:
            mirror = MirrorAverage(partner, g_plane, 0.5 * float(tv[:, 0].min() + tv[:, 0].max()))
    reg = register_generic(tongue, tv, tf, opt, landmarks=landmarks, progress=stage(0.2, 0.8), mirror=mirror)
    timings["registration"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    report(0.8, "muscle transfer")
    # FEreg node positions for every generic node (loose ones by the similarity)
    reg_all = np.empty_like(gen_mm.nodes)
    reg_all[used] = reg.mesh.nodes
    reg_all[loose] = apply_transform(reg.similarity, gen_mm.nodes[loose])
    reg_full = Mesh(reg_all, generic.mesh.cells)
    queue = transfer_bundles(reg_full, generic.bundles, femesh, rule="queue")
    fixed_d = opt.fixed_distance or opt.element_size
    fixed = transfer_bundles(reg_full, generic.bundles, femesh, rule="fixed", fixed_distance=fixed_d)
    timings["transfer"] = time.perf_counter() - t0

    model, muscles, att_report = assemble(generic, femesh, reg_full, reg.similarity, queue, name=name)
    report(0.97, "checks")
    transfer = {"queue": _transfer_figures(queue, None), "fixed": _transfer_figures(fixed, fixed_d)}
    regd = {k: float(getattr(reg, k)) for k in (
        "surface_distance_mean", "surface_distance_max", "distance_before_repair", "repair_steps", "repair_motion_max",
        "min_jacobian_ratio", "mean_jacobian_ratio", "min_corner_jacobian", "shortened_moves")}
    rep = SubjectReport(meshed.quality, dict(meshed.stats), regd, transfer, att_report, timings,
                        {"resampled": float(deviation > 0), "vertices": float(len(tv)), "deviation_mm": deviation})
    meta = {"generic": generic.name, "options": {k: (list(v) if isinstance(v, tuple) else v)
                                                  for k, v in opt.__dict__.items()}}
    report(1.0, "done")
    return SubjectModel(model, Mesh(reg_all, generic.mesh.cells), muscles, rep, meta)


def _transfer_figures(t: TransferResult, d: float | None) -> dict[str, float]:
    out = {"overlaps": float(t.overlaps), "holes": float(t.holes), "unassigned": float(t.unassigned),
           "empty_bundles": float(sum(1 for b in t.bundles if len(b.elements) == 0))}
    if d is not None:
        out["fixed_distance"] = float(d)
    return out


def assemble(
    generic: TongueJawModel,
    femesh: Mesh,
    reg_full: Mesh,
    similarity: np.ndarray,
    transfer: TransferResult,
    *,
    name: str = "subject",
) -> tuple[TongueJawModel, MuscleSet, dict[str, dict[str, float]]]:
    """The subject's :class:`TongueJawModel` (SI) from FEmesh (mm), FEreg (mm, all generic nodes) and the transfer.

    Returns (model, muscle set in metres, attachment figures).
    """
    n_el_nodes = femesh.n_nodes
    _, _, loose = _compact(reg_full)
    # nodes: FEmesh, then the generic's loose points (styloid) where FEreg put them
    nodes_mm = np.vstack([femesh.nodes, reg_full.nodes[loose]])
    mesh_m = Mesh(nodes_mm * MM, femesh.cells)
    loose_new = {int(g): n_el_nodes + i for i, g in enumerate(loose)}
    # attachments: nearest FEmesh nodes (tongue nodes), loose ones to their copies
    attachments: dict[str, IntArray] = {}
    att_report: dict[str, dict[str, float]] = {}
    reg_att = {k: v for k, v in generic.attachments.items()}
    for body, nodes in reg_att.items():
        inner = np.array([n for n in nodes if int(n) not in loose_new], dtype=np.int64)
        extra = np.array([loose_new[int(n)] for n in nodes if int(n) in loose_new], dtype=np.int64)
        got = transfer_attachments(reg_full.nodes, inner, femesh) if len(inner) else np.zeros(0, dtype=np.int64)
        attachments[body] = np.unique(np.concatenate([got, extra])).astype(np.int64)
        if len(inner):
            d = cKDTree(reg_full.nodes[inner]).query(femesh.nodes[got])[0]
            att_report[body] = {"nodes": float(len(got)), "max_distance_mm": float(d.max()), "wrong_side": 0.0}
    # the "side" check: every attachment node is nearer its own FEreg attachment set than another bone's
    bodies_inner = {b: np.array([n for n in v if int(n) not in loose_new], dtype=np.int64) for b, v in reg_att.items()}
    bodies_inner = {b: v for b, v in bodies_inner.items() if len(v)}
    for body in att_report:
        mine = femesh.nodes[attachments[body][attachments[body] < n_el_nodes]]
        dist = {b: cKDTree(reg_full.nodes[v]).query(mine)[0] for b, v in bodies_inner.items()}
        others = [dist[b] for b in dist if b != body]
        if others:
            att_report[body]["wrong_side"] = float(np.sum(np.min(others, axis=0) < dist[body]))

    # fibres: point polylines on FEreg (mm) -> metres; node polylines on the subject mesh
    reg_m = reg_full.nodes * MM
    tree = cKDTree(mesh_m.nodes)
    by_name = {b.name: b for b in transfer.bundles}
    bundles: list[Bundle] = []
    fibre_bundles = []
    point_set = from_node_bundles(generic.bundles, reg_m, radius=1.0)
    for gb, fb in zip(generic.bundles, point_set.bundles):
        nb = by_name[gb.name]
        node_fibres = _snap_fibres(list(fb.fibres), tree)
        bundles.append(Bundle(gb.name, nb.elements, tuple(node_fibres), gb.max_force))
        radius = fit_radius(mesh_m, fb, nb.elements) if len(nb.elements) else fb.radius
        fibre_bundles.append(replace(fb, radius=float(radius)))
    muscles = MuscleSet(tuple(fibre_bundles))
    new_by = {b.name: b for b in bundles}
    exciters = _carry_exciters(generic, element_centroids(reg_full), new_by, mesh_m.nodes / MM,
                               element_centroids(Mesh(nodes_mm, femesh.cells)))

    # bones, jaw muscles, TMJ, landmarks: by the similarity (in metres)
    sim_m = similarity.copy()
    sim_m[:3, 3] = similarity[:3, 3] * MM
    scale = float(np.cbrt(np.linalg.det(similarity[:3, :3])))
    bodies = tuple(_map_body(b, sim_m, scale) for b in generic.bodies)
    jaw = tuple(replace(m, origin=apply_transform(sim_m, m.origin[None])[0], insertion=apply_transform(sim_m, m.insertion[None])[0],
                        lopt=m.lopt * scale, lmax=m.lmax * scale) for m in generic.jaw_muscles)
    tmj = None
    if generic.tmj is not None:
        tmj = TMJSpec(generic.tmj.body, apply_transform(sim_m, generic.tmj.condyles), generic.tmj.travel * scale,
                      generic.tmj.drop * scale, generic.tmj.start_angle, generic.tmj.end_angle)
    gnodes = generic.mesh.nodes
    landmarks = {}
    for k, (body, p) in generic.landmarks.items():
        if body == "tongue":
            gi = int(np.argmin(np.linalg.norm(gnodes - p, axis=1)))
            landmarks[k] = (body, mesh_m.nodes[tree.query(reg_m[gi])[1]])
        else:
            landmarks[k] = (body, apply_transform(sim_m, p[None])[0])
    contour = np.zeros(0, dtype=np.int64)
    if len(generic.contour_nodes):
        c = tree.query(reg_m[generic.contour_nodes])[1]
        contour = c[np.concatenate([[True], c[1:] != c[:-1]])].astype(np.int64)
    model = TongueJawModel(
        name=name, mesh=mesh_m, bundles=tuple(bundles), attachments=attachments, bodies=bodies, jaw_muscles=jaw,
        disabled_muscles=generic.disabled_muscles, tmj=tmj, exciters=exciters, landmarks=landmarks,
        contour_nodes=contour, material=dict(generic.material),
        metadata={"source": f"subject model from {generic.name}", "frame": "RAS+, metres",
                  "similarity_mm": similarity.tolist()},
    )
    return model, muscles, att_report


def boundary_surface(mesh: Mesh, scale: float = 1.0 / MM) -> tuple[FloatArray, IntArray]:
    """The outer boundary of a volumetric mesh as a closed triangle surface (compact vertices).

    ``scale`` multiplies the node positions (default metres -> mm, for an FE model's mesh).
    Returns (vertices (k, 3) float, faces (m, 3) int) oriented as the element faces (outward).
    """
    from workbench.meshing.registration import boundary_triangles

    tongue, _, _ = _compact(mesh)
    tris = boundary_triangles(tongue)
    used = np.unique(tris)
    remap = -np.ones(tongue.n_nodes, dtype=np.int64)
    remap[used] = np.arange(len(used))
    v = tongue.nodes[used] * scale
    f = remap[tris]
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        f = f[:, ::-1]
    return v, f
