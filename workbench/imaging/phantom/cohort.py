"""Writing and reading a generated cohort.

Layout of ``out_dir`` (see ``notes: CONTRACTS``)::

    cohort.json            {"format": "workbench.cohort", "version": 1, "seed": S, "subjects": [...]}
    M01/image.nii.gz       isotropic reconstruction, float32
    M01/labels.nii.gz      uint8, 1 = tongue
    M01/labels_mandible.nii.gz, labels_hyoid.nii.gz, labels_airway.nii.gz
                           uint8, 1 = that structure (cohorts written before these labels lack them)
    M01/tongue.ply         watertight ground-truth surface (mm, outward normals)
    M01/subject.json       the subject's parameters and facts
    ...

The cohort is written into a temporary folder next to ``out_dir`` and swapped into place when complete
(:func:`workbench.outputs.output_folder`), so a failure or a kill leaves no partial cohort behind, a
previous cohort at ``out_dir`` stays intact until the new one is whole, a folder holding files the
cohort did not write is refused unless ``force``, and temporary folders of killed runs are removed by
the next run.
"""

from __future__ import annotations

import contextlib
import gzip
import json
import logging
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from workbench.errors import FormatError, InputError
from workbench.imaging.phantom.structures import STRUCTURES
from workbench.imaging.phantom.subject import (
    DEFAULT_FOV_MM,
    GENERATOR_VERSION,
    IN_PLANE_MM,
    PhantomSubject,
    generate_subject,
)
from workbench.imaging.volume import Volume
from workbench.outputs import output_folder
from workbench.types import StrPath

log = logging.getLogger(__name__)

COHORT_FORMAT = "workbench.cohort"
COHORT_VERSION = 1


@dataclass(frozen=True)
class CohortEntry:
    """One subject of a cohort on disk (paths resolved). ``structures``: (name, label map path) pairs of
    the other labelled structures (:data:`~workbench.imaging.phantom.structures.STRUCTURES`); empty for a
    cohort written before they were labelled."""

    id: str
    group: str
    image: Path
    labels: Path
    surface: Path
    description: Path
    structures: tuple[tuple[str, Path], ...] = field(default=())

    def load_description(self) -> dict[str, Any]:
        return json.loads(self.description.read_text())

    def structure_labels(self, name: str) -> Path | None:
        """The label map of structure ``name`` ("tongue" gives ``labels``); None when not written."""
        if name == "tongue":
            return self.labels
        return dict(self.structures).get(name)


def subject_ids(n_subjects: int) -> list[tuple[str, str]]:
    """(id, group) pairs: ceil(n/2) males M01.., then floor(n/2) females F01.."""
    n_m = (n_subjects + 1) // 2
    n_f = n_subjects // 2
    return [(f"M{i:02d}", "male") for i in range(1, n_m + 1)] + [(f"F{i:02d}", "female") for i in range(1, n_f + 1)]


def subject_seed(cohort_seed: int, subject_id: str) -> int:
    """The seed of one subject, from the cohort's seed and the subject's id (independent of cohort size)."""
    group_code = {"M": 0, "F": 1}[subject_id[0]]
    return int(np.random.SeedSequence([int(cohort_seed), group_code, int(subject_id[1:])]).generate_state(1)[0])


# --- file writers (deterministic bytes) -------------------------------------------------------------
def save_volume(volume: Volume, path: Path) -> None:
    """Writes ``volume`` as NIfTI-1 (.nii.gz), byte-for-byte reproducible (through the workbench's
    ``volume_writers`` when installed; else directly, with a gzip header without a time stamp)."""
    try:
        from workbench.imaging.io import write_volume
        from workbench.registry import registry

        if registry().plugins("volume_writers"):
            write_volume(volume, path)
            return
    except ImportError:
        pass
    import nibabel as nib

    data = volume.data
    img = nib.Nifti1Image(data, volume.affine)
    img.header.set_xyzt_units("mm")
    img.set_qform(volume.affine, code=1)
    img.set_sform(volume.affine, code=1)
    if data.dtype == np.uint8:
        img.header.set_intent("label")
    raw = img.to_bytes()
    with open(path, "wb") as fh, gzip.GzipFile(fileobj=fh, mode="wb", compresslevel=1, mtime=0, filename="") as gz:
        gz.write(raw)


def save_surface(vertices: np.ndarray, faces: np.ndarray, path: Path) -> None:
    """Writes a binary PLY surface (mm)."""
    try:
        from workbench.imaging.io import write_surface
        from workbench.registry import registry

        if registry().plugins("mesh_writers"):
            write_surface(vertices, faces, path)
            return
    except ImportError:
        pass
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    payload = mesh.export(file_type="ply")
    path.write_bytes(payload if isinstance(payload, bytes) else str(payload).encode())


def _write_json(obj: Any, path: Path) -> None:
    path.write_text(json.dumps(obj, indent=1, sort_keys=False) + "\n")


def structure_file(name: str) -> str:
    """File name of a structure's label map in a subject folder ("labels_mandible.nii.gz")."""
    return "labels.nii.gz" if name == "tongue" else f"labels_{name}.nii.gz"


def write_subject(subject: PhantomSubject, folder: Path, tissues: bool = False,
                  structures: bool = False) -> dict[str, str]:
    """Writes one subject's files into ``folder`` (created); returns its cohort.json entry (relative paths).

    structures: also the label maps of the mandible, the hyoid and the airway (:func:`structure_file`;
    entry keys "labels_mandible", ...)."""
    folder.mkdir(parents=True, exist_ok=True)
    save_volume(subject.image, folder / "image.nii.gz")
    save_volume(subject.labels, folder / "labels.nii.gz")
    save_surface(subject.tongue_vertices, subject.tongue_faces, folder / "tongue.ply")
    if tissues:
        save_volume(subject.tissues, folder / "tissues.nii.gz")
    _write_json(subject.description, folder / "subject.json")
    sid = subject.subject_id
    entry = {"id": sid, "group": subject.group, "image": f"{sid}/image.nii.gz", "labels": f"{sid}/labels.nii.gz",
             "surface": f"{sid}/tongue.ply", "description": f"{sid}/subject.json"}
    if tissues:
        entry["tissues"] = f"{sid}/tissues.nii.gz"
    if structures:
        for name in STRUCTURES:
            if name in subject.structures:
                save_volume(subject.structures[name], folder / structure_file(name))
                entry[f"labels_{name}"] = f"{sid}/{structure_file(name)}"
    return entry


def _make_subject(args: tuple[str, str, str, int, dict[str, Any], bool]) -> dict[str, str]:
    tmp, sid, group, seed, options, tissues = args
    subject = generate_subject(sid, group, seed, **options)
    return write_subject(subject, Path(tmp) / sid, tissues, structures=True)


# --- cohort -----------------------------------------------------------------------------------------
def cohort_files(folder: Path) -> set[str] | None:
    """Relative paths of the files a cohort run wrote into ``folder`` (from its cohort.json; the
    subject folders too), or None when ``folder`` holds no readable cohort.json."""
    from workbench.outputs import MANIFEST

    try:
        data = json.loads((folder / "cohort.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != COHORT_FORMAT or not isinstance(data.get("subjects"), list):
        return None
    known = {"cohort.json", MANIFEST}
    for entry in data["subjects"]:
        if not isinstance(entry, dict):
            continue
        for key, value in entry.items():
            if key not in ("id", "group") and isinstance(value, str):
                rel = PurePosixPath(value)
                known.update(str(PurePosixPath(*rel.parts[:i])) for i in range(1, len(rel.parts) + 1))
    return known


def _foreign_files(out: Path) -> list[str]:
    """Files and folders in ``out`` that no cohort run wrote (all of them when there is no cohort.json)."""
    known = cohort_files(out)
    found = sorted(p.relative_to(out).as_posix() for p in out.rglob("*"))
    if known is None:
        return [f for f in found if "/" not in f]
    return [f for f in found if f not in known]


def _top_level_names(folder: Path) -> set[str] | None:
    known = cohort_files(folder)
    return None if known is None else {k for k in known if "/" not in k}


def _check_out_dir(out: Path, force: bool = False) -> None:
    parent = out.parent
    if not parent.is_dir():
        raise InputError("the parent folder of the output does not exist", out)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError("the output folder's parent is not writable", out)
    if out.exists():
        if not out.is_dir():
            raise InputError("the output exists and is not a folder", out)
        foreign = [] if force else _foreign_files(out)
        if foreign:
            shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
            what = ("holds no cohort.json" if cohort_files(out) is None
                    else "holds files the cohort did not write")
            raise InputError(f"the output folder is not empty and {what} ({shown}); refusing to replace it "
                             "(use --force, or choose another folder)", out)
        if not os.access(out, os.W_OK):
            raise InputError("the existing output folder is not writable", out)


def write_cohort(out_dir: StrPath, n_subjects: int = 18, seed: int = 0, workers: int | None = None, *,
                 spacing: float = IN_PLANE_MM, fov_mm: tuple[float, float, float] = DEFAULT_FOV_MM,
                 recon_iterations: int = 2, tissues: bool = False, hard: bool = False,
                 force: bool = False) -> Path:
    """Generates ``n_subjects`` subjects (half male, half female) and writes them to ``out_dir``; returns it.

    workers: processes (default: the machine's CPU count, at most n_subjects; 1 = in this process).
    spacing, fov_mm, recon_iterations: see :func:`generate_subject`. tissues: also write each subject's
    tissue map (tissues.nii.gz). Each subject also gets the label maps of the mandible, the hyoid and
    the airway (labels_mandible.nii.gz, ...; :mod:`workbench.imaging.phantom.structures`). hard: the hard cohort (no shared frame, own fields of view, some single
    anisotropic stacks, some T1-like; see :func:`generate_subject`), recorded in cohort.json. An existing
    cohort at ``out_dir`` is replaced only once the new one is complete (see :mod:`workbench.outputs` for
    the swap); a folder holding files a cohort run did not write is refused unless ``force``. Temporary
    folders of earlier killed runs are removed.
    """
    if isinstance(n_subjects, bool) or not isinstance(n_subjects, (int, np.integer)) or n_subjects < 1:
        raise InputError(f"the number of subjects must be a positive integer, got {n_subjects!r}", "n_subjects")
    if n_subjects > 198:
        raise InputError(f"at most 198 subjects (ids M01..M99, F01..F99), got {n_subjects}", "n_subjects")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}", "seed")
    if workers is not None and (not isinstance(workers, (int, np.integer)) or workers < 1):
        raise InputError(f"workers must be a positive integer, got {workers!r}", "workers")
    out = Path(out_dir).expanduser().absolute()
    _check_out_dir(out, force)
    n_workers = min(int(workers or os.cpu_count() or 1), int(n_subjects))
    fov = [float(v) for v in fov_mm]
    options: dict[str, Any] = {"spacing": float(spacing), "fov_mm": tuple(fov),
                               "recon_iterations": int(recon_iterations)}
    if hard:
        options["hard"] = True
    ids = subject_ids(int(n_subjects))
    dest = output_folder(out, [sid for sid, _ in ids] + ["cohort.json"], force=force, command="phantom cohort",
                         previous=_top_level_names)
    with dest as folder:
        tmp = folder.path
        assert tmp is not None
        jobs = [(str(tmp), sid, group, subject_seed(seed, sid), options, tissues) for sid, group in ids]
        if n_workers == 1:
            entries = [_make_subject(j) for j in jobs]
        else:
            # "spawn": safe even when the caller runs threads (a server), unlike "fork"
            with ProcessPoolExecutor(max_workers=n_workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                entries = list(pool.map(_make_subject, jobs))
        for sid, _ in ids:
            folder.written(sid)
        cohort = {"format": COHORT_FORMAT, "version": COHORT_VERSION, "seed": int(seed),
                  "generator": {"version": GENERATOR_VERSION, "spacing_mm": options["spacing"], "fov_mm": fov,
                                "recon_iterations": options["recon_iterations"],
                                **({"hard": True} if hard else {})},
                  "subjects": entries}
        _write_json(cohort, folder.file("cohort.json"))
        folder.written("cohort.json")
    with contextlib.suppress(OSError):
        os.chmod(out, 0o755)
    log.info("wrote %d subjects to %s", n_subjects, out)
    return out


def load_cohort(cohort_dir: StrPath) -> list[CohortEntry]:
    """Reads ``cohort_dir/cohort.json``; returns the subjects with resolved paths (checked to exist)."""
    folder = Path(cohort_dir).expanduser().absolute()
    index = folder / "cohort.json"
    if not index.is_file():
        raise InputError("no cohort.json in this folder (make one with `workbench phantom cohort`)", folder)
    try:
        data = json.loads(index.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FormatError(f"not valid JSON ({exc})", index) from None
    if not isinstance(data, dict) or data.get("format") != COHORT_FORMAT:
        raise FormatError(f"not a cohort file (format must be {COHORT_FORMAT!r})", index)
    if data.get("version") != COHORT_VERSION:
        raise FormatError(f"unsupported cohort version {data.get('version')!r} (this workbench reads "
                          f"{COHORT_VERSION})", index)
    entries = []
    for s in data.get("subjects", []):
        try:
            extra = tuple((name, folder / s[f"labels_{name}"]) for name in STRUCTURES
                          if isinstance(s.get(f"labels_{name}"), str))
            e = CohortEntry(id=str(s["id"]), group=str(s["group"]), image=folder / s["image"],
                            labels=folder / s["labels"], surface=folder / s["surface"],
                            description=folder / s["description"], structures=extra)
        except (KeyError, TypeError) as exc:
            raise FormatError(f"subject entry {s!r} lacks {exc}", index) from None
        for p in (e.image, e.labels, e.surface, e.description, *(q for _, q in e.structures)):
            if not p.is_file():
                raise InputError(f"subject {e.id}: missing file {p.name}", p)
        entries.append(e)
    return entries


def cohort_entry(cohort_dir: StrPath, subject_id: str) -> CohortEntry:
    """The entry of ``subject_id`` in the cohort at ``cohort_dir``."""
    for e in load_cohort(cohort_dir):
        if e.id == subject_id:
            return e
    ids = ", ".join(e.id for e in load_cohort(cohort_dir))
    raise InputError(f"no subject {subject_id!r} in the cohort (subjects: {ids})", "subject")


def read_nifti(path: Path) -> Volume:
    """Reads a NIfTI file written by :func:`save_volume` (through the workbench's readers when installed)."""
    try:
        from workbench.imaging.io import read_volume
        from workbench.registry import registry

        if registry().plugins("volume_readers"):
            return read_volume(path)
    except ImportError:
        pass
    import nibabel as nib

    try:
        img: Any = nib.load(str(path))
        data = np.asarray(img.dataobj)
    except Exception as exc:
        raise FormatError(f"cannot read NIfTI ({exc})", path) from None
    return Volume(data, img.affine, {"source_format": "nifti"})


__all__ = ["CohortEntry", "cohort_entry", "load_cohort", "read_nifti", "save_volume", "structure_file", "subject_ids",
           "subject_seed", "write_cohort"]
