"""sha256 checksums of the inputs a session depends on (arrays, volumes, surfaces, files)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from workbench.types import StrPath


def array_sha256(*arrays: np.ndarray) -> str:
    """Checksum of arrays' dtype, shape and bytes (C order), so equal content gives equal sums."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def volume_sha256(volume: object) -> str:
    """Checksum of a :class:`~workbench.imaging.volume.Volume`'s voxels and affine (not its metadata)."""
    return array_sha256(np.asarray(volume.data), np.asarray(volume.affine, dtype=np.float64))  # type: ignore[attr-defined]


def surface_sha256(vertices: np.ndarray, faces: np.ndarray) -> str:
    return array_sha256(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64))


def file_sha256(path: StrPath) -> str:
    h = hashlib.sha256()
    with open(Path(path), "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
