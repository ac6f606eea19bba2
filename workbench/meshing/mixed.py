"""Mixed-element FE meshing of a closed surface (after Lobos 2012, thesis 3.1.2).

Pipeline (all in the surface's unit, mm for segmented tongues):

1. a hexahedral grid of the chosen element size covers the surface;
2. cells with little intersection (inside fraction below ``min_fill``) are removed and only the largest
   face-connected component is kept; the grid is centred on the surface's bounding box with a node plane
   through the centre (x = const), and every choice below is mirror-invariant, so a surface symmetric
   about that plane gets a symmetric mesh;
3. cells touching the outside of the kept set are *boundary cells*; the others stay regular hexahedra;
4. every boundary cell is replaced by a conforming mixed pattern around a new centre node: the face it
   shares with a regular hexahedron becomes a pyramid base, every other face is split along the diagonal
   through its lowest-numbered node (both neighbours choose the same diagonal, so the mesh stays
   conforming) and gives two tetrahedra; a boundary cell with an outer side face whose two opposite faces
   both border boundary cells keeps prismatic symmetry and is split into two wedges instead, where both
   wedges would keep a Jacobian ratio of at least ``wedge_min_jr`` with the boundary nodes at their
   closest surface points (a wedge whose outer face lies oblique to the surface is tapered and twisted by
   the projection of its 4-6 surface nodes; such cells are centre-split);
5. the nodes on the outer boundary are projected onto the surface;
6. smart Laplacian smoothing (Freitag & Plassmann 2000): an inner node moves to the mean of its
   neighbours only where the worst scaled Jacobian of its elements does not get worse;
7. a pattern-search optimisation of every node for the quality table's measures (tetrahedra 1 / AR, the
   other elements JR), the boundary nodes sliding along the surface (default ``optimiser="surface"``:
   :func:`workbench.meshing.optimise.optimise_nodes`, moves in the surface's tangent plane, element types
   weighed alike per node; ``"compass"``: the earlier :meth:`MeshTopology.optimise`);
8. on a mirror-symmetric surface the node positions are kept exactly symmetric (mean of each node and
   its twin's mirror image, wherever that leaves every element valid).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.ndimage as ndi
import scipy.sparse as sp

from workbench.errors import InputError
from workbench.fem.mesh import Mesh
from workbench.fem.quality import quadrature_folded
from workbench.geometry import SurfaceLocator, inside_grid
from workbench.meshing.quality import (
    CORNERS,
    QualityRow,
    jacobian_ratio,
    quality_table,
    scaled_jacobians,
    tet_aspect_ratio,
)

log = logging.getLogger(__name__)

# Faces of a VTK hexahedron with normals pointing INTO the cell, and the grid offset of the neighbour.
_HEX_FACES = np.array([[0, 1, 2, 3], [4, 7, 6, 5], [0, 4, 5, 1], [3, 2, 6, 7], [0, 3, 7, 4], [1, 5, 6, 2]])
_FACE_OFFSETS = np.array([[0, 0, -1], [0, 0, 1], [0, -1, 0], [0, 1, 0], [-1, 0, 0], [1, 0, 0]])
_OPPOSITE = np.array([1, 0, 3, 2, 5, 4])


@dataclass
class MeshingResult:
    """A mixed-element mesh with its quality table and the steps' statistics."""

    mesh: Mesh
    quality: list[QualityRow]
    element_size: float
    stats: dict[str, float] = field(default_factory=dict)


def mesh_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    element_size: float,
    *,
    min_fill: float = 0.5,
    subsamples: int = 4,
    smoothing_sweeps: int = 4,
    projection_rounds: int = 4,
    min_quality: float = 0.05,
    optimise_iterations: int = 12,
    balance_types: bool = False,
    keep_hexes: bool = False,
    wedge_min_jr: float = 0.75,
    optimiser: str = "surface",
    optimiser_weights: Any = "balanced",
    progress=None,
) -> MeshingResult:
    """Mesh the inside of a closed surface with hexahedra, wedges, pyramids and tetrahedra.

    Parameters
    ----------
    vertices: (n, 3) float surface vertices (mm); faces: (m, 3) int, closed surface.
    element_size: edge length of the hexahedral grid (same unit), > 0.
    min_fill: cells whose inside fraction is below this are removed (0..1).
    subsamples: inside-fraction samples per cell edge.
    smoothing_sweeps: passes of smart Laplacian smoothing per projection round.
    projection_rounds: rounds of (projection of boundary nodes, smoothing of inner nodes).
    min_quality: a node move is refused where it would leave an element with a scaled Jacobian below it;
        boundary nodes that cannot reach the surface stay short of it (reported as ``max_surface_gap``).
    optimise_iterations: passes of the final quality optimisation (:meth:`MeshTopology.optimise`, first
        steps 0.1 ``element_size``; 0: none).
    balance_types: weigh each element type's elements by the inverse of its count in the optimisation
        (every type's mean counts alike: better wedges and pyramids, worse tetrahedra).
    keep_hexes: keep the regular hexahedra's nodes where smoothing left them in the optimisation (True),
        or let them move too (False: room for the boundary patterns, hexahedra a little less regular).
    wedge_min_jr: a boundary cell splits into two wedges only where both would have a Jacobian ratio of at
        least this with the boundary nodes at their closest surface points (0: wherever the pattern fits);
        the others are centre-split into pyramids and tetrahedra.
    optimiser: ``"compass"`` (:meth:`MeshTopology.optimise`: trial moves along +-x, +-y, +-z, surface
        nodes projected back) or ``"surface"`` (:func:`workbench.meshing.optimise.optimise_nodes`: a
        rotating frame, surface nodes moved in the surface's tangent plane and projected back, element
        types weighed by ``optimiser_weights``, ``"balanced"`` by default).
    progress: optional callable ``progress(fraction, message)``.

    Returns
    -------
    MeshingResult with a valid :class:`Mesh` (all corner Jacobians positive) or raises InputError if the
    element size is too coarse for the surface.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    h = float(element_size)
    if not np.isfinite(h) or h <= 0:
        raise InputError(f"element size must be positive, got {element_size}", "element_size")
    if not 0.0 < min_fill < 1.0:
        raise InputError(f"min_fill must be in (0, 1), got {min_fill}", "min_fill")
    if v.ndim != 2 or v.shape[1] != 3 or len(f) < 4:
        raise InputError("a closed triangle surface is needed", "surface")
    report = progress or (lambda frac, msg: None)
    extent = v.max(axis=0) - v.min(axis=0)
    if np.any(extent < 2 * h):
        raise InputError(f"element size {h} is too coarse for a surface of extent {np.round(extent, 2)}", "element_size")

    # 1-2. grid and occupancy
    report(0.05, "hexahedral grid")
    # the grid is centred on the surface's bounding box with a node plane through its centre, so a
    # mirror-symmetric surface (about x = centre) gets a mirror-symmetric mesh
    box_centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    half = np.ceil((0.5 * (v.max(axis=0) - v.min(axis=0)) + 0.5 * h) / h).astype(int)
    ncell = 2 * half
    origin = box_centre - h * half
    s = int(subsamples)
    sub = inside_grid(v, f, origin + h / (2 * s), np.full(3, h / s), tuple(ncell * s))
    occupancy = sub.reshape(ncell[0], s, ncell[1], s, ncell[2], s).mean(axis=(1, 3, 5))
    keep = occupancy >= min_fill
    labels, n_lab = ndi.label(keep)
    if n_lab == 0:
        raise InputError("no grid cell is inside the surface: is it closed?", "surface")
    sizes = ndi.sum(keep, labels, index=np.arange(1, n_lab + 1))
    keep = labels == (1 + int(np.argmax(sizes)))

    # node numbering of the grid
    nn = ncell + 1
    gi, gj, gk = np.meshgrid(np.arange(nn[0]), np.arange(nn[1]), np.arange(nn[2]), indexing="ij")
    grid_nodes = origin + h * np.stack([gi, gj, gk], axis=-1).reshape(-1, 3)

    def nid(a, b, c):
        return (a * nn[1] + b) * nn[2] + c

    # mirror-invariant node rank (x index counted from the central plane) that picks the face diagonals
    rank = ((np.abs(gi - half[0]) * nn[1] + gj) * nn[2] + gk).reshape(-1)

    cells = np.argwhere(keep)  # (nc, 3)
    ci, cj, ck = cells.T
    hexes = np.stack(
        [nid(ci, cj, ck), nid(ci + 1, cj, ck), nid(ci + 1, cj + 1, ck), nid(ci, cj + 1, ck),
         nid(ci, cj, ck + 1), nid(ci + 1, cj, ck + 1), nid(ci + 1, cj + 1, ck + 1), nid(ci, cj + 1, ck + 1)],
        axis=1,
    )
    # 3. boundary faces, boundary nodes, boundary cells
    padded = np.pad(keep, 1)
    nb_kept = np.stack([padded[ci + 1 + o[0], cj + 1 + o[1], ck + 1 + o[2]] for o in _FACE_OFFSETS], axis=1)
    outer_face = ~nb_kept  # (nc, 6)
    boundary_node = np.zeros(len(grid_nodes), dtype=bool)
    boundary_node[hexes[:, _HEX_FACES][outer_face].ravel()] = True
    is_bcell = boundary_node[hexes].any(axis=1)
    cell_index = -np.ones(ncell, dtype=np.int64)
    cell_index[ci, cj, ck] = np.arange(len(cells))
    # neighbour kind per face: 0 none (outside), 1 regular hex, 2 boundary cell
    nb_idx = np.full((len(cells), 6), -1, dtype=np.int64)
    for fidx, o in enumerate(_FACE_OFFSETS):
        a, b, c = ci + o[0], cj + o[1], ck + o[2]
        inside = (a >= 0) & (b >= 0) & (c >= 0) & (a < ncell[0]) & (b < ncell[1]) & (c < ncell[2])
        nb_idx[inside, fidx] = cell_index[a[inside], b[inside], c[inside]]
    nb_kind = np.where(nb_idx < 0, 0, np.where(is_bcell[np.maximum(nb_idx, 0)], 2, 1))

    # 4. patterns
    report(0.3, "mixed-element patterns")
    wedge_ok = None
    if wedge_min_jr > 0:
        # predicted quality of each candidate wedge pair: the grid with its boundary nodes at their closest
        # surface points (where step 5 takes them); poor pairs are centre-split instead
        pre_locator = SurfaceLocator(v, f)
        predicted = grid_nodes.copy()
        predicted[boundary_node] = pre_locator.closest(grid_nodes[boundary_node])[0]
        wq = _wedge_pair_quality(hexes, predicted, rank, is_bcell)
        if _surface_symmetric(pre_locator, box_centre[0], h):
            # on a mirror-symmetric surface a cell and its mirror image (about the central node plane)
            # decide together, so that rounding in the closest points cannot break the patterns' symmetry
            twin = cell_index[2 * half[0] - 1 - ci, cj, ck]
            has = twin >= 0
            wq[has] = np.minimum(wq[has], wq[twin[has]])
        wedge_ok = wq >= wedge_min_jr
    axis_of = _assign_wedges(nb_idx, nb_kind, is_bcell, np.abs(2 * ci + 1 - 2 * half[0]), cj, ck,
                             allowed=wedge_ok)
    reg = ~is_bcell
    b_cells = np.flatnonzero(is_bcell)
    n_grid = len(grid_nodes)
    tets: list[np.ndarray] = []
    pyrs: list[np.ndarray] = []
    wedges: list[np.ndarray] = []
    centres: list[np.ndarray] = []
    centre_cells: list[np.ndarray] = []
    next_id = n_grid
    for c in b_cells:
        conn = hexes[c]
        if axis_of[c] >= 0:
            wedges.extend(_split_wedges(conn, int(axis_of[c]), rank))
            continue
        centre = next_id
        next_id += 1
        centres.append(grid_nodes[conn].mean(axis=0))
        centre_cells.append(conn)
        for fidx in range(6):
            q = conn[_HEX_FACES[fidx]]
            nb = nb_idx[c, fidx]
            quad = nb_kind[c, fidx] == 1 or (nb >= 0 and axis_of[nb] >= 0 and _face_axis(fidx) != axis_of[nb])
            if quad:
                pyrs.append(np.array([q[0], q[1], q[2], q[3], centre]))
            else:
                for t in _split_quad(q, rank):
                    tets.append(np.array([t[0], t[1], t[2], centre]))
    out_hex = hexes[reg]
    nodes = np.vstack([grid_nodes, np.array(centres).reshape(-1, 3)])
    cells_out = {
        "hex8": out_hex,
        "wedge6": np.array(wedges, dtype=np.int64).reshape(-1, 6),
        "pyr5": np.array(pyrs, dtype=np.int64).reshape(-1, 5),
        "tet4": np.array(tets, dtype=np.int64).reshape(-1, 4),
    }
    # drop unused grid nodes and renumber
    used = np.zeros(len(nodes), dtype=bool)
    for conn in cells_out.values():
        used[conn.ravel()] = True
    remap = -np.ones(len(nodes), dtype=np.int64)
    remap[used] = np.arange(int(used.sum()))
    nodes = nodes[used]
    cells_out = {t: remap[conn] for t, conn in cells_out.items() if len(conn)}
    surf_nodes = np.zeros(len(nodes), dtype=bool)
    surf_nodes[remap[np.flatnonzero(boundary_node & used[:n_grid].astype(bool))]] = True

    # centre nodes at their cells' centroids (already), then
    # 5. projection of boundary nodes onto the surface, keeping every element valid, alternated with
    # 6. smart Laplacian smoothing of the inner nodes that makes room for the next projection round.
    report(0.5, "projection onto the surface")
    surface = SurfaceLocator(v, f)
    closest, dist, _ = surface.closest(nodes[surf_nodes])
    target = nodes.copy()
    target[surf_nodes] = closest
    topo = MeshTopology(len(nodes), cells_out, order=mirror_order(nodes, box_centre[0], h))
    # on a mirror-symmetric surface (and so a symmetric mesh topology), node positions are kept symmetric:
    # the closest-point ties of nodes on the mirror plane and rounding would otherwise break it
    partner = _mirror_partners(nodes, surface, box_centre[0], h)
    if partner is not None:
        target = _symmetrised(target, partner, box_centre[0])
    for _ in range(projection_rounds):
        nodes = topo.move_valid(nodes, target, surf_nodes, min_quality=min_quality)
        nodes = topo.smooth(nodes, fixed=surf_nodes, sweeps=smoothing_sweeps, min_quality=min_quality)
        if partner is not None:
            nodes = _keep_valid(topo, nodes, _symmetrised(nodes, partner, box_centre[0]))
        report(0.5 + 0.4 * (_ + 1) / projection_rounds, "projection and smoothing")
    if optimise_iterations > 0:
        # 7. quality optimisation: every node, the boundary's along the surface
        report(0.9, "quality optimisation")
        locator = SurfaceLocator(v, f, k=8)
        # with keep_hexes, the nodes of the regular hexahedra stay where they are
        on_hex = np.zeros(len(nodes), dtype=bool)
        on_hex[cells_out["hex8"].ravel() if ("hex8" in cells_out and keep_hexes) else []] = True
        counts = {t: len(c) for t, c in cells_out.items()}
        weights = {t: sum(counts.values()) / (len(counts) * n) for t, n in counts.items()} if balance_types else None
        if optimiser == "surface":
            from workbench.meshing.optimise import optimise_nodes

            normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
            normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)

            def locate(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                pts, _, tri = locator.closest(p)
                return pts, normals[tri]

            nodes = optimise_nodes(topo, nodes, on_hex, surf_nodes, locate, optimise_iterations, 0.1 * h,
                                   type_weights=weights if balance_types else optimiser_weights)
        elif optimiser == "compass":
            nodes = topo.optimise(nodes, on_hex, surf_nodes, lambda p: locator.closest(p)[0], optimise_iterations,
                                  0.1 * h, type_weights=weights)
        else:
            raise InputError(f"optimiser must be 'compass' or 'surface', got {optimiser!r}", "optimiser")
        if partner is not None:
            nodes = _keep_valid(topo, nodes, _symmetrised(nodes, partner, box_centre[0]))
        target[surf_nodes] = locator.closest(nodes[surf_nodes])[0]
    residual = np.linalg.norm(nodes[surf_nodes] - target[surf_nodes], axis=1)
    stats = {
        "mirror_symmetric": float(partner is not None),
        "projected_nodes": float(surf_nodes.sum()),
        "max_projection": float(np.max(dist)) if len(dist) else 0.0,
        "unprojected_nodes": float(np.sum(residual > 1e-6 * h)),
        "max_surface_gap": float(residual.max()) if len(residual) else 0.0,
        "mean_surface_gap": float(residual.mean()) if len(residual) else 0.0,
    }
    mesh = Mesh(nodes, cells_out)
    table = quality_table(mesh)
    stats["inverted"] = float(sum(r.inverted for r in table))
    report(1.0, "done")
    return MeshingResult(mesh, table, h, stats)


def _surface_symmetric(surface: SurfaceLocator, plane_x: float, h: float) -> bool:
    """Whether every mirrored vertex (about x = ``plane_x``) of a sample of the surface lies within
    1e-4 ``h`` of it (the test of :func:`_mirror_partners`)."""
    from workbench.meshing.symmetry import mirror_points

    sv = np.asarray(surface.vertices)
    sample = sv[:: max(1, len(sv) // 4000)]
    _, d, _ = surface.closest(mirror_points(sample, plane_x))
    return bool(np.max(d) <= 1e-4 * h)


def _mirror_partners(nodes: np.ndarray, surface: SurfaceLocator, plane_x: float, h: float) -> np.ndarray | None:
    """(n,) mirror partner of each grid node about x = ``plane_x`` when both the surface (every mirrored
    vertex within 1e-4 ``h`` of it) and the node set are mirror-symmetric; None otherwise."""
    from workbench.meshing.symmetry import mirror_partners, mirror_points

    sv = np.asarray(surface.vertices)
    sample = sv[:: max(1, len(sv) // 4000)]
    _, d, _ = surface.closest(mirror_points(sample, plane_x))
    if np.max(d) > 1e-4 * h:
        return None
    return mirror_partners(nodes, plane_x, tol=1e-6 * h)


def _symmetrised(x: np.ndarray, partner: np.ndarray, plane_x: float) -> np.ndarray:
    """(n, 3) the mean of the positions and their partners' mirror images (exactly symmetric)."""
    from workbench.meshing.symmetry import mirror_points

    return 0.5 * (x + mirror_points(x[partner], plane_x))


def _keep_valid(topo: MeshTopology, x: np.ndarray, candidate: np.ndarray) -> np.ndarray:
    """``candidate`` if its worst element (scaled Jacobian) is no worse than ``x``'s or above 0.02, else ``x``."""
    worst = float(topo.quality(candidate).min())
    return candidate if worst >= min(0.02, float(topo.quality(x).min())) else x


def _split_quad(q: np.ndarray, rank: np.ndarray) -> list[np.ndarray]:
    """Two triangles of a quad (same orientation), split along the diagonal through its node of smallest
    ``rank`` (a function of the face alone, so both cells sharing the face split it alike)."""
    if np.argmin(rank[q]) % 2 == 0:
        return [q[[0, 1, 2]], q[[0, 2, 3]]]
    return [q[[1, 2, 3]], q[[1, 3, 0]]]


def _face_axis(fidx: int) -> int:
    """Axis (0: z, 1: y, 2: x) normal to hexahedron face ``fidx`` of ``_HEX_FACES``."""
    return fidx // 2


def _wedge_pair_quality(hexes: np.ndarray, nodes: np.ndarray, rank: np.ndarray, is_bcell: np.ndarray) -> np.ndarray:
    """(cells, 3) the smaller JR of the two wedges each boundary cell would split into along each axis, at
    node positions ``nodes`` (-1 for the other cells, and where a wedge would be tangled)."""
    out = -np.ones((len(hexes), 3))
    cells = np.flatnonzero(is_bcell)
    for axis in range(3):
        face = hexes[cells][:, _HEX_FACES[2 * axis]]
        alt = np.argmin(rank[face], axis=1) % 2 == 1
        worst = np.full(len(cells), np.inf)
        for table, sel in ((_WEDGE_SPLITS, ~alt), (_WEDGE_SPLITS_ALT, alt)):
            for half in table[axis]:
                conn = hexes[cells[sel]][:, half]
                jr = jacobian_ratio(nodes, conn, "wedge6")
                worst[sel] = np.minimum(worst[sel], jr)
        out[cells, axis] = worst
    return out


def _assign_wedges(nb_idx: np.ndarray, nb_kind: np.ndarray, is_bcell: np.ndarray, *order_keys: np.ndarray,
                   allowed: np.ndarray | None = None) -> np.ndarray:
    """Choose the boundary cells that split into two wedges, and along which axis (-1: none).

    A boundary cell may split along axis a (its two faces normal to a become the wedges' triangle pairs)
    when neither of those faces is outer or borders a regular hexahedron, and at least one of its side
    faces is outer. Two wedge cells that share a face must use the same axis; conflicts are resolved
    greedily in the order of ``order_keys`` (lexicographic, first key most significant; cell order if
    none: mirror-invariant keys give a mirror-symmetric choice). Centre-split neighbours then treat a
    wedge's side face as a quad (pyramid).
    """
    n = len(nb_idx)
    axis_of = -np.ones(n, dtype=np.int64)
    cells = np.flatnonzero(is_bcell)
    if order_keys:
        cells = cells[np.lexsort(tuple(np.asarray(k)[cells] for k in reversed(order_keys)))]
    for c in cells:
        for axis in range(3):
            fa, fb = 2 * axis, 2 * axis + 1
            if nb_kind[c, fa] != 2 or nb_kind[c, fb] != 2:
                continue
            sides = [i for i in range(6) if _face_axis(i) != axis]
            if not np.any(nb_kind[c, sides] == 0):
                continue
            if allowed is not None and not allowed[c, axis]:
                continue
            nbs = nb_idx[c]
            if np.any([(nb >= 0 and axis_of[nb] >= 0 and axis_of[nb] != axis) for nb in nbs]):
                continue
            axis_of[c] = axis
            break
    return axis_of


# Two wedges per hexahedron for each split axis (VTK wedge order: base triangle whose normal points away
# from the top triangle). The cutting plane contains the diagonals chosen by ``_split_quad``.
_WEDGE_SPLITS = {
    0: ([0, 2, 1, 4, 6, 5], [0, 3, 2, 4, 7, 6]),  # triangles on the z faces, diagonals 0-2, 4-6
    1: ([0, 5, 4, 3, 6, 7], [0, 1, 5, 3, 2, 6]),  # triangles on the y faces, diagonals 0-5, 3-6
    2: ([0, 7, 3, 1, 6, 2], [0, 4, 7, 1, 5, 6]),  # triangles on the x faces, diagonals 0-7, 1-6
}
# The same with the other diagonals of those faces.
_WEDGE_SPLITS_ALT = {
    0: ([1, 3, 2, 5, 7, 6], [1, 0, 3, 5, 4, 7]),  # diagonals 1-3, 5-7
    1: ([1, 5, 4, 2, 6, 7], [1, 4, 0, 2, 7, 3]),  # diagonals 1-4, 2-7
    2: ([3, 0, 4, 2, 1, 5], [3, 4, 7, 2, 5, 6]),  # diagonals 3-4, 2-5
}


def _split_wedges(conn: np.ndarray, axis: int, rank: np.ndarray) -> list[np.ndarray]:
    """The two wedges of hexahedron ``conn`` (8,) split along ``axis``, cut along the diagonals that
    :func:`_split_quad` picks on the two faces normal to ``axis`` (see ``_WEDGE_SPLITS``)."""
    face = conn[_HEX_FACES[2 * axis]]
    a, b = (_WEDGE_SPLITS_ALT if np.argmin(rank[face]) % 2 else _WEDGE_SPLITS)[axis]
    return [conn[a], conn[b]]


def mirror_order(nodes: np.ndarray, centre_x: float, scale: float) -> np.ndarray:
    """(n,) node order in which mirror images about the plane x = ``centre_x`` come next to each other
    (sorted by |x - centre_x|, then y, z, rounded to 1e-6 ``scale``), for a mirror-symmetric colouring."""
    q = np.round(np.column_stack([np.abs(nodes[:, 0] - centre_x), nodes[:, 1], nodes[:, 2]]) / (1e-6 * scale))
    return np.lexsort((q[:, 2], q[:, 1], q[:, 0]))


def node_neighbours(n_nodes: int, cells: dict[str, np.ndarray]) -> list[np.ndarray]:
    """Edge-connected neighbours of each node (from element edges)."""
    edges = []
    for t, conn in cells.items():
        c = CORNERS[t]
        for col in (1, 2, 3):
            edges.append(np.stack([conn[:, c[:, 0]].ravel(), conn[:, c[:, col]].ravel()], axis=1))
    e = np.vstack(edges)
    e = np.unique(np.sort(e, axis=1), axis=0)
    both = np.vstack([e, e[:, ::-1]])
    order = np.argsort(both[:, 0], kind="stable")
    both = both[order]
    splits = np.searchsorted(both[:, 0], np.arange(n_nodes + 1))
    return [both[splits[i] : splits[i + 1], 1] for i in range(n_nodes)]


class MeshTopology:
    """Node-element incidence, node neighbours and a colouring of the nodes for parallel local moves.

    Nodes of one colour share no element, so moving them all at once changes each element through one
    node only, and the accept/refuse decision per node is exact. The colouring is greedy in ``order``
    (default: node index); :func:`mirror_order` gives mirror images the same colour on a symmetric mesh.
    """

    def __init__(self, n_nodes: int, cells: dict[str, np.ndarray], order: np.ndarray | None = None) -> None:
        self.cells = cells
        self.types = list(cells)
        offsets = np.cumsum([0] + [len(cells[t]) for t in self.types])
        rows = np.concatenate([cells[t].ravel() for t in self.types])
        cols = np.concatenate(
            [np.repeat(np.arange(len(cells[t])) + offsets[i], cells[t].shape[1]) for i, t in enumerate(self.types)]
        )
        self.incidence = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_nodes, offsets[-1]))
        self.neighbours = node_neighbours(n_nodes, cells)
        share = (self.incidence @ self.incidence.T).tocsr()
        colour = np.empty(n_nodes, dtype=np.int64)
        colour.fill(-1)
        for i in (range(n_nodes) if order is None else np.asarray(order)):
            used = colour[share.indices[share.indptr[i] : share.indptr[i + 1]]]
            taken = set(used[used >= 0].tolist())
            c = 0
            while c in taken:
                c += 1
            colour[i] = c
        self.colour = colour
        self.n_colours = int(colour.max() + 1) if n_nodes else 0
        # per node, the list of its elements (for the worst-quality reduction)
        inc = self.incidence
        self.node_elems = np.split(inc.indices, inc.indptr[1:-1])

    def quality(self, x: np.ndarray) -> np.ndarray:
        """(elements,) worst corner scaled Jacobian; -1 where the element (nearly) folds at a quadrature point
        (det there at most 5 % of its largest)."""
        return np.concatenate([np.where(quadrature_folded(x, self.cells[t], t, 0.05), -1.0, scaled_jacobians(x, self.cells[t], t))
                               for t in self.types])

    def worst(self, q: np.ndarray, members: np.ndarray) -> np.ndarray:
        """(len(members),) worst element quality around each node."""
        inc = self.incidence[members]
        vals = q[inc.indices]
        counts = np.diff(inc.indptr)
        out = np.full(len(members), np.inf)
        nz = counts > 0
        out[nz] = np.minimum.reduceat(vals, inc.indptr[:-1][nz])
        return out

    def move_valid(
        self, x: np.ndarray, target: np.ndarray, movable: np.ndarray, min_quality: float,
        fractions: tuple[float, ...] = (1.0, 0.5, 0.25),
    ) -> np.ndarray:
        """Move ``movable`` nodes toward ``target`` as far as (a fraction of) the way keeps elements valid.

        A move is accepted where the worst incident scaled Jacobian stays above ``min_quality`` or, if it
        was already below, does not decrease.
        """
        x = x.copy()
        for col in range(self.n_colours):
            members = np.flatnonzero((self.colour == col) & movable)
            pending = members[np.linalg.norm(target[members] - x[members], axis=1) > 0]
            if not len(pending):
                continue
            base = x.copy()
            worst0 = self.worst(self.quality(base), pending)
            for frac in fractions:
                if not len(pending):
                    break
                cand = base.copy()
                cand[pending] = base[pending] + frac * (target[pending] - base[pending])
                w = self.worst(self.quality(cand), pending)
                ok = (w >= min_quality) | ((worst0 < min_quality) & (w >= worst0))
                x[pending[ok]] = cand[pending[ok]]
                base[pending[ok]] = cand[pending[ok]]
                pending = pending[~ok]
                worst0 = worst0[~ok]
        return x

    def mean(self, q: np.ndarray, members: np.ndarray) -> np.ndarray:
        """(len(members),) mean element quality around each node."""
        inc = self.incidence[members]
        counts = np.diff(inc.indptr)
        out = np.zeros(len(members))
        nz = counts > 0
        out[nz] = np.add.reduceat(q[inc.indices], inc.indptr[:-1][nz]) / counts[nz]
        return out

    @classmethod
    def _view(cls, cells: dict[str, np.ndarray], incidence: Any) -> MeshTopology:
        """A topology of ``cells`` with a given node x element ``incidence`` (rows: the nodes asked about),
        for :meth:`shape_quality`, :meth:`worst` and :meth:`mean` only (no neighbours, no colouring)."""
        view = cls.__new__(cls)
        view.cells, view.types, view.incidence = cells, list(cells), incidence
        return view

    def shape_quality(self, x: np.ndarray) -> np.ndarray:
        """(elements,) shape quality in (0, 1], -1 where an element is inverted: the tetrahedra's inverse
        aspect ratio 1 / AR, the other elements' Jacobian ratio JR (the measures of the quality table)."""
        out = []
        for t in self.types:
            conn = self.cells[t]
            if t == "tet4":
                with np.errstate(divide="ignore"):
                    ar = tet_aspect_ratio(x, conn)  # signed: negative where the tetrahedron is inverted
                out.append(np.where(ar > 0, 1.0 / np.where(ar > 0, ar, 1.0), -1.0))
            else:
                # JR is blind to size: an element flattened into a plane can score 1, so a corner scaled
                # Jacobian below 0.02 or a (nearly) folded quadrature point counts as inverted
                bad = quadrature_folded(x, conn, t, 0.05) | (scaled_jacobians(x, conn, t) < 0.02)
                out.append(np.where(bad, -1.0, jacobian_ratio(x, conn, t)))
        return np.concatenate(out)

    def colour_groups(self, fixed: np.ndarray
                      ) -> list[tuple[np.ndarray, np.ndarray, sp.csr_matrix, dict[str, np.ndarray]]]:
        """Per colour with free nodes: (its free nodes (m,), their elements' global indices (e,) sorted,
        the (m, e) node-element incidence among them, those elements' connectivity per type (types with
        none left out, each in global order)). ``fixed``: (n,) bool."""
        offsets = np.cumsum([0] + [len(self.cells[t]) for t in self.types])
        out = []
        for col in range(self.n_colours):
            members = np.flatnonzero((self.colour == col) & ~fixed)
            if not len(members):
                continue
            inc = self.incidence[members]
            elems = np.unique(inc.indices)
            local = sp.csr_matrix((inc.data, np.searchsorted(elems, inc.indices), inc.indptr),
                                  shape=(len(members), len(elems)))
            sub = {t: self.cells[t][elems[(elems >= offsets[i]) & (elems < offsets[i + 1])] - offsets[i]]
                   for i, t in enumerate(self.types)}
            out.append((members, elems, local, {t: c for t, c in sub.items() if len(c)}))
        return out

    def optimise(self, x: np.ndarray, fixed: np.ndarray, surface: np.ndarray, project, iterations: int,
                 step: float, worst_weight: float = 2.0, worst_cap: float = 0.3, shrink: float = 0.7,
                 type_weights: dict[str, float] | None = None) -> np.ndarray:
        """Pattern-search optimisation of the node positions for the quality table's measures.

        Compass search: in each of ``iterations`` passes over the colours, each node not ``fixed`` tries a
        move of its own step (``step`` at first) along +-x, +-y, +-z (a ``surface`` node's trial position
        is then put back on the surface by ``project``: points (k, 3) -> closest surface points (k, 3))
        and takes the best of them if it raises worst_weight x min(worst incident quality, worst_cap) +
        mean incident quality (:meth:`shape_quality`); no element is ever inverted. A node whose trials
        all fail shrinks its step by ``shrink``. Only the elements around a colour's nodes are evaluated.
        ``type_weights``: element type -> weight of its elements in the incident mean (default 1; e.g. the
        inverse of each type's count, so that every type's mean quality counts alike).
        """
        x = x.copy()
        passes = []  # per colour: its free nodes, and a view of their elements (members x elements incidence)
        for members, _, local, sub in self.colour_groups(fixed):
            wv = np.concatenate([np.full(len(c), (type_weights or {}).get(t, 1.0)) for t, c in sub.items()])
            passes.append((members, MeshTopology._view(sub, local), local, wv, local @ wv))
        dirs = np.vstack([np.eye(3), -np.eye(3)])
        steps = np.full(len(x), float(step))
        for _ in range(iterations):
            for members, view, local, wv, wsum in passes:
                rows = np.arange(len(members))
                q = view.shape_quality(x)
                best = worst_weight * np.minimum(view.worst(q, rows), worst_cap) + (local @ (wv * q)) / wsum
                start = best.copy()
                best_pos = x[members].copy()
                on_surface = surface[members]
                for d in dirs:
                    trial = x[members] + steps[members, None] * d
                    if on_surface.any():
                        trial[on_surface] = project(trial[on_surface])
                    cand = x.copy()
                    cand[members] = trial
                    q = view.shape_quality(cand)
                    worst = view.worst(q, rows)
                    obj = worst_weight * np.minimum(worst, worst_cap) + (local @ (wv * q)) / wsum
                    better = (obj > best + 1e-12) & (worst > 0)
                    best = np.where(better, obj, best)
                    best_pos[better] = trial[better]
                x[members] = best_pos
                steps[members[best <= start]] *= shrink
        return x

    def smooth(self, x: np.ndarray, fixed: np.ndarray, sweeps: int, min_quality: float,
               poor: float = 0.2) -> np.ndarray:
        """Smart Laplacian: a free node moves to its neighbours' mean where its worst element does not get
        worse and its elements get better on average (or, around a poor element, where the worst improves)."""
        x = x.copy()
        free = ~fixed
        for _ in range(sweeps):
            moved = 0
            for col in range(self.n_colours):
                members = np.flatnonzero((self.colour == col) & free)
                if not len(members):
                    continue
                q_old = self.quality(x)
                cand = x.copy()
                cand[members] = np.array([x[self.neighbours[i]].mean(axis=0) for i in members])
                q_new = self.quality(cand)
                w_old, w_new = self.worst(q_old, members), self.worst(q_new, members)
                better_on_average = self.mean(q_new, members) >= self.mean(q_old, members)
                ok = (w_new >= w_old) & (better_on_average | (w_old < poor))
                x[members[ok]] = cand[members[ok]]
                moved += int(ok.sum())
            if moved == 0:
                break
        return x


def smart_laplacian(
    nodes: np.ndarray, cells: dict[str, np.ndarray], fixed: np.ndarray, sweeps: int = 8
) -> np.ndarray:
    """Smart Laplacian smoothing (Freitag & Plassmann 2000) of the nodes not ``fixed``.

    Parameters
    ----------
    nodes: (n, 3) float; cells: element type -> connectivity; fixed: (n,) bool nodes that do not move.

    Returns
    -------
    (n, 3) float smoothed node positions; no node's worst incident scaled Jacobian decreases.
    """
    topo = MeshTopology(len(nodes), cells)
    return topo.smooth(np.asarray(nodes, dtype=np.float64), np.asarray(fixed, dtype=bool), sweeps, 0.0)
