"""Linear elements (hex8, wedge6, pyr5, tet4): shape functions, natural derivatives, quadrature rules.

Natural coordinates (VTK node orders, see :mod:`workbench.fem.mesh`):

- ``hex8``: s in [-1, 1]^3, nodes 0-3 at s3 = -1 (counter-clockwise seen from +s3), 4-7 above them.
- ``wedge6``: triangle coordinates (s1, s2) >= 0, s1 + s2 <= 1, and s3 in [-1, 1]. Node 0 at (0, 0),
  node 1 at (0, 1), node 2 at (1, 0) on s3 = -1 (so triangle 0-1-2 has its normal pointing away from
  3-4-5, the VTK rule), nodes 3-5 above them.
- ``pyr5``: a degenerate hexahedron on [-1, 1]^3 whose top face collapses to the apex (node 4) at s3 = 1;
  base nodes 0-3 at s3 = -1 counter-clockwise seen from the apex.
- ``tet4``: barycentric (s1, s2, s3), node 0 at the origin, nodes 1-3 at the unit points.

Quadrature: hex 2x2x2 Gauss; wedge 3 triangle points x 2 Gauss points; pyramid 5 points; tet 1 point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.errors import InputError

_HEX_CORNERS = np.array(
    [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]],
    dtype=np.float64,
)
_TRI = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]])


def _hex_shape(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = _HEX_CORNERS
    a = 1.0 + s[:, None, :] * c[None]  # (p, 8, 3)
    n = a.prod(axis=2) / 8.0
    d = np.empty(s.shape[:1] + (8, 3))
    d[..., 0] = c[None, :, 0] * a[..., 1] * a[..., 2] / 8.0
    d[..., 1] = c[None, :, 1] * a[..., 0] * a[..., 2] / 8.0
    d[..., 2] = c[None, :, 2] * a[..., 0] * a[..., 1] / 8.0
    return n, d


def _wedge_shape(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = s.shape[0]
    # triangle functions: L0 = 1 - s1 - s2 (node 0), L1 = s2 (node 1 at (0,1)), L2 = s1 (node 2 at (1,0))
    tri = np.stack([1.0 - s[:, 0] - s[:, 1], s[:, 1], s[:, 0]], axis=1)
    dtri = np.array([[-1.0, -1.0], [0.0, 1.0], [1.0, 0.0]])
    lo, hi = (1.0 - s[:, 2]) / 2.0, (1.0 + s[:, 2]) / 2.0
    n = np.concatenate([tri * lo[:, None], tri * hi[:, None]], axis=1)
    d = np.empty((p, 6, 3))
    d[:, :3, :2] = dtri[None] * lo[:, None, None]
    d[:, 3:, :2] = dtri[None] * hi[:, None, None]
    d[:, :3, 2] = -tri / 2.0
    d[:, 3:, 2] = tri / 2.0
    return n, d


def _pyr_shape(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = _HEX_CORNERS[:4, :2]
    a = 1.0 + s[:, None, :2] * c[None]  # (p, 4, 2)
    b = (1.0 - s[:, 2]) / 8.0
    n = np.empty((s.shape[0], 5))
    n[:, :4] = a[..., 0] * a[..., 1] * b[:, None]
    n[:, 4] = (1.0 + s[:, 2]) / 2.0
    d = np.zeros((s.shape[0], 5, 3))
    d[:, :4, 0] = c[None, :, 0] * a[..., 1] * b[:, None]
    d[:, :4, 1] = c[None, :, 1] * a[..., 0] * b[:, None]
    d[:, :4, 2] = -a[..., 0] * a[..., 1] / 8.0
    d[:, 4, 2] = 0.5
    return n, d


def _tet_shape(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.stack([1.0 - s.sum(axis=1), s[:, 0], s[:, 1], s[:, 2]], axis=1)
    d = np.broadcast_to(np.array([[-1.0, -1, -1], [1, 0, 0], [0, 1, 0], [0, 0, 1]]), (s.shape[0], 4, 3)).copy()
    return n, d


_SHAPES = {"hex8": _hex_shape, "wedge6": _wedge_shape, "pyr5": _pyr_shape, "tet4": _tet_shape}


def shape_functions(cell_type: str, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shape functions and natural derivatives at natural points.

    ``s`` (p, 3) float -> ``N`` (p, k), ``dN/ds`` (p, k, 3) for the element's k nodes.
    """
    if cell_type not in _SHAPES:
        raise InputError(f"unknown element type {cell_type!r}", "cell_type")
    return _SHAPES[cell_type](np.atleast_2d(np.asarray(s, dtype=np.float64)))


@dataclass(frozen=True)
class QuadratureRule:
    points: np.ndarray  #: (q, 3) natural coordinates
    weights: np.ndarray  #: (q,)


def _hex_rule() -> QuadratureRule:
    g = 1.0 / np.sqrt(3.0)
    return QuadratureRule(_HEX_CORNERS * g, np.ones(8))


def _wedge_rule() -> QuadratureRule:
    tri = np.array([[1 / 6, 1 / 6], [2 / 3, 1 / 6], [1 / 6, 2 / 3]])
    g = 1.0 / np.sqrt(3.0)
    pts = np.array([[t[0], t[1], r] for r in (-g, g) for t in tri])
    return QuadratureRule(pts, np.full(6, 1.0 / 6.0))


def _pyr_rule() -> QuadratureRule:
    a = 8.0 / 5.0 * np.sqrt(2.0 / 15.0)
    pts = np.array([[-a, -a, -2 / 3], [a, -a, -2 / 3], [a, a, -2 / 3], [-a, a, -2 / 3], [0.0, 0.0, 2 / 5]])
    # Weights of the 5-point rule on the collapsed cube: 81/100 for the four base points, 125/27 for the
    # top one (with the Jacobian of the collapsed map supplying the (1 - s3)^2 factor).
    w = np.array([81.0 / 100.0] * 4 + [125.0 / 27.0])
    return QuadratureRule(pts, w)


def _tet_rule() -> QuadratureRule:
    return QuadratureRule(np.array([[0.25, 0.25, 0.25]]), np.array([1.0 / 6.0]))


QUADRATURE: dict[str, QuadratureRule] = {
    "hex8": _hex_rule(), "wedge6": _wedge_rule(), "pyr5": _pyr_rule(), "tet4": _tet_rule(),
}

#: Natural coordinates of the nodes, per element type, (k, 3).
NODE_COORDS: dict[str, np.ndarray] = {
    "hex8": _HEX_CORNERS.copy(),
    "wedge6": np.array([[*_TRI[i], r] for r in (-1.0, 1.0) for i in range(3)]),
    "pyr5": np.vstack([_HEX_CORNERS[:4], [[0.0, 0.0, 1.0]]]),
    "tet4": np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]),
}

#: Natural-coordinate centre of each element type.
CENTRES: dict[str, np.ndarray] = {
    "hex8": np.zeros(3), "wedge6": np.array([1 / 3, 1 / 3, 0.0]), "pyr5": np.array([0.0, 0.0, -0.5]),
    "tet4": np.array([0.25, 0.25, 0.25]),
}


def inside_natural(cell_type: str, s: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Whether natural points ``s`` (p, 3) lie in the reference element (within ``tol``); (p,) bool."""
    s = np.atleast_2d(s)
    if cell_type == "hex8" or cell_type == "pyr5":
        return np.all(np.abs(s) <= 1.0 + tol, axis=1)
    if cell_type == "wedge6":
        return (s[:, 0] >= -tol) & (s[:, 1] >= -tol) & (s[:, 0] + s[:, 1] <= 1 + tol) & (np.abs(s[:, 2]) <= 1 + tol)
    return np.all(s >= -tol, axis=1) & (s.sum(axis=1) <= 1 + tol)
