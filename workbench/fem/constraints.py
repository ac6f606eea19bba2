"""Joints: constraints on points, bilateral or one-sided (unilateral), solved with the step.

A constraint returns rows ``G`` (c, ndof) of the reduced velocity space, gaps ``g`` (c,) m and a
unilateral mask; the solvers require ``g + h G u >= 0`` (unilateral) or ``= 0`` (bilateral).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from workbench.errors import InputError
from workbench.fem.points import Point

if TYPE_CHECKING:  # pragma: no cover
    from workbench.fem.model import FEModel, State


@dataclass
class CurveConstraint:
    """Keeps ``point`` on the allowed side of the surface swept by a polyline along ``axis``.

    curve (k, 3) m, axis (3,) unit sweep direction (e.g. lateral for the TMJ: the curve is the
    articular eminence in the sagittal plane). The allowed side is that of ``axis x tangent`` where the
    tangent runs from curve[0] to curve[-1]; pass ``flip=True`` for the other side. ``unilateral=False``
    keeps the point on the surface (a sliding joint).
    """

    name: str
    point: Point
    curve: np.ndarray
    axis: np.ndarray
    unilateral: bool = True
    flip: bool = False

    def __post_init__(self) -> None:
        self.curve = np.asarray(self.curve, dtype=np.float64)
        self.axis = np.asarray(self.axis, dtype=np.float64)
        if self.curve.ndim != 2 or self.curve.shape[1] != 3 or len(self.curve) < 2:
            raise InputError("curve must be (k >= 2, 3)", self.name)
        n = np.linalg.norm(self.axis)
        if not n > 0:
            raise InputError("axis must be non-zero", self.name)
        self.axis = self.axis / n

    def closest(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest point on the swept surface (3,) and the allowed-side unit normal (3,)."""
        ax = self.axis
        c = self.curve - np.outer(self.curve @ ax, ax)
        xp = x - (x @ ax) * ax
        a, b = c[:-1], c[1:]
        d = b - a
        t = np.clip(np.einsum("ij,ij->i", xp - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
        p = a + t[:, None] * d
        i = int(np.argmin(np.linalg.norm(p - xp, axis=1)))
        tangent = d[i] / np.linalg.norm(d[i])
        n = np.cross(ax, tangent)
        if self.flip:
            n = -n
        return p[i] + (x @ ax) * ax, n

    def evaluate(self, model: FEModel, state: State) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
        x = model.point_position(self.point, state)
        c, n = self.closest(x)
        J = model.point_jacobian(self.point, state)
        G = sp.csr_matrix(n[None, :] @ J)
        return G, np.array([float(n @ (x - c))]), np.array([self.unilateral])


@dataclass
class PointJoint:
    """Spherical joint: keeps ``point`` at ``target`` (3,) m (default: where it is when added)."""

    name: str
    point: Point
    target: np.ndarray | None = field(default=None)

    def evaluate(self, model: FEModel, state: State) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
        x = model.point_position(self.point, state)
        if self.target is None:
            self.target = x.copy()
        J = model.point_jacobian(self.point, state)
        return sp.csr_matrix(J), np.asarray(x - self.target, dtype=np.float64), np.zeros(3, bool)
