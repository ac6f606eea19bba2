"""Rebuilding a :class:`SegmentationModel` from a session file's inputs and setup (for replay)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from workbench.errors import FormatError, InputError
from workbench.imaging.volume import Volume
from workbench.segmentation.engine import SegmentationModel
from workbench.segmentation.params import EngineParams
from workbench.segmentation.shape_prior import ShapePrior
from workbench.segmentation.source import SourceModel
from workbench.sessions.checksums import array_sha256, surface_sha256, volume_sha256
from workbench.sessions.format import SessionFile
from workbench.sessions.inputs import load_input

ROLES = ("source_image", "source_surface", "target")


def _read_volume(path: Path) -> Volume:
    from workbench.imaging.io import read_volume

    return read_volume(path)


def _read_surface(path: Path) -> tuple[np.ndarray, np.ndarray]:
    from workbench.imaging.io import read_surface

    v, f = read_surface(path)
    return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)


def as_surface(value: Any, role: str = "source_surface") -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) from a tuple or an object with ``tongue_vertices``/``vertices`` and faces."""
    if isinstance(value, tuple) and len(value) == 2:
        return np.asarray(value[0], dtype=np.float64), np.asarray(value[1], dtype=np.int64)
    for vn, fn in (("tongue_vertices", "tongue_faces"), ("vertices", "faces")):
        if hasattr(value, vn) and hasattr(value, fn):
            return np.asarray(getattr(value, vn), dtype=np.float64), np.asarray(getattr(value, fn), dtype=np.int64)
    raise InputError(f"cannot read a surface from {type(value).__name__}", role)


def as_volume(value: Any, role: str) -> Volume:
    if isinstance(value, Volume):
        return value
    if hasattr(value, "image") and isinstance(value.image, Volume):
        return value.image  # type: ignore[no-any-return]
    raise InputError(f"cannot read a volume from {type(value).__name__}", role)


def build_model(session: SessionFile, base_dir: Path, inputs: dict[str, Any], source: str) -> SegmentationModel:
    missing = [r for r in ROLES if r not in session.inputs and r not in inputs]
    if missing:
        raise FormatError(f"session lacks input(s) {', '.join(missing)}", source)
    cache: dict[str, Any] = {}
    resolved: dict[str, Any] = {}
    for role in ROLES:
        if role in inputs:
            value = inputs[role]
        else:
            rec = session.inputs[role]
            key = json.dumps(rec.generator.model_dump(), sort_keys=True) if rec.generator else None
            if key is not None and key in cache:
                value = cache[key]
            else:
                loader = _read_surface if role == "source_surface" else _read_volume
                value = load_input(role, rec, base_dir, loader, source)
                if key is not None:
                    cache[key] = value
        resolved[role] = value
    image = as_volume(resolved["source_image"], "source_image")
    target = as_volume(resolved["target"], "target")
    v, f = as_surface(resolved["source_surface"])
    sums = {"source_image": volume_sha256(image), "target": volume_sha256(target)}
    for role, sha in sums.items():
        got = session.inputs.get(role)
        if got is not None and got.sha256 != sha:
            raise FormatError(
                f"input {role!r} does not match the session (sha256 {sha[:12]}... vs recorded {got.sha256[:12]}...); "
                "refusing to replay on other data", source,
            )
    try:
        params = EngineParams.from_dict(dict(session.setup.get("params", {})))
    except InputError as exc:
        raise FormatError(f"session parameters are invalid: {exc}", source) from exc
    n_vertices = session.setup.get("n_vertices")
    surf = session.inputs.get("source_surface")
    if surf is not None and surf.sha256 != surface_sha256(*_oriented(v, f)):
        raise FormatError("input 'source_surface' does not match the session (sha256 differs); refusing to replay",
                          source)
    origin = {r: {k: val for k, val in session.inputs[r].model_dump().items() if k in ("path", "generator")}
              for r in ROLES if r in session.inputs}
    src = SourceModel(image, v, f, n_vertices, origin)
    want = session.setup.get("source_vertices_sha256")
    if want is not None and array_sha256(src.vertices, src.faces) != want:
        raise FormatError("the remeshed source surface differs from the recorded one; refusing to replay", source)
    if "prior" in session.inputs or "prior" in inputs:
        src.prior = _prior(session, base_dir, inputs, src, source)
        origin["prior"] = ({k: val for k, val in session.inputs["prior"].model_dump().items()
                            if k in ("path", "generator")} if "prior" in session.inputs else {})
    return SegmentationModel(src, target, params, inputs=origin)


def _prior(session: SessionFile, base_dir: Path, inputs: dict[str, Any], src: SourceModel, source: str) -> ShapePrior:
    """The session's statistical shape prior (a ShapePrior passed in, or the recorded .npz), checked."""
    if "prior" in inputs:
        value = inputs["prior"]
        prior = value if isinstance(value, ShapePrior) else ShapePrior.load(value)
    else:
        prior = load_input("prior", session.inputs["prior"], base_dir, ShapePrior.load, source)
    got = session.inputs.get("prior")
    if got is not None and got.sha256 != prior.sha256():
        raise FormatError("input 'prior' does not match the session (sha256 differs); refusing to replay", source)
    try:
        src.check_prior(prior)
    except InputError as exc:
        raise FormatError(f"the session's shape prior does not fit its source: {exc}", source) from exc
    return prior


def _oriented(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from workbench.segmentation.remesh import check_closed_surface

    return check_closed_surface(v, f, "source_surface")
