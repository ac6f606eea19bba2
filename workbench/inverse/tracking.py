"""Data-driven inverse simulation: muscle activations that make FE markers follow measured motion.

Per time step (thesis chapter 4; ArtiSynth's tracking controller, reimplemented from its description):

1. at the current state the implicit step is linearised once, around the previous activations: one
   factorisation of the step matrix gives the next velocities u(a_prev), one back-solve per control j
   gives column j of Hu (the velocity change per unit activation), so u+ = u(a_prev) + Hu (a - a_prev)
   (linearising at a_prev rather than at 0 keeps the activation stiffening in the tangent);
2. marker velocities are J u+; the wanted marker velocities are v* = v_t + (x_t - x) / T (the target
   velocity over the step (mean, from the cubic interpolant) plus a correction of the current tracking error x_t - x over ``T``);
   with joints, the constraint rows active in that step hold in the linearisation (H is projected);
3. the QP min |Hv a - (v* - J u(a_prev) + Hv a_prev)|^2 + alpha |a|^2 + beta |a - a_prev|^2, 0 <= a <= 1 (terms normalised by
   |Hv|_F) gives the activations (OSQP, warm-started); with ``symmetric=True`` left and right controls
   share one variable;
   the QP is iterated with the linearisation (relinearised at its own solution) a few times, since the
   step's response to the activations is not linear;
4. the normal forward step is taken with those activations.

Targets are trajectories in mm (:class:`~workbench.inverse.motion.PointTrajectories`); the FE model is SI.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from workbench.errors import InputError
from workbench.inverse.motion import PointTrajectories
from workbench.inverse.qp import ActivationQP
from workbench.types import FloatArray
from workbench.units import MM

log = logging.getLogger(__name__)


@dataclass
class InverseResult:
    """Activations and tracking errors over time."""

    times: FloatArray  #: (S + 1,) s, from the start
    controls: list[str]
    activations: FloatArray  #: (S + 1, nc), row 0 = initial
    marker_positions: FloatArray  #: (S + 1, nm, 3) mm
    target_positions: FloatArray  #: (S + 1, nm, 3) mm
    flagged_steps: list[int] = field(default_factory=list)  #: steps whose target could not be tracked
    seconds: float = 0.0

    @property
    def errors(self) -> FloatArray:
        """(S + 1, nm) tracking error per step and marker, mm."""
        return np.linalg.norm(self.marker_positions - self.target_positions, axis=2)

    def frame_errors(self, frame_times: np.ndarray) -> FloatArray:
        """(F, nm) errors at the frame times (nearest step)."""
        idx = np.clip(np.searchsorted(self.times, np.asarray(frame_times) - 1e-9), 0, len(self.times) - 1)
        return self.errors[idx]

    def summary(self, frame_times: np.ndarray | None = None) -> tuple[float, float]:
        """Mean of per-marker mean errors and the SD of those means (thesis Table 4.2), mm."""
        e = self.errors[1:] if frame_times is None else self.frame_errors(frame_times)[1:]
        per_marker = e.mean(axis=0)
        return float(per_marker.mean()), float(per_marker.std())


def symmetry_map(controls: Sequence[str]) -> tuple[list[str], np.ndarray]:
    """Shared variables for left/right pairs: (reduced names, S (nc, nr) with a_full = S a_reduced)."""
    reduced: list[str] = []
    cols: dict[str, int] = {}
    rows = []
    for name in controls:
        base = name[:-2] if name.endswith(("_L", "_R")) else name
        partner = base + ("_R" if name.endswith("_L") else "_L")
        key = base if name.endswith(("_L", "_R")) and partner in controls else name
        if key not in cols:
            cols[key] = len(reduced)
            reduced.append(key)
        rows.append(cols[key])
    s = np.zeros((len(controls), len(reduced)))
    s[np.arange(len(controls)), rows] = 1.0
    return reduced, s


class TrackingController:
    """Runs the inverse simulation of an FE model whose markers should follow ``targets``.

    Parameters
    ----------
    model: a :class:`workbench.fem.FEModel` with markers (in the order of the target points).
    targets: trajectories of the markers, mm, time measured from the model's current time.
    controls: names of the controls to estimate (default: all of the model's controls); others stay 0.
    alpha, beta: weights of |a|^2 and |a - a_prev|^2 (relative to the normalised motion term).
    symmetric: left/right controls share one activation.
    h: step, s. tau: error-correction time constant T, s.
    iterations: rounds per step of (linearise at the current estimate, solve the QP): the step's
        response is not linear in the activations (activation stiffening, the fibre stress tangent), so
        the QP is iterated with the forward step until the estimate stops changing.
    body_points: extra tracked points on rigid bodies, (body name, world position (3,) m at the current
        state), e.g. the lower incisor on the mandible; their targets follow the markers' in ``targets``.
    reuse_columns: compute the force columns once per step rather than once per round (faster; the
        step matrix, the joints' active set and u(a) are still relinearised every round).

    Models with rigid bodies and joints (the coupled tongue-jaw-hyoid model) are handled: H includes
    the bodies' degrees of freedom and the joints' constraint rows, and the step taken is
    :func:`workbench.fem.step`, the same constrained step the linearisation describes.
    """

    def __init__(self, model, targets: PointTrajectories, controls: Sequence[str] | None = None, *,
                 alpha: float = 0.01, beta: float = 0.01, symmetric: bool = False, h: float = 0.01,
                 tau: float = 0.01, iterations: int = 3, tolerance: float = 1e-3,
                 body_points: Sequence[tuple[str, Sequence[float] | np.ndarray]] = (),
                 reuse_columns: bool = False) -> None:
        self.model = model
        self.targets = targets
        self.body_points = []
        for body, world in body_points:
            if not any(b.name == body for b in getattr(model, "bodies", [])):
                raise InputError(f"no rigid body {body!r} for a tracked body point", "body_points")
            self.body_points.append(model.body_point(body, [float(c) for c in world]))
        nm = len(model.marker_positions()) + len(self.body_points)
        if targets.n_points != nm:
            raise InputError(f"{targets.n_points} target points for {nm} markers and body points", "targets")
        self.controls = list(model.control_names if controls is None else controls)
        unknown = set(self.controls) - set(model.control_names)
        if unknown:
            raise InputError(f"unknown controls {sorted(unknown)}", "controls")
        if h <= 0 or tau <= 0:
            raise InputError("h and tau must be positive", "h")
        self.h = float(h)
        self.tau = float(tau)
        self.symmetric = symmetric
        if symmetric:
            self.reduced, self.S = symmetry_map(self.controls)
        else:
            self.reduced, self.S = list(self.controls), np.eye(len(self.controls))
        self.qp = ActivationQP(len(self.reduced), alpha, beta)
        self.t0 = float(model.state.time)
        self.delta = 0.01  #: activation step of the force columns' finite differences
        self.iterations = int(iterations)  #: QP / relinearisation rounds per step (at most)
        self.tolerance = float(tolerance)  #: stop the rounds when no activation changes by more
        self.active_rows = np.zeros(0, dtype=np.int64)  #: joint rows active in the last linearisation
        #: keep a step's force columns over its rounds (the step matrix and u(a) are still relinearised)
        self.reuse_columns = bool(reuse_columns)
        axial = getattr(model, "axial_muscles", {})
        exciters = getattr(model, "exciters", {})
        #: controls that drive axial muscles only -> those muscles (their force columns are cheap)
        self._axial_only: dict[str, list[str]] = {}
        for c in self.controls:
            tg = list(exciters[c]) if c in exciters else [c]
            if tg and all(t in axial for t in tg):
                self._axial_only[c] = tg

    def _linearised_step(self, a_prev: np.ndarray, columns: np.ndarray | None = None
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Next velocities u(a_prev) (ndof,) of the constrained step and Hu (ndof, nc) = du/da at a_prev.

        The step matrix and the force columns are taken at the previous activations (tangent of the
        activation-dependent stiffening and fibre forces), so u+ = u(a_prev) + Hu (a - a_prev). With
        joints (TMJ, bite stop, point joints) the step is the one :func:`workbench.fem.step` takes: the
        constraint rows active at a_prev (bilateral rows, unilateral rows with a nonzero multiplier)
        hold, so each column is projected, Hu = (I - Y (G_a Y)^-1 G_a) A^-1 h df/da with Y = A^-1 G_a^T.
        ``columns`` (ndof, nc), if given, are used as h df/da instead of being recomputed; returns
        (u(a_prev), Hu, the force columns).
        """
        from workbench.fem.solvers import implicit_step_system, solve_constrained

        model = self.model
        base = {n: 0.0 for n in model.control_names}
        base.update({c: float(a) for c, a in zip(self.controls, a_prev)})
        a_mat, rhs, ev, rows = implicit_step_system(model, self.h, base)
        # the step matrix changes little between rounds and steps: reuse its factorisation (PCG)
        solve = model.linear_solver("inverse").solver(a_mat)
        cols = self._force_columns(base, a_prev, ev.force) if columns is None else columns  # type: ignore[attr-defined]
        sol = solve(np.column_stack([rhs, cols]))
        u_free, z = sol[:, 0], sol[:, 1:]
        if rows is None:
            self.active_rows = np.zeros(0, dtype=np.int64)
            return u_free, z, cols

        def solve_reusing(b: np.ndarray) -> np.ndarray:
            return u_free if b is rhs else solve(b)

        u, lam = solve_constrained(solve_reusing, rhs, rows)
        g, _, uni = rows
        ia = np.flatnonzero(~uni | (lam != 0.0))
        self.active_rows = ia
        if not len(ia):
            return u, z, cols
        ga = g[ia]
        y = solve(ga.T.copy()).reshape(len(u), len(ia))
        hu = z - y @ np.linalg.lstsq(ga @ y, ga @ z, rcond=None)[0]
        return u, hu, cols

    def _force_columns(self, base: dict[str, float], a_prev: np.ndarray, f_prev: np.ndarray) -> np.ndarray:
        """(ndof, nc): h df/da_j at a_prev by forward differences of step ``delta`` (backward near 1).

        Controls that drive only axial (jaw-hyoid) muscles change only those muscles' tensions along
        their lines, which is evaluated directly; the others need a whole force evaluation each.
        """
        model = self.model
        cols = np.zeros((len(f_prev), len(self.controls)))
        act0 = None
        vmap = None
        for j, (c, a) in enumerate(zip(self.controls, a_prev)):
            d = self.delta if a + self.delta <= 1.0 else -self.delta
            pert = {**base, c: float(a + d)}
            if c in self._axial_only:
                act0 = model.actuator_activations(base) if act0 is None else act0
                vmap = model.velocity_map(model.state) if vmap is None else vmap
                f = self._axial_force_change(act0, model.actuator_activations(pert), self._axial_only[c], vmap)
            else:
                f = model.evaluate(model.state, pert, False).force - f_prev
            cols[:, j] = self.h * f / d
        return cols

    def _axial_force_change(self, act0: dict[str, float], act1: dict[str, float], names: list[str],
                            P) -> np.ndarray:
        """(ndof,) change of the reduced forces when axial muscles ``names`` go from act0 to act1
        (P: the velocity map (3n, ndof) at the current state)."""
        model = self.model
        state = model.state
        f = np.zeros(model.ndof)
        for name in names:
            if act1[name] == act0[name]:
                continue
            am = model.axial_muscles[name]
            xa, xb = model.point_position(am.origin, state), model.point_position(am.insertion, state)
            ln = float(np.linalg.norm(xb - xa))
            t0 = am.law.force(np.array([ln]), np.array([act0[name]]))[0][0]
            t1 = am.law.force(np.array([ln]), np.array([act1[name]]))[0][0]
            jd = model.point_jacobian(am.insertion, state, P) - model.point_jacobian(am.origin, state, P)
            f -= float(t1 - t0) * (((xb - xa) / ln) @ jd)
        return f

    def point_positions(self) -> np.ndarray:
        """(nm + nb, 3) m: the markers, then the body points."""
        m = self.model
        x = m.marker_positions()
        if not self.body_points:
            return x
        return np.vstack([x, [m.point_position(p, m.state) for p in self.body_points]])

    def point_jacobian(self) -> np.ndarray:
        """(3 (nm + nb), ndof): velocities of the markers, then the body points, = J u."""
        m = self.model
        jm = m.marker_jacobian()
        if not self.body_points:
            return jm  # type: ignore[no-any-return]
        return np.vstack([jm.toarray(), *[m.point_jacobian(p, m.state) for p in self.body_points]])

    def _step(self, a_prev_reduced: np.ndarray, t_next: float) -> tuple[np.ndarray, bool]:
        jm = self.point_jacobian()
        x = self.point_positions()  # m
        xt = self.targets.at(t_next - self.h - self.t0) * MM  # target now
        # mean target velocity over the step (backward Euler moves by h u+ over it)
        vt = (self.targets.at(t_next - self.t0) * MM - xt) / self.h
        vstar = (vt + (xt - x) / self.tau).ravel()
        a_lin = a_prev_reduced.copy()
        flagged = False
        cols = None
        for _ in range(self.iterations):
            u_lin, hu, cols = self._linearised_step(self.S @ a_lin, cols if self.reuse_columns else None)
            hv = np.asarray(jm @ hu) @ self.S  # (3 nm, nr)
            # u+ ~ u(a_lin) + Hu (a - a_lin): the QP variable is a, so the target moves by Hv a_lin
            vbar = vstar - np.asarray(jm @ u_lin).ravel() + hv @ a_lin
            scale = np.linalg.norm(hv) or 1.0
            res = self.qp.solve(hv / scale, vbar / scale, a_prev_reduced)
            converged = np.max(np.abs(res.activations - a_lin)) < self.tolerance
            a_lin = res.activations
            flagged = res.flagged
            if converged:
                break
        return a_lin, flagged

    def run(self, duration: float | None = None, progress: Callable[[float], None] | None = None) -> InverseResult:
        """Simulates ``duration`` s (default: the targets' span) and returns activations and errors."""
        from workbench.fem import step

        span = float(self.targets.times[-1] - self.targets.times[0])
        duration = span if duration is None else float(duration)
        n_steps = int(round(duration / self.h))
        nc = len(self.controls)
        acts = np.zeros((n_steps + 1, nc))
        times = self.t0 + self.h * np.arange(n_steps + 1)
        mpos = np.zeros((n_steps + 1, self.targets.n_points, 3))
        tpos = np.zeros_like(mpos)
        mpos[0] = self.point_positions() / MM
        tpos[0] = self.targets.at(0.0)
        a_red = np.zeros(len(self.reduced))
        flagged = []
        start = time.perf_counter()
        for k in range(n_steps):
            t_next = times[k + 1]
            a_red, flag = self._step(a_red, t_next)
            a_full = self.S @ a_red
            if flag:
                flagged.append(k)
                log.warning("step %d: the target motion could not be tracked (least-squares solution used)", k)
            step(self.model, self.h, {c: float(a) for c, a in zip(self.controls, a_full)})
            acts[k + 1] = a_full
            mpos[k + 1] = self.point_positions() / MM
            tpos[k + 1] = self.targets.at(t_next - self.t0)
            if progress is not None:
                progress((k + 1) / n_steps)
        return InverseResult(times - self.t0, list(self.controls), acts, mpos, tpos, flagged,
                             time.perf_counter() - start)
