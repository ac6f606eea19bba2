"""Activation specs, simulation results, export and the CLI commands."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from workbench.anatomy.generic import default_model
from workbench.anatomy.simulate import parse_activation, simulate, value_at
from workbench.cli import main
from workbench.errors import InputError


def test_parse_activation() -> None:
    assert parse_activation("GGP=0.1") == ("GGP", 0.1)
    name, spec = parse_activation("AT_L=0:0,0.2:0.05")
    assert name == "AT_L" and np.allclose(spec[0], [0, 0.2]) and np.allclose(spec[1], [0, 0.05])
    assert value_at(spec, 0.1) == pytest.approx(0.025) and value_at(spec, 5.0) == pytest.approx(0.05)
    for bad in ("GGP", "GGP=1.5", "=0.1", "GGP=x", "GGP=0.2:0.1,0.1:0.1", "GGP=0:-0.1"):
        with pytest.raises(InputError):
            parse_activation(bad)


def test_static_result_and_exports(tmp_path: Path) -> None:
    m = default_model()
    with pytest.raises(InputError, match="unknown control"):
        simulate(m, {"NOPE": 0.1})
    # a time series in static mode solves for its final value
    r = simulate(m, {"GGP": (np.array([0.0, 1.0]), np.array([0.0, 0.1]))})
    assert r.mode == "static" and len(r.times) == 2 and r.info["residual"] < 1e-6
    assert r.activations["GGP"].tolist() == [0.0, 0.1]
    attached = np.concatenate(list(m.attachments.values()))
    assert np.abs(r.displacement()[attached]).max() == 0.0  # bones fixed
    assert np.abs(r.displacement()).max() > 1e-4
    r.save_npz(tmp_path / "a.npz")
    with np.load(tmp_path / "a.npz") as z:
        assert np.array_equal(z["nodes"], r.nodes) and np.array_equal(z["landmark_tongue_tip"], r.landmarks["tongue_tip"])
    r.save_csv(tmp_path / "a.csv")
    rows = list(csv.reader((tmp_path / "a.csv").open()))
    assert len(rows) == 3 and rows[0][0] == "time_s"
    i = rows[0].index("tongue_tip_y_m")
    assert float(rows[2][i]) == pytest.approx(r.landmarks["tongue_tip"][-1, 1], rel=1e-8)


def test_dynamic_fixed_bones_approaches_static() -> None:
    m = default_model()
    st = simulate(m, {"SL": 0.1})
    dy = simulate(m, {"SL": 0.1}, mode="dynamic", duration=0.3, h=0.02)
    assert len(dy.times) == 16 and dy.times[-1] == pytest.approx(0.3)
    d_st = st.displacement()
    d_dy = dy.displacement()
    tip = m.contour_nodes[np.argmax(m.mesh.nodes[m.contour_nodes, 1])]
    # critically damped tissue: after 0.3 s the tip is within 25 % of its equilibrium displacement
    assert np.linalg.norm(d_dy[tip] - d_st[tip]) < 0.25 * np.linalg.norm(d_st[tip])


def test_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["model", "info"]) == 0
    out = capsys.readouterr().out
    assert "GGP_L" in out and "jaw muscles" in out
    assert main(["model", "builtin", "--out", str(tmp_path / "m")]) == 0
    assert main(["model", "info", str(tmp_path / "m"), "--exciters"]) == 0
    assert "GGa_L" in capsys.readouterr().out
    assert main(["simulate", "--model", str(tmp_path / "m"), "-a", "GGP=0.1", "--out", str(tmp_path / "s"),
                 "--plot"]) == 0
    assert (tmp_path / "s" / "motion.npz").is_file() and (tmp_path / "s" / "midsagittal.png").is_file()
    assert "tongue tip moved" in capsys.readouterr().out
    assert main(["simulate", "-a", "GGP=3"]) == 2  # bad input: one-line error, exit code 2
    assert "activations must be in [0, 1]" in capsys.readouterr().err
    assert main(["model", "info", str(tmp_path / "nothing")]) == 2
