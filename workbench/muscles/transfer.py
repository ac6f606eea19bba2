"""Muscle transfer from a registered generic model (FEreg) to a new mesh of the same space (FEmesh).

Thesis 3.1.3, reimplemented from its description. For every element e of the new mesh,
``Distance_i`` is the smallest distance from e's centroid to the centroids of bundle i's elements in
FEreg. The bundles are queued by ascending distance; the first is popped and e joins it if e lies inside
that bundle's region (its centroid is inside one of the bundle's FEreg elements, or, just outside FEreg,
nearest to one); every bundle that does
not interdigitate with it is then dropped from the queue, and popping goes on. Non-interdigitating
bundles therefore never share an element, and an element inside some bundle's region always gets one.

The fixed-distance rule (an element joins every bundle closer than a threshold) is kept for comparison:
it produces both overlaps of non-interdigitating bundles and holes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from workbench.errors import InputError
from workbench.fem.mesh import CELL_TYPES, Mesh
from workbench.muscles.bundles import Bundle
from workbench.types import FloatArray, IntArray

# Tetrahedral splits of each element type (VTK orderings), for point location.
_TETS: dict[str, list[list[int]]] = {
    "hex8": [[0, 1, 3, 4], [1, 2, 3, 6], [1, 3, 4, 6], [1, 6, 4, 5], [3, 4, 6, 7]],
    "wedge6": [[0, 2, 1, 3], [1, 2, 4, 3], [2, 5, 4, 3]],
    "pyr5": [[0, 1, 3, 4], [1, 2, 3, 4]],
    "tet4": [[0, 1, 2, 3]],
}


def element_centroids(mesh: Mesh) -> FloatArray:
    """(n_elements, 3) float centroids (mean of the element's nodes) in the global element order."""
    parts = [mesh.nodes[mesh.cells[t]].mean(axis=1) for t in CELL_TYPES if t in mesh.cells]
    return np.vstack(parts) if parts else np.zeros((0, 3))


class PointLocator:
    """Finds the element of a mesh that contains each query point (via its tetrahedral split)."""

    def __init__(self, mesh: Mesh) -> None:
        tets, owner = [], []
        sl = mesh.element_slices()
        for t in CELL_TYPES:
            conn = mesh.cells.get(t)
            if conn is None:
                continue
            ids = np.arange(sl[t].start, sl[t].stop)
            for split in _TETS[t]:
                tets.append(conn[:, split])
                owner.append(ids)
        self.tets = np.vstack(tets)
        self.owner = np.concatenate(owner)
        x = mesh.nodes[self.tets]  # (m, 4, 3)
        self.x0 = x[:, 0]
        mat = np.stack([x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]], axis=2)
        self.inv = np.linalg.inv(mat)
        self.tree = cKDTree(x.mean(axis=1))
        self.radius = float(np.max(np.linalg.norm(x - x.mean(axis=1, keepdims=True), axis=2)))

    def locate(self, points: np.ndarray, tol: float = 1e-9) -> IntArray:
        """(n,) int element index containing each point, -1 outside the mesh."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        out = -np.ones(len(p), dtype=np.int64)
        k = min(32, len(self.tets))
        _, cand = self.tree.query(p, k=k)
        cand = cand.reshape(len(p), k)
        for col in range(k):
            todo = out < 0
            if not todo.any():
                break
            c = cand[todo, col]
            lam = np.einsum("nij,nj->ni", self.inv[c], p[todo] - self.x0[c])
            inside = np.all(lam >= -tol, axis=1) & (lam.sum(axis=1) <= 1 + tol)
            idx = np.flatnonzero(todo)[inside]
            out[idx] = self.owner[c[inside]]
        return out


@dataclass
class TransferResult:
    """Bundles on the new mesh and the checks of the transfer."""

    bundles: list[Bundle]
    overlaps: int  #: elements shared by two non-interdigitating bundles
    holes: int  #: elements inside some bundle region that got no bundle
    unassigned: int  #: elements in no bundle at all (outside every region)
    region_of: dict[str, IntArray]  #: bundle -> new elements whose centroid is inside its FEreg region


def _regions(reg_mesh: Mesh, bundles: Sequence[Bundle], centroids: np.ndarray):
    locator = PointLocator(reg_mesh)
    host = locator.locate(centroids)  # FEreg element containing each new centroid
    # centroids just outside FEreg (the two boundaries differ by the meshing/registration error) take the
    # element whose centroid is nearest, within one typical element size
    out = host < 0
    if out.any():
        reg_c = element_centroids(reg_mesh)
        d, near = cKDTree(reg_c).query(centroids[out])
        size = np.cbrt(np.prod(np.ptp(reg_mesh.nodes, axis=0)) / max(reg_mesh.n_elements, 1))
        host[np.flatnonzero(out)[d < size]] = near[d < size]
    member = np.zeros((reg_mesh.n_elements, len(bundles)), dtype=bool)
    for i, b in enumerate(bundles):
        member[b.elements, i] = True
    inside = np.zeros((len(centroids), len(bundles)), dtype=bool)
    ok = host >= 0
    inside[ok] = member[host[ok]]
    return inside


def bundle_distances(reg_mesh: Mesh, bundles: Sequence[Bundle], points: np.ndarray) -> FloatArray:
    """(n, n_bundles) float: distance from each point to the nearest element centroid of each bundle."""
    reg_c = element_centroids(reg_mesh)
    d = np.full((len(points), len(bundles)), np.inf)
    for i, b in enumerate(bundles):
        if len(b.elements):
            d[:, i] = cKDTree(reg_c[b.elements]).query(points)[0]
    return d


def transfer_bundles(
    reg_mesh: Mesh,
    bundles: Sequence[Bundle],
    new_mesh: Mesh,
    *,
    interdigitates: Callable[[str, str], bool] | None = None,
    rule: str = "queue",
    fixed_distance: float | None = None,
) -> TransferResult:
    """Assign the elements of ``new_mesh`` to the bundles defined on ``reg_mesh`` (same space and unit).

    Parameters
    ----------
    reg_mesh: the registered generic mesh (FEreg); bundles: its bundles (element indices into it).
    new_mesh: the subject mesh (FEmesh).
    interdigitates: ``f(name_a, name_b) -> bool`` (default: the muscle catalogue's matrix).
    rule: ``"queue"`` (thesis) or ``"fixed"`` (every bundle closer than ``fixed_distance``).

    Returns
    -------
    TransferResult. Fibres are kept as they are (node polylines of ``reg_mesh``); see
    :mod:`workbench.muscles.fibres` for fibres as point polylines that move to any mesh.
    """
    names = [b.name for b in bundles]
    if len(set(names)) != len(names):
        raise InputError("bundle names must be unique", "bundles")
    compat = compatibility(names, interdigitates)
    cent = element_centroids(new_mesh)
    dist = bundle_distances(reg_mesh, bundles, cent)
    inside = _regions(reg_mesh, bundles, cent)
    if rule == "queue":
        assign = queue_assign(dist, inside, compat)
    elif rule == "fixed":
        if fixed_distance is None or fixed_distance <= 0:
            raise InputError("the fixed-distance rule needs a positive fixed_distance", "fixed_distance")
        assign = dist < fixed_distance
    else:
        raise InputError(f"unknown rule {rule!r}; use 'queue' or 'fixed'", "rule")
    out = [b.with_elements(np.flatnonzero(assign[:, i]).tolist()) for i, b in enumerate(bundles)]
    overlaps = count_overlaps(assign, compat)
    holes = int(np.sum(inside.any(axis=1) & ~assign.any(axis=1)))
    # an element inside a bundle's region but not in it, where nothing incompatible took it, is a hole too
    blocked = assign.astype(np.int64) @ (~compat).astype(np.int64) > 0  # (e, i): an incompatible bundle has e
    holes += int(np.sum(inside & ~assign & ~blocked & assign.any(axis=1, keepdims=True)))
    unassigned = int(np.sum(~assign.any(axis=1)))
    region_of = {b.name: np.flatnonzero(inside[:, i]) for i, b in enumerate(bundles)}
    return TransferResult(out, overlaps, holes, unassigned, region_of)


def queue_assign(dist: np.ndarray, inside: np.ndarray, compat: np.ndarray) -> np.ndarray:
    """The queue rule: (n, b) bool assignment from distances (n, b), region tests (n, b), compat (b, b).

    Per element, bundles are popped in ascending distance; a popped bundle whose region holds the
    element takes it and drops every bundle it does not interdigitate with. Vectorised over the
    elements: the b pops are taken rank by rank, for all elements at once.
    """
    n, nb = dist.shape
    assign = np.zeros((n, nb), dtype=bool)
    rows = np.flatnonzero(inside.any(axis=1))
    if len(rows) == 0 or nb == 0:
        return assign
    order = np.argsort(dist[rows], axis=1, kind="stable")
    ins = inside[rows]
    alive = np.ones((len(rows), nb), dtype=bool)
    got = np.zeros((len(rows), nb), dtype=bool)
    r = np.arange(len(rows))
    for rank in range(nb):
        i = order[:, rank]
        take = alive[r, i] & ins[r, i]
        alive[r, i] = False
        got[r[take], i[take]] = True
        alive[take] &= compat[i[take]]
    assign[rows] = got
    return assign


def compatibility(names: Sequence[str], interdigitates: Callable[[str, str], bool] | None = None) -> np.ndarray:
    """(b, b) bool: bundles i and j may share elements (diagonal True)."""
    if interdigitates is None:
        from workbench.muscles.catalogue import interdigitates as _inter

        interdigitates = _inter
    return np.array([[i == j or interdigitates(a, b) for j, b in enumerate(names)] for i, a in enumerate(names)])


def count_overlaps(assign: np.ndarray, compat: np.ndarray) -> int:
    """Number of elements that belong to two bundles that do not interdigitate."""
    shared = np.flatnonzero(np.count_nonzero(assign, axis=1) >= 2)  # only these can hold a conflict
    a = assign[shared].astype(np.int64)
    conflict = (a @ (~compat).astype(np.int64)) * a  # (e, i): i assigned and some incompatible j assigned
    return int(np.sum(conflict.sum(axis=1) > 0))


def transfer_attachments(reg_nodes: np.ndarray, attachment_nodes: IntArray, new_mesh: Mesh) -> IntArray:
    """Nearest nodes of ``new_mesh`` to the given attachment nodes of the registered mesh (unique, sorted)."""
    idx = cKDTree(new_mesh.nodes).query(np.asarray(reg_nodes)[np.asarray(attachment_nodes)])[1]
    return np.unique(idx)
