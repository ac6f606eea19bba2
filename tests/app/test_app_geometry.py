"""Slice placement, click rays, cross-sections and camera projection, checked against independent methods."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from workbench.app import geometry as geo
from workbench.app import slicing
from workbench.imaging.volume import Volume


def _volume(shape=(20, 16, 12), spacing=(1.0, 1.5, 2.0), offset=(-10.0, 5.0, 30.0)) -> Volume:
    aff = np.diag([*spacing, 1.0])
    aff[:3, 3] = offset
    data = np.arange(np.prod(shape), dtype=np.float32).reshape(shape)
    return Volume(data, aff)


def test_plane_section_matches_trimesh_and_is_a_closed_square():
    box = trimesh.creation.box(extents=(2.0, 3.0, 4.0))
    seg = geo.plane_section(box.vertices, box.faces, np.array([0, 0, 0.7]), np.array([0, 0, 1.0]))
    # Every end point lies on the plane, and the perimeter is 2 (2 + 3) = 10.
    assert np.allclose(seg[:, :, 2], 0.7)
    assert np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1).sum() == pytest.approx(10.0)
    ref = trimesh.intersections.mesh_plane(box, plane_normal=[0, 0, 1], plane_origin=[0, 0, 0.7])
    key = lambda s: sorted(map(tuple, np.round(s, 9)))  # noqa: E731
    assert sorted(key(s) for s in seg) == sorted(key(s) for s in ref)


def test_plane_section_of_sphere_oblique_plane_has_circle_radius():
    sph = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    d = 4.0
    seg = geo.plane_section(sph.vertices, sph.faces, d * n, n)
    pts = seg.reshape(-1, 3)
    assert np.allclose(pts @ n, d)
    r = np.linalg.norm(pts - d * n, axis=1)
    # Chords of the faceted sphere: radius within the facet sagitta of sqrt(100 - 16).
    assert np.all(r <= np.sqrt(84.0) + 1e-9)
    assert r.min() > np.sqrt(84.0) * 0.98


def test_plane_section_misses_gives_empty():
    sph = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
    assert geo.plane_section(sph.vertices, sph.faces, np.array([0, 0, 5.0]), np.array([0, 0, 1.0])).shape == (
        0,
        2,
        3,
    )


def test_quaternion_round_trip_matches_scipy():
    rots = Rotation.random(50, random_state=1)
    for r in rots:
        m = r.as_matrix()
        q = geo.rotation_to_wxyz(m)
        xyzw = r.as_quat()
        ref = np.array([xyzw[3], *xyzw[:3]])
        ref = ref if ref[0] >= 0 else -ref
        assert np.allclose(q, ref, atol=1e-9)
        assert np.allclose(geo.wxyz_to_rotation(q), m, atol=1e-12)


@pytest.mark.parametrize("axis", geo.AXES)
def test_slice_node_pose_puts_pixel_corners_at_their_world_points(axis):
    vol = _volume()
    view = slicing.extract(vol, axis, slicing.center_point(vol))
    p = view.plane
    w, h = p.size
    rows, cols = p.shape
    for back in (False, True):
        r = p.rotation(back=back)
        assert np.allclose(r.T @ r, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
        # The rendered image puts its column 0 at local -x, row 0 at local -y (see geometry's docstring);
        # the back copy shows the mirrored image, so its column 0 is the original's last column.
        corner = r @ np.array([-w / 2, -h / 2, 0.0]) + p.center
        col = cols - 0.5 if back else -0.5
        assert np.allclose(corner, p.pixel_to_world(np.array([-0.5]), np.array([col]))[0])
    # front faces +normal, back faces -normal
    assert np.allclose(p.rotation()[:, 2], p.normal)
    assert np.allclose(p.rotation(back=True)[:, 2], -p.normal)
    # pixel mapping agrees with the imaging package's Slice
    from workbench.imaging.slices import extract_slice

    s = extract_slice(vol, axis, slicing.center_point(vol))
    rr, cc = np.array([0.0, 3.0, 5.5]), np.array([0.0, 2.0, 7.25])
    assert np.allclose(p.pixel_to_world(rr, cc), s.pixel_to_world(rr, cc))


def test_ray_hits_axial_plane_at_hand_computed_point():
    vol = _volume()
    view = slicing.extract(vol, "axial", np.array([0.0, 0.0, 40.0]))
    p = view.plane
    hit = p.intersect_ray(np.array([-5.0, 10.0, 100.0]), np.array([0.0, 0.0, -2.0]))
    assert hit is not None
    t, point = hit
    assert t == pytest.approx(60.0)
    assert np.allclose(point, [-5.0, 10.0, 40.0])
    # parallel ray, ray pointing away, and a hit outside the image rectangle give None
    assert p.intersect_ray(np.array([0, 0, 100.0]), np.array([1.0, 0, 0])) is None
    assert p.intersect_ray(np.array([-5.0, 10.0, 100.0]), np.array([0, 0, 1.0])) is None
    assert p.intersect_ray(np.array([500.0, 10.0, 100.0]), np.array([0, 0, -1.0])) is None


def test_projection_inverts_the_ray_of_a_pixel():
    # A camera at (0, -100, 0) looking at the origin with +z up, OpenCV axes.
    fwd = np.array([0.0, 1.0, 0.0])
    down = np.array([0.0, 0.0, -1.0])
    right = np.cross(down, fwd)
    r = np.column_stack([right, down, fwd])
    q = geo.rotation_to_wxyz(r)
    pos = np.array([0.0, -100.0, 0.0])
    fov = np.deg2rad(50.0)
    px = geo.project_points(np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 20.0]]), pos, q, fov, 1.5, 900.0, 600.0)
    assert np.allclose(px[0], [450.0, 300.0])
    f = 300.0 / np.tan(fov / 2)
    # x = +10 is screen right of centre; z = +20 is up (smaller pixel y)
    assert np.allclose(px[1], [450.0 + f * 10 / 100, 300.0 - f * 20 / 100])
    assert np.isnan(geo.project_points(np.array([[0, -200.0, 0]]), pos, q, fov, 1.5, 900.0, 600.0)).all()


@pytest.mark.parametrize("axis", geo.AXES)
def test_snapped_camera_looks_along_the_normal_with_radiological_sides(axis):
    c = np.array([1.0, 2.0, 3.0])
    pose = geo.snapped_camera(axis, c, 100.0)
    fwd = pose["look_at"] - pose["position"]
    fwd /= np.linalg.norm(fwd)
    k = geo.AXIS_INDEX[axis]
    assert abs(fwd[k]) == pytest.approx(1.0)
    screen_right = np.cross(fwd, pose["up"])
    if axis in ("axial", "coronal"):
        assert np.allclose(screen_right, [-1, 0, 0])  # subject's right on the screen's left
    else:
        assert np.allclose(screen_right, [0, -1, 0])  # anterior on the screen's left


def test_window_maps_level_and_edges():
    img = np.array([[0.0, 50.0, 100.0, 200.0]])
    rgb = geo.window_to_rgb(img, level=100.0, width=100.0)
    assert rgb.shape == (1, 4, 3) and rgb.dtype == np.uint8
    assert rgb[0, :, 0].tolist() == [0, 0, 127, 255]
