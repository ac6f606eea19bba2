"""Builders of small test inputs for the imaging tests: affines, analytic fields, DICOM series."""

from __future__ import annotations

from pathlib import Path

import numpy as np

IDENTIFYING = {
    "PatientName": "Doe^Jane",
    "PatientID": "PID-7734921",
    "PatientBirthDate": "19710403",
    "StudyDate": "20240229",
    "InstitutionName": "Secret Clinic",
    "ReferringPhysicianName": "Who^Doctor",
    "AccessionNumber": "ACC99812",
}


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation about ``axis`` by ``angle`` radians (Rodrigues)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def oblique_affine(spacing=(1.2, 0.9, 2.5), origin=(-20.0, 15.0, -30.0), angle=0.4) -> np.ndarray:
    """(4, 4) voxel-to-world affine with rotated axes and anisotropic spacing."""
    a = np.eye(4)
    a[:3, :3] = rotation([1.0, 2.0, 0.5], angle) @ np.diag(spacing)
    a[:3, 3] = origin
    return a


def linear_field(xyz: np.ndarray) -> np.ndarray:
    """f(x, y, z) = 3 + 0.5 x - 0.25 y + 0.75 z (world mm)."""
    xyz = np.asarray(xyz, dtype=float)
    return 3.0 + 0.5 * xyz[..., 0] - 0.25 * xyz[..., 1] + 0.75 * xyz[..., 2]


def voxel_centres(affine: np.ndarray, shape) -> np.ndarray:
    """(I, J, K, 3) world coordinates of the voxel centres."""
    idx = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), axis=-1).astype(float)
    return idx @ affine[:3, :3].T + affine[:3, 3]


def write_dicom_series(
    folder: Path,
    pixels: np.ndarray,
    *,
    row_cos=(1.0, 0.0, 0.0),
    col_cos=(0.0, 1.0, 0.0),
    pixel_spacing=(0.8, 0.6),
    positions: np.ndarray | None = None,
    slice_gap: float = 2.0,
    origin=(10.0, -20.0, 30.0),
    slope: float = 1.0,
    intercept: float = 0.0,
    series_uid: str | None = None,
    description: str = "T2 axial",
    series_number: int = 3,
    modality: str = "MR",
    prefix: str = "im",
    shuffle_seed: int | None = 0,
) -> list[Path]:
    """Writes ``pixels`` (n_slices, rows, cols) int16 as one DICOM file per slice; returns the paths.

    Slice s sits at ``positions[s]`` (LPS mm), by default ``origin + s * slice_gap * normal``. Files are
    named in a shuffled order so readers must sort by position. Identifying tags are filled in
    (:data:`IDENTIFYING`) so tests can check that they are dropped.
    """
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, MRImageStorage, generate_uid

    folder.mkdir(parents=True, exist_ok=True)
    n, rows, cols = pixels.shape
    rc, cc = np.asarray(row_cos, float), np.asarray(col_cos, float)
    normal = np.cross(rc, cc)
    if positions is None:
        positions = np.asarray(origin, float) + np.arange(n)[:, None] * slice_gap * normal
    series_uid = series_uid or generate_uid()
    study_uid = generate_uid()
    names = list(range(n))
    if shuffle_seed is not None:
        np.random.default_rng(shuffle_seed).shuffle(names)
    paths = []
    for s in range(n):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = MRImageStorage
        sop_uid = generate_uid()
        meta.MediaStorageSOPInstanceUID = sop_uid
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = Dataset()
        ds.file_meta = meta
        ds.SOPClassUID = MRImageStorage
        ds.SOPInstanceUID = sop_uid
        for k, v in IDENTIFYING.items():
            setattr(ds, k, v)
        ds.StudyInstanceUID = study_uid
        ds.SeriesInstanceUID = series_uid
        ds.SeriesNumber = series_number
        ds.SeriesDescription = description
        ds.Modality = modality
        ds.Manufacturer = "TestVendor"
        ds.InstanceNumber = s + 1
        ds.ImagePositionPatient = [f"{v:.6f}" for v in positions[s]]
        ds.ImageOrientationPatient = [f"{v:.8f}" for v in (*rc, *cc)]
        ds.PixelSpacing = [f"{pixel_spacing[0]:.6f}", f"{pixel_spacing[1]:.6f}"]
        ds.SliceThickness = f"{slice_gap:.3f}"
        ds.Rows, ds.Columns = rows, cols
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
        ds.RescaleSlope = f"{slope:g}"
        ds.RescaleIntercept = f"{intercept:g}"
        ds.PixelData = np.ascontiguousarray(pixels[s], dtype="<i2").tobytes()
        path = folder / f"{prefix}{names[s]:03d}.dcm"
        ds.save_as(path, enforce_file_format=True)
        paths.append(path)
    return paths
