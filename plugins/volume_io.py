"""Built-in volume readers (NIfTI, DICOM series, NRRD, MetaImage) and the NIfTI writer.

Every reader returns a :class:`~workbench.imaging.volume.Volume` in world RAS+ millimetres with
``data[i, j, k]`` in the file's own index order, and raises :class:`~workbench.errors.FormatError`
(unreadable file) or :class:`~workbench.errors.InputError` (readable but not a usable 3D image) naming
the file and the problem.
"""

from __future__ import annotations

import gzip
import io
import json
import logging
import re
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import SimpleITK as sitk

from workbench.errors import FormatError, InputError
from workbench.imaging.volume import Volume

log = logging.getLogger(__name__)

_LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])
_META_PREFIX = "workbench-metadata:"
#: Metadata keys containing any of these are never written (a guard against identifying fields).
_IDENTIFYING_KEY_PARTS = ("patient", "uid", "date", "birth", "institution", "physician", "operator", "accession", "address")


def _drop_identifying(meta: dict[str, Any]) -> dict[str, Any]:
    """``meta`` without keys that look identifying (see ``_IDENTIFYING_KEY_PARTS``)."""
    return {
        k: v
        for k, v in meta.items()
        if not any(part in str(k).lower() for part in _IDENTIFYING_KEY_PARTS) and str(k).lower() not in ("id", "name")
    }


def _to_3d(data: np.ndarray, path: Path) -> np.ndarray:
    """Drops trailing singleton axes beyond the third; InputError for 2D, 4D+ or single-slice data."""
    shape = data.shape
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim > 3:
        raise InputError(
            f"the image is {len(shape)}D with shape {' x '.join(map(str, shape))}; a 3D volume is needed "
            "(extract one volume of the series first)",
            path,
        )
    if data.ndim < 3 or min(data.shape) < 2:
        raise InputError(
            f"the image is 2D (shape {' x '.join(map(str, shape))}); a 3D volume with at least 2 voxels along "
            "each axis is needed",
            path,
        )
    return data


def make_volume(data: np.ndarray, affine: np.ndarray, metadata: dict[str, Any], path: Path) -> Volume:
    """Builds a Volume from reader output, naming ``path`` in every error (NaNs, bad affine, not 3D)."""
    data = _to_3d(np.asarray(data), path)
    if data.dtype.kind not in "biuf":
        raise InputError(f"unsupported voxel type {data.dtype}", path)
    if data.dtype.kind == "f":
        bad = ~np.isfinite(data)
        if bad.any():
            first = tuple(int(v) for v in np.argwhere(bad)[0])
            raise InputError(f"{int(bad.sum())} voxel(s) are NaN or infinite (first at index {first})", path)
    if data.dtype == np.bool_:
        data = data.astype(np.uint8)
    try:
        return Volume(data, np.asarray(affine, dtype=np.float64), metadata)
    except InputError as exc:
        raise InputError(exc.problem, path) from exc


def _wrap_errors(path: Path, what: str, exc: Exception) -> FormatError:
    return FormatError(f"cannot read as {what}: corrupt or truncated file ({type(exc).__name__}: {exc})", path)


# --- NIfTI ------------------------------------------------------------------------------------------
#: most bytes one byte of deflate-compressed data can expand to (the format's limit is about 1032)
_DEFLATE_MAX_RATIO = 1100


def _nifti_header_sizes(head: bytes) -> tuple[list[int], int, int, bool] | None:
    """(dims, bytes per voxel, data offset, scaled) from the first 540 bytes of a NIfTI-1/2 file, or None
    when they are not a NIfTI header (nibabel then says what is wrong)."""
    import struct

    if len(head) < 348:
        return None
    for end in "<>":
        if struct.unpack(end + "i", head[:4])[0] == 348 and head[344:347] in (b"n+1", b"ni1"):
            ndim, *dims = struct.unpack(end + "8h", head[40:56])
            bitpix = struct.unpack(end + "h", head[72:74])[0]
            offset = int(struct.unpack(end + "f", head[108:112])[0]) if head[344:347] == b"n+1" else 0
            slope, inter = struct.unpack(end + "2f", head[112:120])
            break
        if len(head) >= 540 and struct.unpack(end + "i", head[:4])[0] == 540 and head[4:8] == b"n+2\x00":
            bitpix = struct.unpack(end + "h", head[14:16])[0]
            ndim, *dims = struct.unpack(end + "8q", head[16:80])
            offset = struct.unpack(end + "q", head[168:176])[0]
            slope, inter = struct.unpack(end + "2d", head[176:192])
            break
    else:
        return None
    if not 1 <= ndim <= 7:
        return None
    scaled = (slope not in (0.0, 1.0) and np.isfinite(slope)) or (inter != 0.0 and np.isfinite(inter))
    return [int(d) for d in dims[:ndim]], max(1, int(bitpix) // 8), max(0, int(offset)), bool(scaled)


def check_nifti_size(path: Path, head: bytes | None = None, data_bytes: int | None = None,
                     compressed: bool | None = None) -> None:
    """Refuses a NIfTI file whose header claims more voxel data than the file holds, or than this
    machine's memory allows (:func:`workbench.memory.check_allocation`), before anything is allocated.

    head: the file's first (decompressed) 540 bytes; data_bytes: the decompressed size when known;
    compressed: whether the file is gzip-compressed (default: by its suffix).
    """
    from workbench.memory import check_allocation, human_bytes

    if compressed is None:
        compressed = path.name.lower().endswith(".gz")
    size = path.stat().st_size
    if head is None:
        try:
            opener: Any = gzip.open if compressed else open
            with opener(path, "rb") as fh:
                head = fh.read(540)
        except (OSError, EOFError, zlib.error):
            return  # unreadable: nibabel's own error names the problem
    sizes = _nifti_header_sizes(head)
    if sizes is None:
        return
    dims, item, offset, scaled = sizes
    if any(d < 0 for d in dims):
        raise FormatError(f"the header's dimensions {dims} are negative", path)
    n_voxels = float(np.prod(np.asarray(dims, dtype=np.float64)))
    need = n_voxels * item + offset
    shape = " x ".join(str(d) for d in dims)
    if data_bytes is None and not compressed:
        data_bytes = size
    if data_bytes is not None and need > data_bytes:
        raise FormatError(f"the header claims {shape} voxels ({human_bytes(need)} with the header), but the file "
                          f"holds only {human_bytes(data_bytes)}: corrupt or truncated", path)
    if compressed and data_bytes is None and need > size * _DEFLATE_MAX_RATIO:
        raise FormatError(f"the header claims {shape} voxels ({human_bytes(need)}), more than the "
                          f"{human_bytes(size)} compressed file can hold: corrupt or truncated", path)
    check_allocation(n_voxels, max(item, 8) if scaled else item, f"the image's {shape} voxels", str(path))


#: bytes per value of the NRRD type names (without "signed"/"unsigned", "_t" and spaces)
_NRRD_ITEM_BYTES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "shortint": 2, "ushort": 2,
                    "int16": 2, "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4,
                    "longlong": 8, "longlongint": 8, "ulonglong": 8, "int64": 8, "uint64": 8, "double": 8}


def _check_nrrd_size(path: Path, header: dict[str, Any]) -> None:
    """Refuses an NRRD header whose sizes and type need more memory than this machine allows."""
    from workbench.memory import check_allocation

    sizes = np.asarray(header.get("sizes", []), dtype=np.float64).reshape(-1)
    word = re.sub(r"unsigned|signed|_t|\s", "", str(header.get("type", "")).lower())
    item = _NRRD_ITEM_BYTES.get(word, 8)  # an unusual spelling: bound by the widest type
    if sizes.size and np.all(np.isfinite(sizes)):
        check_allocation(float(np.prod(sizes)), item, f"the image's {' x '.join(str(int(v)) for v in sizes)} voxels",
                         str(path))


class NiftiReader:
    """NIfTI-1/2 (.nii, .nii.gz) via nibabel; affine from the sform, else the qform, else pixdim.

    Files whose spatial unit is metres or microns are converted to mm; "unknown" is taken as mm.
    """

    name = "nifti"
    suffixes = (".nii", ".nii.gz")

    def can_read(self, path: Path) -> bool:
        try:
            opener = gzip.open if Path(path).name.lower().endswith(".gz") else open
            with opener(path, "rb") as fh:
                head = fh.read(540)
        except OSError:
            return False
        return (len(head) >= 348 and head[344:347] in (b"n+1", b"ni1")) or head[4:8] == b"n+2\x00"

    def read(self, path: Path, **options: Any) -> Volume:
        import nibabel as nib

        path = Path(path)
        if options.get("series") is not None:
            raise InputError("series= applies to DICOM folders only", "series")
        try:
            if path.name.lower().endswith(self.suffixes):
                check_nifti_size(path)
                img = nib.load(str(path), mmap=False)
            else:  # recognised by content: read through memory, nibabel insists on the suffix
                raw = path.read_bytes()
                if raw[:2] == b"\x1f\x8b":
                    with gzip.GzipFile(fileobj=io.BytesIO(raw)) as gz:
                        check_nifti_size(path, gz.read(540), compressed=True)
                    raw = gzip.decompress(raw)
                check_nifti_size(path, raw[:540], len(raw))
                cls = nib.Nifti2Image if raw[4:8] == b"n+2\x00" else nib.Nifti1Image
                img = cls.from_bytes(raw)
            if not isinstance(img, nib.Nifti1Image | nib.Nifti2Image):
                raise FormatError(f"not a NIfTI image ({type(img).__name__})", path)
            hdr = img.header
            sform_code = int(hdr["sform_code"])
            qform_code = int(hdr["qform_code"])
            data = np.asanyarray(img.dataobj)
            affine = np.asarray(img.affine, dtype=np.float64)
            meta_ext = [e for e in hdr.extensions if e.get_code() == 6]
            intent = hdr.get_intent()[0]
            unit = hdr.get_xyzt_units()[0]
        except (FormatError, InputError):
            raise
        except Exception as exc:
            raise _wrap_errors(path, "NIfTI", exc) from exc
        meta: dict[str, Any] = {}
        for ext in meta_ext:
            content = ext.get_content()
            text = content.decode("utf-8", "replace") if isinstance(content, bytes) else str(content)
            if text.startswith(_META_PREFIX):
                try:
                    loaded = json.loads(text[len(_META_PREFIX):])
                except ValueError:
                    continue
                if isinstance(loaded, dict):
                    meta.update(_drop_identifying(loaded))
        scale = {"meter": 1000.0, "micron": 1e-3}.get(unit, 1.0)
        if scale != 1.0:  # world coordinates in mm, whatever the file's spatial unit
            affine = affine.copy()
            affine[:3, :] *= scale
        meta["source_format"] = "nifti"
        if intent == "label":
            meta["kind"] = "labels"
        meta["affine_source"] = "sform" if sform_code > 0 else "qform" if qform_code > 0 else "pixdim"
        return make_volume(data, affine, meta, path)


def _nifti_dtype(volume: Volume, path: Path) -> np.ndarray:
    data = volume.data
    labels = volume.metadata.get("kind") == "labels" or data.dtype in (np.bool_, np.uint8)
    if labels:
        if data.dtype.kind == "f" and not np.all(data == np.round(data)):
            raise InputError("a label map must hold integers 0..255", path)
        if data.min() < 0 or data.max() > 255:
            raise InputError(f"a label map must hold integers 0..255, found {data.min()}..{data.max()}", path)
        return data.astype(np.uint8)
    if data.dtype.kind in "iu" and data.dtype.itemsize == 8:
        lo, hi = int(data.min()), int(data.max())
        for t in (np.int16, np.int32):
            if np.iinfo(t).min <= lo and hi <= np.iinfo(t).max:
                return data.astype(t)
        raise InputError(f"integer values {lo}..{hi} do not fit in 32 bits", path)
    if data.dtype == np.float16:
        return data.astype(np.float32)
    return data


class NiftiWriter:
    """Writes NIfTI-1 (.nii or gzipped .nii.gz) with sform = qform = the volume's affine (code 1, mm).

    Label maps (``metadata["kind"] == "labels"`` or bool / uint8 data) are stored as uint8. The
    volume's metadata is kept as a JSON comment extension, except keys that look identifying
    (patient, uid, date, birth, institution, ...; see ``_IDENTIFYING_KEY_PARTS``).
    """

    name = "nifti"
    suffixes = (".nii", ".nii.gz")

    def write(self, volume: Volume, path: Path) -> None:
        import nibabel as nib

        from workbench.imaging.io import atomic_output

        path = Path(path)
        if not path.name.lower().endswith(self.suffixes):
            raise InputError("a NIfTI file name must end in .nii or .nii.gz", path)
        data = _nifti_dtype(volume, path)
        img = nib.Nifti1Image(data, volume.affine)
        img.set_sform(volume.affine, code=1)
        img.set_qform(volume.affine, code=1)
        img.header.set_xyzt_units(xyz="mm")
        img.header.set_data_dtype(data.dtype)
        if data.dtype == np.uint8 and (volume.metadata.get("kind") == "labels" or volume.data.dtype == np.bool_):
            img.header.set_intent("label")
        meta = _drop_identifying(
            {k: v for k, v in volume.metadata.items() if k not in ("source_format", "affine_source")}
        )
        if meta:
            text = _META_PREFIX + json.dumps(meta, default=str, sort_keys=True)
            img.header.extensions.append(nib.nifti1.Nifti1Extension(6, text.encode("utf-8")))
        with atomic_output(path) as tmp:
            nib.save(img, str(tmp))


# --- DICOM -----------------------------------------------------------------------------------------
class DicomReader:
    """A DICOM series from a folder (see :mod:`workbench.imaging.dicom`); ``series=`` chooses one."""

    name = "dicom"
    suffixes = ("/", ".dcm")

    def can_read(self, path: Path) -> bool:
        return Path(path).is_dir()

    def read(self, path: Path, **options: Any) -> Volume:
        from workbench.imaging.dicom import read_dicom_series

        path = Path(path)
        if path.is_file():
            raise InputError("a DICOM volume is read from the folder holding its series, not from one file", path)
        return read_dicom_series(path, series=options.get("series"))


# --- NRRD ------------------------------------------------------------------------------------------
#: NRRD anatomical spaces -> (4, 4) matrix from that space to RAS+.
_NRRD_SPACES = {
    "right-anterior-superior": np.eye(4),
    "ras": np.eye(4),
    "left-anterior-superior": np.diag([-1.0, 1.0, 1.0, 1.0]),
    "las": np.diag([-1.0, 1.0, 1.0, 1.0]),
    "left-posterior-superior": _LPS_TO_RAS,
    "lps": _LPS_TO_RAS,
}


class NrrdReader:
    """NRRD (.nrrd, attached or detached .nhdr) via pynrrd; space directions/origin, RAS/LAS/LPS spaces.

    Without a ``space`` field the image has no world frame: the axes are taken as RAS with the
    ``spacings`` field (1 mm where absent) and origin 0, and ``metadata["frame"]`` says so.
    """

    name = "nrrd"
    suffixes = (".nrrd", ".nhdr")

    def can_read(self, path: Path) -> bool:
        try:
            with open(path, "rb") as fh:
                return fh.read(4) == b"NRRD"
        except OSError:
            return False

    def read(self, path: Path, **options: Any) -> Volume:
        import nrrd

        path = Path(path)
        if options.get("series") is not None:
            raise InputError("series= applies to DICOM folders only", "series")
        try:
            _check_nrrd_size(path, nrrd.read_header(str(path)))
            data, header = nrrd.read(str(path), index_order="F")
        except (FormatError, InputError):
            raise
        except Exception as exc:
            raise _wrap_errors(path, "NRRD", exc) from exc
        data = np.asarray(data)
        ndim = data.ndim
        meta: dict[str, Any] = {"source_format": "nrrd"}
        space = str(header.get("space", "") or "").strip().lower()
        directions = header.get("space directions")
        if space or directions is not None:
            if space and space not in _NRRD_SPACES:
                raise FormatError(
                    f"unsupported NRRD space {space!r}; supported: right-anterior-superior, "
                    "left-anterior-superior, left-posterior-superior",
                    path,
                )
            if directions is None:
                raise FormatError("NRRD 'space' given without 'space directions'", path)
            directions = np.asarray(directions, dtype=np.float64)
            if directions.shape != (ndim, 3):
                raise FormatError(f"'space directions' of shape {directions.shape} for a {ndim}D, 3-space image", path)
            spatial = ~np.any(np.isnan(directions), axis=1)
            if int(spatial.sum()) != 3:
                raise InputError(f"the image has {int(spatial.sum())} spatial axes; a 3D volume is needed", path)
            nonspatial = np.flatnonzero(~spatial)
            for ax in nonspatial[::-1]:
                if data.shape[ax] != 1:
                    raise InputError(
                        f"the image is {ndim}D with shape {' x '.join(map(str, data.shape))} (a non-spatial axis of "
                        f"size {data.shape[ax]}); a 3D volume is needed",
                        path,
                    )
                data = np.take(data, 0, axis=int(ax))
            to_ras = _NRRD_SPACES.get(space or "ras", np.eye(4))
            origin = np.asarray(header.get("space origin", np.zeros(3)), dtype=np.float64)
            if origin.shape != (3,) or not np.all(np.isfinite(origin)):
                raise FormatError(f"bad 'space origin' {origin!r}", path)
            m = np.eye(4)
            m[:3, :3] = directions[spatial].T
            m[:3, 3] = origin
            affine = to_ras @ m
            meta["space"] = space or "unspecified"
        else:
            spacings = header.get("spacings")
            sp = np.ones(ndim) if spacings is None else np.asarray(spacings, dtype=np.float64)
            sp = np.where(np.isfinite(sp), sp, 1.0)
            if ndim > 3:
                data = _to_3d(data, path)
            affine = np.diag([*sp[:3], 1.0]) if len(sp) >= 3 else np.eye(4)
            meta["frame"] = "unknown (no NRRD space): axes taken as RAS"
        return make_volume(data, affine, meta, path)


# --- MetaImage -------------------------------------------------------------------------------------
def _metaimage_header(path: Path) -> tuple[dict[str, str], int]:
    """The ``Key = Value`` fields of a MetaImage header and the byte offset just past its
    ``ElementDataFile`` line (where LOCAL data start); FormatError for anything else."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read(1 << 16)
    except OSError as exc:
        raise FormatError(f"cannot open ({exc})", path) from exc
    line_re = re.compile(rb"\s*([A-Za-z_][A-Za-z0-9_]*)\s*[=:]\s*(.*?)\s*")
    fields: dict[str, str] = {}
    pos = 0
    while pos < len(raw) and len(fields) <= 200:
        end = raw.find(b"\n", pos)
        end = len(raw) if end < 0 else end
        line, pos = raw[pos:end].rstrip(b"\r"), end + 1
        if not line.strip():
            continue
        m = line_re.fullmatch(line)
        if m is None:
            raise FormatError(f"not a MetaImage header line: {line[:60]!r}", path)
        fields[m.group(1).decode("ascii")] = m.group(2).decode("utf-8", "replace")
        if m.group(1) == b"ElementDataFile":
            return fields, pos
    raise FormatError("MetaImage header without an ElementDataFile line (truncated or not MetaImage)", path)


def _sitk_reason(exc: Exception) -> str:
    """The last line of a SimpleITK error (its reason, without the C++ source location)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[-1] if lines else type(exc).__name__


class MetaImageReader:
    """MetaImage (.mha with attached data, .mhd + data file), read by SimpleITK.

    MetaImage positions are in LPS+ (the ITK convention); the volume's affine is their RAS+ form. Before
    SimpleITK reads the data, the header is checked here so that a damaged file gets a clear error: a
    missing ``ElementDataFile`` line or data file, a size that would not fit in memory, binary data shorter
    than the header announces, compressed data without their ``CompressedDataSize`` or that do not
    decompress to the announced size (SimpleITK itself would return such an image half empty).
    """

    name = "mha"
    suffixes = (".mha", ".mhd")

    def can_read(self, path: Path) -> bool:
        try:
            with open(path, "rb") as fh:
                head = fh.read(256)
        except OSError:
            return False
        return b"ObjectType" in head or b"NDims" in head

    def read(self, path: Path, **options: Any) -> Volume:
        path = Path(path)
        if options.get("series") is not None:
            raise InputError("series= applies to DICOM folders only", "series")
        fields, data_offset = _metaimage_header(path)
        reader = sitk.ImageFileReader()
        reader.SetFileName(str(path))
        reader.SetImageIO("MetaImageIO")
        try:
            reader.ReadImageInformation()
        except RuntimeError as exc:
            raise FormatError(f"not a readable MetaImage header ({_sitk_reason(exc)})", path) from None
        dims = [int(d) for d in reader.GetSize()]
        channels = int(reader.GetNumberOfComponents())
        item = sitk.GetArrayFromImage(sitk.Image([1] * len(dims), reader.GetPixelID(), channels)).itemsize
        from workbench.memory import check_allocation

        check_allocation(float(np.prod(np.asarray(dims, dtype=np.float64))) * channels, item,
                         f"the image's {' x '.join(map(str, dims))} voxels", str(path))
        self._check_data(path, fields, data_offset, int(np.prod(dims)) * channels * item, dims)
        try:
            img = reader.Execute()
        except RuntimeError as exc:
            raise FormatError(f"cannot read the image data ({_sitk_reason(exc)})", path) from None
        arr = sitk.GetArrayFromImage(img)  # (k, j, i[, channels])
        nd = img.GetDimension()
        data = np.moveaxis(arr, tuple(range(nd)), tuple(range(nd - 1, -1, -1)))
        if nd != 3:
            make_volume(data, np.eye(4), {}, path)  # raises the 2D / 4D error
        lps = np.eye(4)
        lps[:3, :3] = np.asarray(img.GetDirection(), dtype=np.float64).reshape(3, 3) * np.asarray(img.GetSpacing())
        lps[:3, 3] = img.GetOrigin()
        return make_volume(data, _LPS_TO_RAS @ lps, {"source_format": "metaimage", "reader": "SimpleITK"}, path)

    @staticmethod
    def _check_data(path: Path, fields: dict[str, str], data_offset: int, n_bytes: int, dims: list[int]) -> None:
        """FormatError when the binary data of one LOCAL or detached data file are missing, short, or do
        not decompress to the ``n_bytes`` the header announces (file lists and ASCII data: SimpleITK's)."""
        if fields.get("BinaryData", "True").strip().lower() != "true":
            return
        source = fields["ElementDataFile"].strip()
        if source.upper() == "LOCAL":
            data_path, skip = path, data_offset
        elif " " in source or "%" in source or source.upper().startswith("LIST"):
            return
        else:
            data_path = (path.parent / source).resolve()
            if not data_path.is_file():
                raise FormatError(f"its data file {source!r} does not exist", path)
            try:
                skip = max(int(fields.get("HeaderSize", "0").split()[0]), 0)
            except (ValueError, IndexError):
                raise FormatError(f"bad HeaderSize {fields.get('HeaderSize')!r}", path) from None
        compressed = fields.get("CompressedData", "False").strip().lower() == "true"
        try:
            if not compressed:
                held = data_path.stat().st_size - skip
                if held < n_bytes:
                    raise FormatError(f"truncated: the header announces {n_bytes} bytes of data "
                                      f"({' x '.join(map(str, dims))} {fields.get('ElementType', '').strip()}), "
                                      f"the file holds {held}", path)
                return
            if "CompressedDataSize" not in fields:  # SimpleITK would return the image half empty
                raise FormatError("compressed MetaImage data without a CompressedDataSize line", path)
            z = zlib.decompressobj()
            out = 0
            with open(data_path, "rb") as fh:
                fh.seek(skip)
                while out < n_bytes and (chunk := fh.read(1 << 20)):
                    out += len(z.decompress(chunk, n_bytes - out + 1))
                    while z.unconsumed_tail and out < n_bytes:
                        out += len(z.decompress(z.unconsumed_tail, n_bytes - out + 1))
            if out < n_bytes:
                raise FormatError(f"corrupt or truncated compressed data ({out} of {n_bytes} bytes)", path)
        except zlib.error as exc:
            raise FormatError(f"corrupt or truncated compressed data ({exc})", path) from None
        except OSError as exc:
            raise FormatError(f"cannot read the image data ({exc})", path) from None


NIFTI_READER = NiftiReader()
NIFTI_WRITER = NiftiWriter()
DICOM_READER = DicomReader()
NRRD_READER = NrrdReader()
MHA_READER = MetaImageReader()
