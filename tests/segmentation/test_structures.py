"""The mandible, the hyoid and the airway: phantom labels, the engine from the generic templates, the
airway's threshold baseline, ``workbench segment --structure`` and the protocol's per-structure rows.

One small subject (2 mm grid, as the phantom tests use). The Dice thresholds sit about 10 points below
what this subject gives (measured 2026-12-22: mandible 65.6 %, hyoid 60.8 %, airway 74.5 %, baseline
94.9 %): far above what a misplaced or collapsed surface gives (the hyoid's template where the
generic model alone puts it: 4 % on a development subject; a surface driven off the bone: 25-30 %),
yet not on the edge of the engine's run-to-run platform differences.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.imaging.phantom import PhantomSubject, generate_subject, load_cohort
from workbench.imaging.phantom.cohort import write_subject
from workbench.segmentation import structures as S

#: minimum Dice (%) per structure on the small subject (see the module docstring)
MIN_DICE = {"mandible": 55.0, "hyoid": 50.0, "airway": 65.0, "baseline": 85.0}


@pytest.fixture(scope="module")
def subject() -> PhantomSubject:
    return generate_subject("M01", "male", 11, spacing=2.0)


def test_labels_exist_and_are_disjoint(subject: PhantomSubject, tmp_path: Path) -> None:
    labs = subject.structures
    assert set(labs) == {"mandible", "hyoid", "airway"}
    tongue = np.asarray(subject.labels.data) > 0
    for name, vol in labs.items():
        d = np.asarray(vol.data)
        assert d.dtype == np.uint8 and d.shape == subject.labels.shape and set(np.unique(d)) == {0, 1}, name
        assert np.allclose(vol.affine, subject.labels.affine)
        assert not (tongue & (d > 0)).any(), name
    assert not ((labs["mandible"].data > 0) & (labs["hyoid"].data > 0)).any()
    # mm^3: the mandible is the largest, the hyoid the smallest
    sizes = {k: int(v.data.sum()) for k, v in labs.items()}
    assert sizes["mandible"] > sizes["airway"] > sizes["hyoid"] > 50
    # written next to the tongue label, and read back from a cohort; an old entry without them loads
    entry = write_subject(subject, tmp_path / "M01", structures=True)
    assert entry["labels_mandible"] == "M01/labels_mandible.nii.gz"
    old = {k: v for k, v in entry.items() if not k.startswith("labels_")}
    (tmp_path / "cohort.json").write_text(json.dumps({"format": "workbench.cohort", "version": 1, "seed": 0,
                                                      "subjects": [entry, {**old, "id": "M02"}]}))
    new, legacy = load_cohort(tmp_path)
    assert new.structure_labels("hyoid") == tmp_path / "M01" / "labels_hyoid.nii.gz"
    assert new.structure_labels("tongue") == new.labels
    assert legacy.structures == () and legacy.structure_labels("airway") is None


def test_templates_are_closed_and_placed(subject: PhantomSubject) -> None:
    from workbench.segmentation.metrics import rasterize
    from workbench.segmentation.remesh import check_closed_surface

    for name in S.TEMPLATE_STRUCTURES:
        v, f = S.template(name)
        check_closed_surface(v, f, name)
        assert subject.image.contains(v).all(), name
        # the template's solid where the generic model alone puts it, against the truth's, mm (the generic
        # mandible's rami reach up to the condyles, the phantom's stop lower: its centroid lies 10 mm higher)
        solid = np.argwhere(np.asarray(rasterize(v, f, subject.image).data) > 0)
        truth = np.argwhere(np.asarray(subject.structures[name].data) > 0)
        gap = subject.image.voxel_to_world(solid).mean(axis=0) - subject.image.voxel_to_world(truth).mean(axis=0)
        assert np.linalg.norm(gap) < 15.0, (name, gap)


@pytest.mark.parametrize("name", S.TEMPLATE_STRUCTURES)
def test_engine_segments_each_structure(subject: PhantomSubject, name: str) -> None:
    res = S.segment_structure(subject.image, name)
    r = S.score(res.labels, subject.structures[name], res.vertices, res.faces)
    assert r["dice"] > MIN_DICE[name], (name, r)
    assert r["mhd"] < 4.0, (name, r)


def test_gestures_are_the_tongues(subject: PhantomSubject) -> None:
    """The four gesture types go in as for the tongue (recorded commands), and an inside point on the
    airway's truth pulls the surface over it."""
    from workbench.segmentation.gestures import DragGesture, PointGesture, SideGesture, winding_numbers

    truth = np.argwhere(np.asarray(subject.structures["airway"].data) > 0)
    inside = subject.image.voxel_to_world(truth[len(truth) // 2][None].astype(float))[0]
    v, _ = S.template("airway")
    p = v[0]
    gestures = [PointGesture(tuple(p)), DragGesture(tuple(v[5]), tuple(v[5] + [0.0, 0.0, 1.0])),
                SideGesture(tuple(inside), "inside"), SideGesture(tuple(p + [40.0, 0.0, 0.0]), "outside")]
    res = S.segment_structure(subject.image, "airway", gestures, init_iterations=20, deform_iterations=20,
                              click_iterations=40)
    kinds = [c.name for c in res.model.commands]
    assert {"add_spring", "add_drag", "add_side"} <= set(kinds)
    assert winding_numbers(inside[None], res.vertices, res.faces)[0] > 0.5


def test_airway_baseline(subject: PhantomSubject) -> None:
    lab = S.airway_baseline(subject.image)
    r = S.score(lab, subject.structures["airway"])
    assert r["dice"] > MIN_DICE["baseline"], r
    with pytest.raises(InputError):
        S.airway_baseline(subject.image, seed=np.array([0.0, 60.0, 40.0]), reach_mm=1.0)


def test_cli_segment_structure(subject: PhantomSubject, tmp_path: Path, capsys) -> None:
    from workbench.cli import main
    from workbench.imaging.phantom.cohort import save_volume

    save_volume(subject.image, tmp_path / "img.nii.gz")
    save_volume(subject.structures["hyoid"], tmp_path / "hyoid.nii.gz")
    out = tmp_path / "seg"
    assert main(["segment", "--structure", "hyoid", "--target", str(tmp_path / "img.nii.gz"), "--out", str(out),
                 "--ground-truth", str(tmp_path / "hyoid.nii.gz")]) == 0
    text = capsys.readouterr().out
    assert "Dice" in text and (out / "labels.nii.gz").is_file() and (out / "session.json").is_file()
    dice = float(text.split("Dice ")[1].split(" %")[0])
    assert dice > MIN_DICE["hyoid"]
    # the session names the template's generators, so it replays bit for bit from the target alone
    from workbench.imaging.io import read_surface
    from workbench.sessions.replay import replay

    got = replay(out / "session.json")
    v, _ = read_surface(out / "surface.ply")
    assert np.allclose(got.vertices, v, atol=1e-4)
    # the tongue still needs its source
    assert main(["segment", "--target", str(tmp_path / "img.nii.gz"), "--out", str(tmp_path / "t")]) == 2


def test_protocol_structures_option() -> None:
    from workbench.segmentation.protocol import check_structures, structures_summary

    assert check_structures("airway,tongue") == ["tongue", "airway"]
    with pytest.raises(InputError):
        check_structures("tongue,jaw")
    rows = [{"tag": "structure:hyoid", "target": "M01", "before_dice": 60.0, "before_mhd": 2.0, "after_dice": 70.0,
             "after_mhd": 1.5, "clicks": 3},
            {"tag": "baseline:airway", "target": "M01", "before_dice": 90.0, "before_mhd": 1.0, "after_dice": 90.0,
             "after_mhd": 1.0, "clicks": 0}]
    table = structures_summary(rows)
    assert [(r["structure"], r["method"]) for r in table] == [("hyoid", "engine"), ("airway", "threshold baseline")]
    assert table[0]["after_dice_mean"] == 70.0
