"""Plugin registry: typed extension points discovered through Python entry points.

Each extension point is an entry-point group ``workbench.<point>``; every entry names an object that
implements the point's protocol below. Built-in implementations live in the top-level ``plugins``
package and are registered in ``pyproject.toml`` exactly like a third-party package would register its
own. A plugin that fails to import, or that does not implement its protocol, is reported (see
:func:`broken`) and skipped: it never stops the workbench.

Example (a third-party ``pyproject.toml``)::

    [project.entry-points."workbench.volume_readers"]
    myformat = "my_package.reader:READER"
"""

from __future__ import annotations

import threading
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from workbench.errors import PluginError

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

    from workbench.imaging.volume import Volume


@runtime_checkable
class VolumeReader(Protocol):
    """Reads a 3D image. ``suffixes`` like ``(".nii", ".nii.gz")``; ``"/"`` stands for a folder."""

    name: str
    suffixes: Sequence[str]

    def can_read(self, path: Path) -> bool: ...

    def read(self, path: Path, **options: Any) -> Volume: ...


@runtime_checkable
class VolumeWriter(Protocol):
    """Writes a :class:`~workbench.imaging.volume.Volume` (images and label maps)."""

    name: str
    suffixes: Sequence[str]

    def write(self, volume: Volume, path: Path) -> None: ...


@runtime_checkable
class MeshReader(Protocol):
    """Reads a triangle surface; returns ``(vertices (n, 3) float mm, faces (m, 3) int)``."""

    name: str
    suffixes: Sequence[str]

    def read(self, path: Path) -> tuple[np.ndarray, np.ndarray]: ...


@runtime_checkable
class MeshWriter(Protocol):
    """Writes a triangle surface given ``vertices (n, 3)`` and ``faces (m, 3)``."""

    name: str
    suffixes: Sequence[str]

    def write(self, vertices: np.ndarray, faces: np.ndarray, path: Path) -> None: ...


@runtime_checkable
class SimilarityMeasure(Protocol):
    """Compares reference profiles with candidate windows.

    ``score(reference (n, L), windows (n, k, L)) -> (n, k)``: higher is more similar; NaN where undefined.
    """

    name: str

    def score(self, reference: np.ndarray, windows: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class FEMesher(Protocol):
    """Builds a volumetric FE mesh from a closed surface (mm); returns a ``workbench.fem.mesh.Mesh``."""

    name: str

    def mesh(self, vertices: np.ndarray, faces: np.ndarray, element_size: float, **options: Any) -> Any: ...


@runtime_checkable
class MaterialModel(Protocol):
    """A hyperelastic material factory: ``create(**parameters)`` returns a material for the FE core."""

    name: str

    def create(self, **parameters: Any) -> Any: ...


@runtime_checkable
class AcousticSolver(Protocol):
    """An acoustic solver; ``solve(area_function, **options)`` returns a solver-specific result."""

    name: str

    def solve(self, area_function: Any, **options: Any) -> Any: ...


EXTENSION_POINTS: dict[str, type] = {
    "volume_readers": VolumeReader,
    "volume_writers": VolumeWriter,
    "mesh_readers": MeshReader,
    "mesh_writers": MeshWriter,
    "similarity_measures": SimilarityMeasure,
    "fe_meshers": FEMesher,
    "material_models": MaterialModel,
    "acoustic_solvers": AcousticSolver,
}


@dataclass(frozen=True)
class BrokenPlugin:
    """A plugin that was found but could not be used."""

    point: str
    name: str
    target: str  #: the entry point's ``module:attribute``
    error: str  #: one line naming the problem
    details: str  #: the traceback, for logs


@dataclass(frozen=True)
class LoadedPlugin:
    point: str
    name: str
    target: str
    distribution: str
    obj: Any


class Registry:
    """Discovers and caches the plugins of every extension point.

    ``entry_point_source`` returns the entry points of a group; tests pass their own to simulate
    installed third-party packages.
    """

    def __init__(self, entry_point_source: Callable[[str], Sequence[EntryPoint]] | None = None) -> None:
        self._source = entry_point_source or (lambda group: tuple(entry_points(group=group)))
        self._loaded: dict[str, dict[str, LoadedPlugin]] = {}
        self._broken: dict[str, list[BrokenPlugin]] = {}
        self._extra: dict[str, dict[str, LoadedPlugin]] = {p: {} for p in EXTENSION_POINTS}
        self._lock = threading.Lock()

    def _discover(self, point: str) -> None:
        if point not in EXTENSION_POINTS:
            raise PluginError(f"unknown extension point {point!r}; known: {', '.join(EXTENSION_POINTS)}")
        if point in self._loaded:
            return
        protocol = EXTENSION_POINTS[point]
        loaded: dict[str, LoadedPlugin] = {}
        broken: list[BrokenPlugin] = []
        for ep in self._source(f"workbench.{point}"):
            dist = getattr(getattr(ep, "dist", None), "name", None) or "?"
            try:
                obj = ep.load()
            except Exception as exc:  # a broken plugin is reported, never fatal
                broken.append(
                    BrokenPlugin(point, ep.name, ep.value, f"{type(exc).__name__}: {exc}", traceback.format_exc())
                )
                continue
            if not isinstance(obj, protocol):
                missing = [m for m in _protocol_members(protocol) if not hasattr(obj, m)]
                broken.append(
                    BrokenPlugin(
                        point, ep.name, ep.value,
                        f"does not implement {protocol.__name__} (missing: {', '.join(missing) or '?'})", "",
                    )
                )
                continue
            if ep.name in loaded:
                broken.append(
                    BrokenPlugin(point, ep.name, ep.value, f"duplicate name, already provided by {loaded[ep.name].target}", "")
                )
                continue
            loaded[ep.name] = LoadedPlugin(point, ep.name, ep.value, dist, obj)
        self._loaded[point] = loaded
        self._broken[point] = broken

    def register(self, point: str, name: str, obj: Any) -> None:
        """Registers an object at run time (for scripts and tests); checked against the protocol."""
        protocol = EXTENSION_POINTS.get(point)
        if protocol is None:
            raise PluginError(f"unknown extension point {point!r}")
        if not isinstance(obj, protocol):
            raise PluginError(f"{name!r} does not implement {protocol.__name__}")
        with self._lock:
            self._extra[point][name] = LoadedPlugin(point, name, "<runtime>", "<runtime>", obj)

    def plugins(self, point: str) -> dict[str, Any]:
        """Name -> plugin object for one extension point (working plugins only)."""
        with self._lock:
            self._discover(point)
            out = {n: p.obj for n, p in self._loaded[point].items()}
            out.update({n: p.obj for n, p in self._extra[point].items()})
            return out

    def get(self, point: str, name: str) -> Any:
        """The plugin ``name`` of ``point``; :class:`PluginError` naming the alternatives if absent."""
        found = self.plugins(point)
        if name not in found:
            why = [b.error for b in self.broken(point) if b.name == name]
            hint = f" (it is installed but broken: {why[0]})" if why else ""
            raise PluginError(f"no {point[:-1].replace('_', ' ')} named {name!r}{hint}; available: {', '.join(sorted(found)) or 'none'}")
        return found[name]

    def broken(self, point: str | None = None) -> list[BrokenPlugin]:
        points = [point] if point else list(EXTENSION_POINTS)
        out: list[BrokenPlugin] = []
        with self._lock:
            for p in points:
                self._discover(p)
                out.extend(self._broken[p])
        return out

    def describe(self) -> list[LoadedPlugin]:
        out: list[LoadedPlugin] = []
        with self._lock:
            for p in EXTENSION_POINTS:
                self._discover(p)
                out.extend(self._loaded[p].values())
                out.extend(self._extra[p].values())
        return out


def _protocol_members(protocol: type) -> list[str]:
    return sorted(
        n for n in getattr(protocol, "__protocol_attrs__", None) or vars(protocol)
        if not n.startswith("_")
    )


_REGISTRY: Registry | None = None


def registry() -> Registry:
    """The process-wide registry (created on first use)."""
    global _REGISTRY
    if _REGISTRY is None:
        _REGISTRY = Registry()
    return _REGISTRY
