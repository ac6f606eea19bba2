"""The force terms of :class:`~workbench.fem.model.FEModel`: :meth:`FEModel.evaluate` is their sum.

Each term gives, at a state, its potential energy (J), its forces and its stiffness (the negative
derivative of the forces). Forces come in two kinds: a term acting on FE nodes gives the gradient of its
energy in node coordinates, ``node_gradient`` (3n,) N, which the model maps to the reduced coordinates
(``-P^T g``, P (3n, ndof) the velocity map); a term acting on the reduced coordinates directly (rigid
bodies, axial muscles) gives ``force`` (ndof,) N. Stiffness is always reduced (ndof, ndof): a sparse
matrix, or small dense blocks as COO triplets (:class:`Blocks`).

The terms, in the order the model sums them (:data:`DEFAULT_TERMS`):

* :class:`Continuum`: the hyperelastic elements with their continuum muscle bundles (active and passive
  fibre stresses, activation stiffening); it also gives the FE nodes' lumped mass and the assembler's
  evaluation, and its stiffness and mass are the ones Rayleigh damping uses;
* :class:`NodalLoads`: the nodal forces and gravity on the FE nodes (scaled by ``load_scale``);
* :class:`FibreMuscles`: the point-to-point muscles along node polylines;
* :class:`RigidBodies`: gravity on the dynamic rigid bodies and their inertia (mass blocks);
* :class:`Attachments`: the geometric stiffness of the nodes attached to rotating bodies (the second
  derivative of the node positions in the body rotation, times the node forces of the terms before it);
* :class:`AxialMuscles`: the Peck muscles and passive springs between points.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np
import scipy.sparse as sp

from workbench.fem.actuators import PeckLaw
from workbench.fem.assembly import Evaluation

if TYPE_CHECKING:
    from workbench.fem.model import FEModel, State


@dataclass
class Blocks:
    """Small stiffness or mass blocks in reduced coordinates as COO triplets (summed where they repeat)."""

    rows: list[np.ndarray] = field(default_factory=list)
    cols: list[np.ndarray] = field(default_factory=list)
    vals: list[np.ndarray] = field(default_factory=list)

    def add(self, dofs: np.ndarray, block: np.ndarray, cols: np.ndarray | None = None) -> None:
        """Adds the (k, m) ``block`` at rows ``dofs`` (k,) and columns ``cols`` (m,) (default: ``dofs``)."""
        rr, cc = np.meshgrid(dofs, dofs if cols is None else cols, indexing="ij")
        self.rows.append(rr.ravel())
        self.cols.append(cc.ravel())
        self.vals.append(block.ravel())

    def extend(self, other: Blocks) -> None:
        self.rows += other.rows
        self.cols += other.cols
        self.vals += other.vals

    def __bool__(self) -> bool:
        return bool(self.rows)

    def matrix(self, ndof: int) -> sp.csr_matrix:
        """The (ndof, ndof) sum of the blocks."""
        if not self.rows:
            return sp.csr_matrix((ndof, ndof))
        return sp.csr_matrix((np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
                             shape=(ndof, ndof))


@dataclass
class TermContext:
    """What the terms are evaluated at.

    ``activations``: actuator -> activation in [0, 1]; ``load_scale`` scales gravity and the nodal forces;
    ``theta`` (E,) carried element dilatations and ``psd`` (also the PSD-projected FE tangent): see
    ``Assembler.evaluate``. ``P`` (3n, ndof): the velocity map at ``state``; ``simple``: P only selects the
    free node components. ``node_gradient`` (3n,) N: the sum of the node gradients of the terms evaluated
    so far (what :class:`Attachments` needs).
    """

    model: FEModel
    state: State
    activations: Mapping[str, float]
    load_scale: float = 1.0
    need_tangent: bool = True
    theta: np.ndarray | None = None
    psd: bool = False
    P: sp.csr_matrix = field(init=False)
    simple: bool = field(init=False)
    ndof: int = field(init=False)
    node_gradient: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.P = self.model.velocity_map(self.state)
        self.simple = self.model._selection_only()
        self.ndof = self.model.layout()[2]
        self.node_gradient = np.zeros(3 * self.model.n_nodes)


@dataclass
class TermEvaluation:
    """One term at a state.

    energy: J. node_gradient: (3n,) dE/dx in node coordinates, N (None: acts on no FE node directly).
    force: (ndof,) reduced force besides ``-P^T node_gradient``, N. stiffness: (ndof, ndof) sparse,
    N/m, N, N m (per reduced dof pair); stiffness_psd: its PSD-projected version where it differs;
    blocks: further stiffness as small blocks. mass: (ndof, ndof) reduced mass, kg and kg m^2;
    mass_blocks: further mass as blocks. elastic: the assembler's evaluation (:class:`Continuum`).
    """

    energy: float = 0.0
    node_gradient: np.ndarray | None = None
    force: np.ndarray | None = None
    stiffness: sp.csr_matrix | None = None
    stiffness_psd: sp.csr_matrix | None = None
    blocks: Blocks = field(default_factory=Blocks)
    mass: sp.csr_matrix | None = None
    mass_blocks: Blocks = field(default_factory=Blocks)
    elastic: Evaluation | None = None

    def reduced_force(self, ctx: TermContext) -> np.ndarray:
        """The term's whole reduced force (ndof,) N: ``-P^T node_gradient + force``."""
        f = np.zeros(ctx.ndof)
        if self.node_gradient is not None:
            f -= ctx.P.T @ self.node_gradient
        if self.force is not None:
            f += self.force
        return f

    def reduced_stiffness(self, ndof: int) -> sp.csr_matrix:
        """The term's whole reduced stiffness (ndof, ndof): ``stiffness`` plus its blocks."""
        K = self.blocks.matrix(ndof)
        return K if self.stiffness is None else (self.stiffness + K).tocsr()


class ForceTerm(Protocol):
    """A force term: ``evaluate(ctx)`` at ``ctx.state``. ``rayleigh``: its stiffness and mass are the
    ones Rayleigh damping is made of (the FE continuum's)."""

    rayleigh: ClassVar[bool]

    def evaluate(self, ctx: TermContext) -> TermEvaluation: ...


class Continuum:
    """Hyperelastic elements and continuum muscle bundles (``FEModel.bundles``), through the assembler."""

    rayleigh: ClassVar[bool] = True

    def evaluate(self, ctx: TermContext) -> TermEvaluation:
        model, act = ctx.model, ctx.activations
        coef, kappa = model.element_coefficients(act)
        fibres = []
        for b in model.bundles.values():
            b.fibres.activation = act[b.name]
            fibres.append(b.fibres)
        ev = model.assembler.evaluate(ctx.state.x, coef, kappa, model.bulk_log, fibres,
                                      model.formulation == "mean_dilatation", ctx.need_tangent, theta=ctx.theta,
                                      psd=ctx.psd)
        K = Kpsd = None
        if ctx.need_tangent and ev.stiffness is not None:
            K = model._reduce(ev.stiffness, ctx.state)
            if ev.stiffness_psd is not None:
                Kpsd = model._reduce(ev.stiffness_psd, ctx.state)
        return TermEvaluation(ev.energy, ev.gradient, stiffness=K, stiffness_psd=Kpsd,
                              mass=model._fe_mass(ctx.P, ctx.simple, ctx.state), elastic=ev)


class NodalLoads:
    """``FEModel.nodal_forces`` (n, 3) N and gravity on the lumped node masses, times ``load_scale``:
    energy ``-f . x``, no stiffness."""

    rayleigh: ClassVar[bool] = False

    def evaluate(self, ctx: TermContext) -> TermEvaluation:
        model = ctx.model
        fext = ctx.load_scale * (model.nodal_forces + model.node_mass[:, None] * model.gravity[None])
        return TermEvaluation(-float(np.sum(fext * ctx.state.x)), -fext.ravel())


class FibreMuscles:
    """Point-to-point muscles along node polylines (``FEModel.fibre_muscles``): each segment pulls its two
    nodes together with ``max_force w`` times its law's tension."""

    rayleigh: ClassVar[bool] = False

    def evaluate(self, ctx: TermContext) -> TermEvaluation:
        model, x = ctx.model, ctx.state.x
        segs, T, dT, pot = [], [], [], []
        for fm in model.fibre_muscles.values():
            a = ctx.activations[fm.name]
            if a == 0.0 and not isinstance(fm.law, PeckLaw):
                continue
            d = x[fm.segments[:, 1]] - x[fm.segments[:, 0]]
            ln = np.linalg.norm(d, axis=1)
            t, dt, pe = fm.law.force(ln, np.full(len(ln), a))
            s = fm.max_force * fm.weights
            segs.append(fm.segments)
            T.append(t * s)
            dT.append(dt * s)
            pot.append(pe * s)
        if not segs:
            return TermEvaluation()
        nn = model.n_nodes
        seg = np.vstack(segs)
        Tn, dTn = np.concatenate(T), np.concatenate(dT)
        d = x[seg[:, 1]] - x[seg[:, 0]]
        ln = np.linalg.norm(d, axis=1)
        u = d / ln[:, None]
        g = Tn[:, None] * u
        grad = np.zeros((nn, 3))
        np.add.at(grad, seg[:, 1], g)
        np.add.at(grad, seg[:, 0], -g)
        K = None
        if ctx.need_tangent:
            uu = np.einsum("si,sj->sij", u, u)
            k = dTn[:, None, None] * uu + (Tn / ln)[:, None, None] * (np.eye(3)[None] - uu)
            dofs = np.concatenate([3 * seg[:, :1] + np.arange(3), 3 * seg[:, 1:] + np.arange(3)], axis=1)
            kk = np.zeros((len(seg), 6, 6))
            kk[:, :3, :3] = k
            kk[:, 3:, 3:] = k
            kk[:, :3, 3:] = -k
            kk[:, 3:, :3] = -k
            r = np.repeat(dofs, 6, axis=1).ravel()
            c = np.tile(dofs, (1, 6)).ravel()
            Kfull = sp.csr_matrix((kk.ravel(), (r, c)), shape=(3 * nn, 3 * nn))
            if Kfull.nnz:
                K = (ctx.P.T @ Kfull @ ctx.P).tocsr()
        return TermEvaluation(float(np.concatenate(pot).sum()), grad.ravel(), stiffness=K)


class RigidBodies:
    """Gravity on the dynamic rigid bodies (force ``load_scale m g`` on the centre of mass, energy
    ``-m g . p``) and their inertia: mass blocks ``m I`` and the world-frame inertia ``R I_body R^T``."""

    rayleigh: ClassVar[bool] = False

    def evaluate(self, ctx: TermContext) -> TermEvaluation:
        model, state = ctx.model, ctx.state
        offs = model.layout()[1]
        out = TermEvaluation()
        if not (offs >= 0).any():
            return out
        out.force = np.zeros(ctx.ndof)
        for i, bdy in enumerate(model.bodies):
            o = offs[i]
            if o < 0:
                continue
            fg = ctx.load_scale * bdy.mass * model.gravity
            out.force[o:o + 3] += fg
            out.energy -= float(fg @ state.body_p[i])
            blk = np.zeros((6, 6))
            blk[:3, :3] = bdy.mass * np.eye(3)
            blk[3:, 3:] = state.body_R[i] @ bdy.inertia @ state.body_R[i].T
            out.mass_blocks.add(np.arange(o, o + 6), blk)
        return out


class Attachments:
    """Geometric stiffness of the FE nodes attached to dynamic bodies: their positions ``p + R d0`` are
    nonlinear in the body rotation, so the node forces F of the terms summed before this one
    (``ctx.node_gradient = -F``) add ``(F . d) I - (F d^T + d F^T) / 2`` (summed over the body's attached
    nodes, d = x - p) to the rotation block; the symmetric part of the exact derivative, which is exact
    where the forces' torque about the body vanishes. No energy or force of its own."""

    rayleigh: ClassVar[bool] = False

    def evaluate(self, ctx: TermContext) -> TermEvaluation:
        out = TermEvaluation()
        if not ctx.need_tangent:
            return out
        model, state = ctx.model, ctx.state
        offs = model.layout()[1]
        gnode = ctx.node_gradient.reshape(-1, 3)
        for i in range(len(model.bodies)):
            o = offs[i]
            if o < 0:
                continue
            att = np.flatnonzero(model._attached == i)
            if not len(att):
                continue
            f = -gnode[att]
            dd = state.x[att] - state.body_p[i]
            H = -0.5 * (np.einsum("ki,kj->ij", f, dd) + np.einsum("ki,kj->ij", dd, f)) + np.sum(f * dd) * np.eye(3)
            out.blocks.add(np.arange(o + 3, o + 6), H)
        return out


class AxialMuscles:
    """Peck muscles and passive springs between two points (``FEModel.axial_muscles``): tension t along
    the unit vector u from origin to insertion, reduced through the points' velocity Jacobians J;
    stiffness ``J^T (t' u u^T + t / l (I - u u^T)) J`` (without the second derivative of points fixed to
    rotating bodies)."""

    rayleigh: ClassVar[bool] = False

    def evaluate(self, ctx: TermContext) -> TermEvaluation:
        model, state = ctx.model, ctx.state
        out = TermEvaluation()
        if not model.axial_muscles:
            return out
        out.force = np.zeros(ctx.ndof)
        plan = _axial_plan(model)
        if plan is not None:
            return _axial_vectorised(ctx, plan, out)
        for am in model.axial_muscles.values():
            a = ctx.activations[am.name]
            xa, xb = model.point_position(am.origin, state), model.point_position(am.insertion, state)
            d = xb - xa
            ln = float(np.linalg.norm(d))
            u = d / ln
            t, dt, pe = am.law.force(np.array([ln]), np.array([a]))
            out.energy += float(pe[0])
            # J(insertion) - J(origin) on the columns where either may be non-zero
            ci, Ji = model.point_jacobian_columns(am.insertion, state, ctx.P)
            co, Jo = model.point_jacobian_columns(am.origin, state, ctx.P)
            cols = np.union1d(ci, co)
            Jd = np.zeros((3, len(cols)))
            Jd[:, np.searchsorted(cols, ci)] += Ji
            Jd[:, np.searchsorted(cols, co)] -= Jo
            out.force[cols] -= float(t[0]) * (u @ Jd)
            if ctx.need_tangent:
                k = float(dt[0]) * np.outer(u, u) + float(t[0]) / ln * (np.eye(3) - np.outer(u, u))
                nz = np.flatnonzero(np.abs(Jd).sum(axis=0))
                out.blocks.add(cols[nz], Jd[:, nz].T @ k @ Jd[:, nz])
        return out


@dataclass
class _AxialPlan:
    """The axial muscles as arrays (m muscles), when all are Peck muscles between body or fixed points:
    per end (0 origin, 1 insertion) the body index (-1 for a fixed point), its dof offset (-1: not
    dynamic), the local (body) or world (fixed) position (m, 3); the laws' parameters (m,)."""

    key: tuple
    names: list[str]
    body: np.ndarray  #: (2, m)
    offset: np.ndarray  #: (2, m)
    local: np.ndarray  #: (2, m, 3)
    law: tuple[np.ndarray, ...]  #: max_force, lopt, lmax, tendon_ratio, passive_fraction


def _axial_plan(model: FEModel) -> _AxialPlan | None:
    """The kept :class:`_AxialPlan` of the model's axial muscles (None: some are of another kind)."""
    from workbench.fem.points import BodyPoint, FixedPoint

    muscles = list(model.axial_muscles.values())
    key = (model.layout(), tuple(id(m) for m in muscles), tuple(id(m.law) for m in muscles),
           tuple(id(m.origin) for m in muscles), tuple(id(m.insertion) for m in muscles))
    plan = getattr(model, "_axial_plan_cache", None)
    if plan is not None and plan.key[0] is key[0] and plan.key[1:] == key[1:]:
        return plan
    ok = all(isinstance(m.law, PeckLaw) and m.law.damping == 0.0 and isinstance(m.origin, BodyPoint | FixedPoint)
             and isinstance(m.insertion, BodyPoint | FixedPoint) for m in muscles)
    if not ok:
        return None
    offs = model.layout()[1]
    body = np.full((2, len(muscles)), -1)
    local = np.zeros((2, len(muscles), 3))
    for j, m in enumerate(muscles):
        for e, p in enumerate((m.origin, m.insertion)):
            if isinstance(p, BodyPoint):
                body[e, j] = model.body_index(p.body)
                local[e, j] = p.local
            elif isinstance(p, FixedPoint):
                local[e, j] = p.position
    offset = np.where(body >= 0, offs[np.maximum(body, 0)] if len(offs) else -1, -1)
    law = tuple(np.array([getattr(m.law, a) for m in muscles], dtype=np.float64)
                for a in ("max_force", "lopt", "lmax", "tendon_ratio", "passive_fraction"))
    plan = _AxialPlan(key, [m.name for m in muscles], body, offset, local, law)
    model._axial_plan_cache = plan  # type: ignore[attr-defined]
    return plan


def _axial_vectorised(ctx: TermContext, plan: _AxialPlan, out: TermEvaluation) -> TermEvaluation:
    """:class:`AxialMuscles` for all muscles at once (the same formulas, summed in another order)."""
    from workbench.fem.actuators import peck_force
    from workbench.fem.rigid import skew

    state = ctx.state
    m = len(plan.names)
    pos = np.empty((2, m, 3))
    J = np.zeros((2, m, 3, 6))
    for e in range(2):
        bi = plan.body[e]
        onb = bi >= 0
        pos[e] = plan.local[e]
        if onb.any():
            d = np.einsum("kij,kj->ki", state.body_R[bi[onb]], plan.local[e, onb])
            pos[e, onb] = state.body_p[bi[onb]] + d
            Je = np.zeros((int(onb.sum()), 3, 6))
            Je[:, :, :3] = np.eye(3)
            Je[:, :, 3:] = -skew(d)
            J[e, onb] = Je
    dvec = pos[1] - pos[0]
    ln = np.linalg.norm(dvec, axis=1)
    u = dvec / ln[:, None]
    a = np.array([ctx.activations[n] for n in plan.names], dtype=np.float64)
    t, dt, pe = peck_force(ln, a, *plan.law)
    for v in pe:
        out.energy += float(v)
    # J(insertion) - J(origin) on the columns [insertion body's 6 dofs, origin body's 6 dofs] (m, 3, 12)
    Jd = np.concatenate([J[1], -J[0]], axis=2)
    cols = np.concatenate([plan.offset[1][:, None] + np.arange(6), plan.offset[0][:, None] + np.arange(6)], axis=1)
    live = np.concatenate([np.repeat(plan.offset[1][:, None] >= 0, 6, axis=1),
                           np.repeat(plan.offset[0][:, None] >= 0, 6, axis=1)], axis=1)
    g = -t[:, None] * np.einsum("mi,mic->mc", u, Jd)
    assert out.force is not None
    out.force += np.bincount(cols[live], g[live], minlength=ctx.ndof)
    if ctx.need_tangent:
        uu = np.einsum("mi,mj->mij", u, u)
        k = dt[:, None, None] * uu + (t / ln)[:, None, None] * (np.eye(3) - uu)
        blk = np.einsum("mia,mij,mjb->mab", Jd, k, Jd)  # (m, 12, 12)
        pair = live[:, :, None] & live[:, None, :]
        out.blocks.rows.append(np.broadcast_to(cols[:, :, None], blk.shape)[pair])
        out.blocks.cols.append(np.broadcast_to(cols[:, None, :], blk.shape)[pair])
        out.blocks.vals.append(blk[pair])
    return out


#: the terms of every FE model, in the order ``FEModel.evaluate`` sums them (Attachments after the terms
#: on FE nodes, whose forces it needs)
DEFAULT_TERMS: tuple[ForceTerm, ...] = (Continuum(), NodalLoads(), FibreMuscles(), RigidBodies(), Attachments(),
                                        AxialMuscles())
