"""Built-in triangle-surface reader and writer (STL, PLY, OBJ), lengths in mm.

Reading goes through trimesh without reprocessing, so PLY and OBJ keep their vertex and face order
(segmentation and correspondence code rely on vertex indices); STL, which stores unshared corners,
has coincident vertices merged. PLY is written as binary little-endian with float64 coordinates (exact
round trip); OBJ and STL through trimesh (OBJ with 10 decimals, STL as float32 binary).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.errors import FormatError, InputError
from workbench.types import Faces, Points


def _file_type(path: Path) -> str:
    ext = path.suffix.lower().lstrip(".")
    if ext not in ("stl", "ply", "obj"):
        raise FormatError("unknown surface format; supported: .stl, .ply, .obj", path)
    return ext


class TrimeshReader:
    name = "trimesh"
    suffixes = (".stl", ".ply", ".obj")

    def read(self, path: Path) -> tuple[Points, Faces]:
        import trimesh

        path = Path(path)
        ext = _file_type(path)
        if path.stat().st_size == 0:
            raise FormatError("empty file", path)
        try:
            mesh = trimesh.load(str(path), file_type=ext, force="mesh", process=False, maintain_order=True)
        except Exception as exc:
            raise FormatError(f"cannot read as {ext.upper()}: corrupt or truncated ({type(exc).__name__}: {exc})", path) from exc
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise FormatError("holds no triangles", path)
        if ext == "stl":
            mesh.merge_vertices()
        v = np.asarray(mesh.vertices, dtype=np.float64)
        f = np.asarray(mesh.faces, dtype=np.int64)
        if not np.all(np.isfinite(v)):
            raise InputError("vertices contain NaN or infinite coordinates", path)
        if f.min() < 0 or f.max() >= len(v):
            raise FormatError("face indices outside the vertex list", path)
        return v.copy(), f.copy()


def _ply_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vertices)}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    rec = np.zeros(len(faces), dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    rec["n"] = 3
    rec["idx"] = faces
    return header + np.ascontiguousarray(vertices, dtype="<f8").tobytes() + rec.tobytes()


class TrimeshWriter:
    name = "trimesh"
    suffixes = (".stl", ".ply", ".obj")

    def write(self, vertices: np.ndarray, faces: np.ndarray, path: Path) -> None:
        import trimesh

        from workbench.imaging.io import atomic_output, check_surface

        path = Path(path)
        ext = _file_type(path)
        v, f = check_surface(vertices, faces, str(path))
        if f.max() >= 2**31:
            raise InputError("too many vertices for PLY/OBJ/STL indices", path)
        if ext == "ply":
            payload: bytes | str = _ply_bytes(v, f)
        else:
            mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
            exported = mesh.export(file_type=ext, digits=10) if ext == "obj" else mesh.export(file_type=ext)
            if not isinstance(exported, bytes | str):
                raise InputError(f"trimesh could not export {ext.upper()}", path)
            payload = exported
        with atomic_output(path) as tmp:
            if isinstance(payload, str):
                tmp.write_text(payload)
            else:
                tmp.write_bytes(payload)


TRIMESH_READER = TrimeshReader()
TRIMESH_WRITER = TrimeshWriter()
