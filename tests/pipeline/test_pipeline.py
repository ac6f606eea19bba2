"""A short pipeline run (3 frames, coarse subject model) on a generated cine phantom: the report page and
results.json, their figures checked against the cine's truth and the issue's targets where a short run
can meet them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.pipeline.conftest import N_FRAMES
from workbench.errors import InputError

#: the shared run builds a cine phantom, tracks it and runs every stage (a minute or two alone)
pytestmark = pytest.mark.timeout(900)


def test_files_and_stage_times(run):
    out, res = run
    for name in ("results.json", "report.html", "activations.csv", "tracking/tracking.json",
                 "subject/subject.json", "audio_image.wav", "audio_truth.wav"):
        assert (out / name).is_file(), name
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["format"] == "workbench-pipeline" and on_disk["n_frames"] == N_FRAMES
    secs = on_disk["seconds"]
    assert {"tracking", "subject_model", "inverse", "acoustics", "report", "total"} <= set(secs)
    assert secs["total"] >= sum(v for k, v in secs.items() if k != "total") - 1e-6
    page = (out / "report.html").read_text()
    for text in ("Targets", "Stage times", "shares with the truth", "Segmentation", "Displacement fields",
                 "activations from the images", "Acoustics", "<audio controls"):
        assert text in page, text
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return
    assert page.count("data:image/png;base64,") >= 4


def test_figures_against_the_truth(run, cine_dir):
    from workbench.tracking.cinedata import CineFolder

    out, res = run
    seg = res["segmentation"]
    assert [r["frame"] for r in seg["frames"]] == list(range(N_FRAMES))
    # the segmentation targets hold on a short run
    assert seg["frames"][0]["dice"] >= 92.0 and seg["frames"][0]["gestures"] <= 10
    assert min(r["dice"] for r in seg["frames"][1:]) >= 90.0
    # the field error is measured against the truth field: here the motion is small (< 1 mm)
    cine = CineFolder.open(cine_dir)
    tf, _, inside = cine.truth_fields()
    for r in res["field"]["frames"]:
        true_mean = float(np.linalg.norm(tf[r["frame"]][inside], axis=1).mean())
        assert r["motion_mean"] == pytest.approx(true_mean, rel=1e-6)
        assert r["field_mean"] <= 1.0
    inv = res["inverse"]
    assert inv["activation_rmse"] <= 0.05
    assert inv["tracking_mm"]["mean"] <= 1.0
    # the truth's peaks over these frames are the cine's own activation table's
    t = np.loadtxt(cine_dir / "activations.csv", delimiter=",", skiprows=1)
    names = (cine_dir / "activations.csv").read_text().splitlines()[0].split(",")[1:]
    span = t[:, 0] <= cine.times[N_FRAMES - 1] + 1e-9
    for c, peak in inv["true_peaks"].items():
        assert peak == pytest.approx(float(t[span, 1 + names.index(c)].max()), rel=0.05, abs=1e-4)
    ac = res["acoustics"]
    assert len(ac["frames"]) == N_FRAMES
    for r in ac["frames"]:
        img, tru = np.array(r["image_hz"]), np.array(r["truth_hz"])
        np.testing.assert_allclose(r["error_pct"], 100 * (img - tru) / tru, rtol=1e-9)
        # adult-male-like tract resonances, in order, and within 10 % of the truth airway's
        assert 150 < tru[0] < tru[1] < tru[2] < 4000
        assert np.all(np.abs(r["error_pct"]) <= 10.0)
        assert r["airway_dice"] >= 65.0  # the thin threshold mask (the areas count partial volume)
        assert abs(r["length_mm"]["image"] - r["length_mm"]["truth"]) <= 10.0
    met = {t["figure"]: t["met"] for t in res["targets"]}
    assert met["frame-0 tongue Dice %"] is True
    assert any("shares" in s or "generic" in s for s in res["shared_with_truth"])


def test_refuses_a_folder_with_other_files(cine_dir, tmp_path):
    from workbench.pipeline.run import run_pipeline

    (tmp_path / "keep.txt").write_text("x")
    with pytest.raises(InputError):
        run_pipeline(cine_dir, tmp_path)
    with pytest.raises(InputError):
        from workbench.pipeline.run import PipelineOptions

        run_pipeline(cine_dir, tmp_path / "new", PipelineOptions(frames=1))
