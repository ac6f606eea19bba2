"""Air volume of an airway surface: closing, cutting, Gmsh tetrahedra, Helmholtz vs analytic and Webster."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from workbench.acoustics.airvolume import (
    GLOTTIS,
    MOUTH,
    WALL,
    close_airway,
    cut_airway,
    ear_clip,
    mesh_air_volume,
    midpoint_subdivide,
    ordered_boundary_loops,
    prepare_airway,
)
from workbench.acoustics.airway import Airway, tube_surface
from workbench.acoustics.helmholtz import helmholtz_resonances
from workbench.acoustics.tubemesh import tet_volumes
from workbench.errors import InputError, MissingDependencyError

needs_gmsh = pytest.mark.skipif(importlib.util.find_spec("gmsh") is None, reason="Gmsh is not installed")

N_AROUND = 24


def _polygon_area(r: float, n: int = N_AROUND) -> float:
    return 0.5 * n * np.sin(2 * np.pi / n) * r**2


def straight_airway(length: float, area: float, n_rings: int = 30, n_around: int = N_AROUND) -> Airway:
    """Open circular tube along +z whose 24-gon sections have exactly ``area`` (m^2)."""
    r = np.sqrt(area / (0.5 * n_around * np.sin(2 * np.pi / n_around)))
    z = np.linspace(0.0, length, n_rings)
    line = np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
    # tube_surface takes the ellipse area; aspect 1 gives a circle of radius sqrt(A / pi)
    v, f = tube_surface(line, np.full(z.size, np.pi * r**2), 1.0, n_around)
    return Airway(v, f, line[0].copy(), line[-1].copy())


def test_ear_clip_non_convex_polygon():
    poly = np.array([[0, 0], [3, 0], [3, 1], [1, 1], [1, 3], [0, 3]], dtype=float)  # an L, area 5
    tri = ear_clip(poly)
    p = poly[tri]
    a = 0.5 * ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1]))
    assert tri.shape == (4, 3) and np.all(a > 0) and a.sum() == pytest.approx(5.0)


def test_close_tube_is_watertight_with_exact_volume_and_caps():
    length, area = 0.1, 3e-4
    closed = close_airway(straight_airway(length, area))
    assert ordered_boundary_loops(closed.faces) == []
    assert closed.volume == pytest.approx(area * length, rel=1e-9)
    assert closed.cap_area(GLOTTIS) == pytest.approx(area, rel=1e-9)
    assert closed.cap_area(MOUTH) == pytest.approx(area, rel=1e-9)
    assert sorted(closed.caps.tolist()) == [GLOTTIS, MOUTH]
    # the glottis cap lies at z = 0, the mouth cap at z = length
    zg = closed.vertices[closed.faces[closed.labels == GLOTTIS]][..., 2]
    zm = closed.vertices[closed.faces[closed.labels == MOUTH]][..., 2]
    assert np.allclose(zg, 0.0) and np.allclose(zm, length)


def test_cut_keeps_the_glottis_side():
    length, area = 0.1, 3e-4
    aw = straight_airway(length, area)
    cut, opening = cut_airway(aw, np.array([0, 0, 0.0437]), np.array([0, 0, 1.0]))
    assert np.allclose(cut.vertices[opening, 2], 0.0437)
    aw2 = Airway(cut.vertices, cut.faces, aw.glottis, cut.vertices[opening].mean(axis=0))
    assert close_airway(aw2).volume == pytest.approx(area * 0.0437, rel=1e-9)
    with pytest.raises(InputError, match="does not separate"):
        cut_airway(aw, np.array([0, 0, 0.05]), np.array([0, 0, 1.0]), radius=1e-4)


def test_midpoint_subdivision_keeps_the_surface():
    closed = close_airway(straight_airway(0.05, 2e-4, n_rings=6))
    v, f, lab = midpoint_subdivide(closed.vertices, closed.faces, closed.labels)
    assert f.shape[0] == 4 * closed.faces.shape[0]
    vol = np.einsum("ij,ij->i", v[f][:, 0], np.cross(v[f][:, 1], v[f][:, 2])).sum() / 6
    assert vol == pytest.approx(closed.volume, rel=1e-12)
    assert np.sum(lab == MOUTH) == 4 * np.sum(closed.labels == MOUTH)


@needs_gmsh
@pytest.mark.parametrize("remesh", [True, False])
def test_uniform_tube_volume_mesh_resonances(remesh):
    """17.5 cm, 3 cm^2, closed glottis: (2n - 1) c / 4L within 0.5 %; volume kept."""
    closed = close_airway(straight_airway(0.175, 3e-4, n_rings=60))
    mesh = mesh_air_volume(closed, 0.003, remesh=remesh)
    assert np.all(tet_volumes(mesh.nodes, mesh.tets) > 0)
    # the kept surface bounds the mesh exactly; a remeshed one lies on the input's facets (chords)
    assert mesh.volume == pytest.approx(closed.volume, rel=2e-2 if remesh else 1e-9)

    def area(tris):
        p = mesh.nodes[tris]
        return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    assert area(mesh.mouth) == pytest.approx(3e-4, rel=0.02)
    assert area(mesh.glottis) == pytest.approx(3e-4, rel=0.02)
    f = helmholtz_resonances(mesh, 4, c=350.0).frequencies
    np.testing.assert_allclose(f, [500, 1500, 2500, 3500], rtol=0.005)


@needs_gmsh
def test_duct_first_transverse_mode_on_a_gmsh_mesh():
    length, r, c = 0.1, 0.02, 350.0
    area = _polygon_area(r)
    mesh = mesh_air_volume(close_airway(straight_airway(length, area, n_rings=30, n_around=48)), 0.004)
    f = helmholtz_resonances(mesh, 5, c=c).frequencies
    np.testing.assert_allclose(f[:3], [(2 * k - 1) * c / (4 * length) for k in (1, 2, 3)], rtol=0.005)
    expected = np.hypot(1.8412 * c / (2 * np.pi * r), c / (4 * length))
    assert f[3] == pytest.approx(expected, rel=0.02) and f[4] == pytest.approx(expected, rel=0.02)


@pytest.fixture(scope="module")
def model_airway():
    from workbench.acoustics.airway import airway_for_model
    from workbench.anatomy.generic import default_model

    return airway_for_model(default_model())


@needs_gmsh
def test_model_airway_converges_and_agrees_with_webster(model_airway):
    from workbench.acoustics.airresonance import airway_resonances

    coarse = airway_resonances(model_airway, 0.004, 4, glottis="closed")
    fine = airway_resonances(model_airway, 0.002, 4, glottis="closed")
    assert fine.n_tets > 2 * coarse.n_tets
    # the tetrahedra fill the closed surface exactly
    assert fine.mesh_volume == pytest.approx(fine.surface_volume, rel=1e-9)
    # a remeshed surface approaches the enclosed volume as h shrinks
    err = [abs(mesh_air_volume(fine.closed, h, remesh=True).volume / fine.surface_volume - 1) for h in (0.004, 0.002)]
    assert err[1] < err[0] < 0.03
    # F1-F3 change by less than 0.5 % from h = 4 mm to 2 mm
    np.testing.assert_allclose(coarse.helmholtz[:3], fine.helmholtz[:3], rtol=0.005)
    # 1D Webster of the same airway within 4 %; SR matches F1-F3 on average by construction
    np.testing.assert_allclose(fine.webster[:3], fine.helmholtz[:3], rtol=0.04)
    assert 0.9 < fine.sr_factor < 1.1
    assert np.mean(fine.sr[:3] / fine.helmholtz[:3]) == pytest.approx(1.0, abs=1e-6)


@needs_gmsh
def test_absorbing_glottis_on_the_air_volume(model_airway):
    from workbench.acoustics.airresonance import airway_resonances

    closed = airway_resonances(model_airway, 0.004, 3, glottis="closed")
    absorbing = airway_resonances(model_airway, 0.004, 3, glottis="absorbing")
    assert np.all(absorbing.damping > 0) and np.all(closed.damping == 0)
    np.testing.assert_allclose(absorbing.helmholtz, closed.helmholtz, rtol=0.05)


@needs_gmsh
@pytest.mark.shared_data
def test_artisynth_airway_volume(artisynth_dir):
    from workbench.acoustics.airresonance import airway_resonances
    from workbench.acoustics.airway import load_airway

    aw = load_airway(artisynth_dir / "models" / "jawTongue" / "geometry" / "badinairwaylips_morphed_n.obj")
    cut = prepare_airway(aw)
    # the surface over the face is cut off at the lips; the three laryngeal openings become caps
    closed = close_airway(cut)
    assert ordered_boundary_loops(closed.faces) == []
    assert list(closed.caps).count(GLOTTIS) == 1 and list(closed.caps).count(MOUTH) == 1
    assert list(closed.caps).count(WALL) == 2
    assert 0.5e-4 < closed.cap_area(GLOTTIS) < 3e-4 and 0.5e-4 < closed.cap_area(MOUTH) < 6e-4
    assert 1e-5 < closed.volume < 1e-4
    r = airway_resonances(aw, 0.003, 4, glottis="closed", prepared=cut)
    assert r.mesh_volume == pytest.approx(r.surface_volume, rel=1e-9)
    assert 0.13 < r.area_function.length < 0.2
    np.testing.assert_allclose(r.webster[:3], r.helmholtz[:3], rtol=0.06)


def test_winding_repaired_and_extra_bodies_dropped():
    length, area = 0.05, 2e-4
    aw = straight_airway(length, area, n_rings=6)
    f = aw.faces.copy()
    f[::3] = f[::3, [0, 2, 1]]  # every third face flipped
    # plus a closed box outside the tube: a separate body
    box_v = np.array([[x, y, z] for x in (0.05, 0.06) for y in (0.0, 0.01) for z in (0.0, 0.01)])
    box_f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]) + aw.vertices.shape[0]
    messy = Airway(np.vstack([aw.vertices, box_v]), np.vstack([f, box_f]), aw.glottis, aw.lips)
    closed = close_airway(messy)
    assert closed.volume == pytest.approx(area * length, rel=1e-9)
    assert closed.vertices.shape[0] == aw.vertices.shape[0]


def test_bad_surfaces():
    aw = straight_airway(0.05, 2e-4, n_rings=5)
    one_cap = close_airway(aw)
    keep = one_cap.labels != MOUTH
    with pytest.raises(InputError, match="opening"):
        close_airway(Airway(one_cap.vertices, one_cap.faces[keep], aw.glottis, aw.lips))
    f = np.vstack([aw.faces, aw.faces[:1]])  # an edge shared by three faces
    with pytest.raises(InputError):
        close_airway(Airway(aw.vertices, f, aw.glottis, aw.lips))
    with pytest.raises(InputError):
        mesh_air_volume(close_airway(aw), -1.0)


def test_missing_gmsh(monkeypatch):
    monkeypatch.setitem(sys.modules, "gmsh", None)
    with pytest.raises(MissingDependencyError, match="gmsh"):
        mesh_air_volume(close_airway(straight_airway(0.05, 2e-4, n_rings=5)), 0.005)


@needs_gmsh
def test_cli_volume(capsys, tmp_path):
    from workbench.cli import main

    png = tmp_path / "modes.png"
    assert main(["acoustics", "helmholtz", "airway:default", "--volume", "--h-mm", "4", "--json",
                 "--figure", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = json.loads(capsys.readouterr().out)
    assert out["n_tets"] > 1000 and len(out["helmholtz_hz"]) == 4
    np.testing.assert_allclose(out["webster_hz"][:3], out["helmholtz_hz"][:3], rtol=0.05)
    assert main(["acoustics", "helmholtz", "tube", "--volume"]) == 2
    assert "airway surface" in capsys.readouterr().err


def _saddle_ends(aw: Airway, length: float, amplitude: float) -> Airway:
    """The straight tube with both end rings bent into saddles (z += amplitude cos 2 theta)."""
    v = aw.vertices.copy()
    theta = np.arctan2(v[:, 1], v[:, 0])
    bottom = np.isclose(v[:, 2], 0.0)
    top = np.isclose(v[:, 2], length)
    v[bottom, 2] += amplitude * np.cos(2 * theta[bottom])
    v[top, 2] -= amplitude * np.cos(2 * theta[top])
    return Airway(v, aw.faces, aw.glottis, aw.lips)


def test_non_planar_openings_are_cut_to_clean_rings():
    length, area, amp = 0.1, 3e-4, 0.002
    aw = _saddle_ends(straight_airway(length, area, n_rings=41), length, amp)
    line = np.column_stack([np.zeros(60), np.zeros(60), np.linspace(0.0, length, 60)])
    cut = prepare_airway(aw, line)
    closed = close_airway(cut)
    zg = closed.vertices[np.unique(closed.faces[closed.labels == GLOTTIS])][:, 2]
    zm = closed.vertices[np.unique(closed.faces[closed.labels == MOUTH])][:, 2]
    # glottis cut 1 mm above the saddle's top, mouth cut at a centre-line station below the saddle
    assert np.allclose(zg, amp + 0.001) and np.ptp(zm) < 1e-12 and zm[0] < length - amp
    assert closed.cap_area(GLOTTIS) == pytest.approx(area, rel=1e-9)
    assert closed.cap_area(MOUTH) == pytest.approx(area, rel=1e-9)
    assert closed.volume == pytest.approx(area * (zm[0] - zg[0]), rel=1e-9)


_SIGPIPE_CHECK = """
import os, sys, threading
import numpy as np
from workbench.acoustics.airvolume import close_airway, mesh_air_volume
from workbench.acoustics.airway import Airway, tube_surface
z = np.linspace(0.0, 0.05, 10)
line = np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
v, f = tube_surface(line, np.full(z.size, 3e-4), 1.0, 24)
closed = close_airway(Airway(v, f, line[0].copy(), line[-1].copy()))
if sys.argv[1] == "thread":
    t = threading.Thread(target=mesh_air_volume, args=(closed, 0.006))
    t.start()
    t.join()
else:
    mesh_air_volume(closed, 0.006)
with open("/proc/self/status") as f:
    mask = next(int(line.split()[1], 16) for line in f if line.startswith("SigIgn:"))
print("ignored" if mask & (1 << 12) else "default", flush=True)
r, w = os.pipe()
os.close(r)
try:
    os.write(w, b"x")
except BrokenPipeError:
    print("BrokenPipeError", flush=True)
"""


@needs_gmsh
@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads the signal mask from /proc")
@pytest.mark.parametrize("where", ["main", "thread"])
def test_meshing_keeps_sigpipe_ignored(where):
    """Gmsh's first initialize() in a process resets SIGPIPE to 'terminate'; after meshing (on the main
    thread or another), a write to a closed pipe must still raise BrokenPipeError instead of killing the
    process. Each case runs in a fresh interpreter, so that its meshing is that first initialize()."""
    out = subprocess.run([sys.executable, "-c", _SIGPIPE_CHECK, where], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, f"killed or failed (code {out.returncode}): {out.stderr[-500:]}"
    assert out.stdout.split() == ["ignored", "BrokenPipeError"]
