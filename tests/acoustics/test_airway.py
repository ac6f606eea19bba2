"""Airway surfaces: sections, centre line, area functions; the ArtiSynth airway skin."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from workbench.acoustics.airway import (
    area_function_from_airway,
    centre_line,
    default_airway,
    default_centre_line,
    load_airway,
    plane_section,
    read_obj,
    skinned_area_functions,
)
from workbench.acoustics.skin import Skin, rigid_transform
from workbench.errors import FormatError


@pytest.fixture(scope="module")
def airway():
    return default_airway()


def test_plane_section_of_an_ellipse_tube(airway):
    # a section across the straight pharynx (normal +z) is the built ellipse polygon
    z = airway.glottis[2] + 0.03
    area, cen = plane_section(airway.vertices, airway.faces, np.array([0.0, -0.125, z]), np.array([0, 0, 1.0]))
    cl = default_centre_line(80)
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(cl, axis=0), axis=1))])
    a_expected = (1.5 + 2.0) * 1e-4 * (24 * np.sin(2 * np.pi / 24) / (2 * np.pi))  # polygon of 24 sides
    assert area == pytest.approx(a_expected, rel=0.01)
    np.testing.assert_allclose(cen[:2], [0.0, -0.125], atol=1e-6)
    assert s[-1] == pytest.approx(0.169, abs=0.002)


def test_centre_line_follows_the_built_path(airway):
    cl = centre_line(airway, n_points=40, iterations=5)
    d, _ = cKDTree(default_centre_line(400)).query(cl)
    assert d.max() < 1e-3  # within 1 mm


def test_area_function_of_default_airway(airway):
    af, origins, normals = area_function_from_airway(airway, n_planes=20)
    assert af.n_sections == 19
    assert af.length == pytest.approx(0.169, rel=0.02)
    s = np.linspace(0.02, 0.98, 20) * 0.1693  # the plane stations along the built centre line
    built = (1.5 + 2.0 * np.clip(s / 0.03, 0, 1) - 0.5 * np.exp(-(((s - 0.12) / 0.02) ** 2))) * 1e-4
    polygon = 24 * np.sin(2 * np.pi / 24) / (2 * np.pi)
    np.testing.assert_allclose(af.areas, 0.5 * (built[:-1] + built[1:]) * polygon, rtol=0.03)
    assert af.curvature.max() == pytest.approx(1 / 0.025, rel=0.15)  # the bend radius
    assert np.allclose(np.linalg.norm(normals, axis=1), 1)


def test_rigidly_moved_skin_keeps_its_area_function(airway):
    frame = rigid_transform([0, 0, 0], airway.glottis)
    skin = Skin(airway.vertices, airway.faces, np.zeros((0, 3)), frame[None], np.zeros((len(airway.vertices), 0)),
                np.ones((len(airway.vertices), 1)))
    motion = rigid_transform([0.2, 0.0, 0.1], [0.01, 0.0, 0.0])
    moved = skin.deform(frames=(motion @ frame)[None], blend="dual_quaternion")
    g2 = motion[:3, :3] @ airway.glottis + motion[:3, 3]
    l2 = motion[:3, :3] @ airway.lips + motion[:3, 3]
    from workbench.acoustics.airway import Airway

    base, _, _ = area_function_from_airway(airway, n_planes=12, n_points=30, iterations=3)
    af2, _, _ = area_function_from_airway(Airway(moved, airway.faces, g2, l2), n_planes=12, n_points=30, iterations=3)
    np.testing.assert_allclose(af2.areas, base.areas, rtol=0.02)
    tv = skinned_area_functions(airway, [airway.vertices, moved], np.array([0.0, 0.1]), n_planes=12)
    assert tv.areas.shape == (2, 11) and tv.times is not None


def test_read_obj_errors(tmp_path):
    p = tmp_path / "bad.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")
    with pytest.raises(FormatError, match="out of range"):
        read_obj(p)
    with pytest.raises(FormatError, match="not found"):
        read_obj(tmp_path / "missing.obj")


@pytest.mark.shared_data
def test_artisynth_airway(artisynth_dir):
    path = artisynth_dir / "models" / "jawTongue" / "geometry" / "badinairwaylips_morphed_n.obj"
    aw = load_airway(path)
    assert aw.lips[1] > aw.glottis[1] + 0.04  # lips anterior (+y in RAS)
    assert aw.lips[2] > aw.glottis[2] + 0.02  # and above the glottis
    af, _, _ = area_function_from_airway(aw, n_planes=20)
    assert 0.14 < af.length < 0.22
    assert np.all(af.areas > 0.1e-4) and np.all(af.areas < 8e-4)
