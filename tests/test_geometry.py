"""The one closed-surface voxeliser and the one Dice coefficient, against shapes counted by hand or analytically."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from workbench import geometry
from workbench.errors import InputError
from workbench.geometry import inside_grid, inside_points, rasterize_surface
from workbench.imaging.volume import Volume, dice
from workbench.segmentation import metrics as M
from workbench.segmentation.remesh import sphere_mesh

#: the 12 outward triangles of the unit cube [0, 1]^3 (8 corners, corner index = x + 2 y + 4 z)
_CUBE_FACES = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                        [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
_CUBE_CORNERS = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], dtype=float)


def _box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return lo + _CUBE_CORNERS * (hi - lo), _CUBE_FACES.copy()


def _torus(R: float, r: float, n: int = 96, m: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A closed triangulated torus around z (major radius R, minor r), vertices on the true surface."""
    u, w = np.meshgrid(np.arange(n) * 2 * np.pi / n, np.arange(m) * 2 * np.pi / m, indexing="ij")
    v = np.stack([(R + r * np.cos(w)) * np.cos(u), (R + r * np.cos(w)) * np.sin(u), r * np.sin(w)], -1)
    idx = np.arange(n * m).reshape(n, m)
    a, b = idx, np.roll(idx, -1, axis=0)
    c, d = np.roll(idx, -1, axis=1), np.roll(np.roll(idx, -1, axis=0), -1, axis=1)
    f = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return v.reshape(-1, 3), f


@pytest.mark.parametrize("lo, hi, inside, other_grid", [
    # box [1.5, 6.5] x [2.5, 4.5] x [0.5, 7.5] on the integer grid: 5 x 2 x 7 points inside
    ([1.5, 2.5, 0.5], [6.5, 4.5, 7.5], np.s_[2:7, 3:5, 1:8], True),
    # corners on grid points, the faces' diagonals right above grid columns: a point on a face counts as
    # inside on the low side of x and y (the scan lines run just above the columns) and on the top face
    # in z (crossings strictly below): [2, 7) x [2, 7) x (2, 7] -> 5^3 points, each column counted once
    # (on another grid, rounding moves the corners off the grid points either way: not compared there)
    ([2.0, 2.0, 2.0], [7.0, 7.0, 7.0], np.s_[2:7, 2:7, 3:8], False),
])
def test_a_box_is_counted_exactly(lo, hi, inside, other_grid):
    v, f = _box(lo, hi)
    want = np.zeros((10, 10, 10), dtype=bool)
    want[inside] = True
    np.testing.assert_array_equal(inside_grid(v, f, np.zeros(3), np.ones(3), (10, 10, 10)), want)
    # the face orientation does not matter, nor does a grid with its own origin and steps
    if not other_grid:
        return
    step = np.array([2.0, 0.5, 3.0])
    np.testing.assert_array_equal(inside_grid(v * step + 7.0, f[:, ::-1], np.full(3, 7.0), step, (10, 10, 10)), want)


def test_a_sphere_holds_its_volume_in_voxels():
    v, f = sphere_mesh(4002)
    R, h = 10.0, 0.25
    n = 97
    affine = np.diag([h, h, h, 1.0])
    affine[:3, 3] = -12.0
    inside = rasterize_surface(v * R, f, affine, (n, n, n))
    vol = inside.sum() * h**3
    polyhedron = trimesh.Trimesh(v * R, f, process=False).volume
    assert vol == pytest.approx(4.0 / 3.0 * np.pi * R**3, rel=5e-3)
    assert vol == pytest.approx(polyhedron, rel=1e-3)


def test_a_rotated_grid_and_a_torus_agree_with_the_analytic_inside_test():
    R, r = 8.0, 3.0
    v, f = _torus(R, r)
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    affine = np.eye(4)
    affine[:3, :3] = q * 0.4
    affine[:3, 3] = q @ np.full(3, -12.0)
    shape = (61, 61, 61)
    got = rasterize_surface(v, f, affine, shape)
    ijk = np.indices(shape).reshape(3, -1).T
    x = ijk @ affine[:3, :3].T + affine[:3, 3]
    # distance to the torus' core circle; the polygonal surface lies within 0.05 mm of the true one
    rho = np.hypot(np.hypot(x[:, 0], x[:, 1]) - R, x[:, 2])
    clear = np.abs(rho - r) > 0.1
    assert clear.sum() > 0.9 * len(rho)
    np.testing.assert_array_equal(got.reshape(-1)[clear], (rho < r)[clear])
    # and with the generalised winding number (a second method) at points near the surface
    near = np.nonzero(~clear)[0][::40]
    np.testing.assert_array_equal(got.reshape(-1)[near], inside_points(v, f, x[near]))


def test_the_work_split_in_chunks_gives_the_same_voxels(monkeypatch):
    v, f = sphere_mesh(500)
    affine = np.diag([0.5, 0.5, 0.5, 1.0])
    affine[:3, 3] = -3.0
    whole = rasterize_surface(v * 2.5, f, affine, (13, 13, 13))
    monkeypatch.setattr(geometry, "_PAIR_CHUNK", 7)
    np.testing.assert_array_equal(rasterize_surface(v * 2.5, f, affine, (13, 13, 13)), whole)
    assert whole.sum() > 0


def test_a_hollow_shell_and_a_surface_partly_off_the_grid():
    outer, fo = _box([0.5, 0.5, 0.5], [8.5, 8.5, 8.5])
    inner, fi = _box([2.5, 2.5, 2.5], [5.5, 5.5, 5.5])
    v = np.vstack([outer, inner])
    f = np.vstack([fo, fi + 8])
    got = inside_grid(v, f, np.zeros(3), np.ones(3), (10, 10, 10))
    assert got.sum() == 8**3 - 3**3
    assert not got[3:6, 3:6, 3:6].any()
    # a box reaching past every side of a 4^3 grid fills it
    v, f = _box([-5.5, -5.5, -5.5], [20.5, 20.5, 20.5])
    assert inside_grid(v, f, np.zeros(3), np.ones(3), (4, 4, 4)).all()
    assert not inside_grid(v, f[:0], np.zeros(3), np.ones(3), (4, 4, 4)).any()
    with pytest.raises(InputError):
        inside_grid(v[:, :2], f, np.zeros(3), np.ones(3), (4, 4, 4))


def test_the_segmentation_label_map_is_the_voxeliser_on_a_volume():
    v, f = _box([1.5, 1.5, 1.5], [4.5, 3.5, 5.5])
    affine = np.diag([2.0, 2.0, 2.0, 1.0])
    like = Volume(np.zeros((8, 8, 8), dtype=np.uint8), affine)
    lab = M.rasterize(v * 2.0, f, like)
    assert lab.data.dtype == np.uint8
    assert int(lab.data.sum()) == 3 * 2 * 4
    np.testing.assert_array_equal(lab.affine, affine)


def test_dice_by_hand():
    a = np.zeros((4, 4, 4), dtype=np.uint8)
    b = np.zeros_like(a)
    a[:2] = 1  # 32 voxels
    b[1:4] = 1  # 48 voxels, 16 shared
    assert dice(a, b) == pytest.approx(2 * 16 / (32 + 48))
    assert dice(Volume(a, np.eye(4)), b) == dice(a, b)
    assert M.dice is dice
    # labels: 2 in a (8 voxels), 2 in b (4 of them): 2 * 4 / 12
    a[0, :2] = 2
    b[:] = 0
    b[0, :2, :2] = 2
    assert dice(a, b, label=2) == pytest.approx(8 / 12)
    assert dice(a, b) == pytest.approx(2 * 4 / (32 + 4))
    assert dice(np.zeros(3), np.zeros(3)) == 1.0
    assert dice(a, np.zeros_like(a)) == 0.0
    with pytest.raises(InputError):
        dice(a, a[:2])


# --- boundary faces --------------------------------------------------------------------------------------

def _hex_block(n: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Nodes ((n+1)^3, 3) of the unit grid and the n^3 VTK hexes of an n x n x n block."""
    g = np.arange(n + 1)
    nodes = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3).astype(float)
    nid = np.arange((n + 1) ** 3).reshape(n + 1, n + 1, n + 1)  # nid[x, y, z]
    corners = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]
    x, y, z = (a.reshape(-1) for a in np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij"))
    hexes = np.stack([nid[x + dx, y + dy, z + dz] for dx, dy, dz in corners], axis=1)
    return nodes, hexes


def _positive(nodes: np.ndarray, conn: np.ndarray, cell_type: str) -> bool:
    from workbench.fem.quality import element_corner_jacobians

    return bool((element_corner_jacobians(nodes, conn, cell_type) > 0).all())


def _signed_volume(nodes: np.ndarray, tris: np.ndarray) -> float:
    a, b, c = nodes[tris[:, 0]], nodes[tris[:, 1]], nodes[tris[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def test_each_element_face_points_away_from_its_element():
    ref = {
        "tet4": np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float),
        "hex8": _CUBE_CORNERS[[0, 1, 3, 2, 4, 5, 7, 6]],
        "wedge6": np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [0, 0, 1], [0, 1, 1], [1, 0, 1]], float),
        "pyr5": np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1]], float),
    }
    for cell_type, x in ref.items():
        conn = np.arange(len(x))[None, :]
        assert _positive(x, conn, cell_type), cell_type
        centre = x.mean(axis=0)
        for face in geometry.ELEMENT_FACES[cell_type]:
            p = x[list(face)]
            normal = np.cross(p[1] - p[0], p[2] - p[0])
            assert normal @ (p.mean(axis=0) - centre) > 0, (cell_type, face)
        # a single element: every face is on the boundary, and the boundary encloses its volume
        faces, over = geometry.boundary_faces({cell_type: conn})
        assert (len(faces), over) == (len(geometry.ELEMENT_FACES[cell_type]), 0)


def test_the_boundary_of_a_block_of_hexes_and_of_its_tets():
    nodes, hexes = _hex_block(2)
    assert _positive(nodes, hexes, "hex8")
    faces, over = geometry.boundary_faces({"hex8": hexes})
    # 8 hexes have 48 faces: 6 sides x 4 quads outside, the other 24 pairwise shared
    assert faces.shape == (24, 4) and over == 0
    assert (faces >= 0).all()
    tris = geometry.triangulate_faces(faces)
    assert tris.shape == (48, 3)
    assert _signed_volume(nodes, tris) == pytest.approx(8.0, abs=1e-12)
    surf = trimesh.Trimesh(nodes, tris, process=False)
    assert surf.is_watertight and surf.is_winding_consistent
    # every boundary node lies on the block's surface, and all 26 of them are used
    used = np.unique(faces)
    assert len(used) == 26 and np.all(np.any((nodes[used] == 0) | (nodes[used] == 2), axis=1))
    # the same block in tetrahedra (6 per hex around the diagonal 0-6): 24 x 2 boundary triangles
    paths = [(1, 2), (1, 5), (3, 2), (3, 7), (4, 5), (4, 7)]
    tets = np.concatenate([hexes[:, [0, a, b, 6]] for a, b in paths])
    neg = _tet_volumes(nodes, tets) < 0
    tets[neg] = tets[neg][:, [1, 0, 2, 3]]
    assert _positive(nodes, tets, "tet4")
    tri_faces, over = geometry.boundary_faces({"tet4": tets})
    assert tri_faces.shape == (48, 4) and over == 0 and (tri_faces[:, 3] == -1).all()
    assert _signed_volume(nodes, geometry.triangulate_faces(tri_faces)) == pytest.approx(8.0, abs=1e-12)


def _tet_volumes(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    x = nodes[tets]
    return np.einsum("ij,ij->i", np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), x[:, 3] - x[:, 0]) / 6.0


def test_the_boundary_of_a_mixed_mesh_and_a_non_conforming_count():
    # a unit cube as two wedges (bottom triangles (0,2,1)-(0,3,2) of the square) beside a cube made of
    # six pyramids around its centre: 2 + 2 triangles and 4 quads for the wedges, 6 quads for the pyramids
    # less the shared side x = 1 (a quad of the wedge against a quad of a pyramid base)
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    bottom = np.column_stack([sq, np.zeros(4)])
    nodes = np.vstack([bottom, bottom + [0, 0, 1]])  # 0-3 at z = 0, 4-7 at z = 1
    wedges = np.array([[0, 2, 1, 4, 6, 5], [0, 3, 2, 4, 7, 6]])
    right = nodes + [1, 0, 0]  # the second cube, x in [1, 2]; its nodes 8-15, the shared ones merged below
    nodes = np.vstack([nodes, right, [[1.5, 0.5, 0.5]]])
    centre = 16
    cube2 = np.array([8, 9, 10, 11, 12, 13, 14, 15])  # VTK hex order of the second cube
    # the pyramids' bases: the six faces of the second cube, each seen from the centre (apex) as it must be
    quads = geometry.ELEMENT_FACES["hex8"]
    pyrs = np.array([[cube2[q[0]], cube2[q[3]], cube2[q[2]], cube2[q[1]], centre] for q in quads])
    merge = np.arange(len(nodes))
    merge[[8, 11, 12, 15]] = [1, 2, 5, 6]  # the second cube's face x = 1 is the first cube's
    wedges, pyrs = merge[wedges], merge[pyrs]
    assert _positive(nodes, wedges, "wedge6") and _positive(nodes, pyrs, "pyr5")
    faces, over = geometry.boundary_faces({"wedge6": wedges, "pyr5": pyrs})
    n_tri, n_quad = int((faces[:, 3] < 0).sum()), int((faces[:, 3] >= 0).sum())
    assert (n_tri, n_quad, over) == (4, 3 + 5, 0)
    assert _signed_volume(nodes, geometry.triangulate_faces(faces)) == pytest.approx(2.0, abs=1e-12)
    # three hexes on one face: that face counts as used by more than two elements
    _, hexes = _hex_block(1)
    _, over = geometry.boundary_faces({"hex8": np.repeat(hexes, 3, axis=0)})
    assert over == 6
    with pytest.raises(InputError):
        geometry.boundary_faces({"quad4": hexes})


# --- closest points ----------------------------------------------------------------------------------------

def test_the_surface_locator_is_exact_on_a_surface_of_very_uneven_triangles():
    from workbench.segmentation.geometry import SurfaceLocator

    # a 20 x 20 x 20 mm box whose face z = 10 is cut into 4,000 small triangles, the others 2 each
    box = trimesh.creation.box(extents=[20.0, 20.0, 20.0])
    top = np.nonzero(box.face_normals[:, 2] > 0.9)[0]
    v, f = trimesh.remesh.subdivide(box.vertices, box.faces, face_index=top)
    for _ in range(5):
        top = np.nonzero(trimesh.Trimesh(v, f, process=False).face_normals[:, 2] > 0.9)[0]
        v, f = trimesh.remesh.subdivide(v, f, face_index=top)
    mesh = trimesh.Trimesh(v, f, process=True)
    assert len(mesh.faces) > 2000
    rng = np.random.default_rng(5)
    # points just above the top face near its rim, and points near the big side faces just below it
    pts = np.vstack([np.column_stack([rng.uniform(-10, 10, (300, 2)), rng.uniform(8.5, 10.5, 300)]),
                     np.column_stack([rng.uniform(10.2, 11.0, 300), rng.uniform(-10, 10, 300),
                                      rng.uniform(7.0, 9.5, 300)])])
    _, want, _ = trimesh.proximity.closest_point(mesh, pts)
    # analytic: outside the box along x, the distance is x - 10 (those points lie beside the side x = 10)
    side = pts[:, 0] > 10.0
    np.testing.assert_allclose(want[side], pts[side, 0] - 10.0, atol=1e-12)
    q, d, t = SurfaceLocator(mesh.vertices, mesh.faces, k=4).closest(pts)
    np.testing.assert_allclose(d, want, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q - pts, axis=1), d, atol=1e-12)
    # the returned triangle holds the returned point
    tri = mesh.vertices[mesh.faces[t]]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.abs(np.einsum("ij,ij->i", q - tri[:, 0], normal)).max() < 1e-9
    # the k nearest centroids alone miss the nearest (big) triangle of some of these points
    idx = SurfaceLocator(mesh.vertices, mesh.faces, k=4).tree.query(pts, k=4)[1]
    cand = mesh.vertices[mesh.faces[idx]]
    from workbench.segmentation.geometry import closest_point_on_triangles

    qa = closest_point_on_triangles(pts[:, None], cand[:, :, 0], cand[:, :, 1], cand[:, :, 2])
    approx = np.linalg.norm(qa - pts[:, None], axis=2).min(axis=1)
    assert (approx > want + 1e-6).sum() > 10
