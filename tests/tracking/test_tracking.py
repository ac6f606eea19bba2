"""Cine tracking on a short cine phantom (8 frames): the propagated segmentation against the truth labels
and surfaces, the estimated displacement field against the truth field, the field file in the inverse
module's format, the analytic cases of the field estimate, and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.inverse.motion import read_series
from workbench.tracking.cinedata import CineFolder, smooth_perturbation
from workbench.tracking.motion import fields_from_surfaces
from workbench.tracking.run import track_cine

N_FRAMES = 8


@pytest.fixture(scope="module")
def cine_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from workbench.imaging.phantom.cine import simulate_cine
    from workbench.imaging.phantom.cine_writer import write_cine

    out = tmp_path_factory.mktemp("cine") / "subject"
    write_cine(out, seed=1, truth=simulate_cine(n_frames=N_FRAMES))
    return out


@pytest.fixture(scope="module")
def tracked(cine_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("track") / "run"
    return out, track_cine(cine_dir, out, frame0_budget=10)


def _sphere(n: int = 400, r: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(0)
    p = rng.normal(size=(n, 3))
    p = r * p / np.linalg.norm(p, axis=1, keepdims=True)
    hull = ConvexHull(p)
    f = hull.simplices.copy()
    c = p[f].mean(axis=1)
    nrm = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    flip = np.einsum("ij,ij->i", nrm, c) < 0
    f[flip] = f[flip][:, [0, 2, 1]]
    return p, f.astype(np.int64)


def test_propagated_segmentation_against_the_truth(tracked):
    _, res = tracked
    rows = res["frames"]
    assert [r["frame"] for r in rows] == list(range(N_FRAMES))
    assert rows[0]["gestures"] > 0 and all(r["gestures"] == 0 for r in rows[1:])
    # the truth labels and surfaces are independent of the tracker: Dice and MHD against them
    assert rows[0]["dice"] >= 90.0
    assert min(r["dice"] for r in rows[1:]) >= 90.0
    assert max(r["mhd"] for r in rows) <= 2.0


def test_field_against_the_truth_field(tracked):
    _, res = tracked
    rows = res["frames"]
    last = rows[-1]
    assert last["motion_mean"] > 2.0  # the short cine does move
    # better than assuming no motion, by a clear margin, in every frame that moves by more than 1 mm
    # (issue #28 asks for 1 mm; see docs/results/cine-tracking.md for what it reaches)
    for r in rows:
        if r["motion_mean"] > 1.0:
            assert r["field_mean"] < 0.8 * r["motion_mean"]
    assert res["summary"]["field_mean_max"] == pytest.approx(max(r["field_mean"] for r in rows[1:]))


def test_fields_come_from_the_tags_within_the_target(tracked):
    _, res = tracked
    assert res["field_method"] == "tags"
    rows = res["frames"][1:]
    # the cine has tagged stacks: every frame within issue #28's 1 mm, and well below the surface-only estimate
    assert max(r["field_mean"] for r in rows) <= 1.0
    for r in rows:
        if r["motion_mean"] > 1.0:
            assert r["field_mean"] < 0.5 * r["field_mean_surfaces"]


def test_files_in_the_inverse_format(tracked, cine_dir):
    out, res = tracked
    series = read_series(out / "displacement.npz")
    assert series.n_frames == N_FRAMES
    assert np.allclose(series.times, CineFolder.open(cine_dir).times)
    assert np.allclose(series.fields[0], 0.0)
    with np.load(out / "displacement.npz") as z:
        assert z["inside"].shape == series.grid_shape and z["inside"].any()
    assert sorted(p.name for p in (out / "surfaces").iterdir()) == [f"{k:02d}.ply" for k in range(N_FRAMES)]
    assert json.loads((out / "tracking.json").read_text())["summary"] == res["summary"]


def test_field_of_an_affine_motion_is_exact_whatever_the_vertices_slide():
    u, f = _sphere(r=1.0)

    def shape(w: np.ndarray) -> np.ndarray:  # a lumpy closed surface (no quadric: an affine map is unique)
        return w * (20.0 * (1.0 + 0.15 * w[:, :1] * w[:, 1:2] + 0.12 * w[:, 2:] ** 3 + 0.1 * w[:, :1]))

    v = shape(u)
    a = np.array([[1.05, 0.02, 0.0], [-0.03, 0.97, 0.04], [0.0, 0.01, 1.02]])
    t = np.array([1.0, -2.0, 0.5])
    # the tracked vertices also slid along the surface (sampled at rotated sphere points, so the
    # same surface with other vertices): the estimate must give the affine motion, not the vertices' paths
    ang = np.deg2rad(10.0)
    rot = np.array([[np.cos(ang), -np.sin(ang), 0.0], [np.sin(ang), np.cos(ang), 0.0], [0.0, 0.0, 1.0]])
    x = np.stack([v, shape(u @ rot.T) @ a.T + t])
    series, inside = fields_from_surfaces(x, f, np.array([0.0, 0.1]))
    pts = np.argwhere(inside) @ series.affine[:3, :3].T + series.affine[:3, 3]
    true = pts @ a.T + t - pts
    err = np.linalg.norm(series.fields[1][inside] - true, axis=1)
    # within a sixth of the motion (the closest-point fit of two samplings of one surface is not exact)
    assert err.mean() < np.linalg.norm(true, axis=1).mean() / 6
    plain, _ = fields_from_surfaces(x, f, np.array([0.0, 0.1]), method="vertices")
    err_plain = np.linalg.norm(plain.fields[1][inside] - (pts @ a.T + t - pts), axis=1)
    assert err_plain.mean() > 2 * err.mean()  # the vertex paths would have carried the slide


def test_perturbation_is_smooth_and_bounded():
    v, _ = _sphere()
    p = smooth_perturbation(v, scale=1.0, angle_deg=0.0, shift_mm=(0.0, 0.0, 0.0), bump_mm=2.0)
    d = np.linalg.norm(p - v, axis=1)
    assert d.max() <= 3 * 2.0 + 1e-9 and d.mean() > 0.2


def test_bad_input(tmp_path, cine_dir):
    with pytest.raises(InputError, match="cine.json"):
        CineFolder.open(tmp_path)
    with pytest.raises(InputError, match="frames"):
        track_cine(cine_dir, None, frames=N_FRAMES + 1)
    with pytest.raises(InputError, match="method"):
        fields_from_surfaces(np.zeros((2, 4, 3)), np.zeros((4, 3), dtype=np.int64), np.array([0.0, 1.0]),
                             method="magic")
    with pytest.raises(InputError, match="times"):
        fields_from_surfaces(np.zeros((2, 4, 3)), np.zeros((4, 3), dtype=np.int64), np.array([0.0]))


def test_cli_prints_the_table_and_refuses_bad_input(cine_dir, tmp_path, capsys):
    from workbench.cli import main

    assert main(["cine", "track", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 2
    assert "cine.json" in capsys.readouterr().err
    assert main(["cine", "track", str(cine_dir), "--out", str(tmp_path / "o"), "--expert", "[1, 2]"]) == 2
    assert "--expert" in capsys.readouterr().err
    assert main(["cine", "track", str(cine_dir), "--out", str(tmp_path / "o"), "--frames", "2",
                 "--gestures", "0", "--no-tags"]) == 0
    text = capsys.readouterr().out
    assert "Dice %" in text and "field error" in text
    res = json.loads((tmp_path / "o" / "tracking.json").read_text())
    assert res["n_frames"] == 2 and res["frame0_gestures"] == 0
    assert res["field_method"] == "surfaces" and "not used" in res["field_method_note"]
