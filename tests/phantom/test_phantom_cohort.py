"""Cohort on disk: layout, byte-for-byte reproducibility, atomic output, bad arguments."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from workbench.errors import FormatError, InputError
from workbench.geometry import rasterize_surface
from workbench.imaging.io import read_surface, read_volume
from workbench.imaging.phantom import cohort as cohort_mod
from workbench.imaging.phantom import load_cohort, write_cohort
from workbench.imaging.phantom.surface import is_closed_outward
from workbench.imaging.volume import dice

FAST = {"spacing": 3.0, "recon_iterations": 1}


def _hashes(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def two(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("c") / "cohort"
    write_cohort(out, 2, seed=5, workers=1, **FAST)
    return out


def test_layout_and_contents(two: Path) -> None:
    index = json.loads((two / "cohort.json").read_text())
    assert index["format"] == "workbench.cohort" and index["version"] == 1 and index["seed"] == 5
    assert [s["id"] for s in index["subjects"]] == ["M01", "F01"]
    assert index["subjects"][0] == {"id": "M01", "group": "male", "image": "M01/image.nii.gz",
                                    "labels": "M01/labels.nii.gz", "surface": "M01/tongue.ply",
                                    "description": "M01/subject.json",
                                    "labels_mandible": "M01/labels_mandible.nii.gz",
                                    "labels_hyoid": "M01/labels_hyoid.nii.gz",
                                    "labels_airway": "M01/labels_airway.nii.gz"}
    entries = load_cohort(two)
    assert [(e.id, e.group) for e in entries] == [("M01", "male"), ("F01", "female")]
    for e in entries:
        img = read_volume(e.image)
        lab = read_volume(e.labels)
        v, f = read_surface(e.surface)
        assert img.data.dtype == np.float32 and lab.data.dtype == np.uint8
        np.testing.assert_allclose(img.affine, lab.affine)
        assert is_closed_outward(v, f)
        assert dice(rasterize_surface(v, f, lab.affine, lab.shape), lab.data) >= 0.99
        desc = e.load_description()
        assert desc["id"] == e.id and desc["group"] == e.group


def test_same_seed_gives_identical_files_in_any_number_of_workers(two: Path, tmp_path: Path) -> None:
    again = write_cohort(tmp_path / "again", 2, seed=5, workers=2, **FAST)
    assert _hashes(again) == _hashes(two)
    other = write_cohort(tmp_path / "other", 2, seed=6, workers=1, **FAST)
    assert _hashes(other)["M01/image.nii.gz"] != _hashes(two)["M01/image.nii.gz"]


def test_subject_files_do_not_depend_on_the_cohort_size(two: Path, tmp_path: Path) -> None:
    three = write_cohort(tmp_path / "three", 3, seed=5, workers=1, **FAST)
    h2, h3 = _hashes(two), _hashes(three)
    assert h3["M01/labels.nii.gz"] == h2["M01/labels.nii.gz"]
    assert h3["F01/image.nii.gz"] == h2["F01/image.nii.gz"]
    assert [e.id for e in load_cohort(three)] == ["M01", "M02", "F01"]


def test_failure_leaves_nothing_behind(tmp_path: Path, monkeypatch) -> None:
    calls = []
    real = cohort_mod.generate_subject

    def flaky(sid, group, seed, **kw):
        calls.append(sid)
        if len(calls) == 2:
            raise RuntimeError("disk on fire")
        return real(sid, group, seed, **kw)

    monkeypatch.setattr(cohort_mod, "generate_subject", flaky)
    with pytest.raises(RuntimeError):
        write_cohort(tmp_path / "out", 2, seed=1, workers=1, **FAST)
    assert list(tmp_path.iterdir()) == []


def test_a_previous_cohort_is_replaced_only_when_the_new_one_is_complete(tmp_path: Path, monkeypatch) -> None:
    out = write_cohort(tmp_path / "c", 1, seed=1, workers=1, **FAST)
    before = _hashes(out)

    def broken(*a, **k):
        raise RuntimeError("boom")

    monkeypatch.setattr(cohort_mod, "generate_subject", broken)
    with pytest.raises(RuntimeError):
        write_cohort(out, 1, seed=2, workers=1, **FAST)
    assert _hashes(out) == before
    monkeypatch.undo()
    write_cohort(out, 1, seed=2, workers=1, **FAST)
    assert json.loads((out / "cohort.json").read_text())["seed"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c"]


@pytest.mark.parametrize(("n", "seed", "workers"), [(0, 0, 1), (-3, 0, 1), (2, -1, 1), (2, 0, 0), (1.5, 0, 1)])
def test_bad_counts_and_seeds(tmp_path: Path, n, seed, workers) -> None:
    with pytest.raises(InputError):
        write_cohort(tmp_path / "x", n, seed=seed, workers=workers, **FAST)
    assert not (tmp_path / "x").exists()


def test_unwritable_or_foreign_output(tmp_path: Path) -> None:
    afile = tmp_path / "file.txt"
    afile.write_text("x")
    with pytest.raises(InputError, match="parent folder"):
        write_cohort(afile / "cohort", 1, **FAST)
    with pytest.raises(InputError, match="not a folder"):
        write_cohort(afile, 1, **FAST)
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    with pytest.raises(InputError, match="refusing"):
        write_cohort(foreign, 1, **FAST)
    assert (foreign / "thesis.tex").read_text() == "precious"
    with pytest.raises(InputError, match="parent folder"):
        write_cohort(tmp_path / "missing" / "deeper", 1, **FAST)


def test_load_cohort_errors(two: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no cohort.json"):
        load_cohort(tmp_path)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "cohort.json").write_text("{not json")
    with pytest.raises(FormatError, match="JSON"):
        load_cohort(bad)
    (bad / "cohort.json").write_text(json.dumps({"format": "workbench.cohort", "version": 99, "subjects": []}))
    with pytest.raises(FormatError, match="version"):
        load_cohort(bad)
    index = json.loads((two / "cohort.json").read_text())
    (bad / "cohort.json").write_text(json.dumps(index))
    with pytest.raises(InputError, match="missing file"):
        load_cohort(bad)


def test_an_error_in_a_worker_process_leaves_nothing_behind(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="field of view"):
        write_cohort(tmp_path / "c", 2, seed=0, workers=2, spacing=3.0, fov_mm=(10.0, 10.0, 10.0))
    assert list(tmp_path.iterdir()) == []
