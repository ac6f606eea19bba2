"""Forward-simulation behaviour of both generic models, measured (thesis 3.1.5 and 3.3.2).

Tongue tests: static equilibria at 10 % activation with the bone attachments fixed (as in the thesis'
forward tests). Jaw tests: the coupled model (mandible, hyoid, jaw muscles, TMJ) integrated while the jaw
openers ramp to 10 % or the closers to 5 %.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from workbench.anatomy.build import build_fe
from workbench.anatomy.generic import default_model
from workbench.anatomy.model import TongueJawModel
from workbench.anatomy.simulate import SimulationResult, ramp, simulate

MIRROR = np.array([-1.0, 1.0, 1.0])


def _tip_and_blade(model: TongueJawModel) -> tuple[int, int]:
    """The tongue tip node and a dorsal blade node about 15 mm behind it, from the mid-sagittal contour."""
    c = model.contour_nodes
    x = model.mesh.nodes
    tip = int(c[np.argmax(x[c, 1])])
    d = np.linalg.norm(x[c] - x[tip], axis=1)
    dorsal = (x[c, 2] > x[tip, 2] + 0.002) & (d > 0.008) & (d < 0.025)
    blade = int(c[dorsal][np.argmin(np.abs(d[dorsal] - 0.015))])
    return tip, blade


def _curl(r: SimulationResult, tip: int, blade: int, frame: int) -> float:
    v = r.nodes[frame, tip] - r.nodes[frame, blade]
    return float(np.arctan2(v[2], v[1]))


def _mirror_map(x: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    d, i = cKDTree(x).query(x * MIRROR)
    assert d.max() < 1e-9
    return i


def _asymmetry(r: SimulationResult, mirror: np.ndarray) -> float:
    u = r.displacement()
    return float(np.abs(u - u[mirror] * MIRROR).max() / np.abs(u).max())


def _tongue_checks(model: TongueJawModel) -> dict[str, float]:
    tip, blade = _tip_and_blade(model)
    fe_model = {}
    out = {}
    for name in ("GGP", "SL", "IL", "HG", "STY"):
        r = simulate(model, {name: 0.1})
        fe_model[name] = r
        d = r.nodes[-1, tip] - r.nodes[0, tip]
        out[f"{name}_dy_mm"], out[f"{name}_dz_mm"] = d[1] * 1e3, d[2] * 1e3
        out[f"{name}_curl_deg"] = np.degrees(_curl(r, tip, blade, -1) - _curl(r, tip, blade, 0))
    return out


def _check(out: dict[str, float]) -> None:
    assert out["GGP_dy_mm"] > 0.25  # GGP moves the tip forward (anterior = +y)
    assert out["SL_dz_mm"] > 0.5 and out["SL_curl_deg"] > 1.0  # SL raises and curls the tip up
    assert out["IL_dz_mm"] < -0.05  # IL lowers the tip
    assert out["HG_dy_mm"] < -0.5 and out["STY_dy_mm"] < -0.3  # retractors


def test_tongue_behaviour_builtin() -> None:
    _check(_tongue_checks(default_model()))


def _symmetric(model: TongueJawModel, names: tuple[str, ...]) -> None:
    mirror = _mirror_map(model.mesh.nodes)
    for name in names:
        r = simulate(model, {name: 0.1})
        assert _asymmetry(r, mirror) < 1e-6, name
    # one side alone is not symmetric: the tip moves sideways
    tip, _ = _tip_and_blade(model)
    r = simulate(model, {"GGP_L": 0.1})
    assert _asymmetry(r, mirror) > 1e-2
    assert abs(r.displacement()[tip, 0]) > 1e-5


def test_symmetric_activation_builtin() -> None:
    _symmetric(default_model(), ("GGP", "TRANS", "SL"))


def _gap(r: SimulationResult) -> np.ndarray:
    return np.linalg.norm(r.landmarks["upper_incisor"] - r.landmarks["lower_incisor"], axis=1)


def _jaw(model: TongueJawModel, duration: float, h: float) -> tuple[float, float, float]:
    op = simulate(model, {"jaw_openers": ramp(0.1, duration * 0.7)}, mode="dynamic", bones="coupled",
                  duration=duration, h=h)
    cl = simulate(model, {"jaw_closers": ramp(0.05, duration * 0.7)}, mode="dynamic", bones="coupled",
                  duration=duration, h=h)
    g0 = _gap(op)[0]
    assert _gap(cl)[0] == pytest.approx(g0)
    return g0, _gap(op)[-1], _gap(cl)[-1]


def test_jaw_opening_and_closing_builtin() -> None:
    g0, g_open, g_close = _jaw(default_model(), 0.15, 0.015)
    assert g_open > g0 + 1e-3  # openers at 10 % open the incisor gap by more than 1 mm
    assert g_close < g0 - 1e-3  # closers at 5 % close it by more than 1 mm


def test_coupled_model_has_the_expected_parts() -> None:
    fe, h = build_fe(default_model(), bones="coupled")
    assert h.body_names == ["mandible", "maxilla", "hyoid"]
    assert {c.name for c in fe.constraints} == {"TMJ_L", "TMJ_R", "TMJ_POST_L", "TMJ_POST_R", "BITE"}
    assert "AT_L" in fe.axial_muscles and "GH_L" not in fe.axial_muscles  # GH, AM, PM replaced by the tongue
    assert set(fe.exciters["jaw_openers"]) == {"SP_L", "SP_R", "IP_L", "IP_R", "AD_L", "AD_R"}
    # the bundle's max force is spread over its segments and summed over its FE actuators
    for b in default_model().bundles:
        total = sum(fe.fibre_muscles[a].weights.sum() for a in h.actuators[b.name])
        assert total == pytest.approx(1.0), b.name


# ---------------------------------------------------------------- ArtiSynth model (shared data)

@pytest.fixture(scope="module")
def artisynth(artisynth_dir) -> TongueJawModel:
    from workbench.anatomy.artisynth import import_artisynth

    return import_artisynth(artisynth_dir)


@pytest.mark.shared_data
def test_tongue_behaviour_artisynth(artisynth: TongueJawModel) -> None:
    _check(_tongue_checks(artisynth))


@pytest.mark.shared_data
def test_symmetric_activation_artisynth(artisynth: TongueJawModel) -> None:
    x = artisynth.mesh.nodes.copy()
    # the ANSYS nodes are printed to ~6 digits: nodes 413-825 mirror 0-412 to 4e-6 m. Make them exact so
    # that the test measures the solver and the muscle layout, not the file's rounding.
    pair = np.arange(413)
    assert np.abs(x[pair + 413] - x[pair] * MIRROR).max() < 1e-5
    x[pair + 413] = x[pair] * MIRROR
    x[826:946, 0] = 0.0
    sym = dataclasses.replace(artisynth, mesh=artisynth.mesh.with_nodes(x))
    mirror = _mirror_map(x)
    for g in ("GGP", "HG", "VERT", "TRANS", "IL", "STY"):
        left, right = sym.bundle(f"{g}_L"), sym.bundle(f"{g}_R")
        assert [mirror[f].tolist() for f in left.fibres] == [f.tolist() for f in right.fibres], g
    _symmetric(sym, ("GGP", "SL"))


@pytest.mark.shared_data
def test_jaw_opening_and_closing_artisynth(artisynth: TongueJawModel) -> None:
    g0, g_open, g_close = _jaw(artisynth, 0.2, 0.02)
    assert g_open > g0 + 5e-4  # measured: 10.6 -> 11.9 mm
    assert g_close < g0 - 1e-3  # measured: 10.6 -> 7.2 mm


@pytest.mark.shared_data
def test_artisynth_subgroup_exciters_drive_their_fibres(artisynth: TongueJawModel) -> None:
    fe, h = build_fe(artisynth, bones="fixed")
    for name in ("artisynth:GGPp", "artisynth:TRANSa", "artisynth:SL_L", "GGa_L", "STYp"):
        assert fe.exciters.get(name), name
    # GGPp drives part of GGP only: its segments are a strict subset of the bundle's
    driven = sum(len(fe.fibre_muscles[a].segments) for a in fe.exciters["artisynth:GGPp"])
    total = sum(len(fe.fibre_muscles[a].segments) for a in h.actuators["GGP_L"] + h.actuators["GGP_R"])
    assert 0 < driven < total


def test_continuum_muscles_builtin() -> None:
    # Blemker continuum bundles instead of point-to-point fibres: GGP still protrudes, SL still raises the tip
    model = default_model()
    tip, _ = _tip_and_blade(model)
    fe, h = build_fe(model, bones="fixed", muscles="continuum")
    assert fe.bundles and not fe.fibre_muscles
    d = {}
    for name in ("GGP", "SL"):
        r = simulate(model, {name: 0.1}, built=build_fe(model, bones="fixed", muscles="continuum"))
        d[name] = r.displacement()[tip]
    assert d["GGP"][1] > 0.25e-3 and d["SL"][2] > 0.5e-3


def test_segment_force_shares_follow_element_volumes() -> None:
    # two hexes side by side, the second twice as long: a fibre along their shared bottom edge line gets
    # shares proportional to the volume around each segment (ArtiSynth's rule)
    from workbench.anatomy.build import _segment_weights
    from workbench.anatomy.geometry import element_volumes
    from workbench.fem.mesh import Mesh
    from workbench.muscles.bundles import Bundle

    xs = np.array([0.0, 1.0, 3.0])
    nodes = np.array([[x, y, z] for z in (0.0, 1.0) for y in (0.0, 1.0) for x in xs])
    idx = {tuple(p): i for i, p in enumerate(nodes.tolist())}

    def hexa(x0: float, x1: float) -> list[int]:
        c = [(x0, 0, 0), (x1, 0, 0), (x1, 1, 0), (x0, 1, 0), (x0, 0, 1), (x1, 0, 1), (x1, 1, 1), (x0, 1, 1)]
        return [idx[tuple(float(v) for v in p)] for p in c]

    mesh = Mesh(nodes, {"hex8": np.array([hexa(0.0, 1.0), hexa(1.0, 3.0)])})
    vol = element_volumes(mesh)
    assert vol.tolist() == pytest.approx([1.0, 2.0])
    conn = list(mesh.cells["hex8"])
    eon: list[list[int]] = [[] for _ in range(mesh.n_nodes)]
    for e, row in enumerate(conn):
        for n in row:
            eon[int(n)].append(e)
    fib = np.array([idx[(0.0, 0.0, 0.0)], idx[(1.0, 0.0, 0.0)], idx[(3.0, 0.0, 0.0)]])
    w = _segment_weights(Bundle("B", [0, 1], (fib,), 3.0), eon, vol)
    assert w.tolist() == pytest.approx([1 / 3, 2 / 3])


def test_tmj_keeps_the_condyle_on_its_path() -> None:
    model = default_model()
    r = simulate(model, {"jaw_openers": ramp(0.1, 0.1)}, mode="dynamic", bones="coupled", duration=0.15, h=0.015)
    c0 = model.tmj.condyles[1]
    c = r.landmarks["rtmj"]
    s = c[:, 1] - c0[1]
    height, _ = model.tmj.path_height(s)
    assert s[-1] > 1e-3  # the openers pull the condyle forward ...
    assert c[-1, 2] < c0[2] - 1e-4  # ... and down the articular eminence
    assert np.all(c[:, 2] - c0[2] <= height + 2e-4)  # never above the path (one-sided joint)
    assert np.all(s >= -2e-4)  # nor behind the posterior wall
