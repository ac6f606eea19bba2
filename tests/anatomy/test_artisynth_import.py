"""Importer of the ArtiSynth generic tongue-jaw-hyoid model, checked against PROVENANCE.md figures and the
independent ``larynx_QL2`` export of the same tongue."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from workbench.anatomy.artisynth import import_artisynth, to_ras
from workbench.anatomy.geometry import boundary_triangles, hex_jacobians, mesh_volume
from workbench.anatomy.model import TongueJawModel, mass_properties
from workbench.errors import FormatError

pytestmark = pytest.mark.shared_data

# PROVENANCE.md: elements and fibres per side.
EXPECTED = {
    "GGP": (49, 12), "GGM": (11, 4), "GGA": (14, 6), "STY": (16, 9), "GH": (12, 6), "MH": (24, 14),
    "HG": (20, 10), "VERT": (94, 27), "TRANS": (132, 51), "IL": (14, 4),
}
QL2_NAMES = {
    "GGP": "genioglossus posterior", "GGM": "genioglossus medial", "GGA": "genioglossus anterior",
    "STY": "styloglossus", "GH": "geniohyoid", "MH": "mylohyoid", "HG": "hyoglossus", "VERT": "verticalis",
    "TRANS": "transversus", "IL": "inferior longitudinal",
}


@pytest.fixture(scope="module")
def model(artisynth_dir: Path) -> TongueJawModel:
    return import_artisynth(artisynth_dir)


def test_counts_and_volume(model: TongueJawModel) -> None:
    assert model.mesh.n_nodes == 948  # 946 + the two styloid nodes
    assert model.mesh.counts()["hex8"] == 740
    used = np.unique(model.mesh.cells["hex8"])
    assert len(used) == 946 and used.max() == 945  # the styloid nodes are in no element
    jac = hex_jacobians(model.mesh.nodes, model.mesh.cells["hex8"])
    assert np.all(jac > 0)
    vol = mesh_volume(model.mesh)
    assert vol * 1e6 == pytest.approx(102.3, abs=0.05)
    # second method: divergence theorem over the (triangulated) boundary surface
    tri = boundary_triangles(model.mesh)
    a, b, c = (model.mesh.nodes[tri[:, i]] for i in range(3))
    v_surf = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    assert v_surf == pytest.approx(vol, rel=3e-3)


def test_bundles(model: TongueJawModel) -> None:
    assert len(model.bundles) == 21
    for group, (n_el, n_fib) in EXPECTED.items():
        for side in "LR":
            b = model.bundle(f"{group}_{side}")
            assert (len(b.elements), b.n_fibres) == (n_el, n_fib), b.name
    sl = model.bundle("SL")
    assert (len(sl.elements), sl.n_fibres) == (102, 22)
    assert sum(b.n_fibres for b in model.bundles) == 308
    assert sum(len(b.segments()) for b in model.bundles) == 1574
    # MuscleMaxForce.txt halved per side
    assert model.bundle("GGP_L").max_force == pytest.approx(18.5)
    assert model.bundle("SL").max_force == pytest.approx(19.0)
    in_any = np.unique(np.concatenate([b.elements for b in model.bundles]))
    assert 740 - len(in_any) == 176
    assert set(model.bundle("VERT_L").elements) <= set(model.bundle("TRANS_L").elements)


def test_left_right_and_frame(model: TongueJawModel) -> None:
    cent = model.mesh.nodes[model.mesh.cells["hex8"]].mean(axis=1)
    for b in model.bundles:
        x = cent[b.elements, 0].mean()
        if b.side == "L":
            assert x < -1e-3, b.name
        elif b.side == "R":
            assert x > 1e-3, b.name
        else:
            assert abs(x) < 1e-9
    # tip anterior (+y), base posterior; the tongue is mirror-symmetric in x
    x = model.mesh.nodes[:946]
    tip = model.landmarks["tongue_tip"][1]
    assert tip[1] == pytest.approx(-0.057, abs=1e-3) and abs(tip[0]) < 1e-9
    assert x[:, 1].min() == pytest.approx(-0.131, abs=2e-3)
    mirrored = x[:413] * [-1, 1, 1]
    assert np.abs(mirrored - x[413:826]).max() < 1e-5  # printed to ~6 digits upstream
    # styloid nodes: 946 right (x > 0), 947 left; STY_L fibres end at 947
    assert model.mesh.nodes[946, 0] > 0.03 and model.mesh.nodes[947, 0] < -0.03
    assert all(f[-1] == 947 for f in model.bundle("STY_L").fibres)
    assert all(f[-1] == 946 for f in model.bundle("STY_R").fibres)
    assert set(model.attachments["maxilla"]) == {946, 947}


def test_attachments(model: TongueJawModel) -> None:
    assert len(model.attachments["mandible"]) == 59
    assert len(model.attachments["hyoid"]) == 56
    assert not set(model.attachments["mandible"]) & set(model.attachments["hyoid"])
    # jaw attachments lie anterior-inferior (genial region), hyoid ones posterior-inferior
    y_j = model.mesh.nodes[model.attachments["mandible"], 1].mean()
    y_h = model.mesh.nodes[model.attachments["hyoid"], 1].mean()
    assert y_j > y_h


def _ql2(artisynth_dir: Path) -> tuple[np.ndarray, np.ndarray, dict, dict, dict]:
    d = artisynth_dir / "models" / "larynx_QL2" / "data" / "larynx_QL2"
    nodes, elems = {}, {}
    for row in csv.reader((d / "tongue_fem.csv").open()):
        if row[0] == "node":
            nodes[int(row[1])] = [float(v) for v in row[2:5]]
        elif row[0] == "element":
            vals = [int(v) for v in row[1:] if v.strip()]
            assert vals[1] == 8
            elems[vals[0]] = vals[2:10]
    mel, mseg = defaultdict(list), defaultdict(list)
    for row in csv.reader((d / "tongue_muscles.csv").open()):
        if row[0] == "element":
            mel[row[1].strip()].append(int(row[2]))
        else:
            mseg[row[1].strip()].append((int(row[2]), int(row[3])))
    att = defaultdict(list)
    for row in csv.reader((d / "tongue_attachments.csv").open()):
        att[row[2].strip()].append(int(row[1]))
    n = np.array([nodes[i] for i in range(len(nodes))])
    e = np.array([elems[i] for i in range(len(elems))])
    return n, e, mel, mseg, att


def test_agrees_with_ql2_export(model: TongueJawModel, artisynth_dir: Path) -> None:
    n_q, e_q, mel, mseg, att = _ql2(artisynth_dir)
    # (xQ, yQ, zQ) = (y_A, z_A, x_A) + t; RAS = (y_A, -x_A, z_A)
    x = model.mesh.nodes
    pred = np.stack([x[:, 0], x[:, 2] - 0.0221294, -x[:, 1] - 0.1309493], axis=1)
    assert n_q.shape == (948, 3)
    assert np.abs(pred - n_q).max() < 1e-6
    # QL2 keeps ArtiSynth's hex order, which reverses each face of the VTK/ANSYS order
    ours = model.mesh.cells["hex8"][:, [3, 2, 1, 0, 7, 6, 5, 4]]
    assert np.array_equal(ours, e_q)
    # QL2 calls the y_A < 0 side "right": its "right" bundles are our _L bundles
    for g, full in QL2_NAMES.items():
        for side, ql2_side in (("L", "right"), ("R", "left")):
            b = model.bundle(f"{g}_{side}")
            assert b.elements.tolist() == mel[f"{full} {ql2_side}"], b.name
            assert [tuple(s) for s in b.segments().tolist()] == mseg[f"{full} {ql2_side}"], b.name
    sl = model.bundle("SL")
    assert sl.elements.tolist() == mel["superior longitudinal"]
    assert [tuple(s) for s in sl.segments().tolist()] == mseg["superior longitudinal"]
    assert sorted(att["mandible"]) == sorted(model.attachments["mandible"].tolist())
    assert sorted(att["hyoid"]) == sorted(model.attachments["hyoid"].tolist())


def test_jaw_bodies_and_muscles(model: TongueJawModel) -> None:
    names = {b.name for b in model.bodies}
    assert names == {"mandible", "maxilla", "hyoid"}
    assert model.body("maxilla").fixed and not model.body("mandible").fixed
    mand = model.body("mandible")
    # mass from the closed surface at 2000 kg/m^3, against trimesh's independent mass properties
    import trimesh

    tm = trimesh.Trimesh(mand.vertices, mand.faces, process=False)
    assert tm.is_watertight
    assert mand.mass == pytest.approx(2000.0 * abs(tm.volume), rel=1e-9)
    m, com, inertia = mass_properties(mand.vertices, mand.faces, 2000.0)
    tm.density = 2000.0
    assert np.allclose(com, tm.center_mass, atol=1e-9)
    assert np.allclose(inertia, tm.moment_inertia, rtol=1e-6, atol=1e-12)
    # the jaw muscles of Table 2.2, symmetric pairs; left at x < 0
    groups = {m.group for m in model.jaw_muscles}
    assert {"AT", "MT", "PT", "SM", "DM", "MP", "SP", "IP", "AD", "PD", "AM", "PM", "SH"} <= groups
    for g in groups:
        left, right = model.jaw_muscle(f"{g}_L"), model.jaw_muscle(f"{g}_R")
        assert np.allclose(left.origin * [-1, 1, 1], right.origin)
        assert left.origin[0] <= 0 and left.max_force == right.max_force
        assert left.lopt == pytest.approx(left.rest_length)
    at = model.jaw_muscle("AT_L")
    assert at.max_force == 158.0 and at.lmax / at.lopt == pytest.approx(95.92 / 75.54)
    assert (at.origin_body, at.insertion_body) == ("maxilla", "mandible")
    assert model.jaw_muscle("AD_R").insertion_body == "hyoid"
    assert set(model.disabled_muscles) == {"GH_L", "GH_R", "AM_L", "AM_R", "PM_L", "PM_R"}
    # incisors: the lower incisor is on the mandible below the upper one (gap ~ 1 cm at rest)
    lo, up = model.landmarks["lower_incisor"], model.landmarks["upper_incisor"]
    assert lo[0] == "mandible" and up[0] == "maxilla"
    assert 0.005 < up[1][2] - lo[1][2] < 0.015
    assert model.tmj is not None and model.tmj.condyles[0, 0] < 0 < model.tmj.condyles[1, 0]


def test_exciter_files(model: TongueJawModel) -> None:
    ggpp = model.exciter("artisynth:GGPp")
    assert {t.name for t in ggpp.targets} == {"GGP_L", "GGP_R"}
    assert all(len(t.elements) == 41 for t in ggpp.targets)
    sl_l = model.exciter("artisynth:SL_L")
    assert sl_l.targets[0].name == "SL" and len(sl_l.targets[0].segments) == 108
    # bilateral exciters of bilateralExciters.art
    for g in EXPECTED:
        assert model.exciter(g).target_names() == [f"{g}_L", f"{g}_R"]


def test_functional_segments(model: TongueJawModel) -> None:
    cent = model.mesh.nodes[model.mesh.cells["hex8"]].mean(axis=1)
    for muscle, labels in (("GG", "abcde"), ("VERT", "abcde"), ("TRANS", "abcde"), ("STY", "pa")):
        for side in "LR":
            parts = [model.exciter(f"{muscle}{lab}_{side}") for lab in labels]
            els = [np.concatenate([model.bundle(t.name).elements[t.elements] for t in p.targets]) for p in parts]
            allel = np.concatenate(els)
            assert len(np.unique(allel)) == len(allel) or muscle == "GG"  # a partition (GG parts overlap by 2)
            if muscle != "GG":
                ys = [cent[e, 1].mean() for e in els]
                assert np.all(np.diff(ys) > 0), (muscle, side, ys)  # posterior -> anterior
    # GG: segment a is the posterior-inferior part of the fan, e the anterior-superior one
    a = model.exciter("GGa_L")
    e = model.exciter("GGe_L")
    ca = np.concatenate([cent[model.bundle(t.name).elements[t.elements]] for t in a.targets]).mean(axis=0)
    ce = np.concatenate([cent[model.bundle(t.name).elements[t.elements]] for t in e.targets]).mean(axis=0)
    assert ce[1] > ca[1]


def test_round_trip(model: TongueJawModel, tmp_path: Path) -> None:
    model.save(tmp_path / "m")
    back = TongueJawModel.load(tmp_path / "m")
    assert np.array_equal(back.mesh.nodes, model.mesh.nodes)
    assert np.array_equal(back.mesh.cells["hex8"], model.mesh.cells["hex8"])
    assert [b.name for b in back.bundles] == [b.name for b in model.bundles]
    for b0, b1 in zip(model.bundles, back.bundles):
        assert np.array_equal(b0.elements, b1.elements) and b0.max_force == b1.max_force
        assert all(np.array_equal(f0, f1) for f0, f1 in zip(b0.fibres, b1.fibres))
    for m0, m1 in zip(model.jaw_muscles, back.jaw_muscles):
        assert m0.to_json() == m1.to_json()
    assert [e.to_json() for e in back.exciters] == [e.to_json() for e in model.exciters]
    assert back.summary() == model.summary()


def _fake_tree(src: Path, dst: Path) -> Path:
    """Symlink the shared files into a writable tree so one file can be replaced."""
    for f in (src / "models").rglob("*"):
        if f.is_file():
            t = dst / "models" / f.relative_to(src / "models")
            t.parent.mkdir(parents=True, exist_ok=True)
            t.symlink_to(f)
    return dst


def test_corrupt_files_raise(artisynth_dir: Path, tmp_path: Path) -> None:
    root = _fake_tree(artisynth_dir, tmp_path / "a")
    elem = root / "models" / "tongue3d" / "geometry" / "tongue.elem"
    lines = elem.read_text().splitlines()
    elem.unlink()
    elem.write_text("\n".join(lines[:10] + ["1 2 3"] + lines[11:]) + "\n")
    with pytest.raises(FormatError, match="tongue.elem"):
        import_artisynth(root)
    # an element with its node order flipped (inverted) is refused
    bad = lines[:]
    p = bad[5].split()
    bad[5] = " ".join(p[4:8] + p[0:4] + p[8:])
    elem.write_text("\n".join(bad) + "\n")
    with pytest.raises(FormatError, match="non-positive Jacobian"):
        import_artisynth(root)
    with pytest.raises(FormatError, match="no ArtiSynth models"):
        import_artisynth(tmp_path)


def test_to_ras_is_a_rotation() -> None:
    r = to_ras(np.eye(3))
    assert np.allclose(r @ r.T, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
    assert np.allclose(to_ras(np.array([[1.0, 2.0, 3.0]])), [[2.0, -1.0, 3.0]])
