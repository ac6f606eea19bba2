"""The per-step quadratic program of the inverse solver.

a = argmin |v - H a|^2 + alpha |a|^2 + beta |a - a_prev|^2 subject to 0 <= a <= 1, solved with OSQP
(warm-started from the previous step). The same problem is a bounded linear least-squares problem of the
stacked system [H; sqrt(alpha) I; sqrt(beta) I] a ~ [v; 0; sqrt(beta) a_prev], which
:func:`solve_dense` solves with SciPy as an independent reference.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from workbench.errors import InputError
from workbench.types import FloatArray


@dataclass
class QPResult:
    activations: FloatArray  #: (n,) in [0, 1]
    residual: float  #: |v - H a|
    target_norm: float  #: |v|
    status: str  #: OSQP status, or "dense" for the fallback
    flagged: bool  #: the target could not be tracked (large residual) or the solver fell back


class ActivationQP:
    """Reusable OSQP problem of fixed size; call :meth:`solve` once per step (warm-started)."""

    def __init__(self, n: int, alpha: float, beta: float, eps: float = 1e-7, max_iter: int = 4000) -> None:
        if n <= 0:
            raise InputError("the QP needs at least one control", "controls")
        if alpha < 0 or beta < 0:
            raise InputError(f"alpha and beta must be >= 0, got {alpha}, {beta}", "weights")
        self.n = n
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.eps = eps
        self.max_iter = max_iter
        self._solver: Any = None
        self._last: FloatArray | None = None

    def _matrices(self, h: np.ndarray, v: np.ndarray, a_prev: np.ndarray):
        p = h.T @ h + (self.alpha + self.beta) * np.eye(self.n)
        q = -(h.T @ v) - self.beta * a_prev
        return sp.csc_matrix(np.triu(p)), q

    def solve(self, h: np.ndarray, v: np.ndarray, a_prev: np.ndarray | None = None,
              flag_ratio: float = 0.9) -> QPResult:
        """Solve for ``h`` (m, n), ``v`` (m,); ``flag_ratio``: flag when |v - H a| > ratio |v|."""
        import osqp

        h = np.asarray(h, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        if h.shape != (len(v), self.n):
            raise InputError(f"H must be ({len(v)}, {self.n}), got {h.shape}", "H")
        a_prev = np.zeros(self.n) if a_prev is None else np.asarray(a_prev, dtype=np.float64)
        p, q = self._matrices(h, v, a_prev)
        bounds = sp.identity(self.n, format="csc")
        lo, hi = np.zeros(self.n), np.ones(self.n)
        if self._solver is None:
            s = osqp.OSQP()
            s.setup(P=p, q=q, A=bounds, l=lo, u=hi, verbose=False, eps_abs=self.eps, eps_rel=self.eps,
                    max_iter=self.max_iter, polishing=False)
            self._solver = s
        else:
            self._solver.update(q=q, Px=sp.triu(p).tocsc().data)
        if self._last is not None:
            self._solver.warm_start(x=self._last)
        res = self._solver.solve(raise_error=False)
        status = str(res.info.status)
        a = res.x
        fallback = a is None or not np.all(np.isfinite(a)) or "solved" not in status.lower() or "inaccurate" in status.lower()
        if fallback:
            a = solve_dense(h, v, a_prev, self.alpha, self.beta)
            status = f"dense ({status})"
        a = np.clip(np.asarray(a, dtype=np.float64), 0.0, 1.0)
        self._last = a
        r = float(np.linalg.norm(v - h @ a))
        tn = float(np.linalg.norm(v))
        return QPResult(a, r, tn, status, bool(fallback or (tn > 0 and r > flag_ratio * tn)))


def solve_dense(h: np.ndarray, v: np.ndarray, a_prev: np.ndarray, alpha: float, beta: float) -> FloatArray:
    """Reference solution by bounded least squares (SciPy ``lsq_linear``) of the stacked system."""
    from scipy.optimize import lsq_linear

    n = h.shape[1]
    a_mat = np.vstack([h, np.sqrt(alpha) * np.eye(n), np.sqrt(beta) * np.eye(n)])
    b = np.concatenate([v, np.zeros(n), np.sqrt(beta) * np.asarray(a_prev, dtype=np.float64)])
    return np.asarray(lsq_linear(a_mat, b, bounds=(0.0, 1.0), method="bvls", tol=1e-12).x)
