"""Fibre edits as recorded commands on the generic tongue: each edit's geometry by hand, the incrementally
updated membership against a whole recomputation, mirroring against the reflection formula, undo and
a bit-for-bit replay of the session."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.errors import CommandError
from workbench.muscles.editing import FibreEditor, mirror_name
from workbench.muscles.fibres import membership
from workbench.muscles.transfer import compatibility, queue_assign


def _same_membership(editor: FibreEditor) -> None:
    """The editor's (incremental) membership equals one computed from scratch on the same fibres."""
    full = membership(editor.mesh, editor.muscles)
    got = editor.membership
    for name in editor.muscles.names:
        assert np.array_equal(got.elements[name], full.elements[name]), name
        assert np.allclose(got.directions[name], full.directions[name]), name
    assert got.overlaps == full.overlaps == 0


def _queue_reference(dist, inside, compat):
    """The queue rule element by element, as thesis 3.1.3 states it."""
    n, nb = dist.shape
    out = np.zeros((n, nb), dtype=bool)
    for e in range(n):
        alive = np.ones(nb, dtype=bool)
        for i in np.argsort(dist[e], kind="stable"):
            if alive[i]:
                alive[i] = False
                if inside[e, i]:
                    out[e, i] = True
                    alive &= compat[i]
    return out


def test_vectorised_queue_rule_matches_the_element_by_element_rule():
    rng = np.random.default_rng(3)
    names = ["GGP_L", "GGM_L", "HG_L", "VERT_L", "TRANS_L", "SL", "STY_L"]
    compat = compatibility(names)
    assert not compat.all()  # some pairs do not interdigitate, so the drops matter
    for _ in range(5):
        dist = rng.random((300, len(names)))
        inside = rng.random((300, len(names))) < 0.4
        assert np.array_equal(queue_assign(dist, inside, compat), _queue_reference(dist, inside, compat))


def test_every_edit_changes_the_fibres_as_stated_and_membership_follows(generic):
    ed = FibreEditor(generic.mesh, generic.muscles)
    f0 = ed.muscles.bundle("GGP_L").fibres[2].copy()
    # one control point moved: only that point changes
    target = (f0[1] + [0.0, 4.0, -3.0]).tolist()
    ed.apply("move_point", bundle="GGP_L", index=2, point=1, position=target)
    f1 = ed.muscles.bundle("GGP_L").fibres[2]
    assert np.array_equal(f1[1], target) and np.array_equal(np.delete(f1, 1, 0), np.delete(f0, 1, 0))
    _same_membership(ed)
    # a point inserted at the midpoint of the first segment, then deleted again
    mid = (0.5 * (f1[0] + f1[1])).tolist()
    ed.apply("add_point", bundle="GGP_L", index=2, at=1, position=mid)
    g = ed.muscles.bundle("GGP_L").fibres[2]
    assert len(g) == len(f1) + 1 and np.array_equal(g[1], mid) and np.array_equal(g[2], f1[1])
    _same_membership(ed)
    ed.apply("delete_point", bundle="GGP_L", index=2, point=1)
    assert np.array_equal(ed.muscles.bundle("GGP_L").fibres[2], f1)
    # a whole bundle moved by an offset
    hg = [f.copy() for f in ed.muscles.bundle("HG_R").fibres]
    ed.apply("move_bundle", bundle="HG_R", offset=[0.0, -3.0, 2.0])
    assert all(np.allclose(a, b + [0.0, -3.0, 2.0]) for a, b in zip(ed.muscles.bundle("HG_R").fibres, hg))
    _same_membership(ed)
    # a fibre added (a copy 3 mm up) and deleted
    n = len(ed.muscles.bundle("VERT_L").fibres)
    k = ed.apply("add_fibre", bundle="VERT_L", points=(ed.muscles.bundle("VERT_L").fibres[0] + [0, 0, 3.0]).tolist())
    assert k == n and len(ed.muscles.bundle("VERT_L").fibres) == n + 1
    _same_membership(ed)
    ed.apply("delete_fibre", bundle="VERT_L", index=k)
    _same_membership(ed)


def test_mirroring_an_edit_of_the_left_side_onto_the_right(generic):
    ed = FibreEditor(generic.mesh, generic.muscles)
    plane = generic.mid_x
    # the generic tongue is symmetric: each left fibre's partner is the right fibre of the same index,
    # found by the mirror-image distance alone
    for i in range(len(ed.muscles.bundle("GGP_L").fibres)):
        assert ed.partner_fibre("GGP_L", i, plane) == ("GGP_R", i)
        left, right = ed.muscles.bundle("GGP_L").fibres[i], ed.muscles.bundle("GGP_R").fibres[i]
        assert np.allclose(left[:, 0] + right[:, 0], 2 * plane, atol=1e-6)
    before = ed.membership.elements["GGP_R"].copy()
    left_before = ed.membership.elements["GGP_L"].copy()
    p = ed.muscles.bundle("GGP_L").fibres[1][2]
    ed.apply("move_point", bundle="GGP_L", index=1, point=2, position=(p + [-4.0, 0.0, 10.0]).tolist())
    assert not np.array_equal(left_before, ed.membership.elements["GGP_L"])
    assert np.array_equal(before, ed.membership.elements["GGP_R"])  # the other side waits for the mirror
    _, j = ed.partner_fibre("GGP_L", 1, plane)
    ed.apply("mirror_fibre", bundle="GGP_L", index=1, plane_x=plane, target=j)
    left, right = ed.muscles.bundle("GGP_L").fibres[1], ed.muscles.bundle("GGP_R").fibres[j]
    # the reflection x -> 2 plane - x by hand, y and z kept
    assert np.allclose(right[:, 0], 2 * plane - left[:, 0]) and np.allclose(right[:, 1:], left[:, 1:])
    _same_membership(ed)
    # mirrored membership: the right bundle's element count now equals the left one's within one element
    counts = {k: len(v) for k, v in ed.membership.elements.items()}
    assert abs(counts["GGP_L"] - counts["GGP_R"]) <= 1
    assert not np.array_equal(before, ed.membership.elements["GGP_R"])
    # undo twice: back to the start exactly
    ed.undo()
    ed.undo()
    assert np.array_equal(ed.membership.elements["GGP_R"], before)
    # a whole bundle mirrored; a midline bundle has no other side
    ed.apply("mirror_bundle", bundle="STY_L", plane_x=plane)
    assert len(ed.muscles.bundle("STY_R").fibres) == len(ed.muscles.bundle("STY_L").fibres)
    with pytest.raises(CommandError):
        ed.apply("mirror_fibre", bundle="SL", index=0, plane_x=plane)
    assert mirror_name("IL_R") == "IL_L"


def test_refused_edits_change_nothing(generic):
    ed = FibreEditor(generic.mesh, generic.muscles)
    sha = ed.state_sha256()
    f = ed.muscles.bundle("GH_L").fibres[0]
    for name, args in [
        ("move_point", {"bundle": "GH_L", "index": 0, "point": len(f), "position": [0, 0, 0]}),
        ("move_point", {"bundle": "GH_L", "index": 0, "point": 1, "position": f[0].tolist()}),  # repeats point 0
        ("move_point", {"bundle": "GH_L", "index": 0, "point": 0, "position": [0, 0]}),
        ("add_point", {"bundle": "GH_L", "index": 0, "at": len(f) + 1, "position": [0, 0, 0]}),
        ("delete_point", {"bundle": "GH_L", "index": 9, "point": 0}),
        ("move_bundle", {"bundle": "NOPE", "offset": [1, 0, 0]}),
        ("mirror_fibre", {"bundle": "GH_L", "index": 0, "plane_x": 0.0, "target": 99}),
    ]:
        with pytest.raises(CommandError):
            ed.apply(name, **args)
    two = FibreEditor(generic.mesh, generic.muscles)
    two.apply("add_fibre", bundle="GH_L", points=[[0, -90, 60], [0, -80, 60]])
    with pytest.raises(CommandError):
        two.apply("delete_point", bundle="GH_L", index=len(two.muscles.bundle("GH_L").fibres) - 1, point=0)
    assert ed.state_sha256() == sha


def test_a_session_of_edits_replays_bit_for_bit(generic, tmp_path):
    from workbench.fem.mesh_files import save_mesh_npz
    from workbench.sessions import replay

    mesh_path = tmp_path / "mesh.npz"
    save_mesh_npz(generic.mesh, mesh_path)
    ed = FibreEditor(generic.mesh, generic.muscles, str(mesh_path))
    plane = generic.mid_x
    p = ed.muscles.bundle("GGM_L").fibres[0]
    ed.apply("move_point", bundle="GGM_L", index=0, point=1, position=(p[1] + [1.0, 2.0, 0.5]).tolist())
    ed.apply("mirror_fibre", bundle="GGM_L", index=0, plane_x=plane, target=0)
    ed.apply("move_bundle", bundle="IL_L", offset=[0.5, 0.0, -1.0])
    ed.apply("add_point", bundle="SL", index=0, at=1, position=(0.5 * (ed.muscles.bundle("SL").fibres[0][0]
                                                                      + ed.muscles.bundle("SL").fibres[0][1])).tolist())
    ed.apply("move_fibre", bundle="HG_L", index=1, offset=[0.0, 1.0, 0.0])
    ed.undo()
    s = tmp_path / "fibres.session.json"
    ed.save_session(s)
    again = replay(s)
    assert again.state_sha256() == ed.state_sha256()
    assert again.muscles.to_json() == ed.muscles.to_json()


def test_nearby_segment_distances_match_brute_force_within_reach():
    from scipy.spatial import cKDTree

    from workbench.muscles.fibres import near_segment_distance, point_segment_distance

    rng = np.random.default_rng(7)
    pts = rng.uniform(-30, 30, (4000, 3))
    a = rng.uniform(-20, 20, (40, 3))
    b = a + rng.normal(0, 6, (40, 3))
    reach = 4.0
    d, seg = near_segment_distance(pts, cKDTree(pts), a, b, reach)
    ref, ref_seg = point_segment_distance(pts, a, b)
    near = ref <= reach
    assert near.sum() > 100 and np.isfinite(d[near]).all()
    assert np.allclose(d[near], ref[near]) and np.array_equal(seg[near], ref_seg[near])
    # beyond reach: a distance to some segment (never less than the true one) or inf, above reach either way
    far = ~near
    assert np.all(d[far] >= ref[far] - 1e-12) and np.all(d[far] > reach)
