"""The expert's gestures on the segmentation and the geometry that checks them.

Three gestures, each a recorded command of :class:`~workbench.segmentation.engine.SegmentationModel`:

- point (``add_spring``): the thesis' click, a spring pulling the surface vertex nearest to a boundary
  point onto it;
- drag (``add_drag``): a press on the contour at ``start`` dragged to ``end``: the patch of surface
  within the drag's radius of the press moves with it (smoothly less toward the patch's rim) and the
  vertex pressed ends on ``end``; inside the patch the image force is faded out, so the shape model fills
  in the surface between the expert's point and the untouched surface around it. The radius is
  ``gesture_radius_mm``, or ``drag_radius_factor`` times the drag's length if that is more (at most
  ``drag_radius_max_mm``): a tall bulge is a wide one. With ``drag_hold="plane"`` the patch is held for the
  rest of the session: every patch vertex still short of the plane through ``end`` normal to the drag is
  pushed onto it (by its weight), so the bulge is flattened onto the expert's boundary and the image cannot
  pull it back, while surface already beyond that plane (the other side of a thin part) is left alone;
  ``drag_plateau`` gives the patch a core that moves fully, and ``gesture_prior_fade`` takes the shape
  prior's (or the template fallback's) pull off the patch;
- outside / inside (``add_side``): a voxel that must end outside (inside) the surface; while it lies on
  the wrong side or closer than ``side_margin_mm`` to the surface, the nearest vertex and its patch are
  pushed past it.

A clicks document (the ``--clicks`` file of ``workbench segment``) is a JSON list, or an object whose
``"clicks"`` holds the list, of items in one of these forms (coordinates in mm, RAS+ world frame)::

    [x, y, z]                                   point
    {"point": [x, y, z], "stiffness": k}        point (stiffness optional, in (0, 1])
    {"from": [x, y, z], "to": [x, y, z]}        drag
    {"outside": [x, y, z]}                      outside
    {"inside": [x, y, z]}                       inside

:func:`parse_gestures` reads such a document, :func:`apply_gestures` adds the gestures to a model and
:func:`gesture_residuals` measures, per gesture, how well the current surface keeps it.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from workbench.errors import CommandError, InputError
from workbench.segmentation.geometry import closest_point_on_triangles
from workbench.types import FloatArray, IntArray

if TYPE_CHECKING:
    from workbench.segmentation.engine import SegmentationModel

Vec3 = tuple[float, float, float]
Side = Literal["outside", "inside"]

#: the forms a clicks document's item may take (in error messages)
FORMS = ('[x, y, z]', '{"point": [x, y, z], "stiffness": k}', '{"from": [x, y, z], "to": [x, y, z]}',
         '{"outside": [x, y, z]}', '{"inside": [x, y, z]}')


@dataclass(frozen=True)
class PointGesture:
    """A boundary point (mm) pulled on by a spring; ``stiffness`` None = the model's default."""

    point: Vec3
    stiffness: float | None = None


@dataclass(frozen=True)
class DragGesture:
    """A press on the contour at ``start`` (mm) dragged to ``end`` (mm)."""

    start: Vec3
    end: Vec3


@dataclass(frozen=True)
class SideGesture:
    """A point (mm) that must end on ``side`` ("outside" or "inside") of the surface."""

    point: Vec3
    side: Side


Gesture = PointGesture | DragGesture | SideGesture


# --- parsing a clicks document --------------------------------------------------------------------------
def _shown(value: Any) -> str:
    try:
        return json.dumps(value)
    except (TypeError, ValueError):
        return repr(value)


def _vec3(value: Any, where: str) -> Vec3:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise InputError(f"{where}: expected 3 coordinates [x, y, z] in mm, got {value!r}", "clicks")
    out = []
    for c in value:
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(float(c)):
            raise InputError(f"{where}: coordinates must be finite numbers in mm, got {_shown(value)}", "clicks")
        out.append(float(c))
    return (out[0], out[1], out[2])


def _gesture(item: Any, i: int) -> Gesture:
    where = f"click {i}"
    if isinstance(item, (list, tuple)):
        return PointGesture(_vec3(item, where))
    if not isinstance(item, dict):
        raise InputError(f"{where}: {item!r} is none of the forms {', '.join(FORMS)}", "clicks")
    keys = set(item)
    if keys in ({"point"}, {"point", "stiffness"}):
        k = item.get("stiffness")
        if k is not None and (isinstance(k, bool) or not isinstance(k, (int, float)) or not 0 < float(k) <= 1):
            raise InputError(f"{where}: stiffness must be a number in (0, 1], got {k!r}", "clicks")
        return PointGesture(_vec3(item["point"], f"{where} point"), None if k is None else float(k))
    if keys == {"from", "to"}:
        return DragGesture(_vec3(item["from"], f"{where} from"), _vec3(item["to"], f"{where} to"))
    if keys in ({"outside"}, {"inside"}):
        side: Side = "outside" if "outside" in keys else "inside"
        return SideGesture(_vec3(item[side], f"{where} {side}"), side)
    raise InputError(f"{where}: keys {sorted(keys)} match none of the forms {', '.join(FORMS)}", "clicks")


def parse_gestures(doc: Any) -> list[Gesture]:
    """The gestures of a clicks document (already loaded from JSON): a list of items, or an object whose
    ``"clicks"`` is that list. Raises :class:`InputError` naming the first bad item (``click i``, from 0)."""
    items = doc.get("clicks") if isinstance(doc, dict) else doc
    if not isinstance(items, list):
        raise InputError(f"a clicks document is a list of gestures (or {{\"clicks\": [...]}}); each one of "
                         f"{', '.join(FORMS)}", "clicks")
    return [_gesture(item, i) for i, item in enumerate(items)]


def gesture_command(g: Gesture) -> tuple[str, dict[str, Any]]:
    """The model command (name, arguments) that adds gesture ``g``."""
    if isinstance(g, PointGesture):
        return "add_spring", {"point": list(g.point), "stiffness": g.stiffness}
    if isinstance(g, DragGesture):
        return "add_drag", {"start": list(g.start), "end": list(g.end)}
    return "add_side", {"point": list(g.point), "side": g.side}


def apply_gestures(model: SegmentationModel, gestures: list[Gesture]) -> list[int]:
    """Adds each gesture to ``model`` as a recorded command; returns their ids. Stops at the first one
    the model refuses (CommandError naming it); the gestures before it stay added."""
    ids = []
    for i, g in enumerate(gestures):
        name, args = gesture_command(g)
        try:
            ids.append(int(model.apply(name, **args)))
        except CommandError as exc:
            raise CommandError(f"click {i}: {exc}") from exc
    return ids


# --- geometry -------------------------------------------------------------------------------------------
def surface_distances(points: FloatArray, vertices: FloatArray, faces: IntArray) -> FloatArray:
    """Exact distance (m,) mm from each of ``points`` (m, 3) to the triangle surface (every face tried)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tri = np.asarray(vertices, dtype=np.float64)[faces]
    out = np.empty(p.shape[0])
    for i in range(p.shape[0]):  # one point at a time keeps memory at (faces, 3)
        q = closest_point_on_triangles(p[i][None, :], tri[:, 0], tri[:, 1], tri[:, 2])
        out[i] = float(np.sqrt(np.min(np.einsum("ij,ij->i", q - p[i], q - p[i]))))
    return out


def winding_numbers(points: FloatArray, vertices: FloatArray, faces: IntArray) -> FloatArray:
    """Generalised winding number (m,) of the closed surface at each of ``points`` (m, 3): 1 inside,
    0 outside, whichever way the faces are oriented (sum of the faces' signed solid angles / 4 pi,
    magnitude taken)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tri = np.asarray(vertices, dtype=np.float64)[faces]
    out = np.empty(p.shape[0])
    for i in range(p.shape[0]):
        a, b, c = (tri[:, k] - p[i] for k in range(3))
        la, lb, lc = (np.sqrt(np.einsum("ij,ij->i", v, v)) for v in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", a, c) * lb
               + np.einsum("ij,ij->i", b, c) * la)
        out[i] = abs(float(np.sum(np.arctan2(num, den))) / (2.0 * np.pi))
    return out


@dataclass(frozen=True)
class Residual:
    """How well the surface keeps one gesture: ``distance_mm`` from its target (point, or drag end) to
    the surface; for outside / inside gestures ``on_side`` and the point's distance to the surface."""

    id: int
    kind: str
    distance_mm: float
    on_side: bool | None = None


def gesture_residuals(model: SegmentationModel) -> list[Residual]:
    """Per gesture of ``model`` (springs, drags, outside / inside points, by id): the residual at the
    current surface."""
    x, f = model.vertices, model.faces
    items: list[tuple[int, str, Vec3]] = [(s.id, "point", s.point) for s in model.springs]
    items += [(d.id, "drag", d.end) for d in model.drags]
    sides = {s.id: s for s in model.sides}
    items += [(s.id, s.side, s.point) for s in sides.values()]
    items.sort()
    if not items:
        return []
    pts = np.array([p for _, _, p in items])
    dist = surface_distances(pts, x, f)
    wind = winding_numbers(pts, x, f)
    out = []
    for (gid, kind, _), d, w in zip(items, dist, wind):
        side = None if kind in ("point", "drag") else bool((w > 0.5) == (kind == "inside"))
        out.append(Residual(gid, kind, float(d), side))
    return out
