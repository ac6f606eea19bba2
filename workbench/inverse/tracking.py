"""Data-driven inverse simulation: muscle activations that make FE markers follow measured motion.

Per time step (thesis chapter 4; ArtiSynth's tracking controller, reimplemented from its description):

1. at the current state the implicit step is linearised once, around the previous activations: one
   factorisation of the step matrix gives the next velocities u(a_prev), one back-solve per control j
   gives column j of Hu (the velocity change per unit activation), so u+ = u(a_prev) + Hu (a - a_prev)
   (linearising at a_prev rather than at 0 keeps the activation stiffening in the tangent);
2. marker velocities are J u+; the wanted marker velocities are v* = v_t + (x_t - x) / T (the target
   velocity over the step (mean, from the cubic interpolant) plus a correction of the current tracking error x_t - x over ``T``);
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
    """

    def __init__(self, model, targets: PointTrajectories, controls: Sequence[str] | None = None, *,
                 alpha: float = 0.01, beta: float = 0.01, symmetric: bool = False, h: float = 0.01,
                 tau: float = 0.01, iterations: int = 3, tolerance: float = 1e-3) -> None:
        self.model = model
        self.targets = targets
        nm = len(model.marker_positions())
        if targets.n_points != nm:
            raise InputError(f"{targets.n_points} target points for {nm} markers", "targets")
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

    def _linearised_step(self, a_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Passive-at-a_prev next velocities u(a_prev) (ndof,) and Hu (ndof, nc) = du/da at a_prev.

        The step matrix and the force columns are taken at the previous activations (tangent of the
        activation-dependent stiffening and fibre forces), so u+ = u(a_prev) + Hu (a - a_prev).
        """
        from workbench.fem.solvers import _system

        model = self.model
        base = {n: 0.0 for n in model.control_names}
        base.update({c: float(a) for c, a in zip(self.controls, a_prev)})
        a_mat, rhs, ev = _system(model, self.h, base)
        # the step matrix changes little between rounds and steps: reuse its factorisation (PCG)
        solve = model.linear_solver("inverse").solver(a_mat)
        f_prev = ev.force  # type: ignore[attr-defined]
        cols = []
        for c, a in zip(self.controls, a_prev):
            d = self.delta if a + self.delta <= 1.0 else -self.delta
            f = model.evaluate(model.state, {**base, c: float(a + d)}, False).force
            cols.append(self.h * (f - f_prev) / d)
        rhs_mat = np.column_stack([rhs] + cols)
        sol = solve(rhs_mat)
        return sol[:, 0], sol[:, 1:]

    def _step(self, a_prev_reduced: np.ndarray, t_next: float) -> tuple[np.ndarray, bool]:
        jm = self.model.marker_jacobian()
        x = self.model.marker_positions()  # m
        xt = self.targets.at(t_next - self.h - self.t0) * MM  # target now
        # mean target velocity over the step (backward Euler moves by h u+ over it)
        vt = (self.targets.at(t_next - self.t0) * MM - xt) / self.h
        vstar = (vt + (xt - x) / self.tau).ravel()
        a_lin = a_prev_reduced.copy()
        flagged = False
        for _ in range(self.iterations):
            u_lin, hu = self._linearised_step(self.S @ a_lin)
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
        mpos = np.zeros((n_steps + 1, len(self.model.marker_positions()), 3))
        tpos = np.zeros_like(mpos)
        mpos[0] = self.model.marker_positions() / MM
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
            mpos[k + 1] = self.model.marker_positions() / MM
            tpos[k + 1] = self.targets.at(t_next - self.t0)
            if progress is not None:
                progress((k + 1) / n_steps)
        return InverseResult(times - self.t0, list(self.controls), acts, mpos, tpos, flagged,
                             time.perf_counter() - start)
