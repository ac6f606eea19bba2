"""The simulated expert clicks the true boundary where the surface is most wrong."""

from __future__ import annotations

import numpy as np

from workbench.imaging.volume import Volume
from workbench.segmentation.oracle import Oracle, closest_on_segments, plane_contour
from workbench.segmentation.remesh import sphere_mesh


def _grid() -> Volume:
    affine = np.diag([1.0, 1.0, 1.0, 1.0])
    affine[:3, 3] = -20.0
    return Volume(np.zeros((41, 41, 41), dtype=np.float32), affine)


def test_plane_contour_of_sphere_is_a_circle():
    v, f = sphere_mesh(2000)
    seg = plane_contour(v * 10.0, f, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 6.0]))
    r = np.linalg.norm(seg[..., :2], axis=2)
    assert np.allclose(seg[..., 2], 6.0)
    assert np.all(np.abs(r - 8.0) < 0.1)  # sqrt(10^2 - 6^2)
    q, d = closest_on_segments(np.array([0.0, 3.0, 6.0]), seg)
    assert abs(d - 5.0) < 0.1 and q[1] > 7.9


def test_first_click_lands_on_the_truth_above_the_dent():
    image = _grid()
    v, f = sphere_mesh(1500)
    truth = v * 10.0
    k = int(np.argmax(v @ np.array([0.3, 0.5, 0.81])))
    dent = np.exp(-np.sum((v - v[k]) ** 2, axis=1) / 0.15)
    current = truth * (1.0 - 0.4 * dent)[:, None]  # pushed inward by up to 4 mm around vertex k
    oracle = Oracle(truth, f, image, budget=3)
    c = oracle.next_click(current)
    assert c is not None
    p = np.asarray(c.point)
    assert abs(np.linalg.norm(p) - 10.0) < 0.9  # on the true boundary, up to pixel rounding
    assert np.linalg.norm(p / 10.0 - v[k]) < 0.25  # above the dent
    axis = {"sagittal": 0, "coronal": 1, "axial": 2}[c.axis]
    assert float(p[axis]).is_integer()  # on a slice through voxel centres
    assert c.error_mm > 2.5
    # the next click avoids the same spot; the budget is respected; a good surface needs no click
    c2 = oracle.next_click(current)
    assert c2 is None or np.linalg.norm(np.asarray(c2.point) - p) >= oracle.exclusion_mm - 1.0
    oracle.next_click(current)
    assert oracle.next_click(current) is None
    assert Oracle(truth, f, image).next_click(truth) is None
