"""Reading and writing volumes and surfaces through the plugin registry.

``read_volume`` picks a ``volume_readers`` plugin by the path's suffix (a folder goes to a reader whose
suffixes contain ``"/"``, e.g. DICOM), falling back to each reader's ``can_read``. Writers are chosen the
same way. Every write is atomic: the file is written under a temporary name in the target folder and
renamed into place, so a failed write leaves no partial output behind.

All lengths are millimetres, world frame RAS+ (see ``workbench/CONVENTIONS.md``).
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from workbench.errors import FormatError, InputError, PluginError
from workbench.imaging.volume import Volume
from workbench.outputs import atomic_path
from workbench.registry import registry
from workbench.types import Faces, Points, StrPath

log = logging.getLogger(__name__)

__all__ = [
    "atomic_output",
    "orientation_codes",
    "read_surface",
    "read_volume",
    "volume_info",
    "write_surface",
    "write_volume",
]


# --- atomic output ---------------------------------------------------------------------------------
@contextlib.contextmanager
def atomic_output(path: StrPath) -> Iterator[Path]:
    """Yields a temporary path next to ``path`` (same suffixes); on success it replaces ``path``.

    If the body raises, the temporary file is removed and ``path`` is left as it was.
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise InputError("the output folder does not exist", folder)
    with atomic_path(target) as tmp:
        yield tmp


# --- plugin lookup ---------------------------------------------------------------------------------
def _suffix_match(path: Path, suffixes: Sequence[str]) -> int:
    """Length of the longest of ``suffixes`` that ``path``'s name ends with (0 when none)."""
    name = path.name.lower()
    best = 0
    for s in suffixes:
        s = s.lower()
        if s != "/" and name.endswith(s):
            best = max(best, len(s))
    return best


def _pick(plugins: dict[str, Any], path: Path, kind: str, is_dir: bool = False) -> Any:
    if is_dir:
        found = [p for p in plugins.values() if "/" in p.suffixes]
        if found:
            return found[0]
    else:
        scored = sorted(((_suffix_match(path, p.suffixes), n) for n, p in plugins.items()), reverse=True)
        if scored and scored[0][0] > 0:
            return plugins[scored[0][1]]
    known = sorted({s for p in plugins.values() for s in p.suffixes if s != "/"})
    what = "folder" if is_dir else "file type"
    extra = " or a DICOM folder" if any("/" in p.suffixes for p in plugins.values()) else ""
    raise FormatError(f"unknown {what} for {kind}; supported: {', '.join(known)}{extra}", path)


def _reader_for(path: Path, format: str | None) -> Any:
    readers = registry().plugins("volume_readers")
    if format is not None:
        try:
            return registry().get("volume_readers", format)
        except PluginError as exc:
            raise InputError(str(exc), "format") from None
    try:
        return _pick(readers, path, "reading volumes", is_dir=path.is_dir())
    except FormatError:
        for reader in readers.values():  # last chance: a reader that recognises the content
            try:
                if reader.can_read(path):
                    return reader
            except Exception:  # a sniffing failure only means "not mine"
                continue
        raise


# --- volumes ---------------------------------------------------------------------------------------
def read_volume(path: StrPath, *, series: str | int | None = None, format: str | None = None) -> Volume:
    """Reads a 3D volume: NIfTI (.nii, .nii.gz), a DICOM series folder, NRRD (.nrrd, .nhdr), MHA/MHD.

    Parameters
    ----------
    path: file, or folder of DICOM files.
    series: for DICOM folders holding several series: index (as listed in the error), SeriesInstanceUID
        or series description.
    format: a ``volume_readers`` plugin name to force (e.g. ``"nifti"``).

    Raises
    ------
    FormatError: unknown, corrupt or truncated file. InputError: not 3D, NaNs, bad DICOM series.
    """
    p = Path(path)
    if not p.exists():
        raise InputError("no such file or folder", p)
    reader = _reader_for(p, format)
    options: dict[str, Any] = {}
    if series is not None:
        options["series"] = series
    try:
        return reader.read(p, **options)
    except InputError as exc:
        if exc.source in (None, "data", "affine"):
            raise type(exc)(exc.problem, p) from exc
        raise


def write_volume(volume: Volume, path: StrPath, *, format: str | None = None) -> Path:
    """Writes ``volume`` (NIfTI by suffix .nii / .nii.gz); atomic. Returns the path written.

    Label maps (``metadata["kind"] == "labels"``, or bool / uint8 data) are stored as uint8.
    """
    p = Path(path)
    writers = registry().plugins("volume_writers")
    if format is not None:
        try:
            writer = registry().get("volume_writers", format)
        except PluginError as exc:
            raise InputError(str(exc), "format") from None
    else:
        writer = _pick(writers, p, "writing volumes")
    if not isinstance(volume, Volume):
        raise InputError(f"expected a Volume, got {type(volume).__name__}", "volume")
    writer.write(volume, p)
    return p


def orientation_codes(affine: np.ndarray) -> str:
    """Three letters naming the world direction of voxel axes i, j, k (e.g. ``"RAS"``, ``"LPS"``).

    Each axis takes the world axis it is closest to (largest |cosine|), assigned greedily so the three
    letters are distinct.
    """
    a = np.asarray(affine, dtype=np.float64)[:3, :3]
    cos = a / np.linalg.norm(a, axis=0)
    letters = (("L", "R"), ("P", "A"), ("I", "S"))
    out = [""] * 3
    free_world = {0, 1, 2}
    free_axes = {0, 1, 2}
    for _ in range(3):
        best = max((abs(cos[w, v]), w, v) for w in free_world for v in free_axes)
        _, w, v = best
        out[v] = letters[w][int(cos[w, v] > 0)]
        free_world.remove(w)
        free_axes.remove(v)
    return "".join(out)


def describe_volume(volume: Volume) -> dict[str, Any]:
    """JSON-serialisable summary: shape, spacing (mm), orientation codes, origin, bounds, value range."""
    data = volume.data
    lo, hi = volume.bounds()
    return {
        "shape": list(volume.shape),
        "dtype": str(data.dtype),
        "spacing_mm": [round(float(s), 6) for s in volume.spacing],
        "orientation": orientation_codes(volume.affine),
        "origin_mm": [round(float(v), 6) for v in volume.affine[:3, 3]],
        "bounds_mm": [[round(float(v), 4) for v in lo], [round(float(v), 4) for v in hi]],
        "value_range": [float(np.min(data)), float(np.max(data))],
        "metadata": dict(volume.metadata),
    }


def volume_info(path: StrPath, *, series: str | int | None = None) -> dict[str, Any]:
    """Reads ``path`` and summarises it (see :func:`describe_volume`), plus ``path`` and ``format``."""
    vol = read_volume(path, series=series)
    info = describe_volume(vol)
    return {"path": str(path), "format": vol.metadata.get("source_format", "?"), **info}


# --- surfaces --------------------------------------------------------------------------------------
def read_surface(path: StrPath) -> tuple[Points, Faces]:
    """Reads a triangle surface (STL, PLY, OBJ): ``(vertices (n, 3) float64 mm, faces (m, 3) int64)``."""
    p = Path(path)
    if not p.is_file():
        raise InputError("no such file", p)
    reader = _pick(registry().plugins("mesh_readers"), p, "reading surfaces")
    v, f = reader.read(p)
    return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)


def check_surface(vertices: np.ndarray, faces: np.ndarray, source: str = "surface") -> tuple[Points, Faces]:
    """Validates a triangle surface; returns it as float64 / int64 arrays. InputError on bad shapes."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise InputError(f"vertices must be a non-empty (n, 3) array, got shape {v.shape}", source)
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise InputError(f"faces must be a non-empty (m, 3) array of triangles, got shape {f.shape}", source)
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.equal(np.mod(f, 1), 0)):
            raise InputError("faces must hold integer vertex indices", source)
    v = v.astype(np.float64)
    f = f.astype(np.int64)
    if not np.all(np.isfinite(v)):
        raise InputError("vertices contain NaN or infinite coordinates", source)
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(f"face indices must lie in 0..{len(v) - 1}, found {f.min()}..{f.max()}", source)
    return v, f


def write_surface(vertices: np.ndarray, faces: np.ndarray, path: StrPath) -> Path:
    """Writes a triangle surface (STL, PLY, OBJ by suffix), atomically. Returns the path written."""
    p = Path(path)
    v, f = check_surface(vertices, faces, str(p))
    writer = _pick(registry().plugins("mesh_writers"), p, "writing surfaces")
    writer.write(v, f, p)
    return p
