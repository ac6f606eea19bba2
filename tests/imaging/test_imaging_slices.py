"""Orthogonal slices: orientation rules, oblique volumes, pixel <-> world <-> voxel, default window."""

from __future__ import annotations

import numpy as np
import pytest
from imaging_factories import linear_field, oblique_affine, rotation, voxel_centres

from workbench.errors import InputError
from workbench.imaging.io import read_volume
from workbench.imaging.slices import default_window, extract_orthogonal, extract_slice, world_axis_spacing
from workbench.imaging.volume import Volume
from workbench.imaging.window import apply_window


def _storages():
    """Affines storing the same 40 mm cube region in different voxel orders (all 1 mm voxels)."""
    ras = np.diag([1.0, 1.0, 1.0, 1.0])
    ras[:3, 3] = [-20, -20, -20]
    lps = np.diag([-1.0, -1.0, 1.0, 1.0])
    lps[:3, 3] = [20, 20, -20]
    perm = np.zeros((4, 4))
    perm[0, 2] = perm[1, 0] = 1.0
    perm[2, 1] = -1.0
    perm[3, 3] = 1.0
    perm[:3, 3] = [-20, -20, 20]  # i -> +y, j -> -z, k -> +x
    return {"RAS": ras, "LPS": lps, "permuted": perm}


def _marker_volume(affine, shape=(41, 41, 41), centre=(10.0, 12.0, 8.0), sigma=2.0):
    """A Gaussian blob at world ``centre`` (right, anterior, superior of the origin)."""
    xyz = voxel_centres(affine, shape)
    d2 = np.sum((xyz - np.asarray(centre)) ** 2, axis=-1)
    return Volume(np.exp(-d2 / (2 * sigma**2)), affine)


@pytest.mark.parametrize("storage", ["RAS", "LPS", "permuted"])
def test_orientation_rules_radiological(storage):
    vol = _marker_volume(_storages()[storage])
    point = np.array([10.0, 12.0, 8.0])
    sl = extract_orthogonal(vol, point)
    for axis, s in sl.items():
        r, c = np.unravel_index(np.argmax(s.image), s.image.shape)
        np.testing.assert_allclose(s.pixel_to_world([r], [c])[0], point, atol=1e-9)
        rows, cols = s.shape
        # the blob is right (+x), anterior (+y) and superior (+z) of the volume's centre
        assert r < rows / 2 and c < cols / 2, (axis, r, c)  # top-left quadrant in all three views
    ax, co, sa = sl["axial"], sl["coronal"], sl["sagittal"]
    np.testing.assert_allclose(ax.col_step, [-1, 0, 0])  # columns go to the subject's left
    np.testing.assert_allclose(ax.row_step, [0, -1, 0])  # rows go posterior
    np.testing.assert_allclose(co.row_step, [0, 0, -1])
    np.testing.assert_allclose(sa.col_step, [0, -1, 0])  # sagittal: anterior on the left


def test_same_world_image_whatever_the_storage():
    images = {}
    for name, affine in _storages().items():
        vol = _marker_volume(affine)
        images[name] = {a: s.image for a, s in extract_orthogonal(vol, [3.0, -4.0, 8.0]).items()}
    for name in ("LPS", "permuted"):
        for axis in ("axial", "coronal", "sagittal"):
            np.testing.assert_allclose(images[name][axis], images["RAS"][axis], atol=1e-12)


@pytest.mark.parametrize("axis", ["axial", "coronal", "sagittal"])
def test_oblique_volume_slice_matches_analytic_field(axis):
    affine = oblique_affine(angle=0.5)
    shape = (30, 28, 16)
    vol = Volume(linear_field(voxel_centres(affine, shape)), affine)
    centre = vol.voxel_to_world([[14.5, 13.5, 7.5]])[0]
    s = extract_slice(vol, axis, centre)
    rows, cols = np.meshgrid(np.arange(s.shape[0]), np.arange(s.shape[1]), indexing="ij")
    world = s.pixel_to_world(rows.ravel(), cols.ravel())
    ijk = vol.world_to_voxel(world)
    interior = np.all((ijk >= 0) & (ijk <= np.asarray(shape) - 1), axis=1)
    assert interior.sum() > 100
    np.testing.assert_allclose(s.image.ravel()[interior], linear_field(world[interior]), atol=1e-9)
    assert np.all(s.image.ravel()[~s.inside.ravel()] == 0.0)
    # the plane is world-aligned: its normal coordinate is constant
    normal = {"axial": 2, "coronal": 1, "sagittal": 0}[axis]
    np.testing.assert_allclose(world[:, normal], centre[normal])
    # pixel size defaults to the spacing of the voxel axis closest to each in-plane world axis
    expected = world_axis_spacing(vol)
    in_plane = [w for w in (0, 1, 2) if w != normal]
    assert sorted(s.pixel_spacing) == pytest.approx(sorted(expected[in_plane]))


def test_click_round_trip_on_oblique_volume():
    affine = oblique_affine(angle=0.8)
    shape = (20, 18, 12)
    vol = Volume(np.zeros(shape), affine)
    rng = np.random.default_rng(3)
    voxels = np.stack([rng.integers(1, s - 1, 40) for s in shape], axis=1)
    for axis in ("axial", "coronal", "sagittal"):
        for v in voxels:
            world = vol.voxel_to_world(v[None])[0]
            s = extract_slice(vol, axis, world)
            rc = s.world_to_pixel(world[None])
            np.testing.assert_allclose(s.pixel_to_world(rc[:, 0], rc[:, 1])[0], world, atol=1e-9)
            np.testing.assert_array_equal(s.pixel_to_voxel(vol, rc[:, 0], rc[:, 1])[0], v)


def test_click_on_pixel_centre_of_aligned_volume_hits_that_voxel():
    affine = np.diag([-0.8, 1.2, 2.0, 1.0])
    affine[:3, 3] = [30, -10, 5]
    rng = np.random.default_rng(8)
    data = rng.normal(size=(15, 11, 7))
    vol = Volume(data, affine)
    s = extract_slice(vol, "coronal", vol.voxel_to_world([[0, 4, 0]])[0])
    rows, cols = np.meshgrid(np.arange(s.shape[0]), np.arange(s.shape[1]), indexing="ij")
    vox = s.pixel_to_voxel(vol, rows.ravel(), cols.ravel())
    # each pixel's value is the value of the voxel under it (pixel centres = voxel centres here)
    np.testing.assert_allclose(s.image.ravel(), data[vox[:, 0], vox[:, 1], vox[:, 2]], atol=1e-12)
    assert np.all(vox[:, 1] == 4)
    assert s.shape == (7, 15)


def test_click_outside_and_plane_outside_are_errors():
    vol = Volume(np.zeros((10, 10, 10)), np.eye(4))
    s = extract_slice(vol, "axial", [0, 0, 5])
    with pytest.raises(InputError, match="outside the volume"):
        s.pixel_to_voxel(vol, [-3.0], [2.0])
    with pytest.raises(InputError, match=r"axial plane z = 12.000 mm lies outside the volume \(z from -0.500 to 9.500"):
        extract_slice(vol, "axial", [0, 0, 12])
    with pytest.raises(InputError, match="unknown slice axis"):
        extract_slice(vol, "oblique", [0, 0, 5])
    with pytest.raises(InputError, match="pixel size"):
        extract_slice(vol, "axial", [0, 0, 5], pixel_mm=0)


def test_label_slices_with_nearest_keep_label_values():
    labels = np.zeros((20, 20, 20), np.uint8)
    labels[5:15, 5:15, 5:15] = 1
    labels[8:12, 8:12, 8:12] = 2
    a = np.eye(4)
    a[:3, :3] = rotation([1, 1, 0], 0.3)
    vol = Volume(labels, a)
    s = extract_slice(vol, "sagittal", vol.voxel_to_world([[10, 10, 10]])[0], order=0, pixel_mm=0.4)
    assert set(np.unique(s.image)) == {0.0, 1.0, 2.0}


@pytest.mark.shared_data
def test_ct_slices_and_click(ct_headsq_dir):
    vol = read_volume(ct_headsq_dir)
    voxel = np.array([30, 40, 50])
    world = vol.voxel_to_world(voxel[None])[0]
    for axis in ("axial", "coronal", "sagittal"):
        s = extract_slice(vol, axis, world)
        r, c = np.rint(s.world_to_pixel(world[None])[0]).astype(int)
        assert s.image[r, c] == vol.data[tuple(voxel)]
        np.testing.assert_array_equal(s.pixel_to_voxel(vol, [r], [c])[0], voxel)
    ax = extract_slice(vol, "axial", world)
    assert ax.shape == (64, 64)
    # the CT's i runs to the subject's left and j to posterior, as the axial view's columns and rows:
    # its axial image is the DICOM slice as stored (pixel_array (rows, cols) = data[:, :, k].T)
    np.testing.assert_array_equal(ax.image, vol.data[:, :, 50].T)


def test_default_window_percentiles_of_nonzero_voxels():
    data = np.zeros((10, 10, 20))
    data.reshape(-1)[:1000] = np.arange(1, 1001)
    level, width = default_window(Volume(data, np.eye(4)))
    # by hand: nonzero values 1..1000, 1st percentile 1 + 0.01 * 999 = 10.99, 99th 990.01
    assert level == pytest.approx((10.99 + 990.01) / 2)
    assert width == pytest.approx(990.01 - 10.99)
    assert default_window(np.zeros((3, 3, 3))) == (0.0, 1.0)
    assert default_window(np.full((3, 3, 3), 7.0)) == (7.0, 1.0)
    np.testing.assert_allclose(apply_window(np.array([0.0, 500.5, 2000.0]), level, width), [0.0, 0.5, 1.0])
    with pytest.raises(InputError):
        apply_window(np.zeros(3), 0.0, 0.0)


def test_orthogonal_png_with_label_contours(tmp_path):
    vol = _marker_volume(_storages()["LPS"])
    labels = Volume((vol.data > 0.5).astype(np.uint8), vol.affine)
    out = tmp_path / "views.png"
    from workbench.imaging.slices import save_orthogonal_png

    save_orthogonal_png(vol, str(out), [10.0, 12.0, 8.0], labels=labels, title="blob")
    raw = out.read_bytes()
    assert raw[:8] == b"\x89PNG\r\n\x1a\n" and 5_000 < len(raw) < 300_000
    import matplotlib.image as mpimg

    img = mpimg.imread(str(out))
    red = (img[..., 0] > 0.8) & (img[..., 1] < 0.3) & (img[..., 2] < 0.3)
    assert red.sum() > 30  # the label contour is drawn
    with pytest.raises(InputError, match="output folder does not exist"):
        save_orthogonal_png(vol, str(tmp_path / "missing" / "v.png"))
