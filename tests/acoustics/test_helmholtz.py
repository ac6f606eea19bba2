"""3D Helmholtz resonances (P1 FEM on swept tube meshes) against the analytic duct modes."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.acoustics.area import uniform_tube
from workbench.acoustics.helmholtz import assemble_p1, helmholtz_resonances
from workbench.acoustics.tubemesh import straight_tube, swept_tube, tet_volumes, tube_from_area_function
from workbench.acoustics.webster import scaled_resonances, webster_resonances
from workbench.errors import InputError


def test_mesh_is_conforming_and_fills_the_tube():
    m = straight_tube(0.05, 0.01, n_layers=10, n_rings=3)
    assert np.all(tet_volumes(m.nodes, m.tets) > 0)
    faces = np.sort(np.concatenate([m.tets[:, [0, 1, 2]], m.tets[:, [0, 1, 3]], m.tets[:, [0, 2, 3]],
                                    m.tets[:, [1, 2, 3]]]), axis=1)
    _, counts = np.unique(faces, axis=0, return_counts=True)
    n_boundary = m.glottis.shape[0] + m.mouth.shape[0] + m.wall.shape[0]
    assert set(counts.tolist()) <= {1, 2} and int(np.sum(counts == 1)) == n_boundary
    polygon_area = 0.5 * 18 * np.sin(2 * np.pi / 18) * 0.01**2  # outer ring of 6 x 3 points
    assert m.volume == pytest.approx(polygon_area * 0.05, rel=1e-9)


def test_p1_matrices():
    m = straight_tube(0.05, 0.01, n_layers=6, n_rings=2)
    k, mm = assemble_p1(m.nodes, m.tets)
    assert np.abs(k @ np.ones(k.shape[0])).max() < 1e-12
    assert mm.sum() == pytest.approx(m.volume)
    x = m.nodes[:, 2]
    assert x @ (k @ x) == pytest.approx(m.volume)  # energy of a unit gradient = volume


def test_uniform_tube_helmholtz_within_half_percent():
    m = straight_tube(0.175, np.sqrt(3e-4 / np.pi), n_layers=70, n_rings=3)
    f = helmholtz_resonances(m, 4, c=350.0).frequencies
    np.testing.assert_allclose(f, [500, 1500, 2500, 3500], rtol=0.005)


def test_circular_duct_longitudinal_and_first_transverse_mode():
    length, r, c = 0.1, 0.02, 350.0
    res = helmholtz_resonances(straight_tube(length, r, n_layers=40, n_rings=5), 6, c=c)
    f = res.frequencies
    np.testing.assert_allclose(f[:3], [(2 * k - 1) * c / (4 * length) for k in (1, 2, 3)], rtol=0.005)
    cut_on = 1.8412 * c / (2 * np.pi * r)
    expected = np.hypot(cut_on, c / (4 * length))  # (1,1) mode with the lowest axial wavenumber
    assert f[3] == pytest.approx(expected, rel=0.02) and f[4] == pytest.approx(expected, rel=0.02)  # pair
    assert expected == pytest.approx(cut_on, rel=0.02)
    # the transverse mode is antisymmetric across the axis
    mode = res.modes[:, 3]
    nodes = straight_tube(length, r, n_layers=40, n_rings=5).nodes
    ring = np.isclose(np.hypot(nodes[:, 0], nodes[:, 1]), r) & np.isclose(nodes[:, 2], 0.0)
    assert abs(mode[ring].sum()) < 0.05 * np.abs(mode[ring]).sum()


def test_bent_tube_close_to_webster_and_sr():
    af = uniform_tube(0.17, 3e-4, 40)
    from workbench.acoustics.airway import default_centre_line

    mesh = tube_from_area_function(af, default_centre_line(120), layers_per_m=300, n_rings=3)
    h = helmholtz_resonances(mesh, 3).frequencies
    w = webster_resonances(af, 3).frequencies
    np.testing.assert_allclose(h, w, rtol=0.03)
    factor, sr = scaled_resonances(af, h)
    assert abs(factor - 1) < 0.05
    assert np.mean(sr / h) == pytest.approx(1.0, abs=1e-6)


def test_absorbing_glottis_damps_modes():
    m = straight_tube(0.175, np.sqrt(3e-4 / np.pi), n_layers=40, n_rings=2)
    res = helmholtz_resonances(m, 3, glottis="absorbing")
    assert np.all(res.damping > 0) and np.all(np.diff(res.frequencies) > 0)


def test_bad_input():
    with pytest.raises(InputError):
        swept_tube(np.zeros((3, 3)) + np.arange(3)[:, None], np.array([1.0, -1.0, 1.0]))
    with pytest.raises(InputError):
        helmholtz_resonances(straight_tube(0.1, 0.01, n_layers=4, n_rings=1), 2, glottis="open")
