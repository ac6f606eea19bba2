"""Cubic B-spline free-form deformation lattices (the deformation grid of the FE registration).

A lattice with control-point spacing ``s`` covers a box; the displacement of a point is the tensor
product of uniform cubic B-spline weights with the control displacements. If every component of every
control displacement stays below ``INJECTIVE_BOUND * s`` the map is injective (Choi & Lee 2000), so
successive lattices of halving spacing compose into an invertible, non-folding deformation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from workbench.types import FloatArray

INJECTIVE_BOUND = 0.40  #: fraction of the spacing a control displacement component may reach


def _bspline_basis(t: np.ndarray) -> np.ndarray:
    """(n, 4) uniform cubic B-spline weights for local coordinates t in [0, 1)."""
    t2, t3 = t * t, t * t * t
    return np.stack(
        [(1 - t) ** 3 / 6.0, (3 * t3 - 6 * t2 + 4) / 6.0, (-3 * t3 + 3 * t2 + 3 * t + 1) / 6.0, t3 / 6.0], axis=1
    )


def _bspline_basis_derivative(t: np.ndarray) -> np.ndarray:
    """(n, 4) derivatives of :func:`_bspline_basis` with respect to t."""
    t2 = t * t
    return np.stack([-((1 - t) ** 2) / 2.0, (9 * t2 - 12 * t) / 6.0, (-9 * t2 + 6 * t + 3) / 6.0, t2 / 2.0], axis=1)


@dataclass(frozen=True)
class Lattice:
    """A control lattice: origin (3,), spacing (scalar, same unit as the points), shape (3,) of control points."""

    origin: FloatArray
    spacing: float
    shape: tuple[int, int, int]

    @classmethod
    def covering(cls, lo: np.ndarray, hi: np.ndarray, spacing: float) -> Lattice:
        """A lattice whose B-spline support covers the box [lo, hi] with a margin of one cell."""
        n_cells = np.ceil((np.asarray(hi) - np.asarray(lo)) / spacing).astype(int) + 1
        origin = np.asarray(lo, dtype=np.float64) - spacing  # control point (0,0,0) one cell before the box
        return cls(origin, float(spacing), tuple(int(c) for c in n_cells + 3))  # type: ignore[arg-type]

    @property
    def n_control(self) -> int:
        return int(np.prod(self.shape))

    def weights(self, points: np.ndarray, derivative_axis: int | None = None) -> sp.csr_matrix:
        """(n, n_control) sparse B-spline weights of ``points`` (n, 3) (64 per point).

        With ``derivative_axis`` = a, the weights of d/dx_a (per unit length).
        """
        p = (np.asarray(points, dtype=np.float64) - self.origin) / self.spacing
        cell = np.floor(p).astype(np.int64)
        t = p - cell
        base = cell - 1  # first of the four supporting control points per axis
        shape = np.asarray(self.shape)
        if np.any(base < 0) or np.any(base + 3 >= shape):
            raise ValueError("points outside the lattice support")
        w_axes = []
        for a in range(3):
            w = _bspline_basis(t[:, a])
            if derivative_axis == a:
                w = _bspline_basis_derivative(t[:, a]) / self.spacing
            w_axes.append(w)
        n = len(p)
        wi, wj, wk = w_axes
        w = (wi[:, :, None, None] * wj[:, None, :, None] * wk[:, None, None, :]).reshape(n, 64)
        oi, oj, ok = np.meshgrid(np.arange(4), np.arange(4), np.arange(4), indexing="ij")
        ii = base[:, 0:1] + oi.ravel()
        jj = base[:, 1:2] + oj.ravel()
        kk = base[:, 2:3] + ok.ravel()
        cols = (ii * shape[1] + jj) * shape[2] + kk
        rows = np.repeat(np.arange(n), 64)
        return sp.csr_matrix((w.ravel(), (rows, cols.ravel())), shape=(n, self.n_control))

    def jacobian_determinants(self, points: np.ndarray, control: np.ndarray) -> FloatArray:
        """(n,) det(I + grad u) of the deformation at ``points`` for control displacements (n_control, 3)."""
        grads = np.stack([self.weights(points, a) @ control for a in range(3)], axis=2)  # (n, 3 comp, 3 axes)
        return np.linalg.det(np.eye(3)[None] + grads)
