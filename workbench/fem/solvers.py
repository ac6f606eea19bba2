"""Static equilibrium (Newton, line search, load steps) and implicit dynamics (linearised backward Euler).

Both work in the model's reduced coordinates and solve sparse systems with a direct LU factorisation
(``scipy.sparse.linalg.splu``). Joints enter through their constraint rows with an active-set treatment
of one-sided constraints. On failure (an inverted element, no convergence) they raise
:class:`~workbench.errors.ConvergenceError` and leave the model's state and activations unchanged.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from workbench.errors import ConvergenceError, InputError
from workbench.fem.assembly import InvertedElementError
from workbench.fem.linear import factorize
from workbench.fem.model import FEModel, State

log = logging.getLogger(__name__)


def _factor(A: sp.spmatrix) -> Callable[[np.ndarray], np.ndarray]:
    return factorize(A)


def _constraint_rows(model: FEModel, state: State) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    if not model.constraints:
        return None
    Gs, gs, us = [], [], []
    for c in model.constraints:
        G, g, u = c.evaluate(model, state)
        Gs.append(sp.csr_matrix(G).toarray())
        gs.append(g)
        us.append(u)
    return np.vstack(Gs), np.concatenate(gs), np.concatenate(us)


def solve_constrained(solve: Callable[[np.ndarray], np.ndarray], rhs: np.ndarray,
                      rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
                      max_iter: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """Solves ``A u = rhs + G^T lam`` with ``G u = b`` (bilateral) or ``G u >= b, lam >= 0`` (unilateral).

    rows = (G (c, ndof), b (c,), unilateral (c,) bool). Returns (u, lam (c,)).
    """
    u0 = solve(rhs)
    if rows is None:
        return u0, np.zeros(0)
    G, b, uni = rows
    ycols: dict[int, np.ndarray] = {}  # A^-1 G^T columns, solved only for rows that become active

    def Y(ia: np.ndarray) -> np.ndarray:
        missing = [int(i) for i in ia if int(i) not in ycols]
        if missing:
            sol = solve(G[missing].T.copy())
            sol = sol.reshape(len(u0), len(missing))
            for j, i in enumerate(missing):
                ycols[i] = sol[:, j]
        return np.column_stack([ycols[int(i)] for i in ia]) if len(ia) else np.zeros((len(u0), 0))

    r0 = G @ u0
    active = (~uni) | (r0 < b)
    lam = np.zeros(len(b))
    u = u0
    for _ in range(max_iter):
        lam = np.zeros(len(b))
        ia = np.flatnonzero(active)
        if len(ia):
            Ya = Y(ia)
            lam[ia] = np.linalg.lstsq(G[ia] @ Ya, b[ia] - r0[ia], rcond=None)[0]
            u = u0 + Ya @ lam[ia]
        else:
            u = u0
        neg = uni & active & (lam < 0)
        viol = uni & ~active & (G @ u < b - 1e-12 * (1.0 + np.abs(b)))
        if not neg.any() and not viol.any():
            break
        active = (active & ~neg) | viol
    return u, lam


@dataclass
class StaticResult:
    iterations: int
    residual: float  #: final reduced force norm (N)
    energy: float  #: potential energy (J)
    load_steps: int


def static_solve(model: FEModel, activations: Mapping[str, float] | None = None, load_steps: int = 1,
                 tol: float = 1e-8, max_iter: int = 30) -> StaticResult:
    """Static equilibrium under activations (name -> a in [0, 1]; None keeps the model's).

    Activations go linearly from the model's current ones to the target over ``load_steps``; gravity
    and nodal forces are scaled by the same fraction, and prescribed node positions (``fix_nodes`` with
    ``positions``) move from where they were to their targets. Convergence: reduced force norm <= tol x the
    initial one (or a negligible step). Updates ``model.state`` (velocities zeroed) and ``model.controls``.
    """
    if load_steps < 1:
        raise InputError(f"must be >= 1, got {load_steps}", "load_steps")
    target = model._checked_controls(activations)
    start = dict(model.controls)
    names = set(target) | set(start)
    state = model.state.copy()
    target_x = state.x.copy()
    fixed = model._fixed
    moved_from = np.where(fixed, model.prescribed_from, target_x)
    total_it = 0
    res = 0.0
    energy = 0.0
    f_ref = 0.0
    for k in range(1, load_steps + 1):
        frac = k / load_steps
        ctl = {n: start.get(n, 0.0) + (target.get(n, 0.0) - start.get(n, 0.0)) * frac for n in names}
        scale = frac if load_steps > 1 else 1.0
        state.x[fixed] = (moved_from + frac * (target_x - moved_from))[fixed]
        try:
            ev = model.evaluate(state, ctl, True, scale)
        except InvertedElementError as exc:
            raise ConvergenceError(f"static solve: {exc}") from exc
        f_ref = max(f_ref, float(np.linalg.norm(ev.force)))
        converged = False
        lin = model.linear_solver("static")
        for it in range(max_iter):
            f = ev.force
            res = float(np.linalg.norm(f))
            if res <= tol * max(f_ref, 1e-30):
                converged = True
                break
            rows = _constraint_rows(model, state)
            if rows is not None:
                rows = (rows[0], -rows[1], rows[2])
            assert ev.K is not None
            du, _ = solve_constrained(lin.solver(ev.K, fresh=it == 0), f, rows)
            total_it += 1
            slope = -float(f @ du)
            alpha = 1.0
            trial_ev = None
            for _ls in range(12):
                trial = model.displaced(state, alpha * du)
                try:
                    te = model.evaluate(trial, ctl, False, scale)
                except InvertedElementError:
                    alpha *= 0.5
                    continue
                if te.energy <= ev.energy + 1e-4 * alpha * slope or np.linalg.norm(te.force) < res:
                    trial_ev = te
                    break
                alpha *= 0.5
            if trial_ev is None:
                raise ConvergenceError("static solve: line search failed (element inversion or no descent)")
            state = trial
            ev = model.evaluate(state, ctl, True, scale)
            if float(np.abs(alpha * du).max()) <= 1e-14 * max(1.0, float(np.abs(state.x).max())):
                converged = True
                res = float(np.linalg.norm(ev.force))
                break
        if not converged:
            raise ConvergenceError(f"static solve: no convergence in {max_iter} iterations (residual {res:.3g} N, "
                                   f"load step {k}/{load_steps})")
        energy = ev.energy
    state.v[:] = 0.0
    state.body_v[:] = 0.0
    model.state = state
    model.prescribed_from = state.x.copy()
    model.controls = target
    return StaticResult(total_it, res, energy, load_steps)


def _system(model: FEModel, h: float, controls: Mapping[str, float]) -> tuple[sp.csr_matrix, np.ndarray, object]:
    ev = model.evaluate(model.state, controls, True)
    assert ev.K is not None and ev.K_fe is not None
    alpha, beta = model.rayleigh
    fg, Dv = model.velocity_forces(model.state)
    if ev.K is ev.K_fe and Dv.nnz == 0 and ev.M is ev.M_fe and model._selection_only():
        # common case (no moving bodies): A = (h beta + h^2) K + (1 + h alpha) M with M diagonal
        K = ev.K
        data = K.data * (h * beta + h * h)
        data[_diagonal_positions(K)] += (1.0 + h * alpha) * ev.M.diagonal()
        A = sp.csr_matrix((data, K.indices, K.indptr), shape=K.shape)
    else:
        D = alpha * ev.M_fe + beta * ev.K_fe + Dv
        A = (ev.M + h * D + (h * h) * ev.K).tocsr()
    u = model.reduced_velocity(model.state)
    rhs = ev.M @ u + h * (ev.force + fg)
    return A, rhs, ev


_DIAG_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _diagonal_positions(A: sp.csr_matrix) -> np.ndarray:
    """Positions of the diagonal entries in A.data (all must be stored), cached per sparsity pattern."""
    key = id(A.indptr)
    hit = _DIAG_CACHE.get(key)
    if hit is not None and hit[0] is A.indptr:
        return hit[1]
    n = A.shape[0]
    rows = np.repeat(np.arange(n), np.diff(A.indptr))
    pos = np.flatnonzero(rows == A.indices)
    if len(pos) != n:
        raise ConvergenceError("system matrix lacks diagonal entries")
    if len(_DIAG_CACHE) > 16:
        _DIAG_CACHE.clear()
    _DIAG_CACHE[key] = (A.indptr, pos)
    return pos


def step(model: FEModel, h: float = 0.01, activations: Mapping[str, float] | None = None,
         tangent_interval: int = 1) -> None:
    """One linearised backward-Euler step of length h (s) with the joints; updates ``model.state``.

    ``(M + h D + h^2 K) u+ = M u + h f`` with D = alpha M + beta K (Rayleigh, FE part) plus the bodies'
    and axial muscles' damping, f the non-dissipative forces (elastic, muscles, loads, gyroscopic);
    then q+ = q + h u+ (rotations by the exponential map).

    ``tangent_interval`` > 1 keeps the factorised matrix (tangent K, D) for that many steps and only
    re-evaluates the forces: a linearly implicit Euler step with a lagged Jacobian (still first order;
    much cheaper per step, slightly different damping). 1 (default) uses the tangent of every step.
    """
    if not h > 0:
        raise InputError(f"must be > 0, got {h}", "h")
    if tangent_interval < 1:
        raise InputError(f"must be >= 1, got {tangent_interval}", "tangent_interval")
    ctl = model._checked_controls(activations)
    lagged = model._lagged_step
    try:
        if tangent_interval > 1 and lagged is not None and lagged[0] == h and lagged[1] is model.layout() \
                and lagged[3] < tangent_interval:
            ev = model.evaluate(model.state, ctl, False)
            u0 = model.reduced_velocity(model.state)
            rhs = ev.M @ u0 + h * (ev.force + model.velocity_forces(model.state)[0])
            solve = lagged[2]
            model._lagged_step = (lagged[0], lagged[1], lagged[2], lagged[3] + 1)
        else:
            A, rhs, _ = _system(model, h, ctl)
            if tangent_interval > 1:
                solve = model.linear_solver("lagged").factor(A)
                model._lagged_step = (h, model.layout(), solve, 1)
            else:
                solve = model.linear_solver("dynamic").solver(A)
    except InvertedElementError as exc:
        raise ConvergenceError(f"step at t = {model.state.time:.4f} s: {exc}") from exc
    rows = _constraint_rows(model, model.state)
    if rows is not None:
        rows = (rows[0], -rows[1] / h, rows[2])
    u, _ = solve_constrained(solve, rhs, rows)
    if not np.isfinite(u).all():
        raise ConvergenceError(f"step at t = {model.state.time:.4f} s: non-finite velocities")
    new = model.displaced(model.state, u, h, set_velocity=True)
    new.time = model.state.time + h
    try:
        model.check_inversion(new)
    except InvertedElementError as exc:
        raise ConvergenceError(f"step at t = {model.state.time:.4f} s: {exc}; reduce h") from exc
    model.state = new
    model.controls = ctl


def implicit_step_system(model: FEModel, h: float, activations: Mapping[str, float] | None = None
                         ) -> tuple[sp.csr_matrix, np.ndarray, object,
                                    tuple[np.ndarray, np.ndarray, np.ndarray] | None]:
    """The system :func:`step` solves at the current state, for inverse solvers.

    Returns (A (ndof, ndof), rhs (ndof,), the force evaluation at ``activations``, rows): ``A u+ = rhs +
    G^T lam`` with the joints' rows = (G (c, ndof), b (c,), unilateral (c,) bool), ``G u+ = b`` or
    ``G u+ >= b`` (velocity form, scaled by h as :func:`step` does), or None without joints.
    ``solve_constrained(solver_of_A, rhs, rows)`` then gives the velocities :func:`step` takes.
    """
    if not h > 0:
        raise InputError(f"must be > 0, got {h}", "h")
    ctl = model._checked_controls(activations)
    try:
        A, rhs, ev = _system(model, h, ctl)
    except InvertedElementError as exc:
        raise ConvergenceError(f"step at t = {model.state.time:.4f} s: {exc}") from exc
    rows = _constraint_rows(model, model.state)
    if rows is not None:
        rows = (rows[0], -rows[1] / h, rows[2])
    return A, rhs, ev, rows


@dataclass
class StepSystem:
    """The implicit step at the current state, for inverse solvers (reduced coordinates, ndof).

    solve(rhs) applies the factorised ``A = M + h D + h^2 K``; ``rhs0`` is the right-hand side with all
    controls zero; ``unit_forces[:, j] = f(e_j) - f(0)`` for control ``control_names[j]``; the next
    velocities for controls a are ``solve(rhs0 + h unit_forces @ a)`` (joints not included);
    ``marker_jacobian`` (3 nm, ndof) gives marker velocities ``J u`` (node-major).
    """

    h: float
    A: sp.csr_matrix
    solve: Callable[[np.ndarray], np.ndarray]
    rhs0: np.ndarray
    unit_forces: np.ndarray
    control_names: list[str]
    marker_jacobian: sp.csr_matrix
    velocity: np.ndarray  #: current reduced velocities u (ndof,)
    marker_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def velocities(self, activations: np.ndarray) -> np.ndarray:
        return self.solve(self.rhs0 + self.h * (self.unit_forces @ np.asarray(activations, dtype=np.float64)))


def step_system(model: FEModel, h: float = 0.01, activations: Mapping[str, float] | None = None) -> StepSystem:
    """Builds the :class:`StepSystem` at the current state; the matrix uses the stiffness at
    ``activations`` (default: zero), the force columns come from one force evaluation per control."""
    names = model.control_names
    base = {} if activations is None else model._checked_controls(activations)
    try:
        A, _, _ = _system(model, h, base)
        zero = {n: 0.0 for n in names}
        f0 = model.evaluate(model.state, zero, False)
        u = model.reduced_velocity(model.state)
        rhs0 = f0.M @ u + h * (f0.force + model.velocity_forces(model.state)[0])
        cols = []
        for n in names:
            fj = model.evaluate(model.state, {**zero, n: 1.0}, False).force
            cols.append(fj - f0.force)
    except InvertedElementError as exc:
        raise ConvergenceError(str(exc)) from exc
    U = np.column_stack(cols) if cols else np.zeros((model.ndof, 0))
    return StepSystem(h, A, model.linear_solver("dynamic").solver(A), rhs0, U, list(names), model.marker_jacobian(), u,
                      model.marker_positions())


ActivationSpec = float | Callable[[float], float] | tuple[np.ndarray, np.ndarray]


def _activation_at(spec: ActivationSpec, t: float, name: str) -> float:
    if callable(spec):
        return float(spec(t))
    if isinstance(spec, tuple):
        ts, vs = (np.asarray(a, dtype=np.float64) for a in spec)
        if ts.ndim != 1 or ts.shape != vs.shape or len(ts) < 1:
            raise InputError("a time series is (times (k,), values (k,))", name)
        return float(np.interp(t, ts, vs))
    return float(spec)


@dataclass
class Trajectory:
    """Recorded motion: times (T,) s, nodes (T, n, 3) m, body_positions (T, nb, 3) m, body_rotations
    (T, nb, 3, 3), markers (T, nm, 3) m, activations (T, nc) for ``control_names``."""

    times: np.ndarray
    nodes: np.ndarray
    body_positions: np.ndarray
    body_rotations: np.ndarray
    markers: np.ndarray
    activations: np.ndarray
    control_names: list[str]


def forward_simulate(model: FEModel, activations: Mapping[str, ActivationSpec], duration: float,
                     h: float = 0.01, record_every: int = 1, tangent_interval: int = 1) -> Trajectory:
    """Integrates ``duration`` s in steps of h with activations per control (constant, callable(t) or
    (times, values) piecewise linear; unnamed controls keep 0). Records the start and every
    ``record_every``-th step; ``tangent_interval`` as in :func:`step`. On failure raises
    ConvergenceError; the model keeps the last good state."""
    if not (duration > 0 and h > 0):
        raise InputError("duration and h must be > 0", "duration")
    names = model.control_names
    for n in activations:
        if n not in names and n not in model.actuator_names:
            raise InputError(f"unknown control {n!r}; controls: {names}", "activations")
    n_steps = int(round(duration / h))

    def record(ctl: Mapping[str, float]) -> None:
        s = model.state
        times.append(s.time)
        nodes.append(s.x.copy())
        bp.append(s.body_p.copy())
        bR.append(s.body_R.copy())
        mk.append(model.marker_positions())
        acts.append([ctl.get(n, 0.0) for n in names])

    times: list[float] = []
    nodes: list[np.ndarray] = []
    bp: list[np.ndarray] = []
    bR: list[np.ndarray] = []
    mk: list[np.ndarray] = []
    acts: list[list[float]] = []
    record(model.controls)
    for k in range(n_steps):
        t = model.state.time + h
        ctl = {n: min(max(_activation_at(spec, t, n), 0.0), 1.0) for n, spec in activations.items()}
        step(model, h, ctl, tangent_interval)
        if (k + 1) % record_every == 0 or k == n_steps - 1:
            record(ctl)
    return Trajectory(np.array(times), np.array(nodes), np.array(bp), np.array(bR), np.array(mk),
                      np.array(acts), list(names))
