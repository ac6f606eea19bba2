"""Structured hexahedral meshes of boxes (for tests, benchmarks and examples)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from workbench.errors import InputError
from workbench.fem.mesh import Mesh


def structured_hex_mesh(size: Sequence[float], divisions: Sequence[int],
                        origin: Sequence[float] = (0.0, 0.0, 0.0)) -> Mesh:
    """Box ``origin + [0, size]`` split into ``divisions`` (nx, ny, nz) hex8 elements (VTK order).

    Node index ``i + (nx + 1) (j + (ny + 1) k)``; elements ordered x fastest.
    """
    nx, ny, nz = (int(d) for d in divisions)
    if min(nx, ny, nz) < 1:
        raise InputError(f"divisions must be >= 1, got {tuple(divisions)}", "divisions")
    xs = [np.linspace(o, o + s, n + 1) for o, s, n in zip(origin, size, (nx, ny, nz), strict=True)]
    Z, Y, X = np.meshgrid(xs[2], xs[1], xs[0], indexing="ij")
    nodes = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])

    def nid(i: np.ndarray, j: np.ndarray, k: np.ndarray) -> np.ndarray:
        return i + (nx + 1) * (j + (ny + 1) * k)

    kk, jj, ii = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    i, j, k = ii.ravel(), jj.ravel(), kk.ravel()
    hexes = np.column_stack([
        nid(i, j, k), nid(i + 1, j, k), nid(i + 1, j + 1, k), nid(i, j + 1, k),
        nid(i, j, k + 1), nid(i + 1, j, k + 1), nid(i + 1, j + 1, k + 1), nid(i, j + 1, k + 1),
    ])
    return Mesh(nodes, {"hex8": hexes})
