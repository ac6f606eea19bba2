"""Sparse direct solves that reuse one factorisation over many similar matrices.

``ReusedFactorization.solver(A)`` returns a function solving ``A x = b``. It factorises A (sparse
Cholesky when A is positive definite, else SuperLU); for later
matrices of the same pattern (the next time step, the next Newton iteration) it runs conjugate
gradients preconditioned by the stored factors, which converge in a few iterations while the matrix
changes slowly, and refactorises when they do not (so every solve meets the tolerance).

The sparse Cholesky factorisation is CHOLMOD's supernodal one through ``cvxopt`` when that package is
installed (GPL, imported on use; ``pip install cvxopt``), else CHOLMOD's simplicial one bundled with
``cholespy``. On the 2493-dof step matrix of the ArtiSynth tongue the supernodal numeric factorisation
takes about 9 ms of CPU against about 52 ms for cholespy's (whose BLAS-free row-by-row factorisation
is most of its time); its symbolic analysis (fill-reducing ordering, supernodes) is done once per
sparsity pattern and kept. ``CHOLESKY_BACKEND`` (or ``$WORKBENCH_CHOLESKY``) chooses: "auto",
"cvxopt" or "cholespy".
"""

from __future__ import annotations

import contextlib
import ctypes
import glob
import logging
import os
import sys
import weakref
from collections.abc import Callable, Iterator
from types import ModuleType

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from cholespy import CholeskySolverD, MatrixType

from workbench.errors import ConvergenceError

log = logging.getLogger(__name__)

#: "auto" (supernodal CHOLMOD through cvxopt when installed, else cholespy), "cvxopt" or "cholespy"
CHOLESKY_BACKEND = os.environ.get("WORKBENCH_CHOLESKY", "auto")
#: BLAS threads of cvxopt's bundled OpenBLAS (the supernodal factorisation's dense kernels): one, as the
#: element kernel, on the shared 2-core machine (two threads took 1.5x the wall time under load)
CHOLMOD_BLAS_THREADS = 1

_CVXOPT: list[ModuleType | None] = []


def _cvxopt() -> ModuleType | None:
    """``cvxopt`` with its BLAS threads set (None when it is not installed or not chosen)."""
    if CHOLESKY_BACKEND == "cholespy":
        return None
    if not _CVXOPT:
        try:
            import cvxopt
            import cvxopt.cholmod  # noqa: F401
        except ImportError:
            if CHOLESKY_BACKEND == "cvxopt":
                raise
            _CVXOPT.append(None)
        else:
            libs = glob.glob(os.path.join(os.path.dirname(cvxopt.__file__), os.pardir, "cvxopt.libs",
                                          "libopenblas*.so*"))
            for path in libs:  # pragma: no branch - one library in the wheel
                with contextlib.suppress(OSError, AttributeError):
                    ctypes.CDLL(path).openblas_set_num_threads(int(CHOLMOD_BLAS_THREADS))
            _CVXOPT.append(cvxopt)
    return _CVXOPT[0]


def cholesky_backend() -> str:
    """The sparse Cholesky factorisation in use: "CHOLMOD supernodal (cvxopt)" or "CHOLMOD simplicial (cholespy)"."""
    return "CHOLMOD supernodal (cvxopt)" if _cvxopt() is not None else "CHOLMOD simplicial (cholespy)"


def factorisation_cost() -> float:
    """What a sparse Cholesky factorisation costs in CG iterations on its factors (one back-substitution
    and one sparse product each), as measured on the 2493-dof tongue step matrix: about 100 with
    cholespy (52 ms against 0.5 ms), about 25 with the supernodal factorisation (11-13 ms)."""
    return 25.0 if _cvxopt() is not None else 100.0


class _Pattern:
    """A symmetric sparsity pattern (n, n) as cvxopt's CHOLMOD takes it: the lower triangle in
    compressed columns (``C``), the positions ``take`` of its entries in the CSR data of a matrix of
    the pattern, and kept symbolic factorisations (ordering and supernodes) free for a numeric one."""

    def __init__(self, A: sp.csr_matrix, cvxopt: ModuleType) -> None:
        n = A.shape[0]
        self.indptr, self.indices = A.indptr, A.indices
        rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(A.indptr))
        cols = A.indices.astype(np.int64)
        sel = np.flatnonzero(cols <= rows)
        order = np.lexsort((rows[sel], cols[sel]))  # column-major, as cvxopt stores the entries
        self.take = sel[order]
        self.C = cvxopt.spmatrix(cvxopt.matrix(np.ascontiguousarray(A.data[self.take], dtype=np.float64)),
                                 cvxopt.matrix(rows[self.take]), cvxopt.matrix(cols[self.take]), (n, n))
        if len(self.C.V) != len(self.take):
            raise ValueError("repeated entries in the pattern")
        self.free: list[object] = []

    def same(self, A: sp.csr_matrix) -> bool:
        if A.indptr is self.indptr and A.indices is self.indices:
            return True
        return bool(np.array_equal(A.indptr, self.indptr) and np.array_equal(A.indices, self.indices))

    def release(self, F: object) -> None:
        if len(self.free) < 4:
            self.free.append(F)


_PATTERNS: list[_Pattern] = []


def _pattern(A: sp.csr_matrix, cvxopt: ModuleType) -> _Pattern:
    for p in _PATTERNS:
        if p.C.size[0] == A.shape[0] and len(p.indices) == len(A.indices) and p.same(A):
            return p
    p = _Pattern(A, cvxopt)
    _PATTERNS.insert(0, p)
    del _PATTERNS[8:]
    return p


class _SupernodalCholesky:
    """``b -> x`` with ``A x = b`` (b (n,) or (n, k)) by a supernodal CHOLMOD factorisation of A."""

    cholesky = True

    def __init__(self, F: object, pattern: _Pattern, cvxopt: ModuleType) -> None:
        self._F = F
        self._cvxopt = cvxopt
        weakref.finalize(self, pattern.release, F)  # its symbolic part serves the next factorisation

    def __call__(self, b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, dtype=np.float64)
        if b.size == 0:
            return np.zeros_like(b)
        B = self._cvxopt.matrix(b)
        self._cvxopt.cholmod.solve(self._F, B)
        return np.array(B).reshape(b.shape)


def _supernodal(A: sp.spmatrix, cvxopt: ModuleType) -> _SupernodalCholesky | None:
    """Supernodal Cholesky of the symmetric A (its lower triangle), or None when A is not positive definite."""
    A = sp.csr_matrix(A)
    if not A.has_sorted_indices:
        A = A.sorted_indices()
    pat = _pattern(A, cvxopt)
    cholmod = cvxopt.cholmod
    pat.C.V = cvxopt.matrix(np.ascontiguousarray(A.data[pat.take], dtype=np.float64))
    saved = dict(cholmod.options)
    cholmod.options["supernodal"] = 2
    try:
        F = pat.free.pop() if pat.free else cholmod.symbolic(pat.C)
        cholmod.numeric(pat.C, F)
    except ArithmeticError:  # not positive definite (the factor is dropped)
        return None
    finally:
        cholmod.options.clear()
        cholmod.options.update(saved)
    return _SupernodalCholesky(F, pat, cvxopt)


def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - no C library handle on this platform
        pass


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Sends the C-level standard output (file descriptor 1) to the null device for the block:
    CHOLMOD prints its warnings there, not through Python."""
    fd = 1  # C code writes to descriptor 1 whatever sys.stdout is
    try:
        sys.stdout.flush()
        saved = os.dup(fd)
    except (OSError, ValueError):  # pragma: no cover - no usable descriptor: nothing to redirect
        yield
        return
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, fd)
        yield
    finally:
        _flush_c_stdio()  # C-buffered text must reach the null device, not the restored descriptor
        os.dup2(saved, fd)
        os.close(saved)
        os.close(null)


def factorize(A: sp.spmatrix, cholesky: bool = True) -> Callable[[np.ndarray], np.ndarray]:
    """Direct solver for a square sparse matrix (Cholesky if possible and allowed, else LU).

    The returned function has an attribute ``cholesky`` telling which was used. A matrix that is not
    positive definite makes the Cholesky attempt fail (logged at debug level; CHOLMOD's own message is
    kept off the standard output) and LU is used.
    """
    n = A.shape[0]
    cvx = _cvxopt() if cholesky else None
    if cvx is not None and n:
        supernodal = _supernodal(A, cvx)
        if supernodal is not None:
            return supernodal
        log.debug("Cholesky factorisation failed (matrix not positive definite); using LU")
        cholesky = False
    A = sp.csc_matrix(A)
    if cholesky:
        try:
            def solve_ch(b: np.ndarray) -> np.ndarray:
                b = np.ascontiguousarray(b, dtype=np.float64)
                x = np.zeros_like(b)
                ch.solve(b, x)
                return x

            with _quiet_stdout():
                ch = CholeskySolverD(n, A.indptr.astype(np.int32), A.indices.astype(np.int32),
                                     np.ascontiguousarray(A.data, dtype=np.float64), MatrixType.CSC)
                x = solve_ch(np.ones(n))
            if np.isfinite(x).all():
                solve_ch.cholesky = True  # type: ignore[attr-defined]
                return solve_ch
            log.debug("Cholesky factorisation failed (matrix not positive definite); using LU")
        except (RuntimeError, ValueError):
            log.debug("Cholesky factorisation raised; using LU")
    try:
        lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    except RuntimeError:
        try:
            lu = spla.splu(A)
        except RuntimeError as exc:
            raise ConvergenceError(f"singular system matrix ({exc}); is the model constrained enough?") from exc
    def solve_lu(b: np.ndarray) -> np.ndarray:
        return lu.solve(np.asarray(b, dtype=np.float64))

    solve_lu.cholesky = False  # type: ignore[attr-defined]
    return solve_lu


def factor_pcg(A: sp.csr_matrix, b: np.ndarray, factor: Callable[[np.ndarray], np.ndarray], rtol: float,
               max_iter: int) -> tuple[np.ndarray | None, int]:
    """Conjugate gradients on ``A x = b`` (b (n,)) preconditioned by ``factor`` (the direct solver of a
    nearby matrix), started from ``x = factor(b)``, to the relative residual ``rtol``.

    Returns (x, iterations); x is None on non-positive curvature or without convergence in ``max_iter``
    iterations (the caller then solves directly)."""
    tol = rtol * float(np.linalg.norm(b))
    x = factor(np.ascontiguousarray(b))
    r = b - A @ x
    if float(np.linalg.norm(r)) <= tol:
        return x, 0
    z = factor(r)
    d = z.copy()
    rz = float(r @ z)
    for it in range(max_iter):
        Ad = A @ d
        dAd = float(d @ Ad)
        if not dAd > 0.0:
            return None, it + 1
        a = rz / dAd
        x += a * d
        r -= a * Ad
        if float(np.linalg.norm(r)) <= tol:
            return x, it + 1
        z = factor(r)
        rz_new = float(r @ z)
        d *= rz_new / rz
        d += z
        rz = rz_new
    return None, max_iter


class ReusedFactorization:
    """Keeps one factorisation and solves nearby matrices by preconditioned conjugate gradients."""

    def __init__(self, rtol: float = 1e-9, max_iter: int = 25, refactor_after: int = 8) -> None:
        self.rtol = rtol
        self.max_iter = max_iter
        self.refactor_after = refactor_after
        self._stale = False
        self._skip_cholesky = 0
        self._factor: Callable[[np.ndarray], np.ndarray] | None = None
        self._shape: tuple[int, int] | None = None
        self.factorizations = 0
        self.iterations = 0

    def reset(self) -> None:
        self._factor = None

    def _refactor(self, A: sp.spmatrix) -> Callable[[np.ndarray], np.ndarray]:
        # after a failed Cholesky (matrix not positive definite) use LU for the next few factorisations
        self._factor = factorize(A, cholesky=self._skip_cholesky == 0)
        if getattr(self._factor, "cholesky", False) or self._skip_cholesky:
            self._skip_cholesky = max(self._skip_cholesky - 1, 0)
        else:
            self._skip_cholesky = 10
        self._shape = A.shape
        self.factorizations += 1
        return self._factor

    def factor(self, A: sp.spmatrix) -> Callable[[np.ndarray], np.ndarray]:
        """Factorises A now and returns its exact direct solver (also kept for later PCG solves)."""
        self._stale = False
        return self._refactor(sp.csr_matrix(A))

    def solver(self, A: sp.spmatrix, fresh: bool = False) -> Callable[[np.ndarray], np.ndarray]:
        """A function ``b -> x`` with ``A x = b`` to relative residual ``rtol`` (b (ndof,) or (ndof, k))."""
        A = sp.csr_matrix(A)
        if fresh or self._stale or self._factor is None or self._shape != A.shape:
            self._stale = False
            return self._refactor(A)
        state = {"exact": False}

        def solve(b: np.ndarray) -> np.ndarray:
            b = np.asarray(b, dtype=np.float64)
            if b.ndim == 2:
                return np.column_stack([solve(col) for col in b.T]) if b.shape[1] else np.zeros_like(b)
            if state["exact"]:
                assert self._factor is not None
                return self._factor(b)
            x = self._pcg(A, b)
            if x is None:
                state["exact"] = True
                return self._refactor(A)(b)
            return x

        return solve

    def _pcg(self, A: sp.csr_matrix, b: np.ndarray) -> np.ndarray | None:
        assert self._factor is not None
        x, n = factor_pcg(A, b, self._factor, self.rtol, self.max_iter)
        self.iterations += n
        if n > self.refactor_after:
            self._stale = True
        return x
