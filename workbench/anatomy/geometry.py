"""Element geometry used by the anatomy package: corner Jacobians, element volumes, surfaces.

VTK orderings (see :mod:`workbench.fem.mesh`). Units follow the input (metres for the models).
"""

from __future__ import annotations

import numpy as np

from workbench.fem.mesh import Mesh
from workbench.geometry import boundary_faces, triangulate_faces
from workbench.types import FloatArray, IntArray

#: Natural coordinates of the VTK hex corners on [-1, 1]^3.
HEX_CORNERS = np.array(
    [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]],
    dtype=np.float64,
)


def _hex_dshape(xi: np.ndarray) -> FloatArray:
    """(q, 8, 3) derivatives of the trilinear shape functions at natural points ``xi`` (q, 3)."""
    c = HEX_CORNERS
    f = 1.0 + xi[:, None, :] * c[None, :, :]  # (q, 8, 3)
    d = np.empty((len(xi), 8, 3))
    d[..., 0] = c[None, :, 0] * f[..., 1] * f[..., 2]
    d[..., 1] = c[None, :, 1] * f[..., 0] * f[..., 2]
    d[..., 2] = c[None, :, 2] * f[..., 0] * f[..., 1]
    return d / 8.0


def hex_jacobians(nodes: np.ndarray, hexes: np.ndarray, points: np.ndarray | None = None) -> FloatArray:
    """Jacobian determinants of trilinear hexes.

    Parameters
    ----------
    nodes: (n, 3) float. hexes: (m, 8) int, VTK order.
    points: (q, 3) natural coordinates; default the 8 corners.

    Returns
    -------
    (m, q) float: det(dx/dxi) (positive for a valid VTK-ordered hex).
    """
    xi = HEX_CORNERS if points is None else np.asarray(points, dtype=np.float64)
    d = _hex_dshape(xi)  # (q, 8, 3)
    x = np.asarray(nodes)[np.asarray(hexes)]  # (m, 8, 3)
    J = np.einsum("mai,qaj->mqij", x, d)  # (m, q, 3, 3)
    return np.linalg.det(J)


def hex_volumes(nodes: np.ndarray, hexes: np.ndarray) -> FloatArray:
    """(m,) float: signed volumes of trilinear hexes (2 x 2 x 2 Gauss, exact for trilinear maps)."""
    g = 1.0 / np.sqrt(3.0)
    pts = HEX_CORNERS * g
    return hex_jacobians(nodes, hexes, pts).sum(axis=1)  # weights 1 each


def _tet_volumes(x: np.ndarray, tets: np.ndarray) -> FloatArray:
    a, b, c, d = (x[tets[:, i]] for i in range(4))
    return np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) / 6.0


_WEDGE_TETS = np.array([[0, 1, 2, 3], [1, 2, 3, 4], [2, 3, 4, 5]])
_PYR_TETS = np.array([[0, 1, 2, 4], [0, 2, 3, 4]])


def element_volumes(mesh: Mesh) -> FloatArray:
    """(m,) float signed volume per element in the global element order (hex exact; wedge and pyramid by
    tetrahedral splits, exact for planar faces)."""
    out = []
    x = mesh.nodes
    for t, c in mesh.cells.items():
        if t == "hex8":
            out.append(hex_volumes(x, c))
        elif t == "tet4":
            out.append(_tet_volumes(x, c))
        else:
            split = _WEDGE_TETS if t == "wedge6" else _PYR_TETS
            out.append(np.sum([_tet_volumes(x, c[:, s]) for s in split], axis=0))
    return np.concatenate(out) if out else np.zeros(0)


def mesh_volume(mesh: Mesh) -> float:
    """Total volume of the mesh (sum of element volumes)."""
    return float(element_volumes(mesh).sum())


def element_centroids(mesh: Mesh) -> FloatArray:
    """(m, 3) float: mean of each element's nodes, global element order."""
    return np.concatenate([mesh.nodes[c].mean(axis=1) for c in mesh.cells.values()])


def element_connectivity(mesh: Mesh) -> list[IntArray]:
    """Node indices of each element in the global element order."""
    return [row for c in mesh.cells.values() for row in c]


def boundary_triangles(mesh: Mesh) -> IntArray:
    """(t, 3) int outward triangles of the mesh's boundary (each quad split in two)."""
    return triangulate_faces(boundary_faces(mesh.cells)[0])
