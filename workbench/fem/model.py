"""The FE model: mesh + materials, fixed and attached nodes, rigid bodies, actuators, markers, joints (SI).

Reduced coordinates: the free node components (in node-major order) followed by 6 per dynamic rigid
body (translation of the centre of mass, then a world-frame rotation vector). ``P`` (3n, ndof) maps reduced
velocities to node velocities (zero rows for fixed components, ``[I, -[d]x]`` rows for nodes attached to a
body at world offset d).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from workbench.errors import InputError
from workbench.fem.actuators import BlemkerFibre, ConstantForce, LinearSpring, PeckLaw
from workbench.fem.assembly import Assembler, Evaluation, FibreSet, InvertedElementError
from workbench.fem.elements import CENTRES, QUADRATURE, inside_natural, shape_functions
from workbench.fem.linear import ReusedFactorization
from workbench.fem.materials import MooneyRivlin
from workbench.fem.mesh import CELL_TYPES, Mesh
from workbench.fem.points import BodyPoint, FixedPoint, Marker, NodePoint, Point
from workbench.fem.rigid import RigidBody, rotation, skew
from workbench.fem.terms import DEFAULT_TERMS, Blocks, ForceTerm, TermContext, TermEvaluation

log = logging.getLogger(__name__)


@dataclass
class State:
    """Configuration and velocities: x, v (n, 3) m, m/s; body_p (nb, 3) m; body_R (nb, 3, 3);
    body_v (nb, 6) [linear m/s, angular rad/s, world frame]; time s."""

    x: np.ndarray
    v: np.ndarray
    body_p: np.ndarray
    body_R: np.ndarray
    body_v: np.ndarray
    time: float = 0.0

    def copy(self) -> State:
        return State(self.x.copy(), self.v.copy(), self.body_p.copy(), self.body_R.copy(), self.body_v.copy(),
                     self.time)


@dataclass
class ContinuumBundle:
    """A Blemker continuum muscle bundle as the FE model holds it: elements (k,) and their fibre set.

    (The anatomical description of a bundle, with node-polyline fibres and a maximum force, is
    ``workbench.muscles.bundles.Bundle``.)
    """

    name: str
    elements: np.ndarray
    fibres: FibreSet
    stiffening: bool = True


@dataclass
class FibreMuscle:
    name: str
    segments: np.ndarray  #: (s, 2) node indices (from, to)
    weights: np.ndarray  #: (s,) share of max_force per segment
    max_force: float
    law: PeckLaw | ConstantForce
    elements: np.ndarray  #: stiffened elements


@dataclass
class AxialActuator:
    """A Peck muscle or a passive spring between two points, as the FE model holds it.

    (The anatomical description of a jaw muscle, with its bodies and Peck parameters, is
    ``workbench.muscles.bundles.AxialMuscle``; its ``law`` gives the ``PeckLaw`` used here.)
    """

    name: str
    origin: Point
    insertion: Point
    law: PeckLaw | LinearSpring


@dataclass
class ForceEvaluation:
    """Energy (J), reduced force (ndof,) N (no damping), reduced stiffness K = -df/dq (ndof, ndof),
    the reduced FE stiffness used for Rayleigh damping, the reduced mass matrix and P (3n, ndof)."""

    energy: float
    force: np.ndarray
    K: sp.csr_matrix | None
    K_fe: sp.csr_matrix | None
    M: sp.csr_matrix
    P: sp.csr_matrix
    M_fe: sp.csr_matrix  #: reduced mass of the FE nodes alone (for Rayleigh damping)
    #: K with the FE element matrices projected on the PSD cone (``psd=True`` only)
    K_psd: sp.csr_matrix | None = None
    #: the assembler's evaluation (element volumes and their gradients with mean dilatation)
    elastic: Evaluation | None = None


def _as_materials(material: object, n: int) -> list[MooneyRivlin]:
    if isinstance(material, MooneyRivlin):
        return [material] * n
    if isinstance(material, Sequence) and len(material) == n and all(isinstance(m, MooneyRivlin) for m in material):
        return list(material)
    raise InputError(f"material must be a MooneyRivlin / NeoHookean or a sequence of {n} of them", "material")


class FEModel:
    """A finite-element model of soft tissue, optionally coupled to rigid bodies. See the package docstring."""

    def __init__(self, mesh: Mesh, material: object, density: float | np.ndarray = 1040.0,
                 rayleigh: tuple[float, float] = (40.0, 0.03), formulation: str = "mean_dilatation",
                 gravity: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        if formulation not in ("mean_dilatation", "displacement"):
            raise InputError("must be 'mean_dilatation' or 'displacement'", "formulation")
        self.mesh = mesh
        self.assembler = Assembler(mesh)
        ne, nn = mesh.n_elements, mesh.n_nodes
        mats = _as_materials(material, ne)
        self.materials = mats
        self.coef = np.array([m.coefficients()[:5] for m in mats])
        self.kappa = np.array([m.bulk_modulus for m in mats])
        self.bulk_log = np.array([m.bulk == "log" for m in mats])
        self.stiffening = np.array([m.stiffening for m in mats])
        self.stiffen_bulk = np.array([m.stiffen_bulk for m in mats])
        dens = np.broadcast_to(np.asarray(density, dtype=np.float64), (ne,)).copy()
        if (dens <= 0).any():
            raise InputError("must be > 0", "density")
        self.density = dens
        self.node_mass = self.assembler.lumped_mass(dens)
        self.rayleigh = (float(rayleigh[0]), float(rayleigh[1]))
        self.formulation = formulation
        self.gravity = np.asarray(gravity, dtype=np.float64).reshape(3)
        self.element_volumes = self.assembler.element_volumes()
        self.bodies: list[RigidBody] = []
        self._fixed = np.zeros((nn, 3), bool)
        self._attached = np.full(nn, -1)
        self._attach_local = np.zeros((nn, 3))
        self.bundles: dict[str, ContinuumBundle] = {}
        self.fibre_muscles: dict[str, FibreMuscle] = {}
        self.axial_muscles: dict[str, AxialActuator] = {}
        self.exciters: dict[str, dict[str, float]] = {}
        self.constraints: list = []
        self.markers: list[Marker] = []
        self.nodal_forces = np.zeros((nn, 3))
        self.controls: dict[str, float] = {}
        self.state = State(mesh.nodes.copy(), np.zeros((nn, 3)), np.zeros((0, 3)), np.zeros((0, 3, 3)),
                           np.zeros((0, 6)))
        #: positions of fixed components before their last move (static_solve ramps from them)
        self.prescribed_from = mesh.nodes.copy()
        self._layout_cache: tuple | None = None
        #: purpose ("static", "dynamic") -> reused factorisation of the system matrix
        self.solver_cache: dict[str, ReusedFactorization] = {}
        #: (h, layout, solve, age) of the lagged step matrix used by ``step(..., tangent_interval > 1)``
        self._lagged_step: tuple | None = None
        self._centroids: np.ndarray | None = None

    # ------------------------------------------------------------------ structure
    @property
    def n_nodes(self) -> int:
        return self.mesh.n_nodes

    def linear_solver(self, purpose: str) -> ReusedFactorization:
        return self.solver_cache.setdefault(purpose, ReusedFactorization())

    def fix_nodes(self, nodes: Sequence[int] | np.ndarray, components: str = "xyz",
                  positions: np.ndarray | None = None) -> None:
        """Fixes components (subset of "xyz") of nodes (k,); optional new positions (k, 3) m."""
        idx = self._node_indices(nodes, "nodes")
        comp = ["xyz".index(c) for c in components if c in "xyz"]
        if not comp or len(comp) != len(components):
            raise InputError(f"components must be letters of 'xyz', got {components!r}", "components")
        if (self._attached[idx] >= 0).any():
            raise InputError("some nodes are attached to a body", "nodes")
        if positions is not None:
            pos = np.asarray(positions, dtype=np.float64)
            if pos.shape != (len(idx), 3):
                raise InputError(f"positions must be ({len(idx)}, 3), got {pos.shape}", "positions")
            for c in comp:
                self.prescribed_from[idx, c] = self.state.x[idx, c]
                self.state.x[idx, c] = pos[:, c]
        for c in comp:
            self._fixed[idx, c] = True
            self.state.v[idx, c] = 0.0
        self._layout_cache = None

    def free_nodes(self, nodes: Sequence[int] | np.ndarray) -> None:
        """Releases fixed components of nodes (k,)."""
        idx = self._node_indices(nodes, "nodes")
        self._fixed[idx] = False
        self._layout_cache = None

    def add_rigid_body(self, body: RigidBody) -> RigidBody:
        if any(b.name == body.name for b in self.bodies):
            raise InputError(f"a body named {body.name!r} exists", "body")
        self.bodies.append(body)
        s = self.state
        s.body_p = np.vstack([s.body_p, body.position[None]])
        s.body_R = np.concatenate([s.body_R, np.eye(3)[None]])
        s.body_v = np.vstack([s.body_v, np.zeros((1, 6))])
        self._layout_cache = None
        return body

    def body_index(self, name: str) -> int:
        for i, b in enumerate(self.bodies):
            if b.name == name:
                return i
        raise InputError(f"no body named {name!r}; bodies: {[b.name for b in self.bodies]}", "body")

    def attach_nodes(self, nodes: Sequence[int] | np.ndarray, body: str) -> None:
        """FE nodes (k,) move rigidly with ``body`` from now on (their current offsets are kept)."""
        idx = self._node_indices(nodes, "nodes")
        bi = self.body_index(body)
        if self._fixed[idx].any():
            raise InputError("some nodes are fixed", "nodes")
        s = self.state
        self._attached[idx] = bi
        self._attach_local[idx] = (s.x[idx] - s.body_p[bi]) @ s.body_R[bi]
        self._layout_cache = None

    def body_point(self, body: str, world: Sequence[float]) -> BodyPoint:
        bi = self.body_index(body)
        loc = (np.asarray(world, float) - self.state.body_p[bi]) @ self.state.body_R[bi]
        return BodyPoint(body, (float(loc[0]), float(loc[1]), float(loc[2])))

    def add_bundle(self, name: str, elements: Sequence[int] | np.ndarray, directions: np.ndarray,
                   fibre: BlemkerFibre | None = None, stiffening: bool = True) -> ContinuumBundle:
        """Continuum muscle bundle on elements (k,) with fibre directions (k, 3) or (k, Q, 3) (reference)."""
        self._check_name(name)
        el = np.asarray(elements, dtype=np.int64).ravel()
        if len(el) == 0 or el.min() < 0 or el.max() >= self.mesh.n_elements or len(np.unique(el)) != len(el):
            raise InputError("elements must be distinct indices of the mesh's elements", name)
        d = np.asarray(directions, dtype=np.float64)
        rows: dict[str, np.ndarray] = {}
        dirs: dict[str, np.ndarray] = {}
        for b in self.assembler.blocks:
            inb = (el >= b.elements[0]) & (el <= b.elements[-1])
            if not inb.any():
                continue
            q = len(QUADRATURE[b.cell_type].weights)
            if d.ndim == 2 and d.shape == (len(el), 3):
                dq = np.repeat(d[inb][:, None, :], q, axis=1)
            elif d.ndim == 3 and d.shape[0] == len(el) and d.shape[2] == 3:
                if d.shape[1] != q:
                    raise InputError(f"{b.cell_type} elements need {q} directions per element", name)
                dq = d[inb]
            else:
                raise InputError(f"directions must be ({len(el)}, 3) or ({len(el)}, Q, 3), got {d.shape}", name)
            nrm = np.linalg.norm(dq, axis=-1, keepdims=True)
            if (nrm <= 0).any() or not np.isfinite(dq).all():
                raise InputError("fibre directions must be finite and non-zero", name)
            rows[b.cell_type] = el[inb] - b.elements[0]
            dirs[b.cell_type] = dq / nrm
        fs = FibreSet(fibre or BlemkerFibre(), rows, dirs)
        bundle = ContinuumBundle(name, el, fs, stiffening)
        self.bundles[name] = bundle
        return bundle

    def add_fibre_muscle(self, name: str, fibres: Sequence[Sequence[int]], max_force: float,
                         law: str | PeckLaw = "constant", elements: Sequence[int] | None = None,
                         segment_weights: np.ndarray | None = None) -> FibreMuscle:
        """Point-to-point muscle along node polylines; each segment pulls with ``a max_force w`` (N)."""
        self._check_name(name)
        segs, wts = [], []
        for fib in fibres:
            f = self._node_indices(fib, name)
            if len(f) < 2:
                raise InputError("each fibre needs at least 2 nodes", name)
            segs.append(np.column_stack([f[:-1], f[1:]]))
            wts.append(np.full(len(f) - 1, 1.0 / len(fibres)))
        if not segs:
            raise InputError("no fibres", name)
        seg = np.vstack(segs)
        w = np.concatenate(wts) if segment_weights is None else np.asarray(segment_weights, float).ravel()
        if len(w) != len(seg):
            raise InputError(f"segment_weights needs {len(seg)} values", name)
        if law == "constant":
            lw: PeckLaw | ConstantForce = ConstantForce(1.0)
        elif isinstance(law, PeckLaw):
            lw = law
        else:
            raise InputError("law must be 'constant' or a PeckLaw", name)
        el = np.zeros(0, np.int64) if elements is None else np.asarray(elements, np.int64).ravel()
        fm = FibreMuscle(name, seg, w, float(max_force), lw, el)
        self.fibre_muscles[name] = fm
        return fm

    def add_axial_muscle(self, name: str, origin: Point, insertion: Point,
                         law: PeckLaw | LinearSpring) -> AxialActuator:
        """Axial muscle (PeckLaw) or passive spring (LinearSpring) between two points."""
        self._check_name(name)
        if not isinstance(law, PeckLaw | LinearSpring):
            raise InputError("law must be a PeckLaw or LinearSpring", name)
        m = AxialActuator(name, origin, insertion, law)
        self.axial_muscles[name] = m
        return m

    def add_exciter(self, name: str, targets: Mapping[str, float]) -> None:
        self._check_name(name)
        for t in targets:
            if t not in self.actuator_names:
                raise InputError(f"unknown actuator {t!r}", name)
        self.exciters[name] = {k: float(v) for k, v in targets.items()}

    def add_constraint(self, constraint: object) -> None:
        if not hasattr(constraint, "evaluate"):
            raise InputError("a constraint needs evaluate(model, state)", "constraint")
        self.constraints.append(constraint)

    def add_marker(self, position: Sequence[float], name: str | None = None) -> Marker:
        """Marker at a world point (3,) m in the reference mesh, embedded by natural coordinates."""
        p = np.asarray(position, dtype=np.float64).reshape(3)
        mk = self._embed(p, name or f"marker{len(self.markers)}", self.mesh.nodes)
        self.markers.append(mk)
        return mk

    @property
    def actuator_names(self) -> list[str]:
        return [*self.bundles, *self.fibre_muscles, *self.axial_muscles]

    @property
    def control_names(self) -> list[str]:
        used = {t for ex in self.exciters.values() for t in ex}
        return [*self.exciters, *(a for a in self.actuator_names if a not in used)]

    def set_activations(self, activations: Mapping[str, float]) -> None:
        self.controls = self._checked_controls(activations)

    # ------------------------------------------------------------------ helpers
    def _check_name(self, name: str) -> None:
        if name in self.bundles or name in self.fibre_muscles or name in self.axial_muscles or name in self.exciters:
            raise InputError(f"an actuator or exciter named {name!r} exists", "name")

    def _node_indices(self, nodes: Sequence[int] | np.ndarray, what: str) -> np.ndarray:
        idx = np.asarray(nodes, dtype=np.int64).ravel()
        if len(idx) and (idx.min() < 0 or idx.max() >= self.n_nodes):
            raise InputError(f"node indices must be in 0..{self.n_nodes - 1}", what)
        return idx

    def _checked_controls(self, activations: Mapping[str, float] | None) -> dict[str, float]:
        if activations is None:
            return dict(self.controls)
        out = {}
        known = set(self.exciters) | set(self.actuator_names)
        for k, v in activations.items():
            if k not in known:
                raise InputError(f"unknown actuator or exciter {k!r}; known: {sorted(known)}", "activations")
            v = float(v)
            if not (0.0 <= v <= 1.0):
                raise InputError(f"activation of {k!r} must be in [0, 1], got {v}", "activations")
            out[k] = v
        return out

    def actuator_activations(self, controls: Mapping[str, float] | None = None) -> dict[str, float]:
        """Actuator -> activation in [0, 1] (direct activation plus weighted exciters, clipped)."""
        c = self.controls if controls is None else controls
        out = {a: float(c.get(a, 0.0)) for a in self.actuator_names}
        for ex, targets in self.exciters.items():
            e = float(c.get(ex, 0.0))
            if e:
                for t, w in targets.items():
                    out[t] += w * e
        return {k: min(max(v, 0.0), 1.0) for k, v in out.items()}

    def element_activation(self, act: Mapping[str, float]) -> np.ndarray:
        """Summed activation per element (clipped to 1) over stiffening bundles and fibre muscles (E,);
        the last one is kept for the same activations of the same actuators (a step's iterations)."""
        key = (tuple((b.name, id(b.elements), b.stiffening, act.get(b.name, 0.0)) for b in self.bundles.values()),
               tuple((f.name, id(f.elements), act.get(f.name, 0.0)) for f in self.fibre_muscles.values()))
        cache = getattr(self, "_activation_cache", None)
        if cache is not None and cache[0] == key:
            return cache[1].copy()
        a = self._element_activation(act)
        self._activation_cache = (key, a.copy())
        return a

    def _element_activation(self, act: Mapping[str, float]) -> np.ndarray:
        a = np.zeros(self.mesh.n_elements)
        for b in self.bundles.values():
            if b.stiffening:
                a[b.elements] += act.get(b.name, 0.0)
        for f in self.fibre_muscles.values():
            a[f.elements] += act.get(f.name, 0.0)
        return np.minimum(a, 1.0)

    # ------------------------------------------------------------------ dof layout
    def layout(self) -> tuple[np.ndarray, np.ndarray, int]:
        """(free full dofs (k,), dof offset per body (nb,) (-1 if not dynamic), ndof)."""
        if self._layout_cache is None:
            free = (~self._fixed) & (self._attached < 0)[:, None]
            fd = np.flatnonzero(free.ravel())
            offs = np.full(len(self.bodies), -1)
            o = len(fd)
            for i, b in enumerate(self.bodies):
                if b.dynamic:
                    offs[i] = o
                    o += 6
            self._layout_cache = (fd, offs, o)
            self.solver_cache.clear()
        return self._layout_cache

    @property
    def ndof(self) -> int:
        return self.layout()[2]

    def _map_structure(self) -> tuple:
        """Kept per dof layout: (attached nodes on dynamic bodies (k,), their bodies (k,), the CSR index
        arrays of the attachment map, those of P and where P's attached entries are in its data)."""
        cache = getattr(self, "_map_cache", None)
        if cache is not None and cache[0] is self._layout_cache:
            return cache[1]
        fd, offs, ndof = self.layout()
        nd = 3 * self.n_nodes
        att = np.flatnonzero(self._attached >= 0)
        bi = self._attached[att]
        keep = offs[bi] >= 0 if len(att) else np.zeros(0, bool)
        att, bi = att[keep], bi[keep]
        o = offs[bi]
        # the attachment map: rows 3 a + i of an attached node a, columns o .. o + 5 of its body, in order
        a_rows = np.zeros(nd, np.int64)
        a_rows[(3 * att[:, None] + np.arange(3)).ravel()] = 6
        a_indptr = np.concatenate([[0], np.cumsum(a_rows)]).astype(np.int32)
        a_indices = np.repeat(o[:, None, None] + np.arange(6)[None, None, :], 3, axis=1).ravel().astype(np.int32)
        # P = S + A: one entry (its reduced column) in a free dof's row, six in an attached node's row
        p_rows = a_rows.copy()
        p_rows[fd] = 1
        p_indptr = np.concatenate([[0], np.cumsum(p_rows)]).astype(np.int32)
        p_indices = np.zeros(int(p_indptr[-1]), np.int32)
        p_indices[p_indptr[fd]] = np.arange(len(fd))
        in_att = np.repeat(a_rows > 0, p_rows)
        p_indices[in_att] = a_indices
        struct = (att, bi, a_indptr, a_indices, p_indptr, p_indices, np.flatnonzero(in_att), p_indptr[fd])
        self._map_cache = (self._layout_cache, struct)
        return struct

    def velocity_map(self, state: State) -> sp.csr_matrix:
        """P (3n, ndof): node velocities = P u."""
        fd, offs, ndof = self.layout()
        att, bi, _, _, p_indptr, p_indices, p_att, p_free = self._map_structure()
        data = np.zeros(len(p_indices))
        data[p_free] = 1.0
        if len(att):
            data[p_att] = self._attachment_blocks(state, att, bi).ravel()
        P = sp.csr_matrix((data, p_indices.copy(), p_indptr.copy()), shape=(3 * self.n_nodes, ndof))
        if len(att):
            P.eliminate_zeros()  # the zero diagonal of [d]x (and any zero offset), as a sparse sum drops it
        return P

    @staticmethod
    def _attachment_blocks(state: State, att: np.ndarray, bi: np.ndarray) -> np.ndarray:
        """(k, 3, 6) rows of P of the attached nodes att (k,) on bodies bi (k,): [I, -[d]x], d = x - p."""
        d = state.x[att] - state.body_p[bi]
        return np.concatenate([np.broadcast_to(np.eye(3), (len(att), 3, 3)), -skew(d)], axis=2)

    def attachment_map(self, state: State) -> sp.csr_matrix | None:
        """The rows of P for nodes attached to moving bodies (3n, ndof), or None if there are none."""
        fd, offs, ndof = self.layout()
        att, bi, a_indptr, a_indices = self._map_structure()[:4]
        if not len(att):
            return None
        return sp.csr_matrix((self._attachment_blocks(state, att, bi).ravel(), a_indices, a_indptr),
                             shape=(3 * self.n_nodes, ndof))

    def reduced_velocity(self, state: State) -> np.ndarray:
        fd, offs, ndof = self.layout()
        u = np.zeros(ndof)
        u[:len(fd)] = state.v.ravel()[fd]
        for i, o in enumerate(offs):
            if o >= 0:
                u[o:o + 6] = state.body_v[i]
        return u

    def displaced(self, state: State, du: np.ndarray, h: float = 1.0, set_velocity: bool = False) -> State:
        """New state moved by ``h du`` in reduced coordinates (velocities ``du`` if set_velocity)."""
        fd, offs, _ = self.layout()
        s = state.copy()
        x = s.x.ravel()
        x[fd] += h * du[:len(fd)]
        if set_velocity:
            v = s.v.ravel()
            v[fd] = du[:len(fd)]
        for i, o in enumerate(offs):
            if o < 0:
                continue
            s.body_p[i] = state.body_p[i] + h * du[o:o + 3]
            s.body_R[i] = rotation(h * du[o + 3:o + 6]) @ state.body_R[i]
            if set_velocity:
                s.body_v[i] = du[o:o + 6]
        att = np.flatnonzero(self._attached >= 0)
        if len(att):
            bi = self._attached[att]
            s.x[att] = s.body_p[bi] + np.einsum("kij,kj->ki", s.body_R[bi], self._attach_local[att])
            if set_velocity:
                w = s.body_v[bi]
                s.v[att] = w[:, :3] + np.cross(w[:, 3:], s.x[att] - s.body_p[bi])
        return s

    # ------------------------------------------------------------------ points
    def point_position(self, p: Point, state: State) -> np.ndarray:
        if isinstance(p, NodePoint):
            return state.x[p.node].copy()
        if isinstance(p, Marker):
            return p.position(state.x)
        if isinstance(p, BodyPoint):
            bi = self.body_index(p.body)
            return state.body_p[bi] + state.body_R[bi] @ np.asarray(p.local)
        if isinstance(p, FixedPoint):
            return np.asarray(p.position, dtype=np.float64)
        raise InputError(f"unknown point type {type(p).__name__}", "point")

    def point_jacobian(self, p: Point, state: State, P: sp.csr_matrix | None = None) -> np.ndarray:
        """(3, ndof) velocity Jacobian of a point."""
        ndof = self.ndof
        if isinstance(p, FixedPoint):
            return np.zeros((3, ndof))
        if isinstance(p, BodyPoint):
            bi = self.body_index(p.body)
            o = self.layout()[1][bi]
            J = np.zeros((3, ndof))
            if o >= 0:
                d = state.body_R[bi] @ np.asarray(p.local)
                J[:, o:o + 3] = np.eye(3)
                J[:, o + 3:o + 6] = -skew(d)
            return J
        P = self.velocity_map(state) if P is None else P
        if isinstance(p, NodePoint):
            return P[3 * p.node:3 * p.node + 3].toarray()
        if isinstance(p, Marker):
            J = np.zeros((3, ndof))
            for n, w in zip(p.nodes, p.weights, strict=True):
                J += w * P[3 * n:3 * n + 3].toarray()
            return J
        raise InputError(f"unknown point type {type(p).__name__}", "point")

    def point_jacobian_columns(self, p: Point, state: State, P: sp.csr_matrix | None = None
                               ) -> tuple[np.ndarray, np.ndarray]:
        """The columns of :meth:`point_jacobian` that may be non-zero: (columns (k,) sorted, J (3, k)).

        A body point's are its body's six dofs (none for a fixed body or a fixed point); a node or a
        marker's those where the full Jacobian is non-zero."""
        if isinstance(p, FixedPoint):
            return np.zeros(0, np.int64), np.zeros((3, 0))
        if isinstance(p, BodyPoint):
            bi = self.body_index(p.body)
            o = int(self.layout()[1][bi])
            if o < 0:
                return np.zeros(0, np.int64), np.zeros((3, 0))
            J = np.zeros((3, 6))
            d = state.body_R[bi] @ np.asarray(p.local)
            J[:, :3] = np.eye(3)
            J[:, 3:] = -skew(d)
            return np.arange(o, o + 6), J
        J = self.point_jacobian(p, state, P)
        cols = np.flatnonzero(np.abs(J).sum(axis=0))
        return cols, J[:, cols]

    def marker_positions(self, state: State | None = None) -> np.ndarray:
        s = self.state if state is None else state
        if not self.markers:
            return np.zeros((0, 3))
        return np.array([m.position(s.x) for m in self.markers])

    def marker_jacobian(self, state: State | None = None) -> sp.csr_matrix:
        """(3 nm, ndof): marker velocities (node-major) = J u."""
        s = self.state if state is None else state
        P = self.velocity_map(s)
        rows, cols, vals = [], [], []
        for i, m in enumerate(self.markers):
            for n, w in zip(m.nodes, m.weights, strict=True):
                for c in range(3):
                    rows.append(3 * i + c)
                    cols.append(3 * n + c)
                    vals.append(w)
        W = sp.csr_matrix((vals, (rows, cols)), shape=(3 * len(self.markers), 3 * self.n_nodes))
        return (W @ P).tocsr()

    def _embed(self, p: np.ndarray, name: str, X: np.ndarray) -> Marker:
        if self._centroids is None:
            self._centroids = np.zeros((self.mesh.n_elements, 3))
            for b in self.assembler.blocks:
                self._centroids[b.elements] = X[b.conn].mean(axis=1)
        order = np.argsort(np.linalg.norm(self._centroids - p, axis=1))[:12]
        best: tuple[float, int, np.ndarray] | None = None
        for e in order:
            b = next(bb for bb in self.assembler.blocks if bb.elements[0] <= e <= bb.elements[-1])
            conn = b.conn[e - b.elements[0]]
            s = natural_coordinates(b.cell_type, X[conn], p)
            if s is None:
                continue
            if inside_natural(b.cell_type, s[None])[0]:
                best = (0.0, int(e), s)
                break
            N, _ = shape_functions(b.cell_type, s[None])
            dist = float(np.abs(s - CENTRES[b.cell_type]).max())
            if best is None or dist < best[0]:
                best = (dist, int(e), s)
        if best is None:
            raise InputError(f"could not embed marker at {p.tolist()} m", name)
        _, e, s = best
        b = next(bb for bb in self.assembler.blocks if bb.elements[0] <= e <= bb.elements[-1])
        conn = b.conn[e - b.elements[0]]
        N, _ = shape_functions(b.cell_type, s[None])
        return Marker(name, e, (float(s[0]), float(s[1]), float(s[2])), tuple(int(c) for c in conn),
                      tuple(float(w) for w in N[0]))

    # ------------------------------------------------------------------ forces
    def element_coefficients(self, act: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """Activation-stiffened (E, 5) Mooney-Rivlin coefficients and (E,) bulk moduli."""
        ea = self.element_activation(act)
        scale = 1.0 + self.stiffening * ea
        coef = self.coef.copy()
        coef[:, 0] *= scale
        coef[:, 3] *= scale
        kappa = np.where(self.stiffen_bulk, self.kappa * scale, self.kappa)
        return coef, kappa

    #: the force terms ``evaluate`` sums, in order (:mod:`workbench.fem.terms`; assign a sequence on an
    #: instance to change them)
    terms: Sequence[ForceTerm] = DEFAULT_TERMS

    def evaluate(self, state: State, controls: Mapping[str, float] | None = None, need_tangent: bool = True,
                 load_scale: float = 1.0, theta: np.ndarray | None = None, psd: bool = False, *,
                 terms: Sequence[ForceTerm] | None = None) -> ForceEvaluation:
        """Potential energy, reduced forces (no damping) and stiffness at ``state``: the sum of the force
        terms (``terms``, default ``self.terms``: continuum, nodal loads, fibre muscles, rigid bodies,
        attachments, axial muscles; see :mod:`workbench.fem.terms`).

        ``load_scale`` scales gravity and the nodal forces (load stepping). ``theta`` (E,) carried element
        dilatations and ``psd`` (also the projected tangent ``K_psd``): see ``Assembler.evaluate``.
        """
        act = self.actuator_activations(self._checked_controls(controls) if controls is not None else None)
        ctx = TermContext(self, state, act, load_scale, need_tangent, theta, psd)
        parts: list[tuple[ForceTerm, TermEvaluation]] = []
        energy = 0.0
        for term in self.terms if terms is None else terms:
            part = term.evaluate(ctx)
            parts.append((term, part))
            energy += part.energy
            if part.node_gradient is not None:
                ctx.node_gradient += part.node_gradient
        return self._sum_terms(ctx, parts, energy)

    def _sum_terms(self, ctx: TermContext, parts: list[tuple[ForceTerm, TermEvaluation]],
                   energy: float) -> ForceEvaluation:
        """The ForceEvaluation of the evaluated terms: node gradients mapped by P, reduced forces, the
        sparse stiffness matrices plus all blocks, and the masses."""
        fd, _, ndof = self.layout()
        grad = ctx.node_gradient
        if ctx.simple:
            force = np.zeros(ndof)
            force[:len(fd)] = -grad[fd]
        else:
            force = -(ctx.P.T @ grad)
        blocks, mass_blocks = Blocks(), Blocks()
        stiff: list[tuple[sp.csr_matrix, sp.csr_matrix | None]] = []
        K_fe: list[sp.csr_matrix] = []
        masses: list[sp.csr_matrix] = []
        M_fe: list[sp.csr_matrix] = []
        elastic = None
        for term, part in parts:
            if part.force is not None:
                force += part.force
            if ctx.need_tangent and part.stiffness is not None:
                stiff.append((part.stiffness, part.stiffness_psd))
                if term.rayleigh:
                    K_fe.append(part.stiffness)
            blocks.extend(part.blocks)
            mass_blocks.extend(part.mass_blocks)
            if part.mass is not None:
                masses.append(part.mass)
                if term.rayleigh:
                    M_fe.append(part.mass)
            if elastic is None:
                elastic = part.elastic
        K = Kpsd = None
        if stiff:
            K = _summed([k for k, _ in stiff])
            if any(q is not None for _, q in stiff):
                Kpsd = _summed([k if q is None else q for k, q in stiff])
        if ctx.need_tangent and blocks:
            Kx = blocks.matrix(ndof)
            K = Kx if K is None else (K + Kx).tocsr()
            if Kpsd is not None:
                Kpsd = (Kpsd + Kx).tocsr()
        Mfe = _summed(M_fe) if M_fe else sp.csr_matrix((ndof, ndof))
        Mr = _summed(masses) if masses else Mfe
        if mass_blocks:
            Mr = Mr + mass_blocks.matrix(ndof)
        return ForceEvaluation(energy, np.asarray(force).ravel(), K, _summed(K_fe) if K_fe else None,
                               Mr if Mr is Mfe else sp.csr_matrix(Mr), ctx.P, Mfe, Kpsd, elastic)

    def _selection_only(self) -> bool:
        """True when P only selects free node dofs (no node attached to a moving body)."""
        fd, offs, ndof = self.layout()
        moving = np.flatnonzero(self._attached >= 0)
        return not (len(moving) and (offs[self._attached[moving]] >= 0).any())

    def _fe_mass(self, P: sp.csr_matrix, simple: bool, state: State | None = None) -> sp.csr_matrix:
        """The reduced lumped mass of the FE nodes ``P^T M P`` (ndof, ndof): the free dofs' masses on the
        diagonal and, for nodes attached to dynamic bodies, ``sum_k m_k B_k^T B_k`` in their body's
        6 x 6 block (B_k = [I, -[d_k]x] the node's rows of P at ``state``; without a state, by sparse
        products with P). Exact zeros are not stored, as in the sparse product."""
        fd, offs, ndof = self.layout()
        cache = getattr(self, "_mass_cache", None)
        if cache is None or cache[0] is not self._layout_cache:
            d = np.zeros(ndof)
            d[:len(fd)] = np.repeat(self.node_mass, 3)[fd]
            cache = (self._layout_cache, sp.diags(d).tocsr())
            self._mass_cache = cache
        if simple:
            return cache[1]
        if state is None:
            return (P.T @ sp.diags(np.repeat(self.node_mass, 3)) @ P).tocsr()
        att, bi = self._map_structure()[:2]
        blk = self._attachment_blocks(state, att, bi)  # (k, 3, 6)
        W = np.einsum("k,kia,kib->kab", self.node_mass[att], blk, blk)
        nfe = len(fd)
        data = [cache[1].diagonal()[:nfe]]
        indices = [np.arange(nfe)]
        counts = np.zeros(ndof, np.int64)
        counts[:nfe] = 1
        for b in np.unique(bi):
            o = int(offs[b])
            data.append(W[bi == b].sum(axis=0).ravel())
            indices.append(np.tile(np.arange(o, o + 6), 6))
            counts[o:o + 6] = 6
        # rows in order: the free dofs, then the bodies by offset
        order = np.argsort([int(offs[b]) for b in np.unique(bi)], kind="stable")
        data = data[:1] + [data[1 + i] for i in order]
        indices = indices[:1] + [indices[1 + i] for i in order]
        indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        M = sp.csr_matrix((np.concatenate(data), np.concatenate(indices).astype(np.int32), indptr), shape=(ndof, ndof))
        M.eliminate_zeros()
        return M

    def _reduce(self, Kfull: sp.csr_matrix, state: State) -> sp.csr_matrix:
        """P^T K P: a precomputed gather of the CSR data for the free dofs, plus, for nodes attached to
        moving bodies, the coupling through the attached part A of P = S + A (few columns)."""
        fd, offs, ndof = self.layout()
        base = self._gather_free(Kfull)
        if self._selection_only():
            return base
        Pa = self.attachment_map(state)
        assert Pa is not None
        KA = (Kfull @ Pa).tocsr()  # (3n, ndof), non-zero only in body columns
        S = sp.csr_matrix((np.ones(len(fd)), (np.arange(len(fd)), fd)), shape=(ndof, 3 * self.n_nodes))
        C = (S @ KA).tocsr()
        C.sort_indices()  # sorted terms keep the sum's indices sorted (the sums after it take the quick path)
        corner = (Pa.T @ KA).tocsr()
        corner.sort_indices()
        # the blocks are disjoint (free-free, free-body, body-free, body-body): one sum of the large one
        out = (base + (C + C.T.tocsr() + corner)).tocsr()
        out.sort_indices()
        return out

    def _gather_free(self, Kfull: sp.csr_matrix) -> sp.csr_matrix:
        fd, offs, ndof = self.layout()
        key = "reduce"
        cache = getattr(self, "_reduce_cache", None)
        if cache is None or cache[0] is not self._layout_cache or cache[1] != key:
            A = self.assembler
            nd = 3 * self.n_nodes
            red = np.full(nd, -1)
            red[fd] = np.arange(len(fd))
            rows = np.repeat(np.arange(nd), np.diff(A.indptr))
            keep = (red[rows] >= 0) & (red[A.indices] >= 0)
            sel = np.flatnonzero(keep)
            rr, cc = red[rows[sel]], red[A.indices[sel]]
            indptr = np.searchsorted(rr, np.arange(ndof + 1)).astype(np.int32)
            cache = (self._layout_cache, key, sel, cc.astype(np.int32), indptr)
            self._reduce_cache = cache
        _, _, sel, cc, indptr = cache
        return sp.csr_matrix((Kfull.data[sel], cc, indptr), shape=(ndof, ndof))

    def velocity_forces(self, state: State) -> tuple[np.ndarray, sp.csr_matrix]:
        """Gyroscopic forces (ndof,) N (explicit) and the linear damping matrix Dv (ndof, ndof) of the
        bodies' own damping and the axial muscles' damping (force = -Dv u, taken implicitly)."""
        fd, offs, ndof = self.layout()
        f = np.zeros(ndof)
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        for i, b in enumerate(self.bodies):
            o = offs[i]
            if o < 0:
                continue
            w = state.body_v[i, 3:]
            Iw = state.body_R[i] @ b.inertia @ state.body_R[i].T
            f[o + 3:o + 6] -= np.cross(w, Iw @ w)
            if b.damping[0] or b.damping[1]:
                rows.append(np.arange(o, o + 6))
                cols.append(np.arange(o, o + 6))
                vals.append(np.repeat([float(b.damping[0]), float(b.damping[1])], 3))
        P = None
        for am in self.axial_muscles.values():
            if am.law.damping == 0.0:
                continue
            P = self.velocity_map(state) if P is None else P
            xa, xb = self.point_position(am.origin, state), self.point_position(am.insertion, state)
            e = (xb - xa) / np.linalg.norm(xb - xa)
            Jd = self.point_jacobian(am.insertion, state, P) - self.point_jacobian(am.origin, state, P)
            v = e @ Jd
            nz = np.flatnonzero(v)
            rr, cc = np.meshgrid(nz, nz, indexing="ij")
            rows.append(rr.ravel())
            cols.append(cc.ravel())
            vals.append((am.law.damping * np.outer(v[nz], v[nz])).ravel())
        if rows:
            Dv = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(ndof, ndof))
        else:
            Dv = sp.csr_matrix((ndof, ndof))
        return f, Dv

    def check_inversion(self, state: State) -> None:
        """Raises InvertedElementError if any element has a non-positive Jacobian at ``state`` (compiled
        check of det F at the quadrature points, :func:`workbench.fem.kernels.inverted_elements`)."""
        from workbench.fem.kernels import inverted_elements

        x = np.ascontiguousarray(state.x, dtype=np.float64)
        for b in self.assembler.blocks:
            bad = np.zeros(len(b.conn), bool)
            if inverted_elements(x, b.conn, b.G, bad):
                raise InvertedElementError(b.elements[bad])


def _summed(matrices: Sequence[sp.csr_matrix]) -> sp.csr_matrix:
    """The sum of (ndof, ndof) sparse matrices, in order (the first one itself when alone)."""
    out = matrices[0]
    for m in matrices[1:]:
        out = (out + m).tocsr()
    return out


def natural_coordinates(cell_type: str, Xe: np.ndarray, p: np.ndarray, iters: int = 30) -> np.ndarray | None:
    """Natural coordinates (3,) of world point p in an element with nodes Xe (k, 3) (damped Newton)."""
    if cell_type not in CELL_TYPES:
        raise InputError(f"unknown element type {cell_type!r}", "cell_type")
    s = CENTRES[cell_type].copy()
    N, dN = shape_functions(cell_type, s[None])
    r = N[0] @ Xe - p
    for _ in range(iters):
        J = Xe.T @ dN[0]
        try:
            ds = np.linalg.solve(J, -r)
        except np.linalg.LinAlgError:
            return None
        step = 1.0
        for _ in range(20):
            sn = s + step * ds
            N, dNn = shape_functions(cell_type, sn[None])
            rn = N[0] @ Xe - p
            if np.linalg.norm(rn) < np.linalg.norm(r) or step < 1e-4:
                break
            step *= 0.5
        s, r, dN = sn, rn, dNn
        if np.linalg.norm(r) < 1e-13 * max(1.0, float(np.abs(Xe).max())):
            break
    return s
