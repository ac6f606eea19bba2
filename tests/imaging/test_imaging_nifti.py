"""NIfTI reading and writing: round trips, orientation, sform/qform, bad input, atomic writes."""

from __future__ import annotations

import gzip

import nibabel as nib
import numpy as np
import pytest
from imaging_factories import oblique_affine

from workbench.errors import FormatError, InputError
from workbench.imaging.io import read_volume, write_volume
from workbench.imaging.volume import Volume


def _rng_volume(dtype=np.float32, shape=(7, 5, 4), affine=None, **meta):
    rng = np.random.default_rng(1)
    data = (rng.normal(size=shape) * 100).astype(dtype)
    return Volume(data, oblique_affine() if affine is None else affine, meta)


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int16])
def test_round_trip_identical_data_and_affine(tmp_path, suffix, dtype):
    vol = _rng_volume(dtype, modality="MR")
    path = write_volume(vol, tmp_path / f"img{suffix}")
    back = read_volume(path)
    assert back.data.dtype == dtype
    np.testing.assert_array_equal(back.data, vol.data)
    np.testing.assert_allclose(back.affine, vol.affine, rtol=0, atol=1e-5)
    assert back.metadata["modality"] == "MR"
    assert back.metadata["affine_source"] == "sform"
    # an independent reader sees the same image
    img = nib.load(str(path))
    np.testing.assert_array_equal(np.asanyarray(img.dataobj), vol.data)
    if suffix == ".nii.gz":
        assert path.read_bytes()[:2] == b"\x1f\x8b"


def test_identifying_looking_metadata_keys_are_not_written(tmp_path):
    vol = _rng_volume(modality="MR", PatientName="Doe^Jane", study_date="20240101", series_uid="1.2.840.99.7", id="PID-99887766")
    path = write_volume(vol, tmp_path / "m.nii")
    raw = path.read_bytes()
    for secret in (b"Doe^Jane", b"20240101", b"1.2.840.99.7", b"PID-99887766"):
        assert secret not in raw
    assert read_volume(path).metadata["modality"] == "MR"


def test_label_maps_are_written_as_uint8(tmp_path):
    labels = np.zeros((6, 6, 6), dtype=np.int64)
    labels[2:4, 1:5, 3:] = 1
    vol = Volume(labels, np.diag([0.94, 0.94, 0.94, 1.0]), {"kind": "labels"})
    path = write_volume(vol, tmp_path / "labels.nii.gz")
    img = nib.load(str(path))
    assert img.get_data_dtype() == np.uint8
    assert img.header.get_intent()[0] == "label"
    back = read_volume(path)
    assert back.data.dtype == np.uint8
    assert back.metadata["kind"] == "labels"
    np.testing.assert_array_equal(back.data, labels)
    boolean = Volume(labels.astype(bool), np.eye(4))
    assert nib.load(str(write_volume(boolean, tmp_path / "b.nii"))).get_data_dtype() == np.uint8


def test_label_values_out_of_range_rejected_and_nothing_written(tmp_path):
    vol = Volume(np.full((3, 3, 3), 300, dtype=np.int32), np.eye(4), {"kind": "labels"})
    with pytest.raises(InputError, match="0..255"):
        write_volume(vol, tmp_path / "bad.nii.gz")
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_old_file_and_leaves_no_temp(tmp_path, monkeypatch):
    target = tmp_path / "img.nii.gz"
    write_volume(_rng_volume(), target)
    before = target.read_bytes()

    def boom(img, filename):
        with open(filename, "wb") as fh:
            fh.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(nib, "save", boom)
    with pytest.raises(OSError, match="disk full"):
        write_volume(_rng_volume(np.float64), target)
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["img.nii.gz"]


def test_known_voxel_maps_to_hand_computed_world_point(tmp_path):
    # LPS-ordered storage (like a DICOM export): i -> left, j -> posterior, k -> superior
    affine = np.array([[-0.5, 0.0, 0.0, 60.0], [0.0, -0.75, 0.0, 80.0], [0.0, 0.0, 2.0, -40.0], [0, 0, 0, 1.0]])
    data = np.zeros((10, 8, 6), dtype=np.int16)
    data[3, 2, 4] = 77
    nib.save(nib.Nifti1Image(data, affine), str(tmp_path / "lps.nii"))
    vol = read_volume(tmp_path / "lps.nii")
    # by hand: x = 60 - 0.5*3 = 58.5, y = 80 - 0.75*2 = 78.5, z = -40 + 2*4 = -32
    np.testing.assert_allclose(vol.voxel_to_world([[3, 2, 4]]), [[58.5, 78.5, -32.0]])
    assert vol.sample([58.5, 78.5, -32.0]) == pytest.approx(77)


def test_orientation_agrees_with_simpleitk(tmp_path):
    sitk = pytest.importorskip("SimpleITK")
    vol = _rng_volume(affine=oblique_affine(angle=0.7))
    path = write_volume(vol, tmp_path / "o.nii")
    img = sitk.ReadImage(str(path))
    back = read_volume(path)
    for ijk in [(0, 0, 0), (6, 4, 3), (2, 3, 1)]:
        lps = np.array(img.TransformIndexToPhysicalPoint(ijk))
        np.testing.assert_allclose(back.voxel_to_world([ijk])[0], lps * [-1, -1, 1], atol=1e-4)


def test_metre_units_converted_to_mm(tmp_path):
    affine = np.diag([0.001, 0.001, 0.003, 1.0])
    affine[:3, 3] = [0.01, -0.02, 0.05]
    img = nib.Nifti1Image(np.ones((4, 4, 4), np.float32), affine)
    img.header.set_xyzt_units(xyz="meter")
    nib.save(img, str(tmp_path / "m.nii"))
    vol = read_volume(tmp_path / "m.nii")
    np.testing.assert_allclose(vol.spacing, [1.0, 1.0, 3.0])
    np.testing.assert_allclose(vol.affine[:3, 3], [10.0, -20.0, 50.0])


def test_qform_used_when_sform_absent(tmp_path):
    affine = oblique_affine(angle=0.5)
    img = nib.Nifti1Image(np.ones((4, 4, 4), np.float32), None)
    img.set_qform(affine, code=1)
    img.set_sform(np.eye(4), code=0)
    nib.save(img, str(tmp_path / "q.nii"))
    vol = read_volume(tmp_path / "q.nii")
    assert vol.metadata["affine_source"] == "qform"
    np.testing.assert_allclose(vol.affine, affine, atol=1e-5)


def test_4d_with_single_volume_is_accepted(tmp_path):
    data = np.arange(60, dtype=np.float32).reshape(5, 4, 3, 1)
    nib.save(nib.Nifti1Image(data, np.eye(4)), str(tmp_path / "t1.nii"))
    vol = read_volume(tmp_path / "t1.nii")
    np.testing.assert_array_equal(vol.data, data[..., 0])


@pytest.mark.parametrize(
    "shape, message",
    [((5, 4, 3, 2), r"4D with shape 5 x 4 x 3 x 2"), ((5, 4), r"2D \(shape 5 x 4\)"), ((5, 4, 1), r"2D \(shape 5 x 4 x 1\)")],
)
def test_wrong_dimensionality_is_named(tmp_path, shape, message):
    path = tmp_path / "wrong.nii.gz"
    nib.save(nib.Nifti1Image(np.zeros(shape, np.float32), np.eye(4)), str(path))
    with pytest.raises(InputError, match=message) as e:
        read_volume(path)
    assert str(path) in str(e.value)


def test_nan_voxels_are_named(tmp_path):
    data = np.ones((4, 4, 4), np.float32)
    data[1, 2, 3] = np.nan
    data[2, 2, 2] = np.inf
    path = tmp_path / "nan.nii"
    nib.save(nib.Nifti1Image(data, np.eye(4)), str(path))
    with pytest.raises(InputError, match=r"2 voxel\(s\) are NaN or infinite \(first at index \(1, 2, 3\)\)") as e:
        read_volume(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("keep", [0.9, 0.3, 0.02])
def test_truncated_gz_file(tmp_path, keep):
    path = write_volume(_rng_volume(shape=(20, 20, 20)), tmp_path / "t.nii.gz")
    raw = path.read_bytes()
    path.write_bytes(raw[: int(len(raw) * keep)])
    with pytest.raises(FormatError, match="corrupt or truncated") as e:
        read_volume(path)
    assert str(path) in str(e.value)


def test_truncated_plain_file(tmp_path):
    path = write_volume(_rng_volume(shape=(20, 20, 20)), tmp_path / "t.nii")
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) - 100])
    with pytest.raises(FormatError, match="corrupt or truncated"):
        read_volume(path)


def test_garbage_and_unknown_formats(tmp_path):
    (tmp_path / "g.nii").write_bytes(b"this is not an image" * 30)
    with pytest.raises(FormatError, match="g.nii"):
        read_volume(tmp_path / "g.nii")
    (tmp_path / "g.nii.gz").write_bytes(gzip.compress(b"garbage" * 100))
    with pytest.raises(FormatError, match="g.nii.gz"):
        read_volume(tmp_path / "g.nii.gz")
    (tmp_path / "scan.xyz").write_bytes(b"\x00" * 100)
    with pytest.raises(FormatError, match=r"unknown file type.*supported: .*\.mha.*\.nii\.gz.*\.nrrd"):
        read_volume(tmp_path / "scan.xyz")
    with pytest.raises(InputError, match="no such file"):
        read_volume(tmp_path / "absent.nii")
    with pytest.raises(FormatError, match="unknown file type for writing"):
        write_volume(_rng_volume(), tmp_path / "out.png")


def test_content_sniffing_for_unusual_suffix(tmp_path):
    path = write_volume(_rng_volume(), tmp_path / "img.nii")
    odd = tmp_path / "img.data"
    odd.write_bytes(path.read_bytes())
    vol = read_volume(odd)
    assert vol.shape == (7, 5, 4)
