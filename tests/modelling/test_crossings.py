"""Fibre crossings with a slice plane, checked against hand-computed points."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.modelling.crossings import plane_crossings


def _segments(polyline: np.ndarray) -> np.ndarray:
    return np.stack([polyline[:-1], polyline[1:]], axis=1)


def test_a_fibre_crossing_a_slice_twice_gives_both_points():
    # an arch over x from 0 to 40 mm, up to z = 20 mm: the plane z = 10 cuts it at x = 10 and x = 30
    fibre = np.array([[0.0, 5.0, 0.0], [20.0, 5.0, 20.0], [40.0, 5.0, 0.0]])
    pts, idx = plane_crossings(_segments(fibre), 2, 10.0)
    assert idx.tolist() == [0, 1]
    assert np.allclose(pts, [[10.0, 5.0, 10.0], [30.0, 5.0, 10.0]])


def test_a_crossing_at_a_shared_point_counts_once_and_a_miss_counts_none():
    fibre = np.array([[0.0, 0.0, -5.0], [0.0, 0.0, 0.0], [0.0, 0.0, 5.0]])
    pts, idx = plane_crossings(_segments(fibre), 2, 0.0)
    assert len(pts) == 1 and np.allclose(pts[0], [0.0, 0.0, 0.0])
    pts, _ = plane_crossings(_segments(fibre), 0, 3.0)  # the fibre lies in x = 0
    assert len(pts) == 0


def test_random_fibres_cross_where_the_plane_cuts_their_segments():
    rng = np.random.default_rng(3)
    seg = rng.uniform(-20, 20, size=(200, 2, 3))
    pts, idx = plane_crossings(seg, 1, 2.5)
    a, b = seg[:, 0, 1] - 2.5, seg[:, 1, 1] - 2.5
    assert set(idx.tolist()) == set(np.nonzero(a * b < 0)[0].tolist())
    assert np.allclose(pts[:, 1], 2.5)
    # each point lies on its segment
    d = seg[idx, 1] - seg[idx, 0]
    t = np.einsum("ij,ij->i", pts - seg[idx, 0], d) / np.einsum("ij,ij->i", d, d)
    assert np.allclose(seg[idx, 0] + t[:, None] * d, pts) and np.all((t >= 0) & (t <= 1))


def test_bad_input_is_refused():
    with pytest.raises(InputError, match="segments"):
        plane_crossings(np.zeros((3, 3)), 0, 0.0)
    with pytest.raises(InputError, match="axis"):
        plane_crossings(np.zeros((1, 2, 3)), 3, 0.0)
