"""Surface I/O (STL, PLY, OBJ) and the built-in profile similarity measures; io helpers."""

from __future__ import annotations

import nibabel as nib
import numpy as np
import pytest
import trimesh
from imaging_factories import oblique_affine

from workbench.errors import FormatError, InputError
from workbench.imaging.io import orientation_codes, read_surface, volume_info, write_surface, write_volume
from workbench.imaging.volume import Volume
from workbench.registry import registry


def _shuffled_sphere():
    m = trimesh.creation.icosphere(subdivisions=2, radius=23.7)
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(m.vertices))
    inv = np.argsort(perm)
    v = m.vertices[perm] + [101.25, -40.5, 12.125]
    return v, inv[m.faces]


@pytest.mark.parametrize("suffix, tol", [(".ply", 0.0), (".obj", 1e-9)])
def test_ply_obj_round_trip_keeps_order(tmp_path, suffix, tol):
    v, f = _shuffled_sphere()
    path = write_surface(v, f, tmp_path / f"s{suffix}")
    v2, f2 = read_surface(path)
    assert v2.dtype == np.float64 and f2.dtype == np.int64
    np.testing.assert_allclose(v2, v, rtol=0, atol=tol)
    np.testing.assert_array_equal(f2, f)


def test_stl_round_trip_merges_corners(tmp_path):
    v, f = _shuffled_sphere()
    v2, f2 = read_surface(write_surface(v, f, tmp_path / "s.stl"))
    assert len(v2) == len(v) and len(f2) == len(f)
    mesh = trimesh.Trimesh(v2, f2, process=False)
    assert mesh.is_watertight and mesh.volume > 0  # outward orientation kept
    # same triangles as point triples (float32 in STL)
    a = np.sort(np.round(v[f].reshape(len(f), -1), 3), axis=0)
    b = np.sort(np.round(v2[f2].reshape(len(f2), -1), 3), axis=0)
    np.testing.assert_allclose(a, b, atol=2e-3)


def test_surface_bad_input(tmp_path):
    v, f = _shuffled_sphere()
    with pytest.raises(InputError, match="face indices"):
        write_surface(v, f + 1000, tmp_path / "x.ply")
    with pytest.raises(InputError, match=r"\(n, 3\)"):
        write_surface(v[:, :2], f, tmp_path / "x.ply")
    with pytest.raises(FormatError, match="unknown file type for writing surfaces"):
        write_surface(v, f, tmp_path / "x.vtk")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "empty.stl").write_bytes(b"")
    with pytest.raises(FormatError, match="empty file"):
        read_surface(tmp_path / "empty.stl")
    path = write_surface(v, f, tmp_path / "t.ply")
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(FormatError, match="t.ply"):
        read_surface(path)
    (tmp_path / "junk.obj").write_text("this is not an obj file\n")
    with pytest.raises(FormatError, match="junk.obj"):
        read_surface(tmp_path / "junk.obj")


# --- similarity ------------------------------------------------------------------------------------


def test_similarity_plugins_registered():
    found = registry().plugins("similarity_measures")
    assert {"ncc", "ssd"} <= set(found)


def test_ncc_matches_pearson_and_is_invariant_to_gain_and_offset():
    ncc = registry().get("similarity_measures", "ncc")
    rng = np.random.default_rng(1)
    ref = rng.normal(size=(6, 11))
    win = rng.normal(size=(6, 4, 11))
    win[:, 0] = 3.0 * ref + 2.0  # perfect match up to gain and offset
    win[:, 1] = -ref
    s = ncc.score(ref, win)
    assert s.shape == (6, 4)
    for n in range(6):
        for k in range(4):
            assert s[n, k] == pytest.approx(np.corrcoef(ref[n], win[n, k])[0, 1], abs=1e-12)
    np.testing.assert_allclose(s[:, 0], 1.0)
    np.testing.assert_allclose(s[:, 1], -1.0)


def test_ncc_flat_profiles_are_nan():
    ncc = registry().get("similarity_measures", "ncc")
    ref = np.array([[1.0, 2.0, 3.0], [5.0, 5.0, 5.0]])
    win = np.array([[[2.0, 2.0, 2.0], [1.0, 0.0, 2.0]], [[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]]])
    s = ncc.score(ref, win)
    assert np.isnan(s[0, 0]) and np.isnan(s[1, 0]) and np.isnan(s[1, 1])
    assert s[0, 1] == pytest.approx(0.5)  # by hand: centred (-1,0,1).(0,-1,1) = 1, norms sqrt2*sqrt2


def test_ssd_matches_explicit_sum_and_prefers_identical():
    ssd = registry().get("similarity_measures", "ssd")
    rng = np.random.default_rng(2)
    ref = rng.normal(size=(3, 7))
    win = rng.normal(size=(3, 5, 7))
    win[:, 2] = ref
    s = ssd.score(ref, win)
    for n in range(3):
        for k in range(5):
            assert s[n, k] == pytest.approx(-sum((win[n, k, i] - ref[n, i]) ** 2 for i in range(7)) / 7)
    assert np.all(np.argmax(s, axis=1) == 2)
    with pytest.raises(InputError, match=r"reference \(n, L\)"):
        ssd.score(ref, win[:, :, :5])


# --- io helpers ------------------------------------------------------------------------------------


@pytest.mark.parametrize("angle", [0.0, 0.3, 1.2, 2.5])
def test_orientation_codes_agree_with_nibabel(angle):
    for flip in (np.diag([1, 1, 1, 1.0]), np.diag([-1, 1, -1, 1.0]), np.diag([1, -1, 1, 1.0])):
        a = oblique_affine(angle=angle) @ flip
        assert orientation_codes(a) == "".join(nib.aff2axcodes(a))


def test_volume_info(tmp_path):
    data = np.arange(4 * 5 * 6, dtype=np.int16).reshape(4, 5, 6) - 7
    a = np.diag([-0.5, 0.5, 2.0, 1.0])
    path = write_volume(Volume(data, a, {"modality": "MR"}), tmp_path / "v.nii.gz")
    info = volume_info(path)
    assert info["shape"] == [4, 5, 6]
    assert info["spacing_mm"] == [0.5, 0.5, 2.0]
    assert info["orientation"] == "LAS"
    assert info["value_range"] == [-7.0, 112.0]
    assert info["format"] == "nifti"
    assert info["metadata"]["modality"] == "MR"
