"""Small meshes shared by the FE tests."""

from __future__ import annotations

import numpy as np

from workbench.fem import Mesh

REFERENCE = {
    "hex8": np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1.0]]),
    "wedge6": np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [0, 0, 1], [0, 1, 1], [1, 0, 1.0]]),
    "pyr5": np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1.0]]),
    "tet4": np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]),
}
SIZE = 0.01  # m

def one_element(cell_type: str) -> Mesh:
    return Mesh(REFERENCE[cell_type] * SIZE, {cell_type: np.arange(len(REFERENCE[cell_type]))[None]})


def _oriented(mesh_nodes: np.ndarray, cells: dict[str, list[list[int]]]) -> Mesh:
    """Reverses elements whose corner Jacobians are negative (so the patch can be listed loosely)."""
    from workbench.fem.quality import corner_jacobians

    flip = {"hex8": [0, 3, 2, 1, 4, 7, 6, 5], "wedge6": [0, 2, 1, 3, 5, 4], "pyr5": [0, 3, 2, 1, 4],
            "tet4": [0, 2, 1, 3]}
    out = {}
    for t, c in cells.items():
        arr = np.array(c)
        J = corner_jacobians(Mesh(mesh_nodes, {t: arr}))[t]
        neg = J.min(axis=1) < 0
        arr[neg] = arr[neg][:, flip[t]]
        out[t] = arr
    return Mesh(mesh_nodes, out)


def mixed_patch() -> Mesh:
    """Box [0,2]x[0,1]x[0,2] of four cubes: a hex, two wedges, six pyramids around a centre, and a pyramid
    plus ten tetrahedra around a second centre, all conforming; the two centres are moved off-centre."""
    g = np.array([[i, j, k] for k in range(3) for j in range(2) for i in range(3)], dtype=np.float64)

    def n(i: int, j: int, k: int) -> int:
        return i + 3 * (j + 2 * k)

    cC, cD = 18, 19
    X = np.vstack([g, [[0.45, 0.55, 1.6], [1.58, 0.42, 1.45]]])
    hexes = [[n(0, 0, 0), n(1, 0, 0), n(1, 1, 0), n(0, 1, 0), n(0, 0, 1), n(1, 0, 1), n(1, 1, 1), n(0, 1, 1)]]
    wedges = [[n(1, 0, 0), n(2, 0, 0), n(2, 1, 0), n(1, 0, 1), n(2, 0, 1), n(2, 1, 1)],
              [n(1, 0, 0), n(2, 1, 0), n(1, 1, 0), n(1, 0, 1), n(2, 1, 1), n(1, 1, 1)]]

    def faces(i0: int) -> list[list[int]]:
        i1 = i0 + 1
        return [[n(i0, 0, 1), n(i1, 0, 1), n(i1, 1, 1), n(i0, 1, 1)],  # bottom
                [n(i0, 0, 2), n(i1, 0, 2), n(i1, 1, 2), n(i0, 1, 2)],  # top
                [n(i0, 0, 1), n(i1, 0, 1), n(i1, 0, 2), n(i0, 0, 2)],  # y = 0
                [n(i0, 1, 1), n(i1, 1, 1), n(i1, 1, 2), n(i0, 1, 2)],  # y = 1
                [n(i0, 0, 1), n(i0, 1, 1), n(i0, 1, 2), n(i0, 0, 2)],  # x = i0
                [n(i1, 0, 1), n(i1, 1, 1), n(i1, 1, 2), n(i1, 0, 2)]]  # x = i1

    pyrs = [f + [cC] for f in faces(0)]
    fD = faces(1)
    pyrs.append(fD[4] + [cD])  # shared with cube C's pyramid
    tets = []
    bottom = fD[0]  # split along the wedges' diagonal (1,0,1)-(2,1,1)
    tets += [[bottom[0], bottom[1], bottom[2], cD], [bottom[0], bottom[2], bottom[3], cD]]
    for f in (fD[1], fD[2], fD[3], fD[5]):
        tets += [[f[0], f[1], f[2], cD], [f[0], f[2], f[3], cD]]
    return _oriented(X, {"hex8": hexes, "wedge6": wedges, "pyr5": pyrs, "tet4": tets})
