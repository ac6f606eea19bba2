"""The built-in generic model: size, element validity, muscle layout, bones and jaw muscles."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from workbench.anatomy.generic import R_INNER, STYLOID, default_model
from workbench.anatomy.geometry import boundary_triangles, hex_jacobians, mesh_volume
from workbench.muscles.bundles import overlaps
from workbench.muscles.catalogue import TABLE_2_2, TONGUE_GROUPS, interdigitates


@pytest.fixture(scope="module")
def model():
    return default_model()


def _mirror_index(x: np.ndarray) -> np.ndarray:
    """Index of each node's mirror image (x -> -x)."""
    from scipy.spatial import cKDTree

    d, i = cKDTree(x).query(x * [-1, 1, 1])
    assert d.max() < 1e-12
    return i


def test_size_shape_and_validity(model) -> None:
    m = model.mesh
    assert 300 <= m.counts()["hex8"] <= 1000
    assert np.all(hex_jacobians(m.nodes, m.cells["hex8"]) > 0)
    vol = mesh_volume(m)
    assert 90e-6 < vol < 115e-6
    tri = boundary_triangles(m)
    a, b, c = (m.nodes[tri[:, i]] for i in range(3))
    assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0 == pytest.approx(vol, rel=5e-3)
    tongue = m.nodes[np.unique(m.cells["hex8"])]
    length = tongue[:, 1].max() - tongue[:, 1].min()
    assert 0.060 < length < 0.080  # tip to base, like the ArtiSynth tongue (74 mm)
    assert 0.040 < tongue[:, 0].max() - tongue[:, 0].min() < 0.065
    # exactly mirror-symmetric
    _mirror_index(m.nodes)


def test_bundles_per_side(model) -> None:
    names = [b.name for b in model.bundles]
    assert len(names) == 21
    for g in TONGUE_GROUPS:
        if g == "SL":
            assert "SL" in names
        else:
            assert f"{g}_L" in names and f"{g}_R" in names
    cent = model.mesh.nodes[model.mesh.cells["hex8"]].mean(axis=1)
    mirror = _mirror_index(model.mesh.nodes)
    for b in model.bundles:
        assert len(b.elements) > 0 and b.n_fibres > 0, b.name
        xs = cent[b.elements, 0]
        if b.side == "L":
            assert np.all(xs < 0), b.name
            right = model.bundle(b.name[:-1] + "R")
            # the right bundle is the mirror image of the left one, fibre by fibre
            assert [mirror[f].tolist() for f in b.fibres] == [f.tolist() for f in right.fibres]
        elif b.side is None:
            assert abs(xs.mean()) < 1e-12
    for o in overlaps(model.bundles):
        assert interdigitates(o.a, o.b), o


def test_anatomical_layout(model) -> None:
    x = model.mesh.nodes
    jaw, hyoid = set(model.attachments["mandible"]), set(model.attachments["hyoid"])
    # genioglossus fans out from the genial tubercle (origin) to the dorsum, near the midline
    for g in ("GGP_L", "GGM_L", "GGA_L"):
        for f in model.bundle(g).fibres:
            r = np.linalg.norm(x[f, 1:], axis=1)  # sagittal distance from the genial tubercle
            assert r[0] == pytest.approx(R_INNER, rel=1e-6) and f[0] in jaw
            assert np.all(np.diff(r) > 0)
            assert abs(x[f, 0]).max() < 0.012
    ang = [np.degrees(np.arctan2(x[model.bundle(g).fibres[0][-1], 2], -x[model.bundle(g).fibres[0][-1], 1]))
           for g in ("GGP_L", "GGM_L", "GGA_L")]
    assert ang[0] < ang[1] < ang[2]  # posterior fibres point back, anterior ones to the front
    # hyoglossus rises from the hyoid; styloglossus runs from the tip to the styloid process
    for f in model.bundle("HG_L").fibres:
        assert x[f[-1], 2] > x[f[0], 2]
    assert any(f[0] in hyoid for f in model.bundle("HG_L").fibres)
    sty_node = int(np.argmin(np.linalg.norm(x - STYLOID * [-1, 1, 1], axis=1)))
    assert sty_node in model.attachments["maxilla"]
    for f in model.bundle("STY_L").fibres:
        assert f[-1] == sty_node and x[f[0], 1] > x[f[-2], 1]
    # floor muscles connect the mandible to the hyoid
    for g in ("GH_L", "MH_L"):
        for f in model.bundle(g).fibres:
            assert f[0] in jaw and f[-1] in hyoid
    # SL lies above IL; TRANS fibres run laterally, VERT fibres from the dorsum downwards
    assert x[model.bundle("SL").fibre_nodes(), 2].mean() > x[model.bundle("IL_L").fibre_nodes(), 2].mean()
    for f in model.bundle("TRANS_L").fibres:
        d = x[f[-1]] - x[f[0]]
        assert abs(d[0]) > 0.9 * np.linalg.norm(d) and x[f[0], 0] == pytest.approx(0.0, abs=1e-12)
    for f in model.bundle("VERT_L").fibres:
        d = x[f[-1]] - x[f[0]]
        assert np.linalg.norm(x[f[0]]) > np.linalg.norm(x[f[-1]]) and abs(d[0]) < 0.5 * np.linalg.norm(d)


def test_bones_and_jaw_muscles(model) -> None:
    for b in model.bodies:
        tm = trimesh.Trimesh(b.vertices, b.faces, process=False)
        assert tm.is_watertight and tm.is_winding_consistent and tm.volume > 0, b.name
        assert b.mass == pytest.approx(2000.0 * tm.volume, rel=1e-9)
        assert np.allclose(b.com[1:], tm.center_mass[1:], atol=1e-9)
    assert model.body("maxilla").fixed and 0.05 < model.body("mandible").mass < 0.25
    groups = {m.group for m in model.jaw_muscles}
    assert groups == set(TABLE_2_2)
    for m in model.jaw_muscles:
        e = TABLE_2_2[m.group]
        assert m.max_force == e.max_force and m.lopt == pytest.approx(m.rest_length)
        assert m.lmax / m.lopt == pytest.approx(e.max_length_mm / e.opt_length_mm)
        assert (m.origin_body, m.insertion_body) == (e.origin, e.insertion)
        assert (m.origin[0] < 0) == (m.side == "L")
    # closers pull the mandible up, openers' lines run forward or downward from the mandible
    for g in ("AT", "MT", "SM", "DM", "MP"):
        mu = model.jaw_muscle(f"{g}_R")
        assert mu.origin[2] > mu.insertion[2], g
    for g in ("SP", "IP"):
        mu = model.jaw_muscle(f"{g}_R")
        assert mu.origin[1] > mu.insertion[1], g
    lo, up = model.landmarks["lower_incisor"][1], model.landmarks["upper_incisor"][1]
    assert 0.005 < up[2] - lo[2] < 0.015
    assert set(model.disabled_muscles) == {"GH_L", "GH_R", "AM_L", "AM_R", "PM_L", "PM_R"}


def test_tmj_path(model) -> None:
    tmj = model.tmj
    h, dh = tmj.path_height(np.array([0.0, tmj.travel, -0.001, tmj.travel + 0.002]))
    assert h[0] == 0.0 and h[1] == pytest.approx(-tmj.drop)
    assert dh[0] == pytest.approx(-np.tan(np.deg2rad(40))) and dh[1] == pytest.approx(-np.tan(np.deg2rad(10)))
    assert h[2] == pytest.approx(0.001 * np.tan(np.deg2rad(40)))  # linear extension
    # derivative consistent with the height (central differences)
    s = np.linspace(0.001, tmj.travel - 0.001, 7)
    num = (tmj.path_height(s + 1e-7)[0] - tmj.path_height(s - 1e-7)[0]) / 2e-7
    assert np.allclose(num, tmj.path_height(s)[1], atol=1e-6)


def test_segments_partition_the_muscles(model) -> None:
    cent = model.mesh.nodes[model.mesh.cells["hex8"]].mean(axis=1)
    for muscle, labels in (("GG", "abcde"), ("VERT", "abcde"), ("TRANS", "abcde"), ("STY", "pa")):
        for side in "LR":
            parts = [model.exciter(f"{muscle}{lab}_{side}") for lab in labels]
            els = [np.concatenate([model.bundle(t.name).elements[t.elements] for t in p.targets]) for p in parts]
            counts = [len(e) for e in els]
            assert max(counts) - min(counts) <= 2
            if muscle == "GG":
                origin = np.zeros(3)
                key = [np.arctan2(cent[e, 2] - origin[2], -(cent[e, 1] - origin[1])).mean() for e in els]
            else:
                key = [cent[e, 1].mean() for e in els]
            assert np.all(np.diff(key) > 0), (muscle, side)
            segs = [t.segments for p in parts for t in p.targets]
            assert all(s is not None and len(s) > 0 for s in segs)
