"""NRRD and MetaImage readers: round trips against pynrrd / SimpleITK / a minimal writer, bad input."""

from __future__ import annotations

import zlib
from pathlib import Path

import nrrd
import numpy as np
import pytest
from imaging_factories import rotation

from workbench.errors import FormatError, InputError
from workbench.imaging.io import read_volume


def _data(shape=(6, 5, 4), dtype=np.int16):
    return (np.arange(np.prod(shape)).reshape(shape) * 3 - 20).astype(dtype)


def _directions():
    """(3, 3) rows = world vectors of voxel axes i, j, k (mm per voxel), oblique."""
    return (rotation([0.3, -1.0, 0.4], 0.6) @ np.diag([0.7, 1.1, 2.5])).T


# --- NRRD ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("space, flip", [("left-posterior-superior", [-1, -1, 1]), ("right-anterior-superior", [1, 1, 1]),
                                         ("left-anterior-superior", [-1, 1, 1])])
def test_nrrd_space_directions_and_origin(tmp_path, space, flip):
    data = _data()
    dirs = _directions()
    origin = np.array([12.0, -7.0, 33.0])
    path = tmp_path / "v.nrrd"
    nrrd.write(str(path), data, {"space": space, "space directions": dirs, "space origin": origin})
    vol = read_volume(path)
    np.testing.assert_array_equal(vol.data, data)
    for ijk in [(0, 0, 0), (5, 4, 3), (2, 1, 3)]:
        # NRRD definition: position = origin + sum_a index_a * direction_a, in the file's space
        p_space = origin + np.asarray(ijk, float) @ dirs
        np.testing.assert_allclose(vol.voxel_to_world([ijk])[0], p_space * flip, atol=1e-9)


def test_nrrd_agrees_with_simpleitk(tmp_path):
    sitk = pytest.importorskip("SimpleITK")
    data = _data(dtype=np.float32)
    path = tmp_path / "v.nrrd"
    nrrd.write(str(path), data, {"space": "left-posterior-superior", "space directions": _directions(),
                                 "space origin": np.array([1.0, 2.0, 3.0])})
    img = sitk.ReadImage(str(path))
    vol = read_volume(path)
    np.testing.assert_array_equal(sitk.GetArrayFromImage(img).transpose(2, 1, 0), vol.data)
    for ijk in [(0, 0, 0), (5, 4, 3), (1, 3, 2)]:
        lps = np.array(img.TransformIndexToPhysicalPoint(ijk))
        np.testing.assert_allclose(vol.voxel_to_world([ijk])[0], lps * [-1, -1, 1], atol=1e-6)


def test_nrrd_detached_header(tmp_path):
    data = _data()
    nrrd.write(str(tmp_path / "v.nhdr"), data, {"space": "RAS", "space directions": np.diag([1.0, 2.0, 3.0]),
                                                "space origin": np.zeros(3)}, detached_header=True)
    vol = read_volume(tmp_path / "v.nhdr")
    np.testing.assert_array_equal(vol.data, data)
    np.testing.assert_allclose(vol.spacing, [1, 2, 3])


def test_nrrd_without_space_uses_spacings(tmp_path):
    nrrd.write(str(tmp_path / "v.nrrd"), _data(), {"spacings": [0.5, 0.5, 2.0]})
    vol = read_volume(tmp_path / "v.nrrd")
    np.testing.assert_allclose(vol.affine, np.diag([0.5, 0.5, 2.0, 1.0]))
    assert "no NRRD space" in vol.metadata["frame"]


def test_nrrd_vector_axis(tmp_path):
    dirs = np.vstack([np.full(3, np.nan), np.eye(3)])
    hdr = {"space": "RAS", "space directions": dirs, "kinds": ["vector", "domain", "domain", "domain"]}
    nrrd.write(str(tmp_path / "one.nrrd"), np.ones((1, 4, 4, 4), np.float32), hdr)
    assert read_volume(tmp_path / "one.nrrd").shape == (4, 4, 4)
    nrrd.write(str(tmp_path / "three.nrrd"), np.ones((3, 4, 4, 4), np.float32), hdr)
    with pytest.raises(InputError, match=r"4D with shape 3 x 4 x 4 x 4.*three.nrrd|three.nrrd.*4D with shape 3 x 4 x 4 x 4"):
        read_volume(tmp_path / "three.nrrd")


def test_nrrd_bad_input(tmp_path):
    path = tmp_path / "t.nrrd"
    nrrd.write(str(path), _data(shape=(30, 30, 30)), {"space": "RAS", "space directions": np.eye(3)})
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(FormatError, match="t.nrrd.*corrupt or truncated"):
        read_volume(path)
    (tmp_path / "g.nrrd").write_text("hello\n")
    with pytest.raises(FormatError, match="g.nrrd"):
        read_volume(tmp_path / "g.nrrd")
    nrrd.write(str(tmp_path / "flat.nrrd"), np.zeros((5, 6), np.int16))
    with pytest.raises(InputError, match="2D"):
        read_volume(tmp_path / "flat.nrrd")
    nrrd.write(str(tmp_path / "scanner.nrrd"), _data(), {"space": "scanner-xyz", "space directions": np.eye(3)})
    with pytest.raises(FormatError, match="unsupported NRRD space 'scanner-xyz'"):
        read_volume(tmp_path / "scanner.nrrd")
    bad = np.ones((3, 3, 3), np.float64)
    bad[0, 1, 2] = np.nan
    nrrd.write(str(tmp_path / "nan.nrrd"), bad, {"space": "RAS", "space directions": np.eye(3)})
    with pytest.raises(InputError, match=r"nan.nrrd.*1 voxel\(s\) are NaN"):
        read_volume(tmp_path / "nan.nrrd")


# --- MetaImage -------------------------------------------------------------------------------------


def _write_mha(path: Path, data: np.ndarray, lps_affine: np.ndarray, *, msb=False, compress=False, detached=False):
    """Minimal MetaImage writer (format as documented by ITK's MetaIO), for tests."""
    sp = np.linalg.norm(lps_affine[:3, :3], axis=0)
    dirs = lps_affine[:3, :3] / sp
    etype = {np.dtype(np.int16): "MET_SHORT", np.dtype(np.float32): "MET_FLOAT", np.dtype(np.uint8): "MET_UCHAR"}[data.dtype]
    payload = np.asfortranarray(data).astype(data.dtype.newbyteorder(">" if msb else "<")).tobytes(order="F")
    if compress:
        payload = zlib.compress(payload)
    lines = [
        "ObjectType = Image",
        f"NDims = {data.ndim}",
        "BinaryData = True",
        f"BinaryDataByteOrderMSB = {msb}",
        f"CompressedData = {compress}",
        *([f"CompressedDataSize = {len(payload)}"] if compress else []),
        "TransformMatrix = " + " ".join(f"{v:.12g}" for v in dirs.T.reshape(-1)),
        "Offset = " + " ".join(f"{v:.12g}" for v in lps_affine[:3, 3]),
        "ElementSpacing = " + " ".join(f"{v:.12g}" for v in sp),
        "DimSize = " + " ".join(str(s) for s in data.shape),
        f"ElementType = {etype}",
    ]
    if detached:
        raw = path.with_suffix(".raw")
        raw.write_bytes(payload)
        path.write_text("\n".join([*lines, f"ElementDataFile = {raw.name}"]) + "\n")
    else:
        path.write_bytes(("\n".join([*lines, "ElementDataFile = LOCAL"]) + "\n").encode() + payload)


def _lps_affine():
    a = np.eye(4)
    a[:3, :3] = _directions().T
    a[:3, 3] = [5.0, -3.0, 9.0]
    return a


@pytest.mark.parametrize("msb, compress, detached, suffix",
                         [(False, False, False, ".mha"), (True, False, False, ".mha"), (False, True, False, ".mha"),
                          (False, False, True, ".mhd")])
def test_mha_own_writer_round_trip(tmp_path, msb, compress, detached, suffix):
    data = _data(dtype=np.int16)
    path = tmp_path / f"v{suffix}"
    _write_mha(path, data, _lps_affine(), msb=msb, compress=compress, detached=detached)
    vol = read_volume(path)
    np.testing.assert_array_equal(vol.data, data)
    np.testing.assert_allclose(vol.affine, np.diag([-1, -1, 1, 1.0]) @ _lps_affine(), atol=1e-9)


@pytest.mark.parametrize("suffix, compress", [(".mha", False), (".mha", True), (".mhd", False)])
def test_mha_written_by_simpleitk(tmp_path, suffix, compress):
    sitk = pytest.importorskip("SimpleITK")
    data = _data(dtype=np.float32)
    img = sitk.GetImageFromArray(data.transpose(2, 1, 0))
    a = _lps_affine()
    sp = np.linalg.norm(a[:3, :3], axis=0)
    img.SetSpacing(sp.tolist())
    img.SetOrigin(a[:3, 3].tolist())
    img.SetDirection((a[:3, :3] / sp).reshape(-1).tolist())
    path = tmp_path / f"s{suffix}"
    sitk.WriteImage(img, str(path), compress)
    vol = read_volume(path)
    np.testing.assert_array_equal(vol.data, data)
    for ijk in [(0, 0, 0), (5, 4, 3), (3, 0, 1)]:
        lps = np.array(img.TransformIndexToPhysicalPoint(ijk))
        np.testing.assert_allclose(vol.voxel_to_world([ijk])[0], lps * [-1, -1, 1], atol=1e-6)


def test_mha_bad_input(tmp_path):
    data = _data(shape=(10, 10, 10))
    path = tmp_path / "t.mha"
    _write_mha(path, data, np.eye(4))
    raw = path.read_bytes()
    path.write_bytes(raw[:-50])
    with pytest.raises(FormatError, match=r"t.mha.*truncated: the header announces 2000 bytes"):
        read_volume(path)
    _write_mha(path, data, np.eye(4), compress=True)
    raw = path.read_bytes()
    path.write_bytes(raw[:-20])
    with pytest.raises(FormatError, match="corrupt or truncated compressed data"):
        read_volume(path)
    (tmp_path / "h.mha").write_text("ObjectType = Image\nNDims = 3\nDimSize = 2 2 2\n")
    with pytest.raises(FormatError, match="without an ElementDataFile"):
        read_volume(tmp_path / "h.mha")
    (tmp_path / "g.mha").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 50)
    with pytest.raises(FormatError, match="g.mha"):
        read_volume(tmp_path / "g.mha")
    _write_mha(tmp_path / "d.mhd", data, np.eye(4), detached=True)
    (tmp_path / "d.raw").unlink()
    with pytest.raises(FormatError, match="data file 'd.raw' does not exist"):
        read_volume(tmp_path / "d.mhd")
    flat = np.zeros((4, 5), np.uint8)
    two_d = tmp_path / "two.mha"
    two_d.write_bytes(b"ObjectType = Image\nNDims = 2\nDimSize = 4 5\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n"
                      + flat.tobytes())
    with pytest.raises(InputError, match="2D"):
        read_volume(two_d)
    nan = np.ones((3, 3, 3), np.float32)
    nan[2, 0, 1] = np.nan
    _write_mha(tmp_path / "nan.mha", nan, np.eye(4))
    with pytest.raises(InputError, match=r"NaN or infinite \(first at index \(2, 0, 1\)\)"):
        read_volume(tmp_path / "nan.mha")


def test_mha_ascii_variant_goes_to_simpleitk(tmp_path):
    pytest.importorskip("SimpleITK")
    path = tmp_path / "ascii.mha"
    path.write_text(
        "ObjectType = Image\nNDims = 3\nBinaryData = False\nDimSize = 2 2 2\nElementSpacing = 1 2 3\n"
        "Offset = 1 2 3\nTransformMatrix = 1 0 0 0 1 0 0 0 1\nElementType = MET_SHORT\nElementDataFile = LOCAL\n"
        "0 1 2 3 4 5 6 7\n"
    )
    vol = read_volume(path)
    # i fastest in the file: value = i + 2 j + 4 k
    i, j, k = np.meshgrid(range(2), range(2), range(2), indexing="ij")
    np.testing.assert_array_equal(vol.data, i + 2 * j + 4 * k)
    np.testing.assert_allclose(vol.affine, [[-1, 0, 0, -1], [0, -2, 0, -2], [0, 0, 3, 3], [0, 0, 0, 1]])
    assert vol.metadata["reader"] == "SimpleITK"


def test_mha_compressed_without_its_size_and_an_unreadable_header(tmp_path):
    data = _data(shape=(4, 5, 6))
    path = tmp_path / "z.mha"
    _write_mha(path, data, np.eye(4), compress=True)
    path.write_bytes(b"\n".join(ln for ln in path.read_bytes().split(b"\n") if not ln.startswith(b"CompressedDataSize")))
    with pytest.raises(FormatError, match="z.mha.*without a CompressedDataSize"):
        read_volume(path)
    bad = tmp_path / "bad.mha"
    bad.write_bytes(b"ObjectType = Image\nNDims = 3\nDimSize = 2 2 2\nElementDataFile = LOCAL\n" + bytes(8))
    with pytest.raises(FormatError, match="bad.mha.*not a readable MetaImage header"):
        read_volume(bad)
    # a uint8 image with per-axis spacing: the values and the voxel centres come back (independent: the
    # writer above lays the data out by hand, i fastest)
    lab = (np.arange(4 * 5 * 6) % 7).astype(np.uint8).reshape(4, 5, 6)
    a = np.diag([0.5, 2.0, 3.0, 1.0])
    a[:3, 3] = [1.0, 2.0, 3.0]
    _write_mha(tmp_path / "l.mhd", lab, a, detached=True)
    vol = read_volume(tmp_path / "l.mhd")
    np.testing.assert_array_equal(vol.data, lab)
    np.testing.assert_allclose(vol.voxel_to_world([[3, 4, 5]])[0], [-(1.0 + 1.5), -(2.0 + 8.0), 3.0 + 15.0])
