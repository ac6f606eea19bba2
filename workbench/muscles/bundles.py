"""Muscle data structures shared by the generic models, fibre editing and muscle transfer.

* :class:`Bundle` - a tongue (FE) muscle bundle: a set of mesh elements plus fibres, each fibre a
  polyline of mesh node indices, and the bundle's maximum force.
* :class:`AxialMuscle` - a point-to-point Hill-type (Peck) muscle between two rigid bodies.
* :class:`Exciter` - a named control input that drives parts of bundles and axial muscles with weights.

Everything is SI (metres, newtons) and in the world frame RAS+ (``workbench/CONVENTIONS.md``). Node and
element indices are 0-based into the tongue mesh they belong to. The classes are immutable; the ``with_*``
methods return modified copies, and ``to_json`` / ``from_json`` give plain dictionaries (arrays as lists)
for the model file.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from workbench.errors import InputError
from workbench.fem.actuators import PeckLaw
from workbench.types import FloatArray, IntArray

SIDES = ("L", "R")


def split_name(name: str) -> tuple[str, str | None]:
    """``"GGP_L"`` -> ``("GGP", "L")``; ``"SL"`` -> ``("SL", None)``."""
    if len(name) > 2 and name[-2] == "_" and name[-1] in SIDES:
        return name[:-2], name[-1]
    return name, None


def _int_array(values: Any, what: str) -> IntArray:
    arr = np.asarray(values, dtype=np.int64).reshape(-1)
    if arr.size and arr.min() < 0:
        raise InputError("indices must be >= 0", what)
    return arr


@dataclass(frozen=True, eq=False)
class Bundle:
    """One FE muscle bundle (one side, or a midline bundle such as SL).

    Attributes
    ----------
    name: full name with side suffix (``"GGP_L"``) or without for midline bundles (``"SL"``).
    elements: (k,) int, 0-based indices of the mesh elements in the bundle (muscle region).
    fibres: tuple of (m_i,) int arrays, m_i >= 2: node-index polylines giving the force directions.
    max_force: maximum force of the bundle, N (one side; spread over its fibre segments when built).
    """

    name: str
    elements: IntArray
    fibres: tuple[IntArray, ...]
    max_force: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "elements", _int_array(self.elements, f"bundle {self.name} elements"))
        fibres = tuple(_int_array(f, f"bundle {self.name} fibre") for f in self.fibres)
        for i, f in enumerate(fibres):
            if len(f) < 2:
                raise InputError(f"fibre {i} has {len(f)} node(s); at least 2 are needed", f"bundle {self.name}")
        object.__setattr__(self, "fibres", fibres)
        if not np.isfinite(self.max_force) or self.max_force < 0:
            raise InputError(f"max_force must be finite and >= 0, got {self.max_force}", f"bundle {self.name}")
        object.__setattr__(self, "max_force", float(self.max_force))

    @property
    def group(self) -> str:
        """Muscle group without side (``"GGP"``)."""
        return split_name(self.name)[0]

    @property
    def side(self) -> str | None:
        """``"L"``, ``"R"`` or ``None`` for midline bundles."""
        return split_name(self.name)[1]

    @property
    def n_fibres(self) -> int:
        return len(self.fibres)

    def segments(self) -> IntArray:
        """(s, 2) int: the two-node fibre segments, fibre by fibre, in polyline order."""
        if not self.fibres:
            return np.zeros((0, 2), dtype=np.int64)
        return np.concatenate([np.stack([f[:-1], f[1:]], axis=1) for f in self.fibres])

    def fibre_nodes(self) -> IntArray:
        """(u,) int, sorted unique node indices used by the fibres."""
        if not self.fibres:
            return np.zeros(0, dtype=np.int64)
        return np.unique(np.concatenate(self.fibres))

    def with_elements(self, elements: Iterable[int]) -> Bundle:
        return replace(self, elements=np.fromiter(elements, dtype=np.int64))

    def with_fibres(self, fibres: Sequence[Iterable[int]]) -> Bundle:
        return replace(self, fibres=tuple(np.asarray(list(f), dtype=np.int64) for f in fibres))

    def with_max_force(self, max_force: float) -> Bundle:
        return replace(self, max_force=max_force)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "elements": self.elements.tolist(),
            "fibres": [f.tolist() for f in self.fibres],
            "max_force": self.max_force,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Bundle:
        try:
            return cls(str(d["name"]), d["elements"], tuple(d["fibres"]), float(d["max_force"]))
        except KeyError as exc:
            raise InputError(f"bundle entry lacks {exc.args[0]!r}", "bundles") from None


@dataclass(frozen=True, eq=False)
class AxialMuscle:
    """A point-to-point Hill-type muscle of the Peck form between two rigid bodies (see fe-anchors).

    The Peck parameters carry the names of :class:`workbench.fem.actuators.PeckLaw`, and :attr:`law`
    is that law, as the FE model uses it.

    Attributes
    ----------
    name: ``"AT_L"`` etc.
    origin_body, insertion_body: names of rigid bodies (``"maxilla"``, ``"mandible"``, ``"hyoid"``).
    origin, insertion: (3,) float, world positions at rest, m.
    max_force: N. lopt, lmax: optimal and maximum length, m (lopt = rest length).
    tendon_ratio: fraction of the optimal length taken by tendon (0..1).
    passive_fraction: passive force at and beyond lmax, as a fraction of max_force.
    damping: N s/m along the line of action.
    """

    name: str
    origin_body: str
    insertion_body: str
    origin: FloatArray
    insertion: FloatArray
    max_force: float
    lopt: float
    lmax: float
    tendon_ratio: float = 0.0
    passive_fraction: float = 0.015
    damping: float = 0.0

    #: the legacy file keys of the Peck lengths, still read
    LEGACY_KEYS: ClassVar[dict[str, str]] = {"opt_length": "lopt", "max_length": "lmax"}

    def __post_init__(self) -> None:
        for k in ("origin", "insertion"):
            v = np.asarray(getattr(self, k), dtype=np.float64).reshape(-1)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise InputError(f"{k} must be 3 finite numbers", f"muscle {self.name}")
            object.__setattr__(self, k, v)
        if self.max_force < 0 or self.lopt <= 0 or self.lmax <= self.lopt:
            raise InputError("need max_force >= 0 and 0 < lopt < lmax", f"muscle {self.name}")
        if not 0.0 <= self.tendon_ratio < 1.0:
            raise InputError(f"tendon_ratio must be in [0, 1), got {self.tendon_ratio}", f"muscle {self.name}")

    @property
    def group(self) -> str:
        return split_name(self.name)[0]

    @property
    def side(self) -> str | None:
        return split_name(self.name)[1]

    @property
    def rest_length(self) -> float:
        return float(np.linalg.norm(self.insertion - self.origin))

    @property
    def law(self) -> PeckLaw:
        """The FE model's Peck law with these parameters."""
        return PeckLaw(self.max_force, self.lopt, self.lmax, self.tendon_ratio, self.passive_fraction, self.damping)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "origin_body": self.origin_body,
            "insertion_body": self.insertion_body,
            "origin": self.origin.tolist(),
            "insertion": self.insertion.tolist(),
            "max_force": self.max_force,
            "lopt": self.lopt,
            "lmax": self.lmax,
            "tendon_ratio": self.tendon_ratio,
            "passive_fraction": self.passive_fraction,
            "damping": self.damping,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> AxialMuscle:
        d = {cls.LEGACY_KEYS.get(k, k): v for k, v in d.items()}
        try:
            return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k != "LEGACY_KEYS"})
        except KeyError as exc:
            raise InputError(f"muscle entry lacks {exc.args[0]!r}", "jaw_muscles") from None


@dataclass(frozen=True, eq=False)
class ExciterTarget:
    """What an exciter drives in one bundle or axial muscle.

    Attributes
    ----------
    name: bundle or axial-muscle name.
    elements: (k,) int positions into ``bundle.elements`` (a functional segment), or ``None`` = all.
    segments: (s,) int positions into ``bundle.segments()``, or ``None`` = derived from ``elements``
        (the fibre segments lying in those elements) or all segments when ``elements`` is ``None``.
    weight: gain (activation of the target = weight x exciter activation).
    """

    name: str
    elements: IntArray | None = None
    segments: IntArray | None = None
    weight: float = 1.0

    def __post_init__(self) -> None:
        for k in ("elements", "segments"):
            v = getattr(self, k)
            if v is not None:
                object.__setattr__(self, k, _int_array(v, f"exciter target {self.name} {k}"))

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "weight": self.weight}
        if self.elements is not None:
            d["elements"] = self.elements.tolist()
        if self.segments is not None:
            d["segments"] = self.segments.tolist()
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> ExciterTarget:
        return cls(str(d["name"]), d.get("elements"), d.get("segments"), float(d.get("weight", 1.0)))


@dataclass(frozen=True, eq=False)
class Exciter:
    """A named control input.

    Attributes
    ----------
    name: e.g. ``"GGP"`` (bilateral), ``"GGP_L"``, ``"GGa_L"`` (segment), ``"AT"`` (jaw, bilateral).
    targets: tuple of :class:`ExciterTarget`.
    kind: ``"bundle"``, ``"bilateral"``, ``"segment"``, ``"jaw"`` or ``"group"`` (free text, for listing).
    """

    name: str
    targets: tuple[ExciterTarget, ...]
    kind: str = "group"
    description: str = ""

    def target_names(self) -> list[str]:
        return [t.name for t in self.targets]

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "kind": self.kind,
            "description": self.description,
            "targets": [t.to_json() for t in self.targets],
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Exciter:
        return cls(
            str(d["name"]),
            tuple(ExciterTarget.from_json(t) for t in d.get("targets", [])),
            str(d.get("kind", "group")),
            str(d.get("description", "")),
        )


@dataclass(frozen=True)
class BundleOverlap:
    """Count of elements shared by two bundles (for checking interdigitation)."""

    a: str
    b: str
    shared: int = field(default=0)


def overlaps(bundles: Sequence[Bundle]) -> list[BundleOverlap]:
    """Pairs of bundles that share elements, with the number of shared elements."""
    out = []
    sets = [set(b.elements.tolist()) for b in bundles]
    for i in range(len(bundles)):
        for j in range(i + 1, len(bundles)):
            n = len(sets[i] & sets[j])
            if n:
                out.append(BundleOverlap(bundles[i].name, bundles[j].name, n))
    return out
