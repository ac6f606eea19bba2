"""Fibre editing as recorded session commands with undo.

:class:`FibreEditor` holds an FE mesh and a :class:`~workbench.muscles.fibres.MuscleSet`. Its commands
move one control point of a fibre, move a whole fibre, insert or delete a control point, add or delete
a fibre, move a whole bundle, set a capture radius, and mirror a fibre or a bundle of one side onto its
partner of the other side (``_L`` <-> ``_R``) about a sagittal plane x = const. After every edit the
element membership and the per-element fibre directions are brought up to date; only the edited
bundles' distances are recomputed (:meth:`~workbench.muscles.fibres.MembershipField.updated`). Every edit
is a command of the generic session machinery, so a modelling session made in the browser replays
headlessly to the same muscle set.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from workbench.errors import CommandError, FormatError, InputError
from workbench.fem.mesh import Mesh
from workbench.muscles.bundles import split_name
from workbench.muscles.fibres import FibreBundle, Membership, MuscleSet, membership_field, with_fibres
from workbench.sessions import CommandModel, CommandSpec, InputRecord, SessionFile, register_kind
from workbench.sessions.checksums import array_sha256
from workbench.types import FloatArray

Point = list[float]


class _AddFibre(BaseModel):
    model_config = ConfigDict(extra="forbid")
    bundle: str
    points: list[Point] = Field(min_length=2)


class _FibreRef(BaseModel):
    model_config = ConfigDict(extra="forbid")
    bundle: str
    index: int = Field(ge=0)


class _MoveFibre(BaseModel):
    model_config = ConfigDict(extra="forbid")
    bundle: str
    index: int = Field(ge=0)
    offset: Point | None = None
    points: list[Point] | None = None


class _MovePoint(BaseModel):
    model_config = ConfigDict(extra="forbid")
    bundle: str
    index: int = Field(ge=0)
    point: int = Field(ge=0)
    position: Point = Field(min_length=3, max_length=3)


class _AddPoint(BaseModel):
    model_config = ConfigDict(extra="forbid")
    bundle: str
    index: int = Field(ge=0)
    at: int = Field(ge=0)
    position: Point = Field(min_length=3, max_length=3)


class _DeletePoint(BaseModel):
    model_config = ConfigDict(extra="forbid")
    bundle: str
    index: int = Field(ge=0)
    point: int = Field(ge=0)


class _MoveBundle(BaseModel):
    model_config = ConfigDict(extra="forbid")
    bundle: str
    offset: Point = Field(min_length=3, max_length=3)


class _MirrorFibre(BaseModel):
    model_config = ConfigDict(extra="forbid")
    bundle: str
    index: int = Field(ge=0)
    plane_x: float
    target: int | None = Field(default=None, ge=0)


class _MirrorBundle(BaseModel):
    model_config = ConfigDict(extra="forbid")
    bundle: str
    plane_x: float


class _SetRadius(BaseModel):
    model_config = ConfigDict(extra="forbid")
    bundle: str
    radius: float = Field(gt=0)


def mirror_name(bundle: str) -> str:
    """``"GGP_L"`` -> ``"GGP_R"`` and back; CommandError for a midline bundle (no side)."""
    group, side = split_name(bundle)
    if side is None:
        raise CommandError(f"bundle {bundle} is a midline bundle: it has no other side")
    return f"{group}_{'R' if side == 'L' else 'L'}"


def mirror_points(points: np.ndarray, plane_x: float) -> FloatArray:
    """(m, 3) mirror image of points (m, 3) in the sagittal plane x = ``plane_x``."""
    p = np.array(points, dtype=np.float64)
    p[:, 0] = 2.0 * plane_x - p[:, 0]
    return p


def resample(polyline: np.ndarray, n: int = 32) -> FloatArray:
    """(n, 3) points evenly spaced by arc length along a polyline (m, 3)."""
    p = np.asarray(polyline, dtype=np.float64)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, p[:, k]) for k in range(3)], axis=1)


def mesh_sha256(mesh: Mesh) -> str:
    return array_sha256(mesh.nodes, *[mesh.cells[t] for t in sorted(mesh.cells)])


class FibreEditor(CommandModel):
    """Edits the fibres of a muscle set on a fixed mesh (units of the mesh)."""

    SESSION_KIND: ClassVar[str] = "fibre_editing"
    COMMANDS: ClassVar[dict[str, CommandSpec]] = {
        "add_fibre": CommandSpec("add_fibre", _AddFibre, "_add_fibre"),
        "delete_fibre": CommandSpec("delete_fibre", _FibreRef, "_delete_fibre"),
        "move_fibre": CommandSpec("move_fibre", _MoveFibre, "_move_fibre"),
        "set_radius": CommandSpec("set_radius", _SetRadius, "_set_radius"),
        "move_point": CommandSpec("move_point", _MovePoint, "_move_point"),
        "add_point": CommandSpec("add_point", _AddPoint, "_add_point"),
        "delete_point": CommandSpec("delete_point", _DeletePoint, "_delete_point"),
        "move_bundle": CommandSpec("move_bundle", _MoveBundle, "_move_bundle"),
        "mirror_fibre": CommandSpec("mirror_fibre", _MirrorFibre, "_mirror_fibre"),
        "mirror_bundle": CommandSpec("mirror_bundle", _MirrorBundle, "_mirror_bundle"),
    }

    def __init__(self, mesh: Mesh, muscles: MuscleSet, mesh_path: str | None = None) -> None:
        self.mesh = mesh
        self._initial = muscles
        self.muscles = muscles
        self._mesh_path = mesh_path
        self._membership: Membership | None = None
        self._init_commands()

    # --- state ------------------------------------------------------------------------------------------
    @property
    def membership(self) -> Membership:
        """Elements and fibre directions of every bundle for the current fibres (cached)."""
        if self._membership is None:
            self._membership = membership_field(self.mesh, self.muscles).result()
        return self._membership

    @property
    def mesh_path(self) -> str | None:
        """Where the mesh is kept (recorded in the session for replay), if known."""
        return self._mesh_path

    @property
    def initial_muscles(self) -> MuscleSet:
        """The muscle set the editor started from (the session's setup)."""
        return self._initial

    def partner_fibre(self, bundle: str, index: int, plane_x: float) -> tuple[str, int | None]:
        """The other side's bundle and the fibre of it that mirrors fibre ``index`` of ``bundle``.

        The pairing is read on the initial muscle set (before any edit): the partner fibre is the one of
        the other side whose mirror image about x = ``plane_x`` lies nearest (mean distance of the
        resampled paths) to this fibre's initial path. A fibre added during editing has no partner
        (``None``: mirroring it adds one).
        """
        other = mirror_name(bundle)
        start = self._initial.bundle(bundle)
        mate = self._initial.bundle(other)
        if index >= len(start.fibres) or not mate.fibres:
            return other, None
        ref = resample(start.fibres[index])
        cost = [float(np.mean(np.linalg.norm(resample(mirror_points(f, plane_x)) - ref, axis=1)))
                for f in mate.fibres]
        cost_rev = [float(np.mean(np.linalg.norm(resample(mirror_points(f, plane_x))[::-1] - ref, axis=1)))
                    for f in mate.fibres]
        best = np.minimum(cost, cost_rev)
        return other, int(np.argmin(best))

    def _snapshot(self) -> Any:
        return (self.muscles, self._membership)

    def _restore(self, state: Any) -> None:
        self.muscles, self._membership = state

    def state_sha256(self) -> str:
        h = hashlib.sha256(json.dumps(self.muscles.to_json(), sort_keys=True).encode())
        for name in self.muscles.names:
            h.update(self.membership.elements[name].tobytes())
        return h.hexdigest()

    def _session_inputs(self) -> dict[str, Any]:
        return {"mesh": InputRecord(sha256=mesh_sha256(self.mesh), path=self._mesh_path)}

    def _session_setup(self) -> dict[str, Any]:
        return {"muscles": self._initial.to_json()}

    # --- handlers -----------------------------------------------------------------------------------------
    def _changed(self, *bundles: FibreBundle) -> None:
        """Replace bundles and bring the membership up to date (now, so a failure rejects the command)."""
        muscles = self.muscles
        for b in bundles:
            muscles = muscles.with_bundle(b)
        old = self._membership.field if self._membership is not None else None
        self.muscles = muscles
        if old is None:
            self._membership = None
            _ = self.membership
        else:
            self._membership = old.updated(muscles, [b.name for b in bundles]).result()

    def _fibre(self, bundle: str, index: int) -> FibreBundle:
        b = self.muscles.bundle(bundle)
        if index >= len(b.fibres):
            raise CommandError(f"bundle {bundle} has {len(b.fibres)} fibres; no fibre {index}")
        return b

    def _add_fibre(self, bundle: str, points: list[Point]) -> int:
        b = self.muscles.bundle(bundle)
        self._changed(with_fibres(b, list(b.fibres) + [np.asarray(points, dtype=np.float64)]))
        return len(b.fibres)

    def _delete_fibre(self, bundle: str, index: int) -> int:
        b = self._fibre(bundle, index)
        self._changed(with_fibres(b, [f for i, f in enumerate(b.fibres) if i != index]))
        return len(b.fibres) - 1

    def _move_fibre(self, bundle: str, index: int, offset: Point | None = None,
                    points: list[Point] | None = None) -> int:
        if (offset is None) == (points is None):
            raise CommandError("move_fibre needs exactly one of offset or points")
        b = self._fibre(bundle, index)
        fibres = list(b.fibres)
        if offset is not None:
            if len(offset) != 3:
                raise CommandError("offset must be (dx, dy, dz)")
            fibres[index] = fibres[index] + np.asarray(offset, dtype=np.float64)
        else:
            fibres[index] = np.asarray(points, dtype=np.float64)
        self._changed(with_fibres(b, fibres))
        return index

    def _point(self, bundle: str, index: int, point: int) -> tuple[FibreBundle, FloatArray]:
        b = self._fibre(bundle, index)
        f = b.fibres[index]
        if point >= len(f):
            raise CommandError(f"fibre {index} of {bundle} has {len(f)} control points; no point {point}")
        return b, f

    def _move_point(self, bundle: str, index: int, point: int, position: Point) -> int:
        b, f = self._point(bundle, index, point)
        g = f.copy()
        g[point] = np.asarray(position, dtype=np.float64)
        fibres = list(b.fibres)
        fibres[index] = g
        self._changed(with_fibres(b, fibres))
        return point

    def _add_point(self, bundle: str, index: int, at: int, position: Point) -> int:
        b = self._fibre(bundle, index)
        f = b.fibres[index]
        if at > len(f):
            raise CommandError(f"fibre {index} of {bundle} has {len(f)} control points; cannot insert at {at}")
        fibres = list(b.fibres)
        fibres[index] = np.insert(f, at, np.asarray(position, dtype=np.float64), axis=0)
        self._changed(with_fibres(b, fibres))
        return at

    def _delete_point(self, bundle: str, index: int, point: int) -> int:
        b, f = self._point(bundle, index, point)
        if len(f) <= 2:
            raise CommandError(f"fibre {index} of {bundle} has only two control points; delete the fibre instead")
        fibres = list(b.fibres)
        fibres[index] = np.delete(f, point, axis=0)
        self._changed(with_fibres(b, fibres))
        return len(f) - 1

    def _move_bundle(self, bundle: str, offset: Point) -> int:
        b = self.muscles.bundle(bundle)
        off = np.asarray(offset, dtype=np.float64)
        self._changed(with_fibres(b, [f + off for f in b.fibres]))
        return len(b.fibres)

    def _mirror_fibre(self, bundle: str, index: int, plane_x: float, target: int | None = None) -> int:
        b = self._fibre(bundle, index)
        other = self.muscles.bundle(mirror_name(bundle))
        image = mirror_points(b.fibres[index], plane_x)
        fibres = list(other.fibres)
        if target is None:
            fibres.append(image)
            target = len(fibres) - 1
        elif target < len(fibres):
            fibres[target] = image
        else:
            raise CommandError(f"bundle {other.name} has {len(fibres)} fibres; no fibre {target}")
        self._changed(with_fibres(other, fibres))
        return target

    def _mirror_bundle(self, bundle: str, plane_x: float) -> int:
        b = self.muscles.bundle(bundle)
        other = self.muscles.bundle(mirror_name(bundle))
        self._changed(replace(other, fibres=tuple(mirror_points(f, plane_x) for f in b.fibres), radius=b.radius))
        return len(b.fibres)

    def _set_radius(self, bundle: str, radius: float) -> float:
        self._changed(replace(self.muscles.bundle(bundle), radius=radius))
        return radius


def build_model(session: SessionFile, base_dir: Path, inputs: dict[str, Any], source: str) -> FibreEditor:
    """Rebuilds a :class:`FibreEditor` from a session (replay)."""
    from workbench.fem.mesh_files import load_mesh

    rec = session.inputs.get("mesh")
    if rec is None:
        raise FormatError("session lacks the 'mesh' input", source)
    if "mesh" in inputs:
        mesh = inputs["mesh"]
    elif rec.path:
        p = Path(rec.path)
        mesh = load_mesh(p if p.is_absolute() else base_dir / p)
    else:
        raise InputError("the mesh input has no path; pass replay(..., inputs={'mesh': mesh})", source)
    if mesh_sha256(mesh) != rec.sha256:
        raise FormatError("the mesh does not match the session's checksum", source)
    muscles = MuscleSet.from_json(session.setup.get("muscles", {}), source)
    return FibreEditor(mesh, muscles, rec.path)


register_kind("fibre_editing", "workbench.muscles.editing:build_model")
