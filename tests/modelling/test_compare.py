"""Compare: one activation with two fibre sets on the generic tongue. Checked by symmetry (the generic
tongue is mirror-symmetric, so a bilateral activation with its own fibres gives a mirror-symmetric
equilibrium), by identity (the same set twice differs by nothing), and against the membership computed
from scratch for each set; then the command line, its files and its refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest

from workbench.meshing.symmetry import mirror_partners, mirror_points
from workbench.modelling.compare import compare, landmark_nodes
from workbench.muscles.fibres import membership, with_fibres


def _edited(generic):
    b = generic.muscles.bundle("GGP_L")
    return generic.muscles.with_bundle(with_fibres(b, [f + [-4.0, 0.0, 8.0] for f in b.fibres]))


@pytest.fixture(scope="module")
def result(generic):
    return compare(generic, generic.muscles, _edited(generic), {"GGP": 0.3})


def test_the_same_set_twice_differs_by_nothing_and_is_mirror_symmetric(generic):
    res = compare(generic, generic.muscles, generic.muscles, {"GGP": 0.3})
    assert res.difference.max() == 0.0
    f = res.figures()
    assert f["surface_difference_max_mm"] == 0.0 and all(b["joined"] == b["left"] == 0 for b in f["bundles"].values())
    # the equilibrium of a symmetric tongue under a bilateral activation is its own mirror image
    partner = mirror_partners(generic.mesh.nodes, generic.mid_x, tol=1e-6)
    assert partner is not None
    x = res.before
    assert np.abs(mirror_points(x[partner], generic.mid_x) - x).max() < 1e-5 * np.abs(x - res.rest).max()
    assert np.linalg.norm(x - res.rest, axis=1).max() > 2.0  # and it did move (mm)


def test_an_edit_of_one_side_changes_its_membership_and_breaks_the_symmetry(generic, result):
    edited = _edited(generic)
    a, b = membership(generic.mesh, generic.muscles), membership(generic.mesh, edited)
    for ch in result.bundles:
        ea, eb = set(a.elements[ch.name].tolist()), set(b.elements[ch.name].tolist())
        assert (ch.before, ch.after, ch.joined, ch.left) == (len(ea), len(eb), len(eb - ea), len(ea - eb))
    ggp = next(c for c in result.bundles if c.name == "GGP_L")
    assert ggp.joined > 0 and ggp.left > 0
    f = result.figures()
    s = np.unique(generic.boundary)
    assert f["surface_difference_max_mm"] == pytest.approx(np.linalg.norm(result.after - result.before, axis=1)[s].max())
    assert 0 < f["surface_difference_mean_mm"] < f["surface_difference_max_mm"]
    partner = mirror_partners(generic.mesh.nodes, generic.mid_x, tol=1e-6)
    x = result.after
    assert np.abs(mirror_points(x[partner], generic.mid_x) - x).max() > 0.1  # mm: no longer symmetric
    tip, dorsum = landmark_nodes(generic.mesh.nodes, generic.boundary)
    assert generic.mesh.nodes[tip, 1] == generic.mesh.nodes[s, 1].max()
    assert generic.mesh.nodes[dorsum, 2] == generic.mesh.nodes[s, 2].max()
    assert f["tip_displacement_before_mm"] == pytest.approx((result.before[tip] - result.rest[tip]).tolist())
    text = result.format()
    assert "surface difference max" in text and "GGP_L" in text and "(unchanged)" in text


def test_written_surfaces_are_the_two_deformed_boundaries(result, tmp_path):
    from workbench.imaging.io import read_surface

    files = result.write(tmp_path)
    s = result.surface_nodes
    for key, x in (("before", result.before), ("after", result.after)):
        v, f = read_surface(files[key])
        assert len(v) == len(s) and len(f) == len(result.boundary)
        assert np.allclose(np.asarray(v), x[s], atol=1e-4)
    doc = json.loads(files["json"].read_text())
    assert doc["surface_difference_max_mm"] == pytest.approx(result.figures()["surface_difference_max_mm"])


def test_the_command_line(generic, result, tmp_path, capsys):
    from workbench.cli import main
    from workbench.modelling.fibre_files import save_fibre_set

    b = save_fibre_set(_edited(generic), tmp_path / "edited.json")
    out = tmp_path / "cmp"
    assert main(["model", "compare", "model", str(b), "--activate", "GGP=0.3", "--figure", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "surface difference max" in text and "GGP_L" in text
    doc = json.loads((out / "compare.json").read_text())
    ref = result.figures()
    assert doc["surface_difference_max_mm"] == pytest.approx(ref["surface_difference_max_mm"], rel=1e-9)
    assert (out / "before.ply").is_file() and (out / "after.ply").is_file()
    from PIL import Image

    with Image.open(out / "compare.png") as im:
        assert im.size[0] > 800 and im.size[1] > 400
    # refusals: an unknown muscle, an activation out of range, a set that does not fit; nothing written
    for bad in (["--activate", "NOPE=0.1"], ["--activate", "GGP=1.5"], []):
        assert main(["model", "compare", "model", "model", *bad, "--out", str(tmp_path / "no")]) == 2
    far = generic.muscles.with_bundle(with_fibres(generic.muscles.bundle("SL"),
                                                  [f + [0, 0, 90.0] for f in generic.muscles.bundle("SL").fibres]))
    p = save_fibre_set(far, tmp_path / "far.json")
    assert main(["model", "compare", "model", str(p), "--activate", "SL=0.2", "--out", str(tmp_path / "no")]) == 2
    assert "fibre 0 of SL does not fit" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()
