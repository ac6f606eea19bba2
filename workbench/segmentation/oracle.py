"""A simulated expert: clicks the true boundary where the current surface is most wrong.

Given the ground-truth surface, the oracle finds the region of the current surface farthest from the
truth (vertex distances smoothed over a small neighbourhood, skipping places it already clicked),
chooses the orthogonal slice (axial, coronal or sagittal, through the voxel centre nearest that
region) that best shows the error, intersects the ground truth with that slice and clicks the contour
pixel nearest to the wrong vertex, as an expert looking at that slice would.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from workbench.errors import InputError
from workbench.imaging.volume import Volume
from workbench.segmentation.geometry import SurfaceLocator
from workbench.types import FloatArray, IntArray

log = logging.getLogger(__name__)

AXES = ("sagittal", "coronal", "axial")  # slice normal along voxel axis 0, 1, 2 (x, y, z for RAS grids)


@dataclass
class Click:
    point: tuple[float, float, float]
    axis: str
    vertex: int
    error_mm: float


def plane_contour(vertices: FloatArray, faces: IntArray, normal: FloatArray, origin: FloatArray) -> FloatArray:
    """Segments (k, 2, 3) mm where the plane (unit ``normal``, through ``origin``) cuts the triangle surface."""
    d = (vertices - origin) @ normal
    t = faces
    s = np.sign(d[t])
    s[s == 0] = 1.0
    crossing = ~(np.all(s > 0, axis=1) | np.all(s < 0, axis=1))
    t = t[crossing]
    if not len(t):
        return np.zeros((0, 2, 3))
    dv = d[t]
    sv = np.sign(dv)
    sv[sv == 0] = 1.0
    pts = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        cut = sv[:, a] != sv[:, b]
        w = np.where(cut, dv[:, a] / np.where(cut, dv[:, a] - dv[:, b], 1.0), 0.0)
        p = vertices[t[:, a]] + w[:, None] * (vertices[t[:, b]] - vertices[t[:, a]])
        pts.append((cut, p))
    # each crossing triangle has exactly two cut edges
    seg = np.zeros((len(t), 2, 3))
    filled = np.zeros(len(t), dtype=np.int64)
    for cut, p in pts:
        idx = np.where(cut & (filled < 2))[0]
        seg[idx, filled[idx]] = p[idx]
        filled[idx] += 1
    return seg[filled == 2]


def closest_on_segments(p: FloatArray, seg: FloatArray) -> tuple[FloatArray, float]:
    """Closest point to ``p`` (3,) on segments (k, 2, 3) and its distance."""
    a = seg[:, 0]
    ab = seg[:, 1] - a
    ll = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.where(ll > 0, ll, 1.0), 0.0, 1.0)
    q = a + t[:, None] * ab
    d = np.linalg.norm(q - p, axis=1)
    k = int(np.argmin(d))
    return q[k], float(d[k])


@dataclass
class Oracle:
    """Simulated expert for one target.

    truth_vertices, truth_faces: the ground-truth surface (mm); image: the target Volume (slice grid).
    budget: maximum number of clicks; stop_mm: no click when the worst error is below this.
    exclusion_mm: a new click is not placed within this distance of an earlier one.
    smooth_mm: radius over which vertex errors are averaged to find the worst region.
    """

    truth_vertices: FloatArray
    truth_faces: IntArray
    image: Volume
    budget: int = 10
    stop_mm: float = 1.0
    exclusion_mm: float = 6.0
    smooth_mm: float = 3.0
    clicks: list[Click] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.budget < 0:
            raise InputError("click budget must be >= 0", "budget")
        self._locator = SurfaceLocator(self.truth_vertices, self.truth_faces)
        self._smoother: sp.csr_matrix | None = None

    def _smooth(self, vertices: FloatArray, err: FloatArray) -> FloatArray:
        if self._smoother is None or self._smoother.shape[0] != vertices.shape[0]:
            from scipy.spatial import cKDTree

            pairs = cKDTree(vertices).query_pairs(self.smooth_mm, output_type="ndarray")
            n = vertices.shape[0]
            rows = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
            cols = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
            w = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
            deg = np.asarray(w.sum(axis=1)).ravel()
            self._smoother = (sp.diags(1.0 / deg) @ w).tocsr()
        return self._smoother @ err  # type: ignore[no-any-return]

    def errors(self, vertices: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Per-vertex distance (n,) to the truth and the closest truth points (n, 3)."""
        q, d, _ = self._locator.closest(vertices)
        return d, q

    def next_click(self, vertices: FloatArray) -> Click | None:
        """The next click for the current surface, or None when the budget is spent or the surface is good.

        Candidates are tried from the worst region down; a click is accepted when the surface vertex
        nearest to it (the one its spring will pull) is itself at least half as wrong, so the spring acts
        where the error is.
        """
        if len(self.clicks) >= self.budget:
            return None
        d, q = self.errors(vertices)
        score = self._smooth(vertices, d)
        for c in self.clicks:
            score[np.linalg.norm(vertices - np.asarray(c.point), axis=1) < self.exclusion_mm] = -1.0
        order = np.argsort(-score, kind="stable")
        if score[order[0]] < self.stop_mm:
            return None
        first: Click | None = None
        for v in order[:25]:
            v = int(v)
            if score[v] < self.stop_mm:
                break
            found = self._slice_click(vertices[v], q[v] - vertices[v])
            if found is None:
                continue
            point, axis_name = found
            c = Click(tuple(float(t) for t in point), axis_name, v, float(d[v]))  # type: ignore[arg-type]
            if first is None:
                first = c
            u = int(np.argmin(np.linalg.norm(vertices - point, axis=1)))
            if d[u] >= 0.5 * d[v]:
                self.clicks.append(c)
                return c
        if first is not None:
            self.clicks.append(first)
        return first

    def _slice_click(self, x: FloatArray, err: FloatArray) -> tuple[FloatArray, str] | None:
        """The pixel on the ground-truth contour nearest to ``x`` on the orthogonal slice through ``x``
        that shows most of the error vector ``err`` in its plane."""
        ijk = self.image.world_to_voxel(x[None])[0]
        lin = self.image.affine[:3, :3]
        best: tuple[float, tuple[FloatArray, str]] | None = None
        for axis in range(3):
            normal = lin[:, axis] / np.linalg.norm(lin[:, axis])
            in_plane = float(np.linalg.norm(err - (err @ normal) * normal))
            centre = ijk.copy()
            centre[axis] = np.clip(np.round(centre[axis]), 0, self.image.shape[axis] - 1)
            origin = self.image.voxel_to_world(centre[None])[0]
            seg = plane_contour(self.truth_vertices, self.truth_faces, normal, origin)
            if not len(seg):
                continue
            p, dist = closest_on_segments(x, seg)
            # the pixel the expert clicks: in-plane voxel rounding on that slice
            pij = np.round(self.image.world_to_voxel(p[None])[0])
            pij[axis] = centre[axis]
            pij = np.clip(pij, 0, np.asarray(self.image.shape) - 1)
            click = self.image.voxel_to_world(pij[None])[0]
            key = -in_plane + 0.1 * dist
            if best is None or key < best[0]:
                best = (key, (click, AXES[axis]))
        return None if best is None else best[1]


def run_oracle(model: Any, oracle: Oracle, iterations_per_click: int = 40,
               after_click: Any = None) -> list[Click]:
    """Clicks until the budget is spent or the surface is good; after each click the model converges
    (at most ``iterations_per_click`` iterations). ``after_click(model, click)`` is called after each one."""
    done: list[Click] = []
    while True:
        c = oracle.next_click(model.vertices)
        if c is None:
            break
        model.add_spring(c.point)
        model.converge(max_iterations=iterations_per_click)
        done.append(c)
        if after_click is not None:
            after_click(model, c)
    return done
