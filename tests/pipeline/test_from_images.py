"""The inverse from images on a short cine phantom: a subject model built from the tracked frame-0
surface, markers inside the tongue, the estimated fields as motion; the figures checked against the
cine's truth (activations, true marker paths), and the markers against the surface."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.pipeline.conftest import N_FRAMES
from workbench.errors import InputError

pytestmark = pytest.mark.timeout(900)


@pytest.fixture(scope="module")
def tracked_cine(cine_dir: Path, run: tuple[Path, dict]) -> tuple[Path, Path]:
    """The short cine and the pipeline run's tracking of it."""
    return cine_dir, run[0] / "tracking"


@pytest.fixture(scope="module")
def report(tracked_cine: tuple[Path, Path]):
    from workbench.pipeline.inverse import ImageInverseOptions, invert_from_images

    cine, track = tracked_cine
    opts = ImageInverseOptions(element_size=10.0, n_markers=16, iterations=1)
    return invert_from_images(cine, track, opts)


def test_markers_lie_inside_the_surface_and_off_its_nodes(tracked_cine):
    from workbench.geometry import rasterize_surface
    from workbench.imaging.io import read_surface
    from workbench.pipeline.inverse import tongue_markers

    _, track = tracked_cine
    v, f = read_surface(track / "surfaces" / "00.ply")
    v = np.asarray(v)
    m = tongue_markers(v, np.asarray(f), 20, inset=3.0)
    assert m.shape == (20, 3)
    # each marker is inside the surface, at least the inset (less half a grid step) from every vertex
    aff = np.eye(4)
    for p in m:
        aff[:3, 3] = p
        assert rasterize_surface(v, np.asarray(f), aff, (1, 1, 1))[0, 0, 0]
    d = np.linalg.norm(m[:, None] - v[None], axis=2).min(axis=1)
    assert d.min() >= 2.0
    # spread out: no two markers closer than one grid step
    pair = np.linalg.norm(m[:, None] - m[None], axis=2) + np.eye(len(m)) * 1e9
    assert pair.min() >= 2.0 - 1e-9
    with pytest.raises(InputError):
        tongue_markers(v, np.asarray(f), 20, inset=200.0)


def test_inverse_from_images_against_the_truth(report, tracked_cine):
    from workbench.pipeline.inverse import read_activations_csv

    cine, _ = tracked_cine
    res = report.result
    assert len(res.times) - 1 == round((N_FRAMES - 1) * 0.036 / 0.01)
    # the subject model is not the truth's mesh (the generic model has 946 nodes)
    assert report.model_stats["nodes"] != 946
    assert report.model_stats["marker_embedding_gap_max_mm"] < 1e-6
    # the truth activations interpolated onto the steps, recomputed here from the cine's own table
    t, acts = read_activations_csv(cine / "activations.csv")
    for c in ("HG", "AD", "STY"):
        np.testing.assert_allclose(report.truth_activations[c], np.interp(res.times, t, acts[c]))
    err = res.activations - np.column_stack([report.truth_activations[c] for c in res.controls])
    assert report.activation_rmse == pytest.approx(float(np.sqrt(np.mean(err**2))))
    # the target on activations (the truth's stay below 0.03 over these frames)
    assert report.activation_rmse <= 0.05
    # the markers follow their (estimated) targets; against the true paths they are within the targets'
    # own error plus the tracking error
    assert report.tracking_mean <= 1.0
    assert report.truth_tracking_mean <= report.target_error_mean + report.tracking_mean + 1e-9
    # the true marker paths start at the markers
    np.testing.assert_allclose(report.truth_paths[0], report.markers, atol=1e-9)
    s = report.summary()
    assert s["n_markers"] == 16 and set(s["controls"]) >= {"HG", "AD", "STY", "GGP"}


def test_bad_input(tracked_cine, tmp_path):
    from workbench.pipeline.inverse import ImageInverseOptions, invert_from_images

    cine, track = tracked_cine
    with pytest.raises(InputError):
        invert_from_images(cine, tmp_path, ImageInverseOptions())
    with pytest.raises(InputError):
        invert_from_images(cine, track, ImageInverseOptions(bones="floating"))
    with pytest.raises(InputError):
        invert_from_images(cine, track, ImageInverseOptions(), frames=1)
