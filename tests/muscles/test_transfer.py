"""Muscle transfer by the queue rule vs the fixed-distance rule, on meshes with known bundle regions."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from workbench.fem.mesh import Mesh
from workbench.meshing.mixed import mesh_surface
from workbench.muscles.bundles import Bundle
from workbench.muscles.transfer import PointLocator, element_centroids, transfer_attachments, transfer_bundles


def _hex_box(n=(8, 6, 4), h=5.0):
    g = np.stack(np.meshgrid(*[np.arange(k + 1) * h for k in n], indexing="ij"), -1).reshape(-1, 3)
    ny, nz = n[1] + 1, n[2] + 1

    def nid(i, j, k):
        return (i * ny + j) * nz + k

    hexes = [
        [nid(i, j, k), nid(i + 1, j, k), nid(i + 1, j + 1, k), nid(i, j + 1, k),
         nid(i, j, k + 1), nid(i + 1, j, k + 1), nid(i + 1, j + 1, k + 1), nid(i, j + 1, k + 1)]
        for i in range(n[0]) for j in range(n[1]) for k in range(n[2])
    ]
    return Mesh(g, {"hex8": np.array(hexes)})


@pytest.fixture(scope="module")
def case():
    reg = _hex_box()
    c = element_centroids(reg)
    # A: left half (x < 20), B: right half, C: the top layer (interdigitates with both), D: a slab in A
    a = np.flatnonzero(c[:, 0] < 20)
    b = np.flatnonzero(c[:, 0] >= 20)
    top = np.flatnonzero(c[:, 2] > 15)
    bundles = [Bundle("A_L", a, (), 1.0), Bundle("B_L", b, (), 1.0), Bundle("C_L", top, (), 1.0)]
    box = trimesh.creation.box(extents=[40.0, 30.0, 20.0])
    box.vertices += [20.0, 15.0, 10.0]
    new = mesh_surface(box.vertices, box.faces, 3.3).mesh

    def inter(x, y):
        return x == y or "C_L" in (x, y)

    return reg, bundles, new, inter


def test_point_locator_finds_the_containing_element():
    reg = _hex_box()
    loc = PointLocator(reg)
    c = element_centroids(reg)
    assert np.array_equal(loc.locate(c), np.arange(reg.n_elements))
    assert loc.locate(np.array([[-1.0, 1.0, 1.0]]))[0] == -1


def test_queue_rule_gives_no_overlap_and_no_hole(case):
    reg, bundles, new, inter = case
    res = transfer_bundles(reg, bundles, new, interdigitates=inter)
    assert res.overlaps == 0
    assert res.holes == 0
    got = {b.name: set(b.elements.tolist()) for b in res.bundles}
    assert not (got["A_L"] & got["B_L"])
    c = element_centroids(new)
    # every element with its centroid well inside the left half is in A, in the right half in B
    assert set(np.flatnonzero(c[:, 0] < 19).tolist()) <= got["A_L"]
    assert set(np.flatnonzero(c[:, 0] > 21).tolist()) <= got["B_L"]
    # C keeps the top layer, overlapping both A and B (interdigitation)
    top = set(np.flatnonzero(c[:, 2] > 16).tolist())
    assert top <= got["C_L"] and (got["C_L"] & got["A_L"]) and (got["C_L"] & got["B_L"])


def test_fixed_distance_rule_is_worse_on_the_same_case(case):
    reg, bundles, new, inter = case
    queue = transfer_bundles(reg, bundles, new, interdigitates=inter)
    loose = transfer_bundles(reg, bundles, new, interdigitates=inter, rule="fixed", fixed_distance=6.0)
    tight = transfer_bundles(reg, bundles, new, interdigitates=inter, rule="fixed", fixed_distance=2.0)
    assert loose.overlaps > 0  # a generous threshold makes A and B share elements along x = 20
    assert tight.holes > 0  # a tight one leaves elements of the regions unassigned
    assert queue.overlaps == 0 and queue.holes == 0


def test_attachments_go_to_nearest_nodes(case):
    reg, _, new, _ = case
    idx = transfer_attachments(reg.nodes, np.array([0, 1, 2]), new)
    d = np.linalg.norm(new.nodes[idx][:, None] - reg.nodes[[0, 1, 2]][None], axis=2).min(axis=0)
    assert np.all(d < 3.3)
