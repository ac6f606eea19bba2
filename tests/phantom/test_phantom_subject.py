"""One subject: ground-truth surface and labels agree, tissue intensities are confusable, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy import ndimage

from workbench.errors import InputError
from workbench.geometry import rasterize_surface
from workbench.imaging.phantom import generate_subject
from workbench.imaging.phantom.anatomy import TISSUE_CODES
from workbench.imaging.phantom.surface import is_closed_outward
from workbench.imaging.volume import dice


def test_surface_is_watertight_with_outward_normals(small_subject) -> None:
    v, f = small_subject.tongue_vertices, small_subject.tongue_faces
    assert v.dtype == np.float64 and f.dtype == np.int64 and v.shape[1] == 3 and f.shape[1] == 3
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    assert is_closed_outward(v, f)
    # outward: moving a vertex along its normal leaves the label's interior
    n = mesh.vertex_normals
    lab = small_subject.labels
    out = lab.sample(v + 3.0 * n)
    inn = lab.sample(v - 3.0 * n)
    assert out.mean() < 0.1 and inn.mean() > 0.9


def test_labels_match_the_rasterised_surface(small_subject) -> None:
    lab = small_subject.labels
    assert lab.data.dtype == np.uint8 and set(np.unique(lab.data)) == {0, 1}
    raster = rasterize_surface(small_subject.tongue_vertices, small_subject.tongue_faces, lab.affine, lab.shape)
    assert dice(raster, lab.data) >= 0.99
    # the surface's volume agrees with the voxel count of its label
    vol = trimesh.Trimesh(small_subject.tongue_vertices, small_subject.tongue_faces, process=False).volume
    assert vol == pytest.approx(lab.data.sum() * np.prod(lab.spacing), rel=0.03)
    # a plausible adult tongue: 50 to 140 cm^3
    assert 50e3 < vol < 140e3
    # the tissue map's tongue class is the label
    assert np.array_equal(small_subject.tissues.data == TISSUE_CODES["tongue"], lab.data == 1)


def _winding_number(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalised winding number of a closed surface at points: sum of the triangles' solid angles / 4 pi."""
    out = []
    for chunk in np.array_split(points, max(1, len(points) // 40)):
        a, b, c = (vertices[faces[:, i]][None, :, :] - chunk[:, None, :] for i in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        num = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc + np.einsum("pfi,pfi->pf", a, c) * lb
               + np.einsum("pfi,pfi->pf", b, c) * la)
        out.append(np.arctan2(num, den).sum(axis=1) / (2 * np.pi))
    return np.concatenate(out)


def test_rasteriser_agrees_with_the_winding_number(small_subject) -> None:
    v, f = small_subject.tongue_vertices, small_subject.tongue_faces
    lab = small_subject.labels
    raster = rasterize_surface(v, f, lab.affine, lab.shape)
    near = np.argwhere(ndimage.binary_dilation(raster, iterations=2) & ~ndimage.binary_erosion(raster, iterations=2))
    rng = np.random.default_rng(0)
    pick = near[rng.choice(len(near), size=min(150, len(near)), replace=False)]
    inside = _winding_number(v, f, lab.voxel_to_world(pick.astype(float))) > 0.5
    agree = np.mean(inside == raster[tuple(pick.T)].astype(bool))
    assert agree >= 0.99


def _eroded_mean(img: np.ndarray, mask: np.ndarray) -> float:
    core = ndimage.binary_erosion(mask, iterations=1)
    assert core.sum() > 20
    return float(img[core].mean())


@pytest.mark.parametrize("which", ["small_subject", "small_female"])
def test_tongue_glands_and_floor_of_mouth_look_alike(which, request) -> None:
    s = request.getfixturevalue(which)
    img, t = s.image.data, s.tissues.data
    m = {name: _eroded_mean(img, t == code) for name, code in TISSUE_CODES.items()
         if name in ("tongue", "floor_of_mouth", "sublingual_gland", "submandibular_gland", "fat", "muscle")}
    # the tongue's direct neighbours within 12 %; the submandibular glands (farther, another bias level)
    # within 20 %; the contrast of the acquisition draws them within 6-8 % of the tongue before bias,
    # texture, partial volume and noise
    assert m["floor_of_mouth"] == pytest.approx(m["tongue"], rel=0.12)
    assert m["sublingual_gland"] == pytest.approx(m["tongue"], rel=0.12)
    assert m["submandibular_gland"] == pytest.approx(m["tongue"], rel=0.2)
    assert m["fat"] > 1.8 * m["tongue"]
    # the tongue fuses into the floor of the mouth: no darker band between them
    tongue, fom = t == TISSUE_CODES["tongue"], t == TISSUE_CODES["floor_of_mouth"]
    interface = ndimage.binary_dilation(tongue, iterations=1) & ndimage.binary_dilation(fom, iterations=1)
    assert interface.sum() > 50
    assert float(img[interface].mean()) > 0.8 * min(m["tongue"], m["floor_of_mouth"])


def test_same_seed_same_subject_other_seed_other_subject(small_subject) -> None:
    again = generate_subject("M01", "male", 11, spacing=2.0)
    assert np.array_equal(again.image.data, small_subject.image.data)
    assert np.array_equal(again.labels.data, small_subject.labels.data)
    assert np.array_equal(again.tongue_faces, small_subject.tongue_faces)
    other = generate_subject("M01", "male", 12, spacing=2.0)
    assert not np.array_equal(other.labels.data, small_subject.labels.data)


def test_description_holds_the_parameters(small_subject) -> None:
    d = small_subject.description
    for key in ("pose_rotation_deg", "pose_translation_mm", "jaw_opening_deg", "palate_height_mm",
                "floor_thickness_mm", "gland_scale"):
        assert key in d["surroundings"]
    for key in ("intensity", "bias_strength", "noise_sigma", "gain"):
        assert key in d["acquisition"]
    assert d["group"] == "male" and d["seed"] == 11
    assert d["ground_truth"]["tongue_label_voxels"] == int(small_subject.labels.data.sum())


def test_image_is_isotropic_float32_in_ras(small_subject) -> None:
    img = small_subject.image
    assert img.data.dtype == np.float32
    np.testing.assert_allclose(img.spacing, [2.0, 2.0, 2.0])
    assert np.all(np.diag(img.affine)[:3] > 0)
    assert img.data.min() >= 0


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"group": "other"}, "group"), ({"seed": -1}, "seed"), ({"spacing": 0.0}, "spacing"),
    ({"fov_mm": (10.0, 10.0)}, "fov_mm"),
])
def test_bad_arguments_raise_clear_errors(kwargs, name) -> None:
    args = {"group": "male", "seed": 1, "spacing": 2.0} | kwargs
    with pytest.raises(InputError) as err:
        generate_subject("M01", **args)
    assert name in str(err.value)
