"""Volumetric FE meshes that mix hexahedra, wedges, pyramids and tetrahedra.

Node orderings follow VTK (and so meshio), stated with the right-hand rule:
``hex8`` = VTK_HEXAHEDRON: base 0-1-2-3 whose normal points toward the top face 4-5-6-7 (node 4 above 0, ...);
``wedge6`` = VTK_WEDGE: base triangle 0-1-2 whose normal points AWAY from triangle 3-4-5 (node 3 above 0, ...;
the one VTK type whose base normal points outward); ``pyr5`` = VTK_PYRAMID: base 0-1-2-3 whose normal points
toward the apex 4; ``tet4`` = VTK_TETRA: triangle 0-1-2 whose normal points toward node 3.
Elements in these orderings are "valid" (positive orientation); the FE core's shape functions map them to
positive Jacobians.
Units are those of the caller (mm for meshing, metres inside the FE core); the mesh does not convert.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from workbench.errors import InputError

#: Element type -> number of nodes.
CELL_TYPES: dict[str, int] = {"hex8": 8, "wedge6": 6, "pyr5": 5, "tet4": 4}
#: Element type -> meshio / VTK cell type name.
MESHIO_NAMES: dict[str, str] = {"hex8": "hexahedron", "wedge6": "wedge", "pyr5": "pyramid", "tet4": "tetra"}


@dataclass(frozen=True, eq=False)
class Mesh:
    """An immutable mixed-element mesh.

    Attributes
    ----------
    nodes: (n, 3) float node positions.
    cells: element type (``hex8``, ``wedge6``, ``pyr5``, ``tet4``) -> (m, k) int connectivity.
    cell_data: name -> array per element, in the global element order (types in ``CELL_TYPES`` order,
        then row order within a type).
    """

    nodes: np.ndarray
    cells: dict[str, np.ndarray]
    cell_data: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        nodes = np.asarray(self.nodes, dtype=np.float64)
        if nodes.ndim != 2 or nodes.shape[1] != 3:
            raise InputError(f"nodes must be (n, 3), got {nodes.shape}", "nodes")
        cells: dict[str, np.ndarray] = {}
        for t in CELL_TYPES:
            if t in self.cells and len(self.cells[t]):
                c = np.asarray(self.cells[t], dtype=np.int64)
                if c.ndim != 2 or c.shape[1] != CELL_TYPES[t]:
                    raise InputError(f"{t} connectivity must be (m, {CELL_TYPES[t]}), got {c.shape}", "cells")
                if c.min() < 0 or c.max() >= len(nodes):
                    raise InputError(f"{t} connectivity refers to nodes outside 0..{len(nodes) - 1}", "cells")
                cells[t] = c
        unknown = set(self.cells) - set(CELL_TYPES)
        if unknown:
            raise InputError(f"unknown element types {sorted(unknown)}; known: {list(CELL_TYPES)}", "cells")
        object.__setattr__(self, "nodes", nodes)
        object.__setattr__(self, "cells", cells)
        n = self.n_elements
        for k, v in self.cell_data.items():
            if len(v) != n:
                raise InputError(f"cell_data {k!r} has {len(v)} values for {n} elements", "cell_data")

    @property
    def n_nodes(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def n_elements(self) -> int:
        return int(sum(len(c) for c in self.cells.values()))

    def counts(self) -> dict[str, int]:
        return {t: int(len(self.cells.get(t, ()))) for t in CELL_TYPES}

    def element_slices(self) -> dict[str, slice]:
        """Element type -> its slice of the global element order."""
        out, start = {}, 0
        for t in CELL_TYPES:
            m = len(self.cells.get(t, ()))
            out[t] = slice(start, start + m)
            start += m
        return out

    def with_nodes(self, nodes: np.ndarray) -> Mesh:
        return Mesh(nodes, self.cells, dict(self.cell_data))

    def with_cell_data(self, **data: np.ndarray) -> Mesh:
        return Mesh(self.nodes, self.cells, {**self.cell_data, **data})
