"""`workbench segment` on files, and the protocol's per-run function on a tiny cohort-like layout."""

from __future__ import annotations

import json

import numpy as np
import pytest

from workbench.cli import main
from workbench.segmentation import metrics as M
from workbench.segmentation.synthetic import blob_pair
from workbench.sessions import replay

SMALL = ["--preset", "thesis", "--clusters", "40", "--radius-mm", "4", "--profile-length", "20", "--search-range", "3"]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from workbench.imaging.io import write_surface, write_volume

    d = tmp_path_factory.mktemp("seg")
    src, tgt = blob_pair(3)
    write_volume(src.image, d / "src.nii.gz")
    write_surface(src.vertices, src.faces, d / "src.ply")
    write_volume(tgt.image, d / "tgt.nii.gz")
    write_volume(tgt.labels, d / "tgt_labels.nii.gz")
    write_surface(tgt.vertices, tgt.faces, d / "tgt.ply")
    return d, src, tgt


def _stretched(tgt, tmp_path, scales):
    """Training surfaces: the target's surface stretched along x by each scale, written as PLY (paths)."""
    from workbench.imaging.io import write_surface

    out = []
    for i, s in enumerate(scales):
        p = tmp_path / f"other{i}.ply"
        write_surface(tgt.vertices * np.array([s, 1.0, 1.0]), tgt.faces, p)
        out.append(str(p))
    return out


def test_segment_writes_outputs_and_prints_metrics(files, capsys):
    d, src, tgt = files
    clicks = d / "clicks.json"
    clicks.write_text(json.dumps({"clicks": [list(map(float, tgt.vertices[5]))]}))
    out = d / "out"
    code = main(["segment", "--source-image", str(d / "src.nii.gz"), "--source-surface", str(d / "src.ply"),
                 "--target", str(d / "tgt.nii.gz"), "--out", str(out), "--n-vertices", "642",
                 "--clicks", str(clicks), "--ground-truth", str(d / "tgt.ply"), *SMALL])
    assert code == 0
    text = capsys.readouterr().out
    dice = float(text.split("Dice ")[1].split(" %")[0])
    assert dice > 93.0
    assert (out / "surface.ply").is_file() and (out / "labels.nii.gz").is_file()
    from workbench.imaging.io import read_surface, read_volume

    v, f = read_surface(out / "surface.ply")
    lab = read_volume(out / "labels.nii.gz")
    assert abs(100 * M.dice(lab, tgt.labels) - dice) < 1.0  # the printed Dice is the label map's
    model = replay(out / "session.json")
    assert np.allclose(model.vertices, v, atol=1e-4)  # PLY stores float32
    assert [c.name for c in model.commands][-1] == "converge"


def test_segment_with_similarity_prealign_and_brush_replays_bit_for_bit(files, capsys):
    pytest.importorskip("SimpleITK")
    d, src, tgt = files
    clicks = d / "clicks2.json"
    clicks.write_text(json.dumps([list(map(float, tgt.vertices[11]))]))
    out = d / "out_prealign"
    code = main(["segment", "--source-image", str(d / "src.nii.gz"), "--source-surface", str(d / "src.ply"),
                 "--target", str(d / "tgt.nii.gz"), "--out", str(out), "--n-vertices", "642",
                 "--prealign", "similarity", "--spring-brush-mm", "10", "--clicks", str(clicks),
                 "--ground-truth", str(d / "tgt.ply"), *SMALL])
    assert code == 0
    dice = float(capsys.readouterr().out.split("Dice ")[1].split(" %")[0])
    assert dice > 93.0
    doc = json.loads((out / "session.json").read_text())
    first = doc["commands"][0]
    assert first["name"] == "prealign" and first["args"]["method"] == "similarity"
    from workbench.imaging.io import read_surface

    v, _ = read_surface(out / "surface.ply")
    model = replay(out / "session.json")  # replay checks the final state hash: bit for bit
    assert np.allclose(model.vertices, v, atol=1e-4)
    assert model.params.spring_brush_mm == 10.0


def test_segment_reports_bad_input(files, capsys):
    d, _, _ = files
    code = main(["segment", "--source-image", str(d / "src.nii.gz"), "--source-surface", str(d / "src.ply"),
                 "--target", str(d / "tgt.nii.gz"), "--out", str(d / "bad"), "--clusters", "0"])
    assert code == 2
    assert "clusters" in capsys.readouterr().err


def test_run_one_returns_metrics(files, tmp_path):
    from workbench.segmentation.protocol import run_one

    d, _, _ = files
    res = run_one({
        "source": {"id": "S", "image": str(d / "src.nii.gz"), "surface": str(d / "src.ply")},
        "target": {"id": "T", "image": str(d / "tgt.nii.gz"), "labels": str(d / "tgt_labels.nii.gz"),
                   "surface": str(d / "tgt.ply")},
        "group": "g", "n_vertices": 642, "budget": 2, "iterations_per_click": 10, "init_iterations": 20,
        "deform_iterations": 30, "cache_dir": str(tmp_path / "cache"),
        "engine": {"clusters": 40, "radius_mm": 4.0, "search_range": 3},
    })
    assert res["before_dice"] > res["initial_dice"]
    assert res["clicks"] <= 2 and len(res["curve_dice"]) == res["clicks"] + 1
    assert 0 < res["after_mhd"] < res["initial_mhd"]
    assert list((tmp_path / "cache").glob("*.npz"))


def test_shape_prior_command_and_segment_with_it(files, capsys, tmp_path):
    from workbench.segmentation.shape_prior import ShapePrior

    d, src, tgt = files
    others = _stretched(tgt, tmp_path, (1.1, 0.9))
    prior_path = tmp_path / "prior.npz"
    assert main(["shape-prior", "--source-surface", str(d / "src.ply"), "--surfaces", *others,
                 "--n-vertices", "642", "--out", str(prior_path)]) == 0
    text = capsys.readouterr().out
    assert "shape prior of 3 shapes on 642 vertices: 2 modes" in text
    prior = ShapePrior.load(prior_path)
    out = tmp_path / "seg"
    assert main(["segment", "--source-image", str(d / "src.nii.gz"), "--source-surface", str(d / "src.ply"),
                 "--target", str(d / "tgt.nii.gz"), "--out", str(out), "--n-vertices", "642",
                 "--prior", str(prior_path), "--prior-blend", "0.3", "--ground-truth", str(d / "tgt.ply"),
                 *SMALL]) == 0
    dice = float(capsys.readouterr().out.split("Dice ")[1].split(" %")[0])
    assert dice > 90.0
    doc = json.loads((out / "session.json").read_text())
    assert doc["inputs"]["prior"]["sha256"] == prior.sha256()
    model = replay(out / "session.json")  # bit for bit, with the prior read back from its file
    assert model.source.prior is not None and model.source.prior.sha256() == prior.sha256()
    # a prior made on another mesh is refused with a message, before anything is written
    assert main(["segment", "--source-image", str(d / "src.nii.gz"), "--source-surface", str(d / "src.ply"),
                 "--target", str(d / "tgt.nii.gz"), "--out", str(tmp_path / "bad"), "--n-vertices", "500",
                 "--prior", str(prior_path), "--prior-blend", "0.3"]) == 2
    assert "shape prior" in capsys.readouterr().err and not (tmp_path / "bad").exists()
    # --size-from: the template's size from the source and the chosen surfaces only (the modes are the same)
    sized = tmp_path / "sized.npz"
    assert main(["shape-prior", "--source-surface", str(d / "src.ply"), "--surfaces", *others,
                 "--n-vertices", "642", "--size-from", others[1], "--out", str(sized)]) == 0
    capsys.readouterr()
    part = ShapePrior.load(sized)
    assert np.allclose(part.mean, prior.mean) and np.allclose(part.modes, prior.modes)
    assert part.size_factor != pytest.approx(prior.size_factor, rel=1e-3)
    assert main(["shape-prior", "--source-surface", str(d / "src.ply"), "--surfaces", *others,
                 "--n-vertices", "642", "--size-from", str(d / "tgt.ply"), "--out", str(tmp_path / "no.npz")]) == 2
    assert "is not one of the --surfaces" in capsys.readouterr().err and not (tmp_path / "no.npz").exists()


def test_shape_prior_with_images_gives_an_appearance_model_the_segment_command_uses(files, capsys, tmp_path):
    from workbench.segmentation.shape_prior import ShapePrior

    d, src, tgt = files
    others = _stretched(tgt, tmp_path, (1.05, 0.95))
    prior_path = tmp_path / "prior.npz"
    base = ["shape-prior", "--source-surface", str(d / "src.ply"), "--surfaces", *others, "--n-vertices", "642",
            "--out", str(prior_path)]
    # one image per surface, or a message and no file
    assert main([*base, "--images", str(d / "tgt.nii.gz")]) == 2
    assert "one image per training surface" in capsys.readouterr().err and not prior_path.exists()
    assert main([*base, "--images", str(d / "tgt.nii.gz"), str(d / "tgt.nii.gz"), "--feature", "edges"]) == 2
    assert "feature" in capsys.readouterr().err and not prior_path.exists()
    assert main([*base, "--images", str(d / "tgt.nii.gz"), str(d / "tgt.nii.gz"), "--source-image",
                 str(d / "src.nii.gz"), "--profile-length", "20"]) == 0
    text = capsys.readouterr().out
    assert "appearance model: mean of 3 subjects' gradient_magnitude profiles, L = 20" in text
    prior = ShapePrior.load(prior_path)
    assert prior.appearance is not None and prior.appearance.profiles.shape == (642, 20)
    seg = ["segment", "--source-image", str(d / "src.nii.gz"), "--source-surface", str(d / "src.ply"),
           "--target", str(d / "tgt.nii.gz"), "--n-vertices", "642", "--prior", str(prior_path),
           "--prior-blend", "0.3", "--appearance", "model", "--ground-truth", str(d / "tgt.ply")]
    out = tmp_path / "seg"
    assert main([*seg, "--out", str(out), *SMALL]) == 0
    dice = float(capsys.readouterr().out.split("Dice ")[1].split(" %")[0])
    assert dice > 90.0
    model = replay(out / "session.json")
    assert model.params.appearance == "model" and model.source.prior.sha256() == prior.sha256()
    # other profile settings than the model's: refused with a message naming them, nothing written
    small = [a if a != "20" else "30" for a in SMALL]
    assert main([*seg, "--out", str(tmp_path / "bad"), *small]) == 2
    assert "profile_length 30" in capsys.readouterr().err and not (tmp_path / "bad").exists()


def test_run_one_with_training_images_builds_and_reuses_the_appearance_model(files, tmp_path):
    from workbench.segmentation.protocol import run_one
    from workbench.segmentation.shape_prior import ShapePrior

    d, _, tgt = files
    train = _stretched(tgt, tmp_path, (1.05, 0.95))
    task = {
        "source": {"id": "S", "image": str(d / "src.nii.gz"), "surface": str(d / "src.ply")},
        "target": {"id": "T", "image": str(d / "tgt.nii.gz"), "labels": str(d / "tgt_labels.nii.gz"),
                   "surface": str(d / "tgt.ply")},
        "group": "g", "n_vertices": 642, "budget": 0, "init_iterations": 20, "deform_iterations": 30,
        "cache_dir": str(tmp_path / "cache"), "training": train, "training_images": [str(d / "tgt.nii.gz")] * 2,
        "engine": {"clusters": 40, "radius_mm": 4.0, "search_range": 3}, "session_out": str(tmp_path / "a.json"),
    }
    first = run_one(task)
    assert len(list((tmp_path / "cache").glob("appearance_*.npz"))) == 1
    second = run_one({**task, "session_out": str(tmp_path / "b.json")})  # from the cache: the same run
    assert second["before_dice"] == first["before_dice"] and first["prior_shapes"] == 3
    pa, pb = ShapePrior.load(tmp_path / "a.prior.npz"), ShapePrior.load(tmp_path / "b.prior.npz")
    assert pa.appearance is not None and pa.appearance.subjects == 3 and pa.sha256() == pb.sha256()
    model = replay(tmp_path / "a.json")
    assert model.params.appearance == "model"
    # without training images the run falls back to the source's own profiles
    plain = run_one({**task, "training_images": [], "session_out": None})
    assert plain["before_dice"] != first["before_dice"]


def test_segment_defaults_are_the_validated_preset(files, capsys):
    """Without flags `workbench segment` runs the validated preset: the global start, the preset's engine
    settings (no prior: the source's own shape and profiles) and iteration caps; `--preset thesis` gives
    the EngineParams field defaults and no prealignment. Both segment the pair."""
    from workbench.segmentation import EngineParams
    from workbench.segmentation.params import PRESET_ITERATIONS, preset_params

    d, _, _ = files
    runs = {}
    for preset in ("validated", "thesis"):
        out = d / f"out_{preset}"
        argv = ["segment", "--source-image", str(d / "src.nii.gz"), "--source-surface", str(d / "src.ply"),
                "--target", str(d / "tgt.nii.gz"), "--out", str(out), "--n-vertices", "642",
                "--ground-truth", str(d / "tgt.ply")]
        assert main(argv + (["--preset", "thesis"] if preset == "thesis" else [])) == 0
        text = capsys.readouterr().out
        runs[preset] = (json.loads((out / "session.json").read_text()), float(text.split("Dice ")[1].split(" %")[0]))
    doc, dice = runs["validated"]
    names = [c["name"] for c in doc["commands"]]
    assert doc["commands"][0]["name"] == "prealign" and doc["commands"][0]["args"]["method"] == "global"
    assert EngineParams.from_dict(doc["setup"]["params"]) == preset_params("validated", prior=False)
    runs_iter = [c["args"] for c in doc["commands"] if c["name"] in ("run", "converge")]
    assert runs_iter[0].get("iterations", runs_iter[0].get("max_iterations")) == PRESET_ITERATIONS["validated"][
        "init_iterations"]
    assert dice > 90.0, dice  # measured 93.3 %
    tdoc, tdice = runs["thesis"]
    assert "prealign" not in [c["name"] for c in tdoc["commands"]]
    assert EngineParams.from_dict(tdoc["setup"]["params"]) == EngineParams()
    assert tdice > 85.0 and names != [c["name"] for c in tdoc["commands"]]
