"""Muscle sets with fibres as point polylines: membership and fibre directions on any mesh.

A :class:`MuscleSet` holds, per bundle, fibres as polylines of points (so they survive a change of mesh
and can be edited freely), a capture radius and the maximum force. On a given mesh, the elements of the
bundles follow from the fibres by the queue rule of the muscle transfer: an element lies in bundle i's
region when its centroid is within the capture radius of one of i's fibres, bundles are popped by
distance, and non-interdigitating bundles never share an element. Each member element takes the
direction of the nearest fibre segment of its bundle.

Units are those of the mesh (metres for FE models). Muscle sets are saved as JSON
(``{"format": "workbench.muscles", "version": 1, ...}``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from workbench.errors import FormatError, InputError
from workbench.fem.mesh import Mesh
from workbench.muscles.bundles import Bundle
from workbench.muscles.transfer import compatibility, element_centroids, queue_assign
from workbench.outputs import write_atomic
from workbench.types import FloatArray, IntArray, StrPath

FORMAT = "workbench.muscles"
VERSION = 1


def _polyline(points: Any, what: str) -> FloatArray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        raise InputError(f"a fibre needs at least two (x, y, z) points, got shape {p.shape}", what)
    if not np.all(np.isfinite(p)):
        raise InputError("fibre points must be finite", what)
    if np.any(np.linalg.norm(np.diff(p, axis=0), axis=1) == 0):
        raise InputError("consecutive fibre points must differ", what)
    return p


@dataclass(frozen=True, eq=False)
class FibreBundle:
    """One bundle: fibres (tuple of (m_i, 3) float point polylines), capture radius, max force (N)."""

    name: str
    fibres: tuple[FloatArray, ...]
    radius: float
    max_force: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "fibres", tuple(_polyline(f, f"bundle {self.name}") for f in self.fibres))
        if not np.isfinite(self.radius) or self.radius <= 0:
            raise InputError(f"capture radius must be positive, got {self.radius}", f"bundle {self.name}")
        if not np.isfinite(self.max_force) or self.max_force < 0:
            raise InputError(f"max_force must be >= 0, got {self.max_force}", f"bundle {self.name}")

    def segments(self) -> tuple[FloatArray, FloatArray]:
        """Segment start points (s, 3) and end points (s, 3) over all fibres."""
        if not self.fibres:
            return np.zeros((0, 3)), np.zeros((0, 3))
        return np.vstack([f[:-1] for f in self.fibres]), np.vstack([f[1:] for f in self.fibres])

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "radius": self.radius, "max_force": self.max_force,
                "fibres": [f.tolist() for f in self.fibres]}


@dataclass(frozen=True, eq=False)
class MuscleSet:
    """An ordered set of :class:`FibreBundle` (names unique)."""

    bundles: tuple[FibreBundle, ...]

    def __post_init__(self) -> None:
        names = [b.name for b in self.bundles]
        if len(set(names)) != len(names):
            raise InputError("bundle names must be unique", "muscle set")

    @property
    def names(self) -> list[str]:
        return [b.name for b in self.bundles]

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(f"no bundle named {name!r}; known: {', '.join(self.names)}", "bundle") from None

    def bundle(self, name: str) -> FibreBundle:
        return self.bundles[self.index(name)]

    def with_bundle(self, bundle: FibreBundle) -> MuscleSet:
        i = self.index(bundle.name)
        return MuscleSet(self.bundles[:i] + (bundle,) + self.bundles[i + 1 :])

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "version": VERSION, "bundles": [b.to_json() for b in self.bundles]}

    @classmethod
    def from_json(cls, d: Mapping[str, Any], source: str = "muscle set") -> MuscleSet:
        if not isinstance(d, Mapping) or d.get("format") != FORMAT:
            raise FormatError(f"not a muscle set (format must be {FORMAT!r})", source)
        if d.get("version") != VERSION:
            raise FormatError(f"muscle set version {d.get('version')!r} is not supported (expected {VERSION})", source)
        try:
            return cls(tuple(
                FibreBundle(str(b["name"]), tuple(b["fibres"]), float(b["radius"]), float(b["max_force"]))
                for b in d["bundles"]
            ))
        except (KeyError, TypeError) as exc:
            raise FormatError(f"malformed muscle set: {exc}", source) from None

    def save(self, path: StrPath) -> Path:
        """Writes the JSON file atomically."""
        return write_atomic(path, json.dumps(self.to_json()).encode())

    @classmethod
    def load(cls, path: StrPath) -> MuscleSet:
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise FormatError(f"cannot read muscle set: {exc}", str(path)) from None
        return cls.from_json(d, str(path))


def from_node_bundles(bundles: Sequence[Bundle], nodes: np.ndarray, radius: float) -> MuscleSet:
    """Muscle set whose fibres are the node polylines of ``bundles`` on a mesh with ``nodes`` (n, 3)."""
    nodes = np.asarray(nodes, dtype=np.float64)
    return MuscleSet(tuple(
        FibreBundle(b.name, tuple(nodes[f] for f in b.fibres), radius, b.max_force) for b in bundles
    ))


def point_segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[FloatArray, np.ndarray]:
    """Distance from each point (n, 3) to the nearest of the segments a (s, 3) -> b (s, 3), and its index."""
    if len(a) == 0:
        return np.full(len(points), np.inf), np.zeros(len(points), dtype=np.int64)
    ab = b - a
    denom = np.maximum(np.einsum("si,si->s", ab, ab), 1e-300)
    best = np.full(len(points), np.inf)
    arg = np.zeros(len(points), dtype=np.int64)
    chunk = max(1, 2_000_000 // max(len(a), 1))
    for s in range(0, len(points), chunk):
        p = points[s : s + chunk]
        t = np.clip(np.einsum("psi,si->ps", p[:, None, :] - a[None], ab) / denom, 0.0, 1.0)
        d = np.linalg.norm(p[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=2)
        arg[s : s + chunk] = np.argmin(d, axis=1)
        best[s : s + chunk] = d[np.arange(len(p)), arg[s : s + chunk]]
    return best, arg


@dataclass(frozen=True)
class Membership:
    """Elements and fibre directions of every bundle on one mesh."""

    elements: dict[str, np.ndarray]  #: bundle -> sorted element indices
    directions: dict[str, FloatArray]  #: bundle -> (k, 3) unit fibre direction of each member element
    overlaps: int  #: elements shared by non-interdigitating bundles (0 by construction)
    #: the per-element distances behind it, for an incremental update after an edit of a few bundles
    field: MembershipField | None = None


@dataclass(frozen=True, eq=False)
class MembershipField:
    """What membership is computed from, kept so that an edit of one bundle recomputes one column.

    Attributes
    ----------
    names: bundle names, in the muscle set's order (b of them).
    centroids: (e, 3) element centroids (mesh unit).
    distance: (e, b) distance of each centroid to the nearest fibre segment of each bundle, exact within
        the bundle's capture radius and only known to exceed it beyond (see :func:`near_segment_distance`):
        only which bundles hold a centroid within their radius, and the order of those, decide membership.
    direction: (e, b, 3) unit direction of that nearest segment (zero where the distance is inf).
    radius: (b,) capture radii. compat: (b, b) bool, bundles that may share an element.
    assign: (e, b) bool, the queue rule's result. The arrays are never changed in place.
    """

    names: tuple[str, ...]
    centroids: FloatArray
    distance: FloatArray
    direction: FloatArray
    radius: FloatArray
    compat: np.ndarray
    assign: np.ndarray
    tree: Any = None  #: scipy cKDTree of the centroids (built once, shared by updated fields)

    def result(self) -> Membership:
        from workbench.muscles.transfer import count_overlaps

        a = self.assign
        elements = {n: np.flatnonzero(a[:, i]) for i, n in enumerate(self.names)}
        directions = {n: self.direction[a[:, i], i] for i, n in enumerate(self.names)}
        return Membership(elements, directions, count_overlaps(a, self.compat), self)

    def updated(self, muscles: MuscleSet, changed: Sequence[str]) -> MembershipField:
        """The field after bundles ``changed`` of ``muscles`` were edited (same names, same order).

        Only the changed bundles' columns are recomputed, and the queue rule only for the elements
        that lie in one of their regions before or after the edit: an element outside a bundle's
        region is not affected by where that bundle lies.
        """
        if tuple(muscles.names) != self.names:
            raise InputError("the muscle set's bundles differ from the membership's", "membership")
        cols = [self.names.index(n) for n in dict.fromkeys(changed)]
        if not cols:
            return self
        dist = self.distance.copy()
        direc = self.direction.copy()
        radius = self.radius.copy()
        for i in cols:
            b = muscles.bundles[i]
            dist[:, i], direc[:, i] = _bundle_field(self.centroids, b, self.tree)
            radius[i] = b.radius
        old_in = self.distance[:, cols] <= self.radius[cols][None, :]
        new_in = dist[:, cols] <= radius[cols][None, :]
        rows = np.flatnonzero(old_in.any(axis=1) | new_in.any(axis=1))
        assign = self.assign.copy()
        if len(rows):
            inside = dist[rows] <= radius[None, :]
            assign[rows] = queue_assign(dist[rows], inside, self.compat)
        return MembershipField(self.names, self.centroids, dist, direc, radius, self.compat, assign, self.tree)


def near_segment_distance(points: FloatArray, tree: Any, a: FloatArray, b: FloatArray,
                          reach: float) -> tuple[FloatArray, IntArray]:
    """Distance (n,) from each point to the nearest segment a (s, 3) -> b (s, 3), and its index (n,).

    Exact for every point within ``reach`` of some segment (found through ``tree``, a cKDTree of the
    points: each segment's candidates lie within reach plus half its length of its midpoint). For the
    others it is more than ``reach``: the distance to a nearby segment, or inf (index 0) when none is near.
    """
    n = len(points)
    dist = np.full(n, np.inf)
    arg = np.zeros(n, dtype=np.int64)
    if len(a) == 0 or n == 0:
        return dist, arg
    u = b - a
    half = 0.5 * np.linalg.norm(u, axis=1)
    lists = tree.query_ball_point(0.5 * (a + b), reach + half)
    counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
    if counts.sum() == 0:
        return dist, arg
    pts = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists])
    seg = np.repeat(np.arange(len(a)), counts)
    w = points[pts] - a[seg]
    t = np.clip(np.einsum("ki,ki->k", w, u[seg]) / np.maximum(np.einsum("ki,ki->k", u, u)[seg], 1e-300), 0.0, 1.0)
    d = np.linalg.norm(w - t[:, None] * u[seg], axis=1)
    order = np.lexsort((seg, d, pts))  # per point: nearest first (ties: lowest segment, as argmin does)
    first = np.ones(len(order), dtype=bool)
    first[1:] = pts[order[1:]] != pts[order[:-1]]
    keep = order[first]
    dist[pts[keep]] = d[keep]
    arg[pts[keep]] = seg[keep]
    return dist, arg


def _bundle_field(centroids: FloatArray, bundle: FibreBundle, tree: Any) -> tuple[FloatArray, FloatArray]:
    """Distance (e,) of each centroid to the bundle's nearest fibre segment (inf beyond reach, see
    :class:`MembershipField`) and that segment's unit direction (e, 3)."""
    a, c = bundle.segments()
    d, seg = near_segment_distance(centroids, tree, a, c, bundle.radius)
    direc = np.zeros((len(centroids), 3))
    if len(a) == 0:
        return d, direc
    u = c - a
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    near = np.isfinite(d)
    direc[near] = u[seg[near]]
    return d, direc


def membership_field(mesh: Mesh, muscles: MuscleSet,
                     interdigitates: Callable[[str, str], bool] | None = None) -> MembershipField:
    """The :class:`MembershipField` of ``muscles`` on ``mesh``, computed whole."""
    from scipy.spatial import cKDTree

    cent = element_centroids(mesh)
    tree = cKDTree(cent)
    nb = len(muscles.bundles)
    dist = np.full((len(cent), nb), np.inf)
    direc = np.zeros((len(cent), nb, 3))
    for i, b in enumerate(muscles.bundles):
        dist[:, i], direc[:, i] = _bundle_field(cent, b, tree)
    radius = np.array([b.radius for b in muscles.bundles], dtype=np.float64)
    compat = compatibility(muscles.names, interdigitates)
    assign = queue_assign(dist, dist <= radius[None, :], compat)
    return MembershipField(tuple(muscles.names), cent, dist, direc, radius, compat, assign, tree)


def membership(mesh: Mesh, muscles: MuscleSet,
               interdigitates: Callable[[str, str], bool] | None = None) -> Membership:
    """Elements and per-element fibre directions of every bundle of ``muscles`` on ``mesh``."""
    return membership_field(mesh, muscles, interdigitates).result()


def fit_radius(mesh: Mesh, bundle: FibreBundle, target_elements: np.ndarray,
               candidates: np.ndarray | None = None) -> float:
    """The capture radius whose radius-only membership best matches ``target_elements`` (Dice)."""
    cent = element_centroids(mesh)
    a, c = bundle.segments()
    d, _ = point_segment_distance(cent, a, c)
    target = np.zeros(len(cent), dtype=bool)
    target[np.asarray(target_elements, dtype=np.int64)] = True
    if candidates is None:
        size = np.cbrt(np.prod(np.ptp(mesh.nodes, axis=0)) / max(mesh.n_elements, 1))
        candidates = size * np.linspace(0.25, 3.0, 23)
    best, best_r = -1.0, float(candidates[0])
    for r in candidates:
        got = d <= r
        dice = 2 * np.sum(got & target) / max(got.sum() + target.sum(), 1)
        if dice > best:
            best, best_r = dice, float(r)
    return best_r


def with_fibres(bundle: FibreBundle, fibres: Sequence[np.ndarray]) -> FibreBundle:
    return replace(bundle, fibres=tuple(np.asarray(f, dtype=np.float64) for f in fibres))
