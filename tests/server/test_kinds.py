"""Domain run kinds through the job runner, checked against direct calls of the domain functions."""

from __future__ import annotations

import io

import numpy as np
import pytest

from server.client import Client
from server.kinds import KINDS


def test_forward_run_equals_one_direct_forward_simulate(client: Client) -> None:
    ok, why = KINDS["forward"].availability()
    if not ok:
        pytest.skip(why)
    from workbench.anatomy.build import build_fe
    from workbench.anatomy.generic import default_model
    from workbench.fem.solvers import forward_simulate

    acts = {"GGP": 0.4, "SL": 0.2}
    rid = client.submit_run("forward", {"activations": acts, "duration_s": 0.03, "step_s": 0.01})
    fe, _ = build_fe(default_model())  # meanwhile, the same simulation in one call, in this process
    direct = forward_simulate(fe, acts, 0.03, h=0.01)
    st = client.wait(rid, timeout=120)
    assert st["state"] == "succeeded", st
    z = np.load(io.BytesIO(client.download(rid, "trajectory.npz")), allow_pickle=False)
    assert np.allclose(z["times"], direct.times, atol=1e-12)
    assert np.allclose(z["nodes"], direct.nodes, rtol=0, atol=1e-9)  # metres: chunking changes nothing
    assert list(z["control_names"]) == direct.control_names
    assert st["result"]["steps"] == 3 and st["result"]["active_controls"] == ["GGP", "SL"]
    disp = np.linalg.norm(direct.nodes[-1] - direct.nodes[0], axis=1).max() * 1000
    assert st["result"]["max_node_displacement_mm"] == pytest.approx(disp, rel=1e-9)


def test_forward_rejects_unknown_controls_with_a_message(client: Client) -> None:
    ok, why = KINDS["forward"].availability()
    if not ok:
        pytest.skip(why)
    rid = client.submit_run("forward", {"activations": {"NOT_A_MUSCLE": 0.5}, "duration_s": 0.01})
    st = client.wait(rid, timeout=120)
    assert st["state"] == "failed" and "NOT_A_MUSCLE" in st["error"]


def test_availability_reports_missing_modules_and_attributes() -> None:
    from server.kinds import RunKind
    from server.kinds.params import SelftestParams

    missing = RunKind("x1", SelftestParams, "server.kinds.selftest:run", ("workbench.no_such_module",), "")
    assert missing.availability() == (False, "needs workbench.no_such_module, which is not installed")
    no_attr = RunKind("x2", SelftestParams, "server.kinds.selftest:run", ("workbench.errors:NoSuchThing",), "")
    assert no_attr.availability() == (True, "")  # the shallow check finds the module without importing it
    ok, why = no_attr.availability(deep=True)
    assert not ok and "workbench.errors:NoSuchThing" in why
    present = RunKind("x3", SelftestParams, "server.kinds.selftest:run", ("workbench.errors:InputError",), "")
    assert present.availability(deep=True) == (True, "")
