"""The real head CT (../shared/data/ct-headsq, 3.2 x 3.2 x 1.5 mm) through ``workbench airway segment``:
the figures checked against each other (voxel and surface volumes, geodesic and centre-line lengths,
Helmholtz and Webster resonances) and for plausibility (the pharynx's length and areas, resonances in the
range of adult formants for a tract of the imaged length). Skips where the data is absent."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

C = 350.0  # m/s, the acoustics' default speed of sound

#: seeds for this scan (world mm, RAS+): the front of the oral air, and the oropharynx behind the velum
LIPS = (-96.0, -51.2, 58.5)
VIA = (-96.0, -104.0, 60.0)


@pytest.fixture(scope="module")
def ct_airway(ct_headsq_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    from workbench.cli import main

    out = tmp_path_factory.mktemp("airway") / "ct"
    rc = main(["airway", "segment", str(ct_headsq_dir), "--out", str(out), "--lips", *map(str, LIPS),
               "--via", *map(str, VIA)])
    assert rc == 0
    return out, json.loads((out / "airway.json").read_text())


def test_outputs_are_written(ct_airway):
    out, summary = ct_airway
    for name in ("airway_label.nii.gz", "airway_surface.ply", "area_function.csv", "airway.png"):
        assert (out / name).stat().st_size > 0
    from workbench.acoustics.area import load_area_csv
    from workbench.imaging.io import read_volume

    label = read_volume(out / "airway_label.nii.gz")
    assert int(np.asarray(label.data).astype(bool).sum()) == summary["label_voxels"]
    af = load_area_csv(out / "area_function.csv")
    assert af.length * 1e3 == pytest.approx(summary["centre_line_length_mm"], rel=5e-3)  # line resampled


def test_volumes_and_lengths_agree_between_methods(ct_airway):
    _, s = ct_airway
    # the voxel count and the iso-surface (sub-voxel wall, one voxel of side branches more) enclose the
    # same air within a quarter
    assert s["surface_volume_mm3"] == pytest.approx(s["label_volume_mm3"], rel=0.25)
    # the centre line (smoothed, ends 3 mm inside the seeds) is shorter than the voxel staircase path and
    # longer than 85 % of the straight segments glottis - via - lips
    g, v, lips = (np.asarray(p, float) for p in (s["glottis_mm"], VIA, LIPS))
    chord = np.linalg.norm(v - g) + np.linalg.norm(lips - v)
    assert 0.85 * chord < s["centre_line_length_mm"] < s["geodesic_length_mm"]


def test_pharynx_is_plausible(ct_airway):
    _, s = ct_airway
    # the scan shows the pharynx from the lower edge of the field of view (above the larynx) to the velum
    assert 35.0 <= s["pharynx_length_mm"] <= 90.0
    ph = s["pharynx_area_cm2"]
    # adult pharyngeal sections are some tenths to a few cm^2; at 3.2 mm voxels this pharynx is 1 - 3 voxels
    # wide, so its sections come out at the narrow end
    assert 0.05 <= ph["min"] <= 0.5
    assert 0.5 <= ph["max"] <= 5.0
    assert 1.0 <= s["tract_area_cm2"]["max"] <= 8.0  # the oral cavity is wider than the pharynx


def test_resonances_agree_and_are_in_the_adult_range(ct_airway):
    _, s = ct_airway
    helm = np.asarray(s["helmholtz_hz"]["closed"][:3])
    web = np.asarray(s["webster_hz"]["closed"][:3])
    # one air volume, two models: within a quarter of each other (the 1D model misses the side pockets)
    assert np.all(np.abs(helm / web - 1.0) < 0.25), (helm, web)
    # near the quarter-wave resonances of a uniform tube of the same length (the shape moves them)
    quarter = (2 * np.arange(1, 4) - 1) * C / (4 * s["centre_line_length_mm"] * 1e-3)
    assert np.all((helm > 0.5 * quarter) & (helm < 1.6 * quarter)), (helm, quarter)
    # R2 and R3 in the span of adult formants (F2 ~ 800-3000 Hz, F3 ~ 1700-3800 Hz); R1 of this tract, about
    # 10 cm long (the larynx lies below the field of view and the lips are closed), sits just above the adult
    # F1 span (~ 250-1050 Hz): allowed up to 1200 Hz
    for f, (lo, hi) in zip(helm, [(250, 1200), (800, 3000), (1700, 3800)], strict=True):
        assert lo <= f <= hi
