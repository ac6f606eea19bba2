"""Untangling-free quality optimisation of a mixed mesh's nodes, with the surface nodes kept on the surface.

:func:`optimise_nodes` is a coloured, vectorised local search (one colour's nodes share no element, so
they all move at once and each accept/refuse decision is exact). A node tries moves of its own step
along a frame of six directions, rotated about the x axis from pass to pass (a rotation about x commutes
with the mirror x -> -x, so a mirror-symmetric mesh stays symmetric); a *surface* node's directions are
put into the tangent plane of the surface at its closest point and its trial position is projected back
onto the surface, so the surface fit is unchanged. A trial is taken where it raises

    worst_weight * min(worst incident quality, worst_cap) + weighted mean incident quality

and leaves every incident element valid (no inverted, flat or folded element: it is never accepted); a
node whose trials all fail shrinks its step. The qualities are the quality table's own measures
(:meth:`workbench.meshing.mixed.MeshTopology.shape_quality`: 1 / AR for tetrahedra, the Jacobian ratio
JR for the others). The weights per element type (``type_weights``) decide the balance between types:
with ``"balanced"`` every type counts as much as the others in a node's mean (its elements weighed by the
inverse of the type's share of the node's elements), so the few wedges and pyramids next to many
tetrahedra are not outvoted.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
import scipy.sparse as sp

__all__ = ["optimise_nodes", "frame"]

_GOLDEN = np.pi * (3.0 - np.sqrt(5.0))


def frame(k: int) -> np.ndarray:
    """(6, 3) the search directions of pass ``k``: +-x and +-y, +-z rotated about x by k golden angles."""
    a = k * _GOLDEN
    c, s = np.cos(a), np.sin(a)
    base = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])
    return np.vstack([base, -base])


def _tangential(d: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(k, 3) direction ``d`` (3,) put into the planes of ``normals`` (k, 3) and rescaled to unit length
    (zero where ``d`` is along the normal)."""
    t = d[None, :] - (normals @ d)[:, None] * normals
    n = np.linalg.norm(t, axis=1, keepdims=True)
    return np.divide(t, n, out=np.zeros_like(t), where=n > 1e-3)


def optimise_nodes(
    topo,
    x: np.ndarray,
    fixed: np.ndarray,
    surface: np.ndarray,
    locate: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    iterations: int,
    step: float,
    *,
    type_weights: str | Mapping[str, float] | None = "balanced",
    worst_weight: float = 2.0,
    worst_cap: float = 0.3,
    shrink: float = 0.7,
    min_step: float = 0.0,
) -> np.ndarray:
    """Optimise the nodes not ``fixed`` of mesh ``topo`` (:class:`~workbench.meshing.mixed.MeshTopology`).

    Parameters
    ----------
    topo: the mesh's topology (elements, incidence, colouring).
    x: (n, 3) float node positions, every element valid.
    fixed: (n,) bool nodes that stay; surface: (n,) bool nodes kept on the surface.
    locate: points (k, 3) -> (closest surface points (k, 3), unit surface normals there (k, 3)).
    iterations: passes over the colours; step: first trial step (length unit of ``x``).
    type_weights: ``"balanced"`` (each type's share of a node's elements counts alike), None (every
        element 1), or element type -> weight.
    worst_weight, worst_cap: weight and cap of the worst incident quality in the objective.
    shrink: step factor of a node none of whose trials was taken; min_step: steps below it stop.

    Returns
    -------
    (n, 3) float new positions; no element becomes invalid (the objective refuses it), the ``surface``
    nodes are on the surface (wherever a trial was taken).
    """
    x = np.array(x, dtype=np.float64, copy=True)
    fixed = np.asarray(fixed, dtype=bool)
    surface = np.asarray(surface, dtype=bool)
    types = topo.types
    elem_type = np.concatenate([np.full(len(topo.cells[t]), i) for i, t in enumerate(types)])
    passes = []
    for members, elems, local, sub in topo.colour_groups(fixed):
        etype = elem_type[elems]  # in the order of ``sub``'s concatenation (elements sorted by global index)
        if type_weights == "balanced":
            # per node: weight of an element = 1 / (number of the node's elements of its type)
            onehot = sp.csr_matrix((np.ones(len(elems)), (np.arange(len(elems)), etype)),
                                   shape=(len(elems), len(types)))
            per_type = (local @ onehot).toarray()  # (members, types): the node's element count per type
            row = np.repeat(np.arange(len(members)), np.diff(local.indptr))
            w = 1.0 / np.maximum(per_type[row, etype[local.indices]], 1.0)
            w_local = sp.csr_matrix((w, local.indices, local.indptr), shape=local.shape)
        else:
            if isinstance(type_weights, str):
                raise ValueError(f"type_weights must be 'balanced', None or a mapping, got {type_weights!r}")
            tw = np.array([1.0 if type_weights is None else float(type_weights.get(t, 1.0)) for t in types])
            w_local = sp.csr_matrix(local.multiply(tw[etype][None, :]))
        wsum = np.asarray(w_local.sum(axis=1)).ravel()
        view = topo._view(sub, local)
        passes.append((members, view, w_local, wsum))
    steps = np.full(len(x), float(step))
    for k in range(iterations):
        dirs = frame(k)
        for members, view, w_local, wsum in passes:
            active = steps[members] > min_step
            if not active.any():
                continue
            rows = np.arange(len(members))
            q = view.shape_quality(x)
            best = worst_weight * np.minimum(view.worst(q, rows), worst_cap) + (w_local @ q) / wsum
            start = best.copy()
            best_pos = x[members].copy()
            on_s = surface[members]
            normals = None
            if on_s.any():
                _, normals = locate(x[members[on_s]])
            for d in dirs:
                dd = np.broadcast_to(d, (len(members), 3)).copy()
                if normals is not None:
                    dd[on_s] = _tangential(d, normals)
                trial = x[members] + steps[members, None] * dd
                if on_s.any():
                    trial[on_s] = locate(trial[on_s])[0]
                moved = active & (np.abs(trial - x[members]).sum(axis=1) > 0)
                if not moved.any():
                    continue
                cand = x.copy()
                cand[members[moved]] = trial[moved]
                q = view.shape_quality(cand)
                worst = view.worst(q, rows)
                obj = worst_weight * np.minimum(worst, worst_cap) + (w_local @ q) / wsum
                better = moved & (obj > best + 1e-12) & (worst > 0)
                best = np.where(better, obj, best)
                best_pos[better] = trial[better]
            x[members] = best_pos
            steps[members[best <= start]] *= shrink
    return x
