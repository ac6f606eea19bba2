"""Tagged stacks of the cine phantom: the cine's other outputs unchanged by them (a recorded hash, and
the same folder written with and without tags), the tags carried by the truth motion (against the truth
displacement field), the modulation and its fading against the formula, and the files."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.imaging.phantom.cine import (
    TONGUE,
    CineTruth,
    acquire_frame,
    fine_grid,
    simulate_cine,
    truth_labels,
)
from workbench.imaging.phantom.cine_tags import (
    TAG_ACQUISITIONS,
    TAG_SPACING_MM,
    TAG_T1_S,
    TongueMotion,
    material_coordinates,
    tag_seed,
    tagged_object,
)
from workbench.imaging.phantom.cine_writer import frame_seed, write_cine

N_FRAMES = 4
#: sha256 of acquire_frame's stack (data, then affine) for the label map of _labels(), noise stream
#: [0, 3], recorded with the code before the tagged stacks existed
STACK_SHA256 = "1dea46389b168590ba0a170c6513d1036d8762ed3578cc995142923e1babc4a8"


def _labels() -> tuple[np.ndarray, np.ndarray]:
    ijk = np.stack(np.meshgrid(*[np.arange(s) for s in (30, 28, 26)], indexing="ij"), -1).astype(float)
    lab = np.zeros((30, 28, 26), dtype=np.uint8)
    for code, c, r in ((5, (8, 8, 8), 6), (1, (16, 14, 13), 8), (2, (24, 20, 18), 4), (3, (6, 22, 20), 3),
                       (4, (22, 6, 6), 4)):
        lab[np.linalg.norm(ijk - c, axis=-1) < r] = code
    aff = np.diag([0.9375, 0.9375, 0.9375, 1.0])
    aff[:3, 3] = (-10.0, 5.0, 2.5)
    return lab, aff


@pytest.fixture(scope="module")
def truth() -> CineTruth:
    return simulate_cine(n_frames=N_FRAMES)


@pytest.fixture(scope="module")
def both(truth: CineTruth, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("cine_tags")
    write_cine(root / "tags", seed=2, truth=truth)
    write_cine(root / "plain", seed=2, truth=truth, tags=False)
    return root / "tags", root / "plain"


def test_the_cine_stack_is_as_before():
    lab, aff = _labels()
    v = acquire_frame(lab, aff, np.random.default_rng([0, 3]))
    digest = hashlib.sha256(np.ascontiguousarray(v.data).tobytes() + np.asarray(v.affine, dtype=np.float64).tobytes())
    assert digest.hexdigest() == STACK_SHA256


def test_other_outputs_do_not_depend_on_the_tags(both):
    tags, plain = both
    for f in range(N_FRAMES):
        for name in ("cine.nii.gz", "labels.nii.gz", "tongue.ply"):
            assert (tags / "frames" / f"{f:02d}" / name).read_bytes() == (plain / "frames" / f"{f:02d}" / name).read_bytes()
        assert sorted(p.name for p in (tags / "frames" / f"{f:02d}").glob("tag_*")) == [
            f"tag_{n}.nii.gz" for n in sorted(TAG_ACQUISITIONS)]
        assert not list((plain / "frames" / f"{f:02d}").glob("tag_*"))
    with np.load(tags / "displacement.npz") as a, np.load(plain / "displacement.npz") as b:
        assert all(np.array_equal(a[k], b[k]) for k in b.files)
    # the tag noise has streams of its own
    assert not np.array_equal(tag_seed(2, 1, "y").standard_normal(8), frame_seed(2, 1).standard_normal(8))


def test_tagged_stacks_geometry_and_index(both):
    import json

    from workbench.imaging.io import read_volume

    tags, plain = both
    idx = json.loads((tags / "cine.json").read_text())
    assert idx["tagged"]["spacing_mm"] == TAG_SPACING_MM and idx["tagged"]["t1_s"] == TAG_T1_S
    assert json.loads((plain / "cine.json").read_text())["tagged"] is None
    cine = read_volume(tags / "frames" / "01" / "cine.nii.gz")
    for name, (direction, axis) in TAG_ACQUISITIONS.items():
        v = read_volume(tags / "frames" / "01" / f"tag_{name}.nii.gz")
        step = np.abs(np.diag(v.affine)[:3])
        assert step[axis] == pytest.approx(6.0) and np.allclose(np.delete(step, axis), 1.875)
        assert direction != axis  # the tags lie across the slices, not along them
        if axis == 0:
            assert v.shape == cine.shape and np.allclose(v.affine, cine.affine)


def test_material_coordinates_invert_the_truth_motion(truth: CineTruth):
    from workbench.imaging.phantom.cine import FINE_MM, displacement_fields
    from workbench.imaging.volume import sample_voxels

    aff, shape = fine_grid(truth)
    motion = TongueMotion.of(truth, FINE_MM)
    fields, faff, _ = displacement_fields(truth)
    f = N_FRAMES - 1
    lab = truth_labels(truth, f, aff, shape)
    mat = material_coordinates(truth, f, lab, aff, motion)
    m = lab == TONGUE
    x = np.argwhere(m) * FINE_MM + aff[:3, 3]
    big_x = mat[m].astype(np.float64)
    ijk = (big_x - faff[:3, 3]) / faff[0, 0]
    u = np.stack([sample_voxels(fields[f][..., c], ijk) for c in range(3)], axis=1)
    gap = np.linalg.norm(big_x + u - x, axis=1)  # the truth field carries X back to x
    assert np.linalg.norm(x - big_x, axis=1).mean() > 0.3  # it did move
    assert np.median(gap) < 0.02 and np.percentile(gap, 99) < 0.1
    # outside the moving structures the tissue stays where it is
    still = lab == 0
    assert np.allclose(mat[still], (np.argwhere(still) * FINE_MM + aff[:3, 3]), atol=1e-4)


def test_modulation_and_fading_follow_the_formula():
    lab = np.full((4, 4, 40), TONGUE, dtype=np.uint8)
    z = 0.5 * np.arange(40)
    mat = np.zeros((4, 4, 40, 3), dtype=np.float32)
    mat[..., 2] = z
    for t in (0.0, 0.3, 0.9):
        obj = tagged_object(lab, mat, t, 2)
        a = np.exp(-t / TAG_T1_S)
        want = 0.35 * (1 - a + a * 0.5 * (1 + np.cos(2 * np.pi * z / TAG_SPACING_MM)))
        assert np.allclose(obj[0, 0], want, atol=1e-6)
    with pytest.raises(InputError, match="direction"):
        tagged_object(lab, mat, 0.0, 3)
