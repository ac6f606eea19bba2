"""Static equilibrium (trust-region Newton, load steps) and implicit dynamics (linearised backward Euler).

Both work in the model's reduced coordinates. Statics minimises the potential energy by a trust-region
Newton method: the step minimises the quadratic model with the exact tangent inside a trust region, by
conjugate gradients (Steihaug-Toint) preconditioned by a sparse Cholesky factorisation of the modified
tangent whose element matrices are projected on the positive semi-definite cone; the factorised matrix is
positive definite by construction, an indefinite exact tangent shows as negative curvature inside the CG
and ends the step on the trust-region boundary. Joints enter through their constraint rows with an
active-set treatment of one-sided constraints (then a line search on the energy replaces the trust
region). On failure (an inverted element, no convergence) they raise
:class:`~workbench.errors.ConvergenceError` and leave the model's state and activations unchanged.
"""

from __future__ import annotations

import logging
import weakref
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp

from workbench.errors import ConvergenceError, InputError
from workbench.fem.assembly import InvertedElementError
from workbench.fem.linear import factor_pcg, factorisation_cost, factorize
from workbench.fem.model import FEModel, ForceEvaluation, State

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
                      max_iter: int = 25, columns: dict[int, np.ndarray] | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Solves ``A u = rhs + G^T lam`` with ``G u = b`` (bilateral) or ``G u >= b, lam >= 0`` (unilateral).

    rows = (G (c, ndof), b (c,), unilateral (c,) bool). Returns (u, lam (c,)). ``columns``: the columns
    ``A^-1 G^T`` (row index -> (ndof,)) solved so far, kept by a caller that solves again with the same
    ``solve`` and G (filled in here as rows become active).
    """
    u0 = solve(rhs)
    if rows is None:
        return u0, np.zeros(0)
    G, b, uni = rows
    # A^-1 G^T columns, solved only for rows that become active
    ycols: dict[int, np.ndarray] = {} if columns is None else columns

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


class StaleFactorSolver:
    """Solves the step matrices of successive time steps by CG preconditioned by one kept factorisation.

    ``solver(A)`` returns ``b -> x`` with ``A x = b`` for b (n,) or (n, k) to a relative residual
    ``rtol`` per column (the columns are iterated together: one multi-column back-substitution and one
    sparse product per iteration). The factorisation (sparse Cholesky, or LU when A is not positive
    definite) is of an earlier A of the same shape. It is refreshed at the next matrix when the solves
    of the last one cost more than the mean per matrix since the factorisation, the factorisation
    included (the refresh that minimises the mean cost while the solves grow dearer as the matrices
    drift). Costs are counted, not timed, so the same run makes the same choices on any machine: one
    back-substituted column (with its CG iteration's sparse product) is 1, a factorisation ``factor_cost``
    (default :func:`~workbench.fem.linear.factorisation_cost`: on the 2500-dof tongue a factorisation
    costs about a hundred CG iterations with cholespy's simplicial CHOLMOD, about 25 with the
    supernodal one),
    or when a solve needed more than ``refactor_after`` iterations; at once (then solving directly) when
    CG meets non-positive curvature or does not converge in ``max_iter`` iterations; and while the kept
    factors are LU ones (back to Cholesky as soon as A is positive definite again).
    """

    def __init__(self, rtol: float = 1e-10, max_iter: int = 40, refactor_after: int = 25,
                 factor_cost: float | None = None) -> None:
        self.rtol = rtol
        self.factor_cost = factorisation_cost() if factor_cost is None else float(factor_cost)
        self.max_iter = max_iter
        self.refactor_after = refactor_after
        self.factorizations = 0
        self.iterations = 0  #: CG iterations (each over all the columns still unconverged)
        self.solves = 0
        self._factor: Callable[[np.ndarray], np.ndarray] | None = None
        self._shape: tuple[int, int] | None = None
        self._stale = False
        #: cost (back-substituted columns) of the factorisation, of the solves since it, of the current
        #: matrix's solves; matrices since the factorisation
        self._costs = [0.0, 0.0, 0.0]
        self._matrices = 0

    def _refactor(self, A: sp.csr_matrix) -> Callable[[np.ndarray], np.ndarray]:
        raw = factorize(A)

        def counted(b: np.ndarray) -> np.ndarray:
            self._costs[2] += 1.0 if b.ndim == 1 else float(b.shape[1])
            return raw(b)

        self._factor = counted
        self._costs = [self.factor_cost, 0.0, 0.0]
        self._matrices = 0
        self._shape = A.shape
        self._stale = not getattr(raw, "cholesky", False)
        self.factorizations += 1
        return self._factor

    def _worth_refactoring(self) -> bool:
        """Closes the last matrix's account: True when its solves cost more than the mean per matrix."""
        fact, spent, last = self._costs
        if self._matrices == 0:
            return False
        self._costs = [fact, spent + last, 0.0]
        return last > (fact + spent + last) / self._matrices

    def solver(self, A: sp.spmatrix) -> Callable[[np.ndarray], np.ndarray]:
        """``b -> x`` for this A (see the class docstring)."""
        A = sp.csr_matrix(A)
        exact = None
        if self._worth_refactoring() or self._factor is None or self._stale or self._shape != A.shape:
            exact = self._refactor(A)
        self._matrices += 1
        state = {"exact": exact}

        def solve(b: np.ndarray) -> np.ndarray:
            b = np.asarray(b, dtype=np.float64)
            self.solves += 1
            f = state["exact"]
            if f is not None:
                return f(np.ascontiguousarray(b))
            x = self._pcg(A, b.reshape(len(b), -1))
            if x is None:
                state["exact"] = f = self._refactor(A)
                self._matrices = 1
                return f(np.ascontiguousarray(b))
            return x.reshape(b.shape)

        return solve

    def _pcg(self, A: sp.csr_matrix, B: np.ndarray) -> np.ndarray | None:
        """Column-wise preconditioned CG from X = M^-1 B, all columns at once (B (n, k)); None on
        non-positive curvature or no convergence."""
        assert self._factor is not None
        f = self._factor
        if B.shape[1] == 1:
            x = self._pcg1(A, B[:, 0])
            return None if x is None else x[:, None]
        tol = self.rtol * np.linalg.norm(B, axis=0)
        X = f(np.ascontiguousarray(B))
        R = B - A @ X
        live = np.flatnonzero(np.linalg.norm(R, axis=0) > tol)
        if not len(live):
            return X
        Z = f(np.ascontiguousarray(R[:, live]))
        Pd = Z.copy()
        rz = np.einsum("ij,ij->j", R[:, live], Z)
        for it in range(self.max_iter):
            self.iterations += 1
            if it >= self.refactor_after:
                self._stale = True
            AP = A @ Pd
            pAp = np.einsum("ij,ij->j", Pd, AP)
            if not (pAp > 0).all():
                return None
            alpha = rz / pAp
            X[:, live] += Pd * alpha
            R[:, live] -= AP * alpha
            rn = np.linalg.norm(R[:, live], axis=0)
            keep = rn > tol[live]
            if not keep.any():
                return X
            live, Pd, rz = live[keep], Pd[:, keep], rz[keep]
            Z = f(np.ascontiguousarray(R[:, live]))
            rz_new = np.einsum("ij,ij->j", R[:, live], Z)
            Pd = Z + Pd * (rz_new / rz)
            rz = rz_new
        return None


    def _pcg1(self, A: sp.csr_matrix, b: np.ndarray) -> np.ndarray | None:
        """:meth:`_pcg` for one right-hand side b (n,), on plain vectors (:func:`factor_pcg`)."""
        assert self._factor is not None
        x, n = factor_pcg(A, b, self._factor, self.rtol, self.max_iter)
        self.iterations += n
        if n > self.refactor_after:
            self._stale = True
        return x


_STEP_SOLVERS: weakref.WeakKeyDictionary[FEModel, tuple[object, StaleFactorSolver]] = weakref.WeakKeyDictionary()


def step_solver(model: FEModel) -> StaleFactorSolver:
    """The :class:`StaleFactorSolver` of :func:`step` on ``model`` (new when the dof layout changed)."""
    hit = _STEP_SOLVERS.get(model)
    if hit is None or hit[0] is not model.layout():
        hit = (model.layout(), StaleFactorSolver())
        _STEP_SOLVERS[model] = hit
    return hit[1]


@dataclass
class StaticResult:
    iterations: int  #: Newton iterations (tangent evaluations and factorisations)
    residual: float  #: final reduced force norm (N)
    energy: float  #: potential energy (J)
    load_steps: int
    trials: int = 0  #: trial steps (energy evaluations; rejected ones reuse the factorisation)
    cg_iterations: int = 0  #: preconditioned CG iterations of the trust-region subproblems
    reference_force: float = 0.0  #: the force norm the tolerance is relative to (N)
    factorizations: int = 0  #: sparse Cholesky factorisations (the preconditioner is reused while it works)
    kept_tangents: int = 0  #: iterations on the previous iteration's tangent (chord steps, no tangent evaluation)


def steihaug_cg(K: sp.spmatrix, g: np.ndarray, M: sp.spmatrix, Minv: Callable[[np.ndarray], np.ndarray],
                radius: float, rtol: float = 1e-10, max_iter: int = 60) -> tuple[np.ndarray, bool, int]:
    """Approximate minimiser of ``g.s + s.K s / 2`` over ``||s||_M <= radius`` (Steihaug-Toint).

    K (n, n) symmetric, possibly indefinite; M (n, n) positive definite with solver Minv (the
    preconditioner, also the norm). Preconditioned CG from s = 0; stops at negative curvature or on the
    boundary (the step then goes to the boundary along the last direction) or when ``|K s + g| <= rtol
    |g|``. Returns (s (n,), on_boundary, CG iterations).
    """
    s = np.zeros_like(g)
    r = g.copy()
    y = Minv(r)
    d = -y
    ry = float(r @ y)
    gn = float(np.linalg.norm(g))
    ss = 0.0  # ||s||_M^2

    def boundary(s: np.ndarray, d: np.ndarray) -> np.ndarray:
        if not np.isfinite(radius):
            return s
        Md = M @ d
        a, b, c = float(d @ Md), 2.0 * float(s @ Md), ss - radius * radius
        tau = (-b + np.sqrt(max(b * b - 4.0 * a * c, 0.0))) / (2.0 * a)
        return s + tau * d

    for it in range(max_iter):
        Kd = K @ d
        kap = float(d @ Kd)
        if not kap > 0.0:
            return boundary(s, d), True, it + 1
        a = ry / kap
        sn = s + a * d
        ssn = float(sn @ (M @ sn))
        if ssn >= radius * radius:
            return boundary(s, d), True, it + 1
        s, ss = sn, ssn
        r = r + a * Kd
        if float(np.linalg.norm(r)) <= rtol * gn:
            return s, False, it + 1
        y = Minv(r)
        ry_new = float(r @ y)
        d = -y + (ry_new / ry) * d
        ry = ry_new
    return s, False, max_iter


def _psd_solver(K: sp.spmatrix, K_psd: sp.spmatrix) -> Callable[[np.ndarray], np.ndarray]:
    """Solves with the exact tangent K by CG preconditioned by the factorised PSD-projected K_psd; once
    K shows negative curvature (or CG stalls) it solves with K_psd itself for this and every later
    right-hand side (a modified-Newton step; one linear operator for all the joints' columns)."""
    Minv = factorize(K_psd)
    modified = [False]

    def solve(b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, dtype=np.float64)
        if b.ndim == 2:
            return np.column_stack([solve(c) for c in b.T]) if b.shape[1] else np.zeros_like(b)
        if not modified[0]:
            s, hit, n_cg = steihaug_cg(K, -b, K_psd, Minv, np.inf, max_iter=60)
            if not hit and n_cg < 60 and np.isfinite(s).all():
                return s
            modified[0] = True
        return Minv(b)

    return solve


def static_solve(model: FEModel, activations: Mapping[str, float] | None = None, load_steps: int = 1,
                 tol: float = 1e-8, max_iter: int = 60) -> StaticResult:
    """Static equilibrium under activations (name -> a in [0, 1]; None keeps the model's).

    Activations go linearly from the model's current ones to the target over ``load_steps``; gravity
    and nodal forces are scaled by the same fraction, and prescribed node positions (``fix_nodes`` with
    ``positions``) move from where they were to their targets. Convergence: reduced force norm <= tol x the
    initial one (or a negligible step); ``max_iter`` bounds the Newton iterations per load step. Without
    joints the steps come from the trust-region Newton method of the module docstring, with joints from a
    Newton iteration with a line search on the energy. Updates ``model.state`` (velocities zeroed) and
    ``model.controls``.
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
    counts = {"it": 0, "trials": 0, "cg": 0, "factorizations": 0, "kept": 0}
    res = 0.0
    energy = 0.0
    f_ref = 0.0
    for k in range(1, load_steps + 1):
        frac = k / load_steps
        ctl = {n: start.get(n, 0.0) + (target.get(n, 0.0) - start.get(n, 0.0)) * frac for n in names}
        scale = frac if load_steps > 1 else 1.0
        state.x[fixed] = (moved_from + frac * (target_x - moved_from))[fixed]
        try:
            ev = model.evaluate(state, ctl, True, scale, psd=True)
        except InvertedElementError as exc:
            raise ConvergenceError(f"static solve: {exc}") from exc
        f_ref = max(f_ref, float(np.linalg.norm(ev.force)))
        if model.constraints:
            state, ev, converged, res = _newton_line_search(model, state, ev, ctl, scale, tol * f_ref, max_iter,
                                                            counts)
        else:
            state, ev, converged, res = _newton_trust_region(model, state, ev, ctl, scale, tol * f_ref, max_iter,
                                                             counts)
        if not converged:
            raise ConvergenceError(f"static solve: no convergence in {max_iter} iterations (residual {res:.3g} N, "
                                   f"load step {k}/{load_steps})")
        energy = ev.energy
    log.debug("static solve: %d Newton iterations, %d trial steps, %d CG iterations, residual %.3g N",
              counts["it"], counts["trials"], counts["cg"], res)
    state.v[:] = 0.0
    state.body_v[:] = 0.0
    model.state = state
    model.prescribed_from = state.x.copy()
    model.controls = target
    return StaticResult(counts["it"], res, energy, load_steps, counts["trials"], counts["cg"], f_ref,
                        counts["factorizations"], counts["kept"])


def _negligible(step: np.ndarray, state: State) -> bool:
    return float(np.abs(step).max()) <= 1e-14 * max(1.0, float(np.abs(state.x).max()))


def _newton_trust_region(model: FEModel, state: State, ev: ForceEvaluation, ctl: Mapping[str, float],
                         scale: float, ftol: float, max_iter: int, counts: dict[str, int]
                         ) -> tuple[State, ForceEvaluation, bool, float]:
    """Trust-region Newton iterations at one load step until |f| <= ftol (N).

    Radius in the norm of the factorised modified tangent (sqrt(J)); trial steps are rated by the
    ratio of the actual to the predicted energy change (an inverted element counts as a failure). The
    factorised preconditioner is kept over iterations while the steps are interior Newton steps for
    which the CG needed at most ``refresh_cg`` iterations (the factorisation is the dominant cost of an
    iteration, with the element projections; a back-solve costs well under a hundredth of it). Near the
    solution the tangent itself is kept too, after an interior step that cut the force by a factor 20
    and then while each step cuts it by a factor 5 (chord steps: linear convergence at the rate of the
    change of the tangent, one force evaluation an iteration); the stopping test is always on the force
    at the new iterate.
    Returns (state, its evaluation with tangent, converged, residual N).
    """
    refresh_cg = 25
    lag_ratio, refresh_ratio = 0.05, 0.2
    kept = False
    radius: float | None = None
    res = float(np.linalg.norm(ev.force))
    res0 = max(res, 1e-300)
    M: sp.csr_matrix | None = None
    Minv: Callable[[np.ndarray], np.ndarray] | None = None
    last_cg, last_boundary = 0, True
    for _ in range(max_iter):
        if res <= ftol:
            return state, ev, True, res
        assert ev.K is not None
        if Minv is None or M is None or last_boundary or last_cg > refresh_cg:
            if ev.K_psd is None:
                ev = model.evaluate(state, ctl, True, scale, psd=True)
            assert ev.K_psd is not None
            M = ev.K_psd
            Minv = factorize(M)
            counts["factorizations"] += 1
        counts["it"] += 1
        g = -ev.force
        if radius is None:  # twice the modified-Newton step length (that step itself stays inside)
            y = Minv(g)
            radius = 2.0 * float(np.sqrt(max(float(g @ y), 0.0)))
        for _trial in range(40):
            # inexact Newton: CG to a relative residual shrinking with the force (quadratic convergence
            # kept; CG iterations are cheap next to a tangent evaluation)
            eta = min(1e-2, res / res0)
            s, on_boundary, n_cg = steihaug_cg(ev.K, g, M, Minv, radius, rtol=max(eta, 1e-10))
            last_cg, last_boundary = n_cg, on_boundary
            counts["cg"] += n_cg
            counts["trials"] += 1
            pred = float(g @ s) + 0.5 * float(s @ (ev.K @ s))
            trial = model.displaced(state, s)
            try:
                te = model.evaluate(trial, ctl, False, scale)
                actual = te.energy - ev.energy
                if pred < -1e-12 * max(abs(ev.energy), 1e-300):
                    rho = actual / pred
                else:  # at round-off level of the energy: judge by the force
                    rho = 1.0 if float(np.linalg.norm(te.force)) < res else 0.0
            except InvertedElementError:
                rho = -np.inf
            s_norm = float(np.sqrt(max(float(s @ (M @ s)), 0.0)))
            if rho < 0.25:
                radius = 0.25 * s_norm
            elif rho > 0.75 and on_boundary:
                radius = 2.0 * radius
            if rho > 0.05:
                break
            if not radius > 0.0 or _negligible(s, state):
                raise ConvergenceError("static solve: the trust region shrank to nothing (no descent)")
        else:
            raise ConvergenceError("static solve: no acceptable trial step in 40 tries")
        state = trial
        res_trial = float(np.linalg.norm(te.force))
        # the tangent is kept (a chord step) after an interior step that cut the force by lag_ratio or
        # more; a kept tangent that cut it by less than refresh_ratio is re-evaluated (the guard)
        keep = (not last_boundary and last_cg <= refresh_cg
                and res_trial < (refresh_ratio if kept else lag_ratio) * res)
        if keep:
            ev = replace(te, K=ev.K, K_fe=ev.K_fe, K_psd=None)
            counts["kept"] = counts.get("kept", 0) + 1
        else:
            try:  # the projected tangent only where the preconditioner will be refreshed
                ev = model.evaluate(state, ctl, True, scale, psd=last_boundary or last_cg > refresh_cg)
            except InvertedElementError as exc:  # pragma: no cover - the trial evaluation succeeded
                raise ConvergenceError(f"static solve: {exc}") from exc
        kept = keep
        res = float(np.linalg.norm(ev.force))
        if _negligible(s, state):
            return state, ev, True, res
    return state, ev, res <= ftol, res


def _newton_line_search(model: FEModel, state: State, ev: ForceEvaluation, ctl: Mapping[str, float],
                        scale: float, ftol: float, max_iter: int, counts: dict[str, int]
                        ) -> tuple[State, ForceEvaluation, bool, float]:
    """Newton iterations with the joints' rows and a backtracking line search on the energy."""
    res = float(np.linalg.norm(ev.force))
    for _ in range(max_iter):
        f = ev.force
        res = float(np.linalg.norm(f))
        if res <= ftol:
            return state, ev, True, res
        rows = _constraint_rows(model, state)
        if rows is not None:
            rows = (rows[0], -rows[1], rows[2])
        assert ev.K is not None and ev.K_psd is not None
        du, _ = solve_constrained(_psd_solver(ev.K, ev.K_psd), f, rows)
        counts["it"] += 1
        counts["factorizations"] += 1
        slope = -float(f @ du)
        alpha = 1.0
        trial_ev = None
        for _ls in range(12):
            counts["trials"] += 1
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
        ev = model.evaluate(state, ctl, True, scale, psd=True)
        if _negligible(alpha * du, state):
            return state, ev, True, float(np.linalg.norm(ev.force))
    res = float(np.linalg.norm(ev.force))
    return state, ev, res <= ftol, res


def _system(model: FEModel, h: float, controls: Mapping[str, float]) -> tuple[sp.csr_matrix, np.ndarray, object]:
    ev = model.evaluate(model.state, controls, True)
    fg, Dv = model.velocity_forces(model.state)
    A = _step_matrix(model, ev, ev.M, Dv, h)
    u = model.reduced_velocity(model.state)
    rhs = ev.M @ u + h * (ev.force + fg)
    return A, rhs, ev


def _step_matrix(model: FEModel, ev: ForceEvaluation, M: sp.csr_matrix, Dv: sp.csr_matrix,
                 h: float) -> sp.csr_matrix:
    """``M + h (alpha M_fe + beta K_fe + Dv) + h^2 K`` (ndof, ndof) with the tangent of ``ev``."""
    assert ev.K is not None and ev.K_fe is not None
    alpha, beta = model.rayleigh
    if ev.K is ev.K_fe and Dv.nnz == 0 and M is ev.M_fe and model._selection_only():
        # common case (no moving bodies): A = (h beta + h^2) K + (1 + h alpha) M with M diagonal
        K = ev.K
        data = K.data * (h * beta + h * h)
        data[_diagonal_positions(K)] += (1.0 + h * alpha) * M.diagonal()
        return sp.csr_matrix((data, K.indices, K.indptr), shape=K.shape)
    terms = [(1.0, M), (h * alpha, ev.M_fe), (h * beta, ev.K_fe), (h, Dv), (h * h, ev.K)]
    return _PATTERN_SUMS.setdefault(model, PatternSum())([(c, m) for c, m in terms if m.nnz])


class PatternSum:
    """``sum_i c_i A_i`` (n, n) of sparse matrices whose sparsity patterns repeat from call to call.

    The union pattern and each term's positions in its CSR data array are computed when the terms'
    patterns differ from the last call's (compared entry by entry) and reused otherwise, so that a
    sum is one scaled gather per term instead of a sparse addition each. Entries summing to zero stay
    stored (explicit zeros).
    """

    def __init__(self) -> None:
        self._patterns: list[tuple[np.ndarray, np.ndarray]] = []
        self._positions: list[np.ndarray] = []
        self._indptr = np.zeros(1, np.int32)
        self._indices = np.zeros(0, np.int32)
        self._shape: tuple[int, int] = (0, 0)

    def __call__(self, terms: list[tuple[float, sp.spmatrix]]) -> sp.csr_matrix:
        mats = []
        for _, m in terms:
            m = m if isinstance(m, sp.csr_matrix) else sp.csr_matrix(m)
            if not m.has_canonical_format:
                m = m.copy()
                m.sum_duplicates()
            mats.append(m)
        if not self._same(mats):
            self._build(mats)
        data = np.zeros(len(self._indices))
        for (c, _), m, pos in zip(terms, mats, self._positions, strict=True):
            data[pos] += c * m.data
        return sp.csr_matrix((data, self._indices, self._indptr), shape=self._shape)

    def _same(self, mats: list[sp.csr_matrix]) -> bool:
        if len(mats) != len(self._patterns) or not mats or mats[0].shape != self._shape:
            return False
        return all(np.array_equal(m.indptr, ip) and np.array_equal(m.indices, ix)
                   for m, (ip, ix) in zip(mats, self._patterns, strict=True))

    def _build(self, mats: list[sp.csr_matrix]) -> None:
        n = mats[0].shape[1]
        pattern = mats[0].copy()
        pattern.data = np.ones(len(pattern.data))
        for m in mats[1:]:  # positive entries: nothing cancels in the union
            pattern = pattern + sp.csr_matrix((np.ones(len(m.data)), m.indices, m.indptr), shape=m.shape)
        pattern.sort_indices()
        union = np.repeat(np.arange(pattern.shape[0], dtype=np.int64), np.diff(pattern.indptr)) * n + pattern.indices
        self._positions = [np.searchsorted(union, np.repeat(np.arange(m.shape[0], dtype=np.int64), np.diff(m.indptr))
                                           * n + m.indices) for m in mats]
        self._indices = pattern.indices.astype(np.int32)
        self._indptr = pattern.indptr.astype(np.int32)
        self._patterns = [(m.indptr.copy(), m.indices.copy()) for m in mats]
        self._shape = mats[0].shape


_PATTERN_SUMS: weakref.WeakKeyDictionary[FEModel, PatternSum] = weakref.WeakKeyDictionary()


def _fe_force(model: FEModel, ev: ForceEvaluation) -> np.ndarray:
    """Reduced force (ndof,) N of the FE elements alone (elastic and continuum muscle stress)."""
    assert ev.elastic is not None
    if model._selection_only():
        fd, _, ndof = model.layout()
        out = np.zeros(ndof)
        out[:len(fd)] = -ev.elastic.gradient[fd]
        return out
    return -np.asarray(ev.P.T @ ev.elastic.gradient).ravel()


@dataclass
class _LaggedMatrix:
    """The factorised step matrix of :func:`implicit_step`, kept over steps."""

    h: float
    layout: object
    A: sp.csr_matrix
    solve: Callable[[np.ndarray], np.ndarray]


_LAGGED: weakref.WeakKeyDictionary[FEModel, _LaggedMatrix] = weakref.WeakKeyDictionary()


@dataclass
class StepStats:
    """Counters of :func:`implicit_step` over the steps taken (per model)."""

    steps: int = 0
    iterations: int = 0  #: corrections (each one force evaluation and one back-substitution)
    refreshes: int = 0  #: tangent evaluations and factorisations of the step matrix


_STATS: weakref.WeakKeyDictionary[FEModel, StepStats] = weakref.WeakKeyDictionary()


def implicit_step_stats(model: FEModel) -> StepStats:
    """The counters of :func:`implicit_step` on ``model`` (created at zero on first use)."""
    return _STATS.setdefault(model, StepStats())


def implicit_step(model: FEModel, h: float = 0.01, activations: Mapping[str, float] | None = None,
                  newton: bool = False, tol: float = 1e-9, max_iter: int = 30, contraction: float = 0.5,
                  anderson: int = 5) -> None:
    """One fully implicit backward-Euler step of length h (s) with the joints; updates ``model.state``.

    Solves for the reduced velocities u+ (ndof,) with q+ = q + h u+ (rotations by the exponential map)::

        M (u+ - u) = h [f(q+) + f_g - alpha M_fe u+ - Dv u+] + beta [f_fe(q+) - f_fe(q)] + G^T lam

    f the non-dissipative forces (elastic, muscles, loads) at the step's activations, f_fe the FE
    elements' part of them, f_g the gyroscopic forces and Dv the bodies' and axial muscles' damping at
    the start of the step, and the joints' rows as :func:`step` has them. The stiffness-proportional
    Rayleigh term is taken on the secant of the FE forces over the step, ``beta K_fe u+`` to first
    order, so that the step needs forces only. The equations are solved by chord iterations
    ``A (u_{k+1} - u_k) = -R(u_k)`` from u_0 = 0 with ``A = M + h (alpha M_fe + beta K_fe + Dv) + h^2 K``
    factorised once and kept over steps (the first correction is then the linearised step of
    :func:`step`); the guard refactorises A at the current iterate whenever a correction shrinks by less
    than ``contraction`` times the previous one, or A belongs to another h or dof layout. The step ends
    when h max|u_{k+1} - u_k| <= tol (m). ``newton=True`` refactorises at every iterate (Newton's
    method on the same equations, the reference the chord iterations converge to).
    """
    if not h > 0:
        raise InputError(f"must be > 0, got {h}", "h")
    ctl = model._checked_controls(activations)
    state0 = model.state
    stats = implicit_step_stats(model)
    lagged = _LAGGED.get(model)
    refresh = newton or lagged is None or lagged.h != h or lagged.layout is not model.layout()
    alpha, beta = model.rayleigh
    try:
        ev = model.evaluate(state0, ctl, refresh)
    except InvertedElementError as exc:
        raise ConvergenceError(f"step at t = {state0.time:.4f} s: {exc}") from exc
    M, Mfe = ev.M, ev.M_fe
    u0 = model.reduced_velocity(state0)
    fg, Dv = model.velocity_forces(state0)
    ffe0 = _fe_force(model, ev)
    rows = _constraint_rows(model, state0)
    if rows is not None:
        rows = (rows[0], -rows[1] / h, rows[2])
    u = np.zeros_like(u0)
    R = -(M @ u0) - h * (ev.force + fg)
    prev = np.inf
    dF: list[np.ndarray] = []  # Anderson history: differences of the corrections and of the images
    dG: list[np.ndarray] = []
    last: tuple[np.ndarray, np.ndarray] | None = None
    columns: dict[int, np.ndarray] = {}
    for _ in range(max_iter):
        if refresh:  # the step matrix at the current iterate
            A = _step_matrix(model, ev, M, Dv, h)
            lagged = _LaggedMatrix(h, model.layout(), A, factorize(A))
            _LAGGED[model] = lagged
            stats.refreshes += 1
            dF.clear()
            dG.clear()
            last = None
            columns.clear()
        assert lagged is not None
        # the chord image of u (the joints' columns A^-1 G^T kept while A is)
        g, _ = solve_constrained(lagged.solve, lagged.A @ u - R, rows, columns=columns)
        f = g - u
        change = h * float(np.abs(f).max()) if len(u) else 0.0
        stats.iterations += 1
        if not np.isfinite(change):
            raise ConvergenceError(f"step at t = {state0.time:.4f} s: non-finite velocities")
        if change <= tol:
            u = g
            break
        refresh = newton or change > contraction * prev
        prev = change
        if last is not None and not refresh:  # Anderson acceleration of the chord iterations
            dF.append(f - last[0])
            dG.append(g - last[1])
            if len(dF) > anderson:
                dF.pop(0)
                dG.pop(0)
        last = (f, g)
        if dF and not refresh:
            gamma = np.linalg.lstsq(np.column_stack(dF), f, rcond=None)[0]
            u = g - np.column_stack(dG) @ gamma
        else:
            u = g
        try:
            ev = model.evaluate(model.displaced(state0, u, h), ctl, refresh)
        except InvertedElementError as exc:
            raise ConvergenceError(f"step at t = {state0.time:.4f} s: {exc}; reduce h") from exc
        R = M @ (u - u0) - h * (ev.force + fg - alpha * (Mfe @ u) - Dv @ u) - beta * (_fe_force(model, ev) - ffe0)
    else:
        raise ConvergenceError(f"step at t = {state0.time:.4f} s: no convergence in {max_iter} iterations")
    new = model.displaced(state0, u, h, set_velocity=True)
    new.time = state0.time + h
    try:
        model.check_inversion(new)
    except InvertedElementError as exc:
        raise ConvergenceError(f"step at t = {state0.time:.4f} s: {exc}; reduce h") from exc
    stats.steps += 1
    model.state = new
    model.controls = ctl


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

    The step matrix is solved by CG preconditioned by a factorisation kept over steps
    (:class:`StaleFactorSolver`, ``step_solver(model)``) to a relative residual of 1e-10: the same
    answer as a direct solve of every step's matrix.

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
                solve = step_solver(model).solver(A)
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
                     h: float = 0.01, record_every: int = 1, tangent_interval: int = 1,
                     method: str = "linearised") -> Trajectory:
    """Integrates ``duration`` s in steps of h with activations per control (constant, callable(t) or
    (times, values) piecewise linear; unnamed controls keep 0). Records the start and every
    ``record_every``-th step. ``method``: "linearised" (:func:`step`, with ``tangent_interval``),
    "implicit" (:func:`implicit_step`, chord iterations on a kept step matrix) or "newton"
    (:func:`implicit_step` with Newton's method). On failure raises ConvergenceError; the model keeps the
    last good state."""
    if not (duration > 0 and h > 0):
        raise InputError("duration and h must be > 0", "duration")
    if method not in ("linearised", "implicit", "newton"):
        raise InputError(f"must be 'linearised', 'implicit' or 'newton', got {method!r}", "method")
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
        if method == "linearised":
            step(model, h, ctl, tangent_interval)
        else:
            implicit_step(model, h, ctl, newton=method == "newton")
        if (k + 1) % record_every == 0 or k == n_steps - 1:
            record(ctl)
    return Trajectory(np.array(times), np.array(nodes), np.array(bp), np.array(bR), np.array(mk),
                      np.array(acts), list(names))
