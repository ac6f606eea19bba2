"""Element quality: Jacobians at quadrature points and corners, Jacobian ratio, tetrahedron aspect ratio.

Works in any length unit. Corner Jacobians are the determinants of the three edge vectors leaving a
node, ordered so that a valid element (VTK order) gives positive values; for the pyramid apex, which
has four edges, the minimum over its four consecutive edge triples is used.
"""

from __future__ import annotations

import numpy as np

from workbench.fem.elements import QUADRATURE, shape_functions
from workbench.fem.mesh import CELL_TYPES, Mesh

#: Element type -> (corner node, three neighbour nodes forming a right-handed triple) rows.
CORNERS: dict[str, np.ndarray] = {
    "hex8": np.array([[0, 1, 3, 4], [1, 2, 0, 5], [2, 3, 1, 6], [3, 0, 2, 7],
                      [4, 7, 5, 0], [5, 4, 6, 1], [6, 5, 7, 2], [7, 6, 4, 3]]),
    "wedge6": np.array([[0, 2, 1, 3], [1, 0, 2, 4], [2, 1, 0, 5], [3, 4, 5, 0], [4, 5, 3, 1], [5, 3, 4, 2]]),
    "pyr5": np.array([[0, 1, 3, 4], [1, 2, 0, 4], [2, 3, 1, 4], [3, 0, 2, 4],
                      [4, 2, 1, 0], [4, 3, 2, 1], [4, 0, 3, 2], [4, 1, 0, 3]]),
    "tet4": np.array([[0, 1, 2, 3], [1, 2, 0, 3], [2, 0, 1, 3], [3, 0, 2, 1]]),
}


def quadrature_jacobians(mesh: Mesh) -> dict[str, np.ndarray]:
    """Element type -> det(dX/ds) (m, q) at the quadrature points of the FE core."""
    out = {}
    for t, conn in mesh.cells.items():
        _, dN = shape_functions(t, QUADRATURE[t].points)
        J = np.einsum("mki,qkj->mqij", mesh.nodes[conn], dN)
        out[t] = np.linalg.det(J)
    return out


def corner_jacobians(mesh: Mesh) -> dict[str, np.ndarray]:
    """Element type -> corner Jacobians (m, c) (c = 8, 6, 8, 4; for pyr5 the last 4 are the apex triples)."""
    out = {}
    for t, conn in mesh.cells.items():
        X = mesh.nodes[conn]
        c = CORNERS[t]
        e1 = X[:, c[:, 1]] - X[:, c[:, 0]]
        e2 = X[:, c[:, 2]] - X[:, c[:, 0]]
        e3 = X[:, c[:, 3]] - X[:, c[:, 0]]
        out[t] = np.einsum("mci,mci->mc", np.cross(e1, e2), e3)
    return out


def jacobian_ratio(mesh: Mesh) -> np.ndarray:
    """(m,) min / max nodal Jacobian per element in the global element order (apex: its minimum)."""
    out = np.zeros(mesh.n_elements)
    sl = mesh.element_slices()
    for t, J in corner_jacobians(mesh).items():
        if t == "pyr5":
            J = np.column_stack([J[:, :4], J[:, 4:].min(axis=1)])
        mx = J.max(axis=1)
        out[sl[t]] = np.where(mx > 0, J.min(axis=1) / np.where(mx > 0, mx, 1.0), -1.0)
    return out


def tet_aspect_ratio(mesh: Mesh) -> np.ndarray:
    """(m_tet,) ``(mean squared edge length)^(3/2) / (6 sqrt(2) V)``: 1 for the regular tetrahedron."""
    conn = mesh.cells.get("tet4")
    if conn is None:
        return np.zeros(0)
    X = mesh.nodes[conn]
    pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    l2 = np.stack([np.sum((X[:, a] - X[:, b]) ** 2, axis=1) for a, b in pairs], axis=1).mean(axis=1)
    v = np.einsum("mi,mi->m", np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]), X[:, 3] - X[:, 0]) / 6.0
    return l2**1.5 / (6.0 * np.sqrt(2.0) * v)


_ = CELL_TYPES
