"""Element quality for meshing: the quality table, scaled Jacobians, volumes (boundary faces: :mod:`workbench.geometry`).

The measures themselves (corner and nodal Jacobians, Jacobian ratio JR = min / max nodal Jacobian with
the pyramid apex's Jacobian the smallest of its four edge triples, tetrahedron aspect ratio AR) are those
of :mod:`workbench.fem.quality`, re-exported here per element type: ``f(nodes, conn, cell_type)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.fem.mesh import CELL_TYPES, Mesh
from workbench.fem.quality import CORNERS as FE_CORNERS
from workbench.fem.quality import (
    element_corner_jacobians,
    element_jacobian_ratio,
    nodal_jacobians,
    quadrature_folded,
    tet_aspect_ratios,
)
from workbench.types import FloatArray

#: element type -> (corners, 4) rows (node, a, b, c): Jacobian = det(x_a - x_n, x_b - x_n, x_c - x_n);
#: the FE core's table, shared.
CORNERS = FE_CORNERS

__all__ = ["CORNERS", "corner_jacobians", "nodal_jacobians", "jacobian_ratio", "scaled_jacobians",
           "tet_aspect_ratio", "tet_volumes", "element_volumes", "QualityRow", "quality_table",
           "format_quality_table"]


def corner_jacobians(nodes: np.ndarray, conn: np.ndarray, cell_type: str) -> FloatArray:
    """(m, corners) float corner Jacobians of the elements ``conn`` (m, k) of one type (pyr5: 4 base
    corners, then the apex's 4 triples)."""
    return element_corner_jacobians(nodes, conn, cell_type)


def scaled_jacobians(nodes: np.ndarray, conn: np.ndarray, cell_type: str) -> FloatArray:
    """(m,) float: min over corners of det(e1, e2, e3) / (|e1| |e2| |e3|) (1 for right-angled corners).

    For tetrahedra the value is multiplied by sqrt(2) so that the regular tetrahedron scores 1.
    """
    x = np.asarray(nodes, dtype=np.float64)[np.asarray(conn)]
    c = CORNERS[cell_type]
    origin = x[:, c[:, 0]]
    e1, e2, e3 = (x[:, c[:, i]] - origin for i in (1, 2, 3))
    det = np.einsum("mci,mci->mc", np.cross(e1, e2), e3)
    norm = np.linalg.norm(e1, axis=-1) * np.linalg.norm(e2, axis=-1) * np.linalg.norm(e3, axis=-1)
    sj = np.divide(det, norm, out=np.zeros_like(det), where=norm > 0)
    if cell_type == "tet4":
        sj = sj * np.sqrt(2.0)
    return sj.min(axis=1)


def jacobian_ratio(nodes: np.ndarray, conn: np.ndarray, cell_type: str) -> FloatArray:
    """(m,) float JR = min / max nodal Jacobian (pyramid apex: its smallest triple; negative if the
    element is tangled, -1 if no nodal Jacobian is positive)."""
    return element_jacobian_ratio(nodes, conn, cell_type)


def tet_volumes(nodes: np.ndarray, tets: np.ndarray) -> FloatArray:
    """(m,) float signed volumes of VTK-ordered tetrahedra."""
    return corner_jacobians(nodes, tets, "tet4")[:, 0] / 6.0  # corner 0 of the shared table


def tet_aspect_ratio(nodes: np.ndarray, tets: np.ndarray) -> FloatArray:
    """(m,) float AR = (mean squared edge length)^(3/2) / (6 sqrt(2) V), 1 for the regular tetrahedron
    (negative where inverted; the thesis writes the constant as 8.47867)."""
    return tet_aspect_ratios(nodes, tets)


def element_volumes(mesh: Mesh) -> FloatArray:
    """(n_elements,) float volumes in the global element order, by splitting into tetrahedra."""
    out = []
    for t in CELL_TYPES:
        if t not in mesh.cells:
            continue
        conn = mesh.cells[t]
        vol = np.zeros(len(conn))
        for tet in _TET_SPLITS[t]:
            vol += tet_volumes(mesh.nodes, conn[:, tet])
        out.append(vol)
    return np.concatenate(out) if out else np.zeros(0)


# Splits of each element type into tetrahedra (VTK orderings), used for volumes only.
_TET_SPLITS: dict[str, list[list[int]]] = {
    "hex8": [[0, 1, 3, 4], [1, 2, 3, 6], [1, 3, 4, 6], [1, 6, 4, 5], [3, 4, 6, 7]],
    "wedge6": [[0, 2, 1, 3], [1, 2, 4, 3], [2, 5, 4, 3]],
    "pyr5": [[0, 1, 3, 4], [1, 2, 3, 4]],
    "tet4": [[0, 1, 2, 3]],
}


@dataclass(frozen=True)
class QualityRow:
    """One row of the quality table (thesis Table 3.1 layout)."""

    cell_type: str
    count: int
    mean: float  #: mean JR (hex, wedge, pyramid) or mean AR (tet)
    minimum: float  #: min JR, or max AR for tets (worst value)
    inverted: int  #: elements inverted or flat: corner scaled Jacobian or quadrature-point Jacobian (relative to the element's largest) <= 1e-6


def quality_table(mesh: Mesh) -> list[QualityRow]:
    """Counts and quality per element type: JR for hex/wedge/pyramid, AR for tets."""
    rows = []
    for t in ("tet4", "pyr5", "wedge6", "hex8"):
        conn = mesh.cells.get(t)
        if conn is None or len(conn) == 0:
            rows.append(QualityRow(t, 0, float("nan"), float("nan"), 0))
            continue
        inverted = int(np.sum((scaled_jacobians(mesh.nodes, conn, t) <= 1e-6)
                              | quadrature_folded(mesh.nodes, conn, t, 1e-6)))
        if t == "tet4":
            ar = tet_aspect_ratio(mesh.nodes, conn)
            rows.append(QualityRow(t, len(conn), float(np.mean(ar)), float(np.max(ar)), inverted))
        else:
            jr = jacobian_ratio(mesh.nodes, conn, t)
            rows.append(QualityRow(t, len(conn), float(np.mean(jr)), float(np.min(jr)), inverted))
    return rows


def format_quality_table(rows: list[QualityRow]) -> str:
    """Plain-text table: type, count, mean and worst JR (AR for tets), inverted count."""
    names = {"tet4": "tetrahedra", "pyr5": "pyramids", "wedge6": "wedges", "hex8": "hexahedra"}
    lines = [f"{'element':<11} {'count':>6} {'mean':>8} {'worst':>8} {'measure':>8} {'inverted':>9}"]
    for r in rows:
        meas = "AR" if r.cell_type == "tet4" else "JR"
        lines.append(f"{names[r.cell_type]:<11} {r.count:>6} {r.mean:>8.3f} {r.minimum:>8.3f} {meas:>8} {r.inverted:>9}")
    lines.append(f"{'total':<11} {sum(r.count for r in rows):>6}")
    return "\n".join(lines)

