"""Build an FE model (``workbench.fem``) from a :class:`~workbench.anatomy.model.TongueJawModel`.

What is built
-------------
* Tongue: Mooney-Rivlin (thesis 3.1.4: C10 = 1037 Pa, C20 = 486 Pa, bulk kappa = 100 C10 with a
  (ln J)^2 term, density 1040 kg/m^3, Rayleigh 40 1/s and 0.03 s, activation stiffening 1 + 9 a), mean
  dilatation per element.
* Muscles as ArtiSynth's generic tongue has them (``muscles="fibres"``, the default): point-to-point forces
  along each bundle's fibre segments, constant tension ``a x fmax x w_s`` per segment, with the bundle's
  ``fmax`` spread over its segments by the volume of the elements around each segment
  (``w_s = V_s / sum V``); no continuum muscle stress; the bundle's elements stiffen with activation.
  ``muscles="continuum"`` instead gives each bundle a Blemker fibre stress (sigma_max 1e5 Pa,
  lambda_opt 1.1, lambda* 1.5; thesis values) with per-element directions from the fibres.
* Each bundle is split into as many FE actuators as the exciters need (the classes of segments, or
  elements, driven by the same set of exciters), named ``<bundle>#<k>``; every exciter of the model becomes
  an FE exciter of the same name over those actuators (bundles ``GGP_L``, bilateral ``GGP``, segments
  ``GGa_L`` / ``GGa``, ArtiSynth sub-groups ``artisynth:GGPp``, jaw groups ``AT``, ``jaw_openers``...).
* Bones: ``bones="fixed"`` (thesis 3.1.5 forward tests: attachments fixed, no jaw muscles) fixes the
  nodes attached to the mandible, hyoid and skull; ``bones="coupled"`` (thesis 3.3) makes the mandible
  and hyoid rigid bodies (2000 kg/m^3) carrying their attached nodes, the maxilla fixed, the jaw-hyoid
  Peck muscles between body points and, per condyle, a one-sided TMJ (the condyle stays below the
  articular path of :class:`~workbench.anatomy.model.TMJSpec` and in front of the posterior wall of the
  fossa, as ArtiSynth's jaw model has) and a one-sided bite stop (the lower
  incisor stays below the level of the upper one). Gravity is off. Body damping as ArtiSynth's jaw model
  (mandible 403 N s/m, 1.089 N m s; hyoid 50 N s/m, 0.01 N m s; the FE core treats it implicitly).

Landmarks are tracked as body points (incisors) or nodes (the tongue tip), see :class:`FEHandles`.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from workbench.anatomy.geometry import element_volumes
from workbench.anatomy.model import TongueJawModel
from workbench.errors import InputError
from workbench.muscles.bundles import Bundle
from workbench.types import FloatArray, IntArray

if TYPE_CHECKING:  # pragma: no cover
    from workbench.fem.model import FEModel

log = logging.getLogger(__name__)

#: Body damping (linear N s/m, angular N m s), from ArtiSynth's jaw model.
BODY_DAMPING = {"mandible": (403.0, 1.089), "hyoid": (50.0, 0.01)}


@dataclass
class FEHandles:
    """What :func:`build_fe` made, to drive and measure the FE model.

    Attributes
    ----------
    model: the description it was built from.
    bones: ``"fixed"`` or ``"coupled"``.
    muscles: ``"fibres"`` or ``"continuum"``.
    controls: names accepted by ``set_activations`` / the simulation (exciters, then jaw muscles).
    actuators: bundle name -> FE actuator names it was split into.
    body_names: rigid bodies in the FE model, in order.
    landmark_refs: landmark -> ("node", [index]) | ("body", [body index, local x, y, z]) | ("fixed", xyz).
    body_damping: body -> (linear N s/m, angular N m s), as given to the FE bodies.
    """

    model: TongueJawModel
    bones: str
    muscles: str
    controls: list[str]
    actuators: dict[str, list[str]]
    body_names: list[str]
    landmark_refs: dict[str, tuple[str, np.ndarray]] = field(default_factory=dict)
    body_damping: dict[str, tuple[float, float]] = field(default_factory=dict)

    def landmark_positions(self, fe: Any, state: Any = None) -> dict[str, FloatArray]:
        """Landmark name -> (3,) world position (m) at ``state`` (default the model's current state)."""
        s = fe.state if state is None else state
        out = {}
        for name, (kind, ref) in self.landmark_refs.items():
            if kind == "node":
                out[name] = s.x[int(ref[0])].copy()
            elif kind == "body":
                bi = int(ref[0])
                out[name] = s.body_p[bi] + s.body_R[bi] @ ref[1:]
            else:
                out[name] = np.asarray(ref, dtype=np.float64).copy()
        return out

    def body_transform(self, fe: Any, name: str, state: Any = None) -> tuple[FloatArray, FloatArray]:
        """(R (3, 3), t (3,)) mapping rest world points of body ``name`` to their current position."""
        s = fe.state if state is None else state
        if name not in self.body_names:
            return np.eye(3), np.zeros(3)
        bi = self.body_names.index(name)
        com0 = self.model.body(name).com
        R = s.body_R[bi]
        return R, s.body_p[bi] - R @ com0

    def incisor_gap(self, fe: Any, state: Any = None) -> float:
        """Distance between the upper and lower incisor landmarks, m."""
        p = self.landmark_positions(fe, state)
        if "lower_incisor" not in p or "upper_incisor" not in p:
            raise InputError("the model has no incisor landmarks", "landmarks")
        return float(np.linalg.norm(p["upper_incisor"] - p["lower_incisor"]))


def _segment_weights(bundle: Bundle, elements_of_node: list[list[int]], vol: FloatArray) -> FloatArray:
    """Share of the bundle's max force per fibre segment: the volume of the elements around each segment."""
    segs = bundle.segments()
    w = np.zeros(len(segs))
    for s, (a, b) in enumerate(segs):
        shared = set(elements_of_node[a]) & set(elements_of_node[b])
        around = shared if shared else set(elements_of_node[a]) | set(elements_of_node[b])
        w[s] = float(np.sum(np.abs(vol[list(around)]))) if around else 0.0
    if np.all(w == 0):
        w[:] = 1.0
    w[w == 0] = np.mean(w[w > 0])
    return w / w.sum()


def _segments_in_elements(segs: IntArray, elements: IntArray, conn: list[np.ndarray]) -> IntArray:
    """Positions of the segments whose two nodes both belong to one of ``elements``."""
    hit = np.zeros(len(segs), dtype=bool)
    for e in elements:
        en = conn[int(e)]
        hit |= np.isin(segs[:, 0], en) & np.isin(segs[:, 1], en)
    return np.flatnonzero(hit)


def _target_sets(model: TongueJawModel, conn: list[np.ndarray], by_segments: bool) -> dict[str, dict[str, list[tuple[str, IntArray, float]]]]:
    """bundle -> exciter -> list of (exciter, member positions (segments or bundle elements), weight)."""
    by_name = {b.name: b for b in model.bundles}
    out: dict[str, dict[str, list[tuple[str, IntArray, float]]]] = {b: {} for b in by_name}
    for ex in model.exciters:
        for t in ex.targets:
            if t.name not in by_name:
                continue
            b = by_name[t.name]
            segs = b.segments()
            if by_segments:
                if t.segments is not None:
                    members = t.segments
                elif t.elements is not None:
                    members = _segments_in_elements(segs, b.elements[t.elements], conn)
                else:
                    members = np.arange(len(segs))
            else:
                members = np.arange(len(b.elements)) if t.elements is None else t.elements
            out[t.name].setdefault(ex.name, []).append((ex.name, np.asarray(members, dtype=np.int64), t.weight))
    return out


def _classes(n: int, targets: Mapping[str, list[tuple[str, IntArray, float]]]) -> list[IntArray]:
    """Partition 0..n-1 by the set of exciters that drive each member."""
    sig: list[list[str]] = [[] for _ in range(n)]
    for ex, items in targets.items():
        for _, members, _w in items:
            for m in members:
                if 0 <= m < n and ex not in sig[m]:
                    sig[m].append(ex)
    groups: dict[tuple[str, ...], list[int]] = {}
    for i, s in enumerate(sig):
        groups.setdefault(tuple(sorted(s)), []).append(i)
    return [np.asarray(v, dtype=np.int64) for _, v in sorted(groups.items(), key=lambda kv: kv[1][0])]


def _fibre_directions(bundle: Bundle, nodes: FloatArray, centroids: FloatArray, conn: list[np.ndarray]) -> FloatArray:
    """(k, 3) unit fibre direction per bundle element: mean of the (sign-aligned) fibre segments inside the
    element, else the nearest segment."""
    segs = bundle.segments()
    if len(segs) == 0:
        raise InputError("a continuum bundle needs fibres for its directions", bundle.name)
    d = nodes[segs[:, 1]] - nodes[segs[:, 0]]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    mids = nodes[segs].mean(axis=1)
    out = np.zeros((len(bundle.elements), 3))
    for k, e in enumerate(bundle.elements):
        en = conn[int(e)]
        inside = np.isin(segs[:, 0], en) & np.isin(segs[:, 1], en)
        if inside.any():
            dd = d[inside]
            dd = dd * np.sign(dd @ dd[0])[:, None]
            v = dd.sum(axis=0)
        else:
            v = d[int(np.argmin(np.linalg.norm(mids - centroids[e], axis=1)))]
        out[k] = v / np.linalg.norm(v)
    return out


def build_fe(
    model: TongueJawModel,
    *,
    bones: str = "coupled",
    muscles: str = "fibres",
    material: Mapping[str, float] | None = None,
) -> tuple[FEModel, FEHandles]:
    """Build the FE model.

    Parameters
    ----------
    model: the description. bones: ``"coupled"`` or ``"fixed"``. muscles: ``"fibres"`` or ``"continuum"``.
    material: overrides of ``model.material`` entries (``c10``, ``c20``, ``kappa``, ``density``, ...).

    Returns
    -------
    (``workbench.fem.FEModel``, :class:`FEHandles`).
    """
    from workbench.fem import BlemkerFibre, CurveConstraint, FEModel, MooneyRivlin, RigidBody

    if bones not in ("coupled", "fixed"):
        raise InputError(f"must be 'coupled' or 'fixed', got {bones!r}", "bones")
    if muscles not in ("fibres", "continuum"):
        raise InputError(f"must be 'fibres' or 'continuum', got {muscles!r}", "muscles")
    mat = {**model.material, **(material or {})}
    for key in ("c10", "c20", "kappa", "density"):
        if key not in mat or not np.isfinite(mat[key]) or mat[key] < 0:
            raise InputError(f"material {key} must be a finite number >= 0", "material")
    mesh = model.mesh
    mr = MooneyRivlin(c10=mat["c10"], c20=mat["c20"], kappa=mat["kappa"],
                      bulk="log" if mat.get("bulk_log", 1.0) else "quadratic",
                      stiffening=mat.get("activation_stiffening", 9.0))
    fe = FEModel(mesh, mr, density=mat["density"],
                 rayleigh=(mat.get("rayleigh_mass", 40.0), mat.get("rayleigh_stiffness", 0.03)))
    conn = [row for c in mesh.cells.values() for row in c]
    vol = element_volumes(mesh)
    elements_of_node: list[list[int]] = [[] for _ in range(mesh.n_nodes)]
    for ei, row in enumerate(conn):
        for n in row:
            elements_of_node[int(n)].append(ei)

    # ---- bones
    body_names: list[str] = []
    attached = np.zeros(mesh.n_nodes, dtype=bool)
    if bones == "fixed":
        allatt = np.unique(np.concatenate([v for v in model.attachments.values()] or [np.zeros(0, np.int64)]))
        if len(allatt):
            fe.fix_nodes(allatt)
            attached[allatt] = True
    else:
        for spec in model.bodies:
            fe.add_rigid_body(RigidBody(spec.name, spec.mass, spec.inertia, spec.com, spec.vertices - spec.com,
                                        spec.faces, dynamic=not spec.fixed,
                                        damping=BODY_DAMPING.get(spec.name, (0.0, 0.0))))
            body_names.append(spec.name)
        for bname, nodes in model.attachments.items():
            if len(nodes):
                fe.attach_nodes(nodes, bname)
                attached[nodes] = True
    # nodes in no element (e.g. styloid points) must be held
    in_elem = np.zeros(mesh.n_nodes, dtype=bool)
    for row in conn:
        in_elem[row] = True
    loose = np.flatnonzero(~in_elem & ~attached)
    if len(loose):
        fe.fix_nodes(loose)

    # ---- tongue muscles
    targets = _target_sets(model, conn, muscles == "fibres")
    actuators: dict[str, list[str]] = {}
    exciter_map: dict[str, dict[str, float]] = {}
    cent = np.array([mesh.nodes[row].mean(axis=0) for row in conn])
    for bun in model.bundles:
        segs = bun.segments()
        if muscles == "fibres":
            if len(segs) == 0:
                log.warning("bundle %s has no fibres; skipped", bun.name)
                continue
            w = _segment_weights(bun, elements_of_node, vol)
            classes = _classes(len(segs), targets[bun.name])
            # each bundle element stiffens with the class owning most of its segments (or the nearest one)
            el_owner = np.zeros(len(bun.elements), dtype=np.int64)
            seg_class = np.zeros(len(segs), dtype=np.int64)
            for ci, c in enumerate(classes):
                seg_class[c] = ci
            mids = mesh.nodes[segs].mean(axis=1)
            for pos, el in enumerate(bun.elements):
                inside = np.flatnonzero(np.isin(segs[:, 0], conn[el]) & np.isin(segs[:, 1], conn[el]))
                if len(inside):
                    el_owner[pos] = np.bincount(seg_class[inside]).argmax()
                else:
                    el_owner[pos] = seg_class[int(np.argmin(np.linalg.norm(mids - cent[el], axis=1)))]
            names = []
            for ci, c in enumerate(classes):
                aname = f"{bun.name}#{ci}"
                fibres = [segs[s] for s in c]
                fe.add_fibre_muscle(aname, fibres, bun.max_force, "constant", elements=bun.elements[el_owner == ci],
                                    segment_weights=w[c])
                names.append(aname)
                members = set(c.tolist())
                for ex_name, items in targets[bun.name].items():
                    for _, mem, wt in items:
                        if members & set(mem.tolist()):
                            exciter_map.setdefault(ex_name, {})[aname] = wt
        else:
            dirs = _fibre_directions(bun, mesh.nodes, cent, conn)
            classes = _classes(len(bun.elements), targets[bun.name])
            names = []
            for ci, c in enumerate(classes):
                aname = f"{bun.name}#{ci}"
                fe.add_bundle(aname, bun.elements[c], dirs[c], fibre=BlemkerFibre())
                names.append(aname)
                members = set(c.tolist())
                for ex_name, items in targets[bun.name].items():
                    for _, mem, wt in items:
                        if members & set(mem.tolist()):
                            exciter_map.setdefault(ex_name, {})[aname] = wt
        actuators[bun.name] = names

    # ---- jaw muscles and TMJ
    jaw_names: list[str] = []
    if bones == "coupled":
        for m in model.active_jaw_muscles:
            o = fe.body_point(m.origin_body, m.origin.tolist())
            ins = fe.body_point(m.insertion_body, m.insertion.tolist())
            fe.add_axial_muscle(m.name, o, ins, m.law)
            jaw_names.append(m.name)
        for jex in model.exciters:
            for tg in jex.targets:
                if tg.name in jaw_names and not (len(jex.targets) == 1 and jex.name == tg.name):
                    exciter_map.setdefault(jex.name, {})[tg.name] = tg.weight
        if model.tmj is not None and model.tmj.body in body_names:
            tmj = model.tmj
            s = np.linspace(-0.5 * tmj.travel, 1.5 * tmj.travel, 41)
            h, _ = tmj.path_height(s)
            for side, c in zip(("L", "R"), tmj.condyles):
                curve = np.stack([np.full_like(s, c[0]), c[1] + s, c[2] + h], axis=1)
                fe.add_constraint(CurveConstraint(f"TMJ_{side}", fe.body_point(tmj.body, c.tolist()), curve,
                                                  np.array([1.0, 0.0, 0.0]), unilateral=True, flip=True))
                # posterior wall of the glenoid fossa: the condyle does not move behind its rest position
                wall = np.array([[c[0], c[1], c[2] - 0.03], [c[0], c[1], c[2] + 0.03]])
                fe.add_constraint(CurveConstraint(f"TMJ_POST_{side}", fe.body_point(tmj.body, c.tolist()), wall,
                                                  np.array([1.0, 0.0, 0.0]), unilateral=True, flip=True))
        lm = model.landmarks
        if "lower_incisor" in lm and "upper_incisor" in lm and lm["lower_incisor"][0] in body_names:
            lo, up = lm["lower_incisor"][1], lm["upper_incisor"][1]
            line = np.array([[lo[0], up[1] - 0.03, up[2]], [lo[0], up[1] + 0.03, up[2]]])
            fe.add_constraint(CurveConstraint("BITE", fe.body_point(lm["lower_incisor"][0], lo.tolist()), line,
                                              np.array([1.0, 0.0, 0.0]), unilateral=True, flip=True))
    for ex_name, tmap in exciter_map.items():
        if tmap:
            fe.add_exciter(ex_name, tmap)

    # ---- landmarks
    refs: dict[str, tuple[str, np.ndarray]] = {}
    for name, (owner, p) in model.landmarks.items():
        if owner == "tongue":
            node = int(np.argmin(np.linalg.norm(mesh.nodes - p, axis=1)))
            refs[name] = ("node", np.array([node]))
        elif owner in body_names:
            bi = body_names.index(owner)
            refs[name] = ("body", np.concatenate([[bi], p - model.body(owner).com]))
        else:
            refs[name] = ("fixed", p)
    controls = [*exciter_map, *(n for n in jaw_names if n not in exciter_map)]
    damping = {b: BODY_DAMPING[b] for b in body_names if b in BODY_DAMPING}
    handles = FEHandles(model, bones, muscles, controls, actuators, body_names, refs, damping)
    return fe, handles

