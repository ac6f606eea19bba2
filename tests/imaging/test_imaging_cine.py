"""The cine phantom: frame count and timing, truth labels against the truth surfaces, the displacement
field against the FE motion, the activations against their formula, the acquisition's geometry and noise,
and determinism by seed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.imaging.phantom.cine import (
    CINE_PATTERN,
    FRAME_INTERVAL,
    INTENSITY,
    NOISE_SIGMA,
    TONGUE,
    CineTruth,
    acquire_frame,
    fine_grid,
    simulate_cine,
    truth_labels,
)
from workbench.imaging.phantom.cine_writer import frame_seed, write_cine


def _volume(v: np.ndarray, f: np.ndarray) -> float:
    """Enclosed volume (mm^3) by the divergence theorem."""
    p = v[f]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


@pytest.fixture(scope="module")
def truth() -> CineTruth:
    return simulate_cine()


@pytest.fixture(scope="module")
def written(truth: CineTruth, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("cine") / "subject"
    index = write_cine(out, seed=3, truth=truth)
    return out, index


def test_frames_and_timing(truth: CineTruth, written):
    out, index = written
    assert truth.n_frames == 26 and index["n_frames"] == 26
    assert np.allclose(truth.times, FRAME_INTERVAL * np.arange(26))
    assert truth.times[-1] == pytest.approx(0.9)
    assert sorted(p.name for p in (out / "frames").iterdir()) == [f"{k:02d}" for k in range(26)]
    assert json.loads((out / "cine.json").read_text())["times_s"] == pytest.approx(truth.times.tolist())
    assert (out / "cine.png").stat().st_size > 10_000


def test_stack_geometry_is_cine_like(written):
    from workbench.imaging.io import read_volume

    out, _ = written
    st = read_volume(out / "frames" / "05" / "cine.nii.gz")
    sp = np.linalg.norm(st.affine[:3, :3], axis=0)
    assert sp == pytest.approx([6.0, 1.875, 1.875])  # sagittal slices 6 mm apart, 1.875 mm in-plane
    lab = read_volume(out / "frames" / "05" / "labels.nii.gz")
    # as many whole 6 mm slabs as fit across the label grid along x, centred on it
    ext_lab = lab.shape[0] * float(lab.affine[0, 0])
    assert st.shape[0] == int(ext_lab // 6.0)
    centre_lab = lab.affine[0, 3] + 0.5 * (lab.shape[0] - 1) * lab.affine[0, 0]
    centre_st = st.affine[0, 3] + 0.5 * (st.shape[0] - 1) * 6.0
    assert centre_st == pytest.approx(centre_lab, abs=1e-6)
    # in-plane: 2 x 2 blocks of the label grid, the block centre half a fine voxel past the first one
    assert st.affine[1, 3] == pytest.approx(lab.affine[1, 3] + 0.5 * lab.affine[1, 1])


def test_labels_match_the_surfaces(truth: CineTruth, written):
    from workbench.imaging.io import read_surface, read_volume

    out, index = written
    vols = []
    for f in (0, 8, 16, 25):
        lab = read_volume(out / "frames" / f"{f:02d}" / "labels.nii.gz")
        v, fc = read_surface(out / "frames" / f"{f:02d}" / "tongue.ply")
        vs = _volume(v, fc)
        vl = float((np.asarray(lab.data) == TONGUE).sum()) * abs(np.linalg.det(lab.affine[:3, :3]))
        assert vl == pytest.approx(vs, rel=0.01), f  # 0.94 mm voxels of a ~100 cm^3 tongue
        vols.append(vs)
        assert np.array_equal(np.asarray(lab.data), truth_labels(truth, f, lab.affine, lab.shape))
    # the tongue's tissue is nearly incompressible: its volume stays within 1 % while it moves
    assert max(vols) / min(vols) < 1.01


def test_the_tongue_and_jaw_move(truth: CineTruth):
    disp = np.linalg.norm(truth.nodes - truth.nodes[0], axis=2).max(axis=1)  # (F,) mm
    assert disp[0] == 0.0
    assert 3.0 < disp.max() < 20.0
    v0, _ = truth.body_surface("mandible", 0)
    moved = [np.linalg.norm(truth.body_surface("mandible", f)[0] - v0, axis=1).max() for f in range(truth.n_frames)]
    assert max(moved) > 0.5
    # rigid: the distances between bone vertices do not change
    vf, _ = truth.body_surface("mandible", int(np.argmax(moved)))
    i = np.arange(0, v0.shape[0], 7)
    d0 = np.linalg.norm(v0[i, None] - v0[None, i], axis=2)
    df = np.linalg.norm(vf[i, None] - vf[None, i], axis=2)
    assert np.abs(df - d0).max() < 1e-6


def test_displacement_field_follows_the_fe_motion(truth: CineTruth, written):
    from workbench.anatomy.generic import default_model
    from workbench.inverse.motion import read_series

    out, _ = written
    series = read_series(out / "displacement.npz")
    assert series.n_frames == truth.n_frames and np.allclose(series.times, truth.times)
    assert np.abs(series.fields[0]).max() == 0.0
    cells = np.concatenate(list(default_model().mesh.cells.values()))  # hex8: the centroid is the node mean
    c0 = truth.nodes[0][cells].mean(axis=1)
    errs = []
    for f in (8, 16, 21):
        expected = truth.nodes[f][cells].mean(axis=1)
        got = c0 + series.sample(f, c0)
        errs.append(np.linalg.norm(got - expected, axis=1))
        motion = np.linalg.norm(expected - c0, axis=1).mean()
        assert motion > 1.0  # the comparison is not trivial
    e = np.concatenate(errs)
    assert e.mean() < 0.15 and np.percentile(e, 95) < 0.4  # mm, 2 mm grid of a linear interpolant


def test_activations_are_the_pattern(truth: CineTruth, written):
    out, _ = written
    rows = (out / "activations_frames.csv").read_text().splitlines()
    names = rows[0].split(",")[1:]
    table = np.array([[float(x) for x in r.split(",")] for r in rows[1:]])
    assert set(names) == set(CINE_PATTERN) and table.shape == (26, 1 + len(names))
    for j, name in enumerate(names):
        peak, frame, width = CINE_PATTERN[name]
        formula = peak * np.exp(-0.5 * ((np.arange(26) - frame) / width) ** 2)
        assert np.allclose(table[:, 1 + j], formula, rtol=1e-5, atol=1e-7)
        assert int(np.argmax(table[:, 1 + j])) == int(round(frame))


def test_acquisition_noise_and_determinism(truth: CineTruth):
    aff, shape = fine_grid(truth)
    lab = truth_labels(truth, 3, aff, shape)
    clean = acquire_frame(lab, aff, None).data
    a = acquire_frame(lab, aff, frame_seed(0, 3)).data
    b = acquire_frame(lab, aff, frame_seed(0, 3)).data
    c = acquire_frame(lab, aff, frame_seed(1, 3)).data
    d = acquire_frame(lab, aff, frame_seed(0, 4)).data
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(a, d)
    # where the slab holds soft tissue only, the noise-free value is the tissue's intensity, and two noise
    # draws differ by sqrt(2) sigma (Rician ~ Gaussian at this SNR)
    flat = np.isclose(clean, INTENSITY[0], atol=1e-6)
    assert flat.sum() > 1000
    assert np.std((a - c)[flat]) == pytest.approx(np.sqrt(2) * NOISE_SIGMA, rel=0.1)
    assert np.mean(a[flat]) == pytest.approx(INTENSITY[0], abs=0.01)


def test_bad_options_are_named():
    with pytest.raises(InputError, match="n_frames"):
        simulate_cine(n_frames=1)
    with pytest.raises(InputError, match="h"):
        simulate_cine(h=0.05)
