"""DICOM series reading: the real head CT, synthetic oblique series, series choice and bad series."""

from __future__ import annotations

import shutil

import numpy as np
import pydicom
import pytest
from imaging_factories import IDENTIFYING, write_dicom_series

from workbench.errors import FormatError, InputError
from workbench.imaging.io import orientation_codes, read_volume, write_volume

# --- the real CT -----------------------------------------------------------------------------------


@pytest.mark.shared_data
def test_ct_headsq_shape_spacing_orientation(ct_headsq_dir):
    vol = read_volume(ct_headsq_dir)
    assert vol.shape == (64, 64, 93)
    np.testing.assert_allclose(vol.spacing, [3.2, 3.2, 1.5])
    # Header (by hand): IOP = (1,0,0 | 0,1,0), PixelSpacing 3.2 x 3.2, IPP of slice n = (0, 0, 1.5 (n - 1)).
    # Voxel (i=10 column, j=20 row, k=30) -> LPS (10*3.2, 20*3.2, 30*1.5) = (32, 64, 45) -> RAS (-32, -64, 45).
    np.testing.assert_allclose(vol.voxel_to_world([[10, 20, 30]]), [[-32.0, -64.0, 45.0]], atol=1e-9)
    assert orientation_codes(vol.affine) == "LPS"
    assert vol.metadata["modality"] == "CT"


@pytest.mark.shared_data
def test_ct_headsq_voxel_values_follow_column_row_slice_order(ct_headsq_dir):
    vol = read_volume(ct_headsq_dir)
    # CTHead31.dcm sits at z = 45 mm = slice k = 30; pixel_array is (rows, cols) = (j, i)
    ds = pydicom.dcmread(ct_headsq_dir / "CTHead31.dcm")
    assert float(ds.ImagePositionPatient[2]) == 45.0
    pix = ds.pixel_array
    assert not np.array_equal(pix, pix.T)  # the test can tell i from j
    np.testing.assert_array_equal(vol.data[:, :, 30], pix.T)
    assert vol.data[10, 20, 30] == pix[20, 10]


@pytest.mark.shared_data
def test_ct_headsq_agrees_with_simpleitk(ct_headsq_dir):
    sitk = pytest.importorskip("SimpleITK")
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(reader.GetGDCMSeriesFileNames(str(ct_headsq_dir)))
    img = reader.Execute()
    vol = read_volume(ct_headsq_dir)
    np.testing.assert_array_equal(sitk.GetArrayFromImage(img).transpose(2, 1, 0), vol.data)
    for ijk in [(0, 0, 0), (63, 5, 92), (17, 40, 60)]:
        lps = np.array(img.TransformIndexToPhysicalPoint(ijk))
        np.testing.assert_allclose(vol.voxel_to_world([ijk])[0], lps * [-1, -1, 1], atol=1e-6)


@pytest.mark.shared_data
def test_ct_headsq_metadata_and_saved_file_hold_no_identifying_tags(ct_headsq_dir, tmp_path):
    vol = read_volume(ct_headsq_dir)
    ds = pydicom.dcmread(ct_headsq_dir / "CTHead1.dcm")
    secrets = [str(ds.PatientName), str(ds.PatientID), str(ds.PatientBirthDate), str(ds.StudyDate),
               str(ds.SeriesInstanceUID), str(ds.StudyInstanceUID), str(ds.InstitutionName)]
    text = repr(vol.metadata)
    for s in secrets:
        assert s not in text
    out = write_volume(vol, tmp_path / "ct.nii")
    raw = out.read_bytes()
    for s in secrets:
        assert s.encode() not in raw


@pytest.mark.shared_data
def test_ct_headsq_missing_slice_is_named(ct_headsq_dir, tmp_path):
    folder = tmp_path / "ct"
    shutil.copytree(ct_headsq_dir, folder)
    (folder / "CTHead41.dcm").unlink()  # z = 60 mm
    with pytest.raises(InputError, match=r"1 slice\(s\) missing.*CTHead40.dcm.*58.500.*CTHead42.dcm.*61.500") as e:
        read_volume(folder)
    assert str(folder) in str(e.value)


# --- synthetic series ------------------------------------------------------------------------------


def _pixels(n=5, rows=6, cols=9):
    s, r, c = np.meshgrid(np.arange(n), np.arange(rows), np.arange(cols), indexing="ij")
    return (1000 * s + 10 * r + c).astype(np.int16)  # unique value per (slice, row, col)


def test_oblique_series_index_order_and_world_points(tmp_path):
    rot = np.array([[np.cos(0.3), np.sin(0.3), 0.0], [-np.sin(0.3), np.cos(0.3), 0.0], [0.0, 0.0, 1.0]])
    tilt = np.array([[1, 0, 0], [0, np.cos(0.2), np.sin(0.2)], [0, -np.sin(0.2), np.cos(0.2)]])
    m = tilt @ rot
    row_cos, col_cos = m[0], m[1]
    pix = _pixels()
    write_dicom_series(tmp_path, pix, row_cos=row_cos, col_cos=col_cos, pixel_spacing=(0.8, 0.6), slice_gap=2.0)
    vol = read_volume(tmp_path)
    assert vol.shape == (9, 6, 5)  # (columns, rows, slices)
    normal = np.cross(row_cos, col_cos)
    origin = np.array([10.0, -20.0, 30.0])
    for s, r, c in [(0, 0, 0), (4, 5, 8), (2, 3, 1)]:
        assert vol.data[c, r, s] == pix[s, r, c]
        # DICOM PS3.3 C.7.6.2.1: P = IPP + c * colspacing * row_cos + r * rowspacing * col_cos (LPS)
        ipp = origin + s * 2.0 * normal
        lps = ipp + c * 0.6 * row_cos + r * 0.8 * col_cos
        np.testing.assert_allclose(vol.voxel_to_world([[c, r, s]])[0], lps * [-1, -1, 1], atol=1e-5)
    np.testing.assert_allclose(vol.spacing, [0.6, 0.8, 2.0], atol=1e-6)


def test_slices_sorted_by_position_not_name_and_descending_positions(tmp_path):
    pix = _pixels(n=4)
    # positions decreasing with slice index: the reader orders by position on the normal
    pos = np.array([[0.0, 0.0, 9.0], [0.0, 0.0, 6.0], [0.0, 0.0, 3.0], [0.0, 0.0, 0.0]])
    write_dicom_series(tmp_path, pix, positions=pos, shuffle_seed=3)
    vol = read_volume(tmp_path)
    np.testing.assert_array_equal(vol.data[:, :, 0], pix[3].T)
    np.testing.assert_array_equal(vol.data[:, :, 3], pix[0].T)
    assert vol.affine[2, 2] == pytest.approx(3.0)


def test_rescale_slope_and_intercept(tmp_path):
    pix = _pixels(n=3)
    write_dicom_series(tmp_path, pix, slope=0.5, intercept=-1024)
    vol = read_volume(tmp_path)
    np.testing.assert_allclose(vol.data[:, :, 1], 0.5 * pix[1].T.astype(float) - 1024)
    assert vol.metadata["rescale_applied"] is True


def test_identifying_tags_never_in_metadata(tmp_path):
    write_dicom_series(tmp_path, _pixels(n=3))
    vol = read_volume(tmp_path)
    text = repr(vol.metadata)
    for v in IDENTIFYING.values():
        assert v not in text and v.split("^")[0] not in text
    assert vol.metadata["series_description"] == "T2 axial"
    assert vol.metadata["modality"] == "MR"
    out = write_volume(vol, tmp_path / "x.nii.gz")
    import gzip

    raw = gzip.decompress(out.read_bytes())
    for v in IDENTIFYING.values():
        assert v.encode() not in raw


def test_several_series_need_a_choice(tmp_path):
    write_dicom_series(tmp_path, _pixels(n=3), description="T2 axial", series_number=3, prefix="a",
                       series_uid="1.2.3.4.5")
    write_dicom_series(tmp_path, _pixels(n=4) + 7, description="T1 sagittal", series_number=5, prefix="b",
                       series_uid="1.2.3.4.6")
    with pytest.raises(InputError, match=r"2 series.*\[0\] 'T2 axial'.*\[1\] 'T1 sagittal'"):
        read_volume(tmp_path)
    assert read_volume(tmp_path, series=1).shape[2] == 4
    assert read_volume(tmp_path, series="1.2.3.4.5").shape[2] == 3
    assert read_volume(tmp_path, series="t1 SAGITTAL").shape[2] == 4
    with pytest.raises(InputError, match="no series matches 'flair'"):
        read_volume(tmp_path, series="flair")
    with pytest.raises(InputError, match="out of range"):
        read_volume(tmp_path, series=7)


def test_uneven_spacing_is_named(tmp_path):
    pos = np.array([[0, 0, 0.0], [0, 0, 2.0], [0, 0, 4.0], [0, 0, 6.7], [0, 0, 8.7]])
    write_dicom_series(tmp_path, _pixels(n=5), positions=pos)
    with pytest.raises(InputError, match=r"uneven slice spacing: gap of 2.700 mm .* expected 2.000 mm"):
        read_volume(tmp_path)


def test_missing_slice_is_named(tmp_path):
    paths = write_dicom_series(tmp_path, _pixels(n=6), origin=(0, 0, 0), slice_gap=2.0, shuffle_seed=None)
    paths[2].unlink()
    with pytest.raises(InputError, match=r"1 slice\(s\) missing: gap of 4.000 mm .*at 2.000 mm.*at 6.000 mm"):
        read_volume(tmp_path)


def test_single_slice_is_2d(tmp_path):
    write_dicom_series(tmp_path, _pixels(n=1))
    with pytest.raises(InputError, match="single slice.*2D"):
        read_volume(tmp_path)


def test_duplicate_positions_rejected(tmp_path):
    pos = np.array([[0, 0, 0.0], [0, 0, 2.0], [0, 0, 2.0], [0, 0, 4.0]])
    write_dicom_series(tmp_path, _pixels(n=4), positions=pos)
    with pytest.raises(InputError, match="share the position 2.000"):
        read_volume(tmp_path)


@pytest.mark.parametrize("keep", [0.97, 0.5, 0.25])
def test_truncated_file_is_named(tmp_path, keep):
    paths = write_dicom_series(tmp_path, _pixels(n=4, rows=16, cols=16))
    raw = paths[1].read_bytes()
    paths[1].write_bytes(raw[: int(len(raw) * keep)])
    with pytest.raises(FormatError) as e:
        read_volume(tmp_path)
    assert paths[1].name in str(e.value)


def test_non_dicom_files_are_skipped_and_empty_folder_rejected(tmp_path):
    write_dicom_series(tmp_path / "s", _pixels(n=3))
    (tmp_path / "s" / "README.txt").write_text("notes about the scan\n")
    assert read_volume(tmp_path / "s").shape == (9, 6, 3)
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "junk.bin").write_bytes(b"\x00" * 300)
    with pytest.raises(FormatError, match="no DICOM images"):
        read_volume(tmp_path / "empty")


def test_single_file_points_to_folder(tmp_path):
    paths = write_dicom_series(tmp_path, _pixels(n=3))
    with pytest.raises(InputError, match="from the folder"):
        read_volume(paths[0])
