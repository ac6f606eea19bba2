"""Loading inputs for the browser app: volumes from paths and uploads, cohort examples, source models.

Uploads arrive as ``(file name, bytes)``; they are written to a private temporary folder and read by
the imaging package's readers (NIfTI, NRRD, MHA, a DICOM series inside a zip). Nothing uploaded is
kept after reading.
"""

from __future__ import annotations

import io
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from workbench.app.state import GroundTruth
from workbench.errors import FormatError, InputError
from workbench.imaging.volume import Volume
from workbench.types import StrPath

#: Largest accepted upload, bytes.
MAX_UPLOAD_BYTES = 512 * 1024 * 1024
VOLUME_SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".nhdr", ".mha", ".mhd", ".zip")
SURFACE_SUFFIXES = (".stl", ".ply", ".obj")


def _suffix(name: str) -> str:
    low = name.lower()
    for s in (".nii.gz",):
        if low.endswith(s):
            return s
    return Path(low).suffix


def read_volume_path(path: StrPath) -> Volume:
    """Read a volume from a file or a DICOM folder (InputError naming the path when it is absent)."""
    from workbench.imaging.io import read_volume

    if not str(path).strip():
        raise InputError("no path given: enter the path of an image file or DICOM folder", "path")
    p = Path(path).expanduser()
    if not p.exists():
        raise InputError("no such file or folder", p)
    return read_volume(p)


def _safe_extract(zf: zipfile.ZipFile, dest: Path) -> None:
    for info in zf.infolist():
        name = PurePosixPath(info.filename)
        if name.is_absolute() or ".." in name.parts:
            raise FormatError(f"zip entry {info.filename!r} escapes the archive", "upload")
    total = sum(i.file_size for i in zf.infolist())
    if total > MAX_UPLOAD_BYTES * 4:
        raise InputError(f"the zip expands to {total} bytes, more than allowed", "upload")
    zf.extractall(dest)


def _dicom_root(folder: Path) -> Path:
    """The folder inside an extracted zip that holds the files (descends single sub-folders)."""
    here = folder
    while True:
        entries = [e for e in here.iterdir() if not e.name.startswith((".", "__MACOSX"))]
        if len(entries) == 1 and entries[0].is_dir():
            here = entries[0]
            continue
        return here


def volume_from_upload(name: str, content: bytes) -> Volume:
    """Read an uploaded volume: NIfTI / NRRD / MHA file, or a zip of one DICOM series (or one such file).

    Errors name the uploaded file (not the temporary copy).
    """
    try:
        return _volume_from_upload(name, content)
    except InputError as exc:
        if exc.source is not None and "workbench-upload-" in exc.source:
            raise type(exc)(exc.problem, name) from exc
        raise


def _volume_from_upload(name: str, content: bytes) -> Volume:
    if len(content) == 0:
        raise InputError("the uploaded file is empty", name or "upload")
    if len(content) > MAX_UPLOAD_BYTES:
        raise InputError(f"the upload has {len(content)} bytes, more than {MAX_UPLOAD_BYTES}", name)
    suffix = _suffix(name)
    if suffix not in VOLUME_SUFFIXES:
        raise FormatError(f"unsupported volume type {suffix!r} (use {', '.join(VOLUME_SUFFIXES)})", name)
    with tempfile.TemporaryDirectory(prefix="workbench-upload-") as tmp:
        tmpdir = Path(tmp)
        os.chmod(tmpdir, 0o700)
        if suffix == ".zip":
            try:
                zf = zipfile.ZipFile(io.BytesIO(content))
            except zipfile.BadZipFile as exc:
                raise FormatError(f"not a valid zip archive ({exc})", name) from exc
            with zf:
                _safe_extract(zf, tmpdir / "x")
            root = _dicom_root(tmpdir / "x")
            files = [p for p in root.iterdir() if p.is_file()]
            single = [p for p in files if _suffix(p.name) in VOLUME_SUFFIXES and _suffix(p.name) != ".zip"]
            target = single[0] if len(files) == 1 and single else root
            return read_volume_path(target)
        path = tmpdir / ("upload" + suffix)
        path.write_bytes(content)
        return read_volume_path(path)


def surface_from_upload(name: str, content: bytes) -> tuple[Any, Any]:
    """Read an uploaded surface (STL / PLY / OBJ, mm) -> (vertices (n, 3), faces (m, 3))."""
    from workbench.imaging.io import read_surface

    suffix = _suffix(name)
    if suffix not in SURFACE_SUFFIXES:
        raise FormatError(f"unsupported surface type {suffix!r} (use {', '.join(SURFACE_SUFFIXES)})", name)
    if not content:
        raise InputError("the uploaded file is empty", name)
    with tempfile.TemporaryDirectory(prefix="workbench-upload-") as tmp:
        path = Path(tmp) / ("surface" + suffix)
        path.write_bytes(content)
        return read_surface(path)


@dataclass(frozen=True)
class Example:
    """A cohort subject offered as a built-in example (paths resolved)."""

    id: str
    group: str
    image: Path
    labels: Path | None
    surface: Path | None


def cohort_examples(cohort_dir: StrPath) -> list[Example]:
    """The subjects of a generated cohort folder (empty list when the folder has no cohort.json)."""
    d = Path(cohort_dir)
    if not (d / "cohort.json").is_file():
        return []
    from workbench.imaging.phantom import load_cohort

    out = []
    for e in load_cohort(d):
        out.append(
            Example(
                str(e.id),
                str(e.group),
                Path(e.image),
                Path(e.labels) if getattr(e, "labels", None) else None,
                Path(e.surface) if getattr(e, "surface", None) else None,
            )
        )
    return out


def load_example_target(example: Example) -> tuple[Volume, GroundTruth]:
    """The example's image and its ground truth (labels and surface) for the metrics panel."""
    from workbench.imaging.io import read_surface, read_volume

    image = read_volume(example.image)
    truth = GroundTruth()
    if example.labels is not None and example.labels.exists():
        truth.labels = read_volume(example.labels)
    if example.surface is not None and example.surface.exists():
        truth.vertices, truth.faces = read_surface(example.surface)
    return image, truth


def source_from_example(example: Example, n_vertices: int = 2502) -> Any:
    """A source model (image + template surface remeshed to ``n_vertices``) from a cohort subject."""
    from workbench.segmentation import SourceModel

    if example.surface is None:
        raise InputError("this cohort subject has no surface", example.id)
    return SourceModel.from_files(example.image, example.surface, n_vertices=n_vertices)


def source_from_paths(image: StrPath, surface: StrPath, n_vertices: int = 2502) -> Any:
    """A source model from an image file (or DICOM folder) and a surface file, remeshed to ``n_vertices``."""
    from workbench.segmentation import SourceModel

    for p, what in ((image, "source image"), (surface, "source surface")):
        if not str(p).strip():
            raise InputError("no path given", what)
        if not Path(p).expanduser().exists():
            raise InputError("no such file or folder", str(p))
    return SourceModel.from_files(Path(image).expanduser(), Path(surface).expanduser(), n_vertices=n_vertices)


def keep_volume(volume: Volume, folder: StrPath, stem: str) -> Path:
    """Write an uploaded volume into ``folder`` (NIfTI) so that sessions refer to a file; returns the path."""
    from workbench.imaging.io import write_volume

    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{_stem(stem)}.nii.gz"
    write_volume(volume, path)
    return path


def keep_surface(vertices: Any, faces: Any, folder: StrPath, stem: str) -> Path:
    """Write an uploaded surface into ``folder`` (PLY); returns the path."""
    from workbench.imaging.io import write_surface

    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{_stem(stem)}.ply"
    write_surface(vertices, faces, path)
    return path


def _stem(name: str) -> str:
    base = Path(name).name
    for s in (".nii.gz", *VOLUME_SUFFIXES, *SURFACE_SUFFIXES):
        if base.lower().endswith(s):
            base = base[: -len(s)]
            break
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in base)
    return safe or "upload"


def attach_cohort_prior(source: Any, examples: list[Example], exclude: set[str], cache_dir: StrPath,
                        appearance: dict[str, Any] | None = None, size_group: str | None = None) -> int:
    """Gives ``source`` (a ``SourceModel``) a statistical shape prior built from the surfaces of the cohort
    ``examples`` whose ids are not in ``exclude`` (the target's and the source's own). The prior is saved
    under ``cache_dir`` (correspondences are kept there too) and recorded in the source's origin, so
    sessions replay with it. With ``appearance`` (profile settings: feature, blur_sigma_mm, length,
    spacing_mm) it also holds the mean profiles of those subjects' images and the source's
    (:mod:`~workbench.segmentation.appearance`). ``size_group``: the template takes the typical size of
    the source and that group's subjects only (the evaluation protocol's "cohort" scope). Returns the
    number of shapes (0 = too few subjects, no prior)."""
    from workbench.imaging.io import read_surface, read_volume
    from workbench.segmentation.shape_prior import build_prior

    train = [e for e in examples if e.id not in exclude and e.surface is not None and e.surface.exists()]
    if not train:
        return 0
    surfaces = []
    for e in train:
        v, f = read_surface(e.surface)  # type: ignore[arg-type]
        surfaces.append((np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)))
    images = [read_volume(e.image) for e in train] if appearance is not None else None
    size_from = None if size_group is None else [e.group == size_group for e in train]
    prior = build_prior(source.vertices, source.faces, surfaces, cache_dir=Path(cache_dir) / "correspondences",
                        size_from=size_from, images=images, source_image=source.image if images is not None else None,
                        appearance=appearance)
    source.check_prior(prior)
    path = prior.save(Path(cache_dir) / f"prior-{prior.sha256()[:16]}.npz")
    source.prior = prior
    source.origin = {**(source.origin or {}), "prior": {"path": str(path.resolve())}}
    return len(train) + 1
