"""The trust-region Newton of ``static_solve``: the projected tangent, the Steihaug-Toint subproblem,
the carried-pressure kernel mode, and the answers against a second method and a second code."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from tests.fem.fem_cases import mixed_patch
from workbench.fem import FEModel, MooneyRivlin
from workbench.fem.linear import factorize
from workbench.fem.solvers import _newton_line_search, static_solve, steihaug_cg
from workbench.fem.structured import structured_hex_mesh


def _stressed_patch() -> tuple[FEModel, np.ndarray]:
    mesh = mixed_patch()
    model = FEModel(mesh, MooneyRivlin(c10=1000.0, c20=300.0, kappa=5e4))
    rng = np.random.default_rng(3)
    x = mesh.nodes * [1.3, 0.8, 0.9] + rng.normal(0, 0.04, mesh.nodes.shape)
    return model, x


def _evaluate(model: FEModel, x: np.ndarray, **kw: object):  # noqa: ANN202
    coef, kappa = model.element_coefficients({})
    return model.assembler.evaluate(x, coef, kappa, model.bulk_log, [], True, True, **kw)  # type: ignore[arg-type]


def test_projected_tangent_is_psd_and_dominates_the_exact_one() -> None:
    model, x = _stressed_patch()
    ev = _evaluate(model, x, psd=True)
    K, Kp = ev.stiffness.toarray(), ev.stiffness_psd.toarray()
    scale = np.abs(K).max()
    assert np.linalg.eigvalsh(K).min() < -1e-3 * scale  # the exact tangent is indefinite here
    assert np.linalg.eigvalsh(Kp).min() > -1e-8 * scale
    # element-wise projection only raises negative eigenvalues: Kp - K is a sum of PSD matrices
    assert np.linalg.eigvalsh(Kp - K).min() > -1e-8 * scale
    # at rest every element matrix is PSD and the projection changes nothing
    rest = _evaluate(model, model.mesh.nodes, psd=True)
    d = (rest.stiffness_psd - rest.stiffness).toarray()
    assert np.abs(d).max() <= 1e-12 * np.abs(rest.stiffness.toarray()).max()


def test_carried_dilatation_kernel_mode() -> None:
    model, x = _stressed_patch()
    base = _evaluate(model, x)
    V0 = model.element_volumes
    V = base.volumes
    # element volumes and their gradients against central differences
    rng = np.random.default_rng(1)
    dx = rng.normal(size=x.shape) * 1e-6
    plus, minus = _evaluate(model, x + dx), _evaluate(model, x - dx)
    fd = (plus.volumes - minus.volumes) / 2.0
    lin = model.assembler.volume_change(base, dx)
    np.testing.assert_allclose(lin, fd, rtol=1e-7, atol=1e-9 * np.abs(fd).max())
    # theta = v / V reproduces the displacement-only mean dilatation exactly
    same = _evaluate(model, x, theta=V / V0)
    np.testing.assert_allclose(same.gradient, base.gradient, atol=1e-12 * np.abs(base.gradient).max())
    assert np.abs((same.stiffness - base.stiffness).toarray()).max() <= 1e-12 * np.abs(base.stiffness.toarray()).max()
    # another theta: the force takes p = U'(th) + U''(th) (v/V - th), here U = kappa/2 (J - 1)^2
    th = V / V0 + rng.uniform(-0.05, 0.05, len(V))
    kap = model.kappa
    mixed = _evaluate(model, x, theta=th)
    p_lin = kap * (th - 1.0) + kap * (V / V0 - th)
    p_disp = kap * (V / V0 - 1.0)
    expect = base.gradient.copy()
    for b, dv in zip(model.assembler.blocks, base.volume_gradients, strict=True):
        np.add.at(expect, b.dofs.ravel(), ((p_lin - p_disp)[b.elements][:, None] * dv).ravel())
    np.testing.assert_allclose(mixed.gradient, expect, atol=1e-9 * np.abs(expect).max())
    assert mixed.energy == pytest.approx(base.energy, rel=1e-13)  # the energy stays the displacement one


def test_steihaug_cg_interior_boundary_and_negative_curvature() -> None:
    rng = np.random.default_rng(0)
    n = 12
    Q = np.linalg.qr(rng.normal(size=(n, n)))[0]
    M = sp.csr_matrix(np.diag(rng.uniform(1.0, 2.0, n)))
    Minv = factorize(M)
    g = rng.normal(size=n)
    Kpd = sp.csr_matrix(Q @ np.diag(rng.uniform(1.0, 5.0, n)) @ Q.T)
    s, hit, _ = steihaug_cg(Kpd, g, M, Minv, 1e6)
    assert not hit
    np.testing.assert_allclose(s, np.linalg.solve(Kpd.toarray(), -g), rtol=1e-8)
    for K in (Kpd, sp.csr_matrix(Q @ np.diag(np.r_[-3.0, rng.uniform(1.0, 5.0, n - 1)]) @ Q.T)):
        radius = 0.1 * float(np.sqrt(s @ (M @ s)))
        t, hit, _ = steihaug_cg(K, g, M, Minv, radius)
        assert hit
        assert float(np.sqrt(t @ (M @ t))) == pytest.approx(radius, rel=1e-10)
        model_value = float(g @ t + 0.5 * t @ (K @ t))
        # at least the Cauchy decrease along the preconditioned steepest descent direction
        d = -Minv(g)
        tau = radius / float(np.sqrt(d @ (M @ d)))
        curv = float(d @ (K @ d))
        if curv > 0:
            tau = min(tau, -float(g @ d) / curv)
        assert model_value <= float(g @ (tau * d) + 0.5 * tau * tau * curv) + 1e-14


def _sagging_block() -> FEModel:
    mesh = structured_hex_mesh((0.06, 0.02, 0.02), (6, 2, 2))
    model = FEModel(mesh, MooneyRivlin(c10=1037.0, c20=486.0), density=1040.0, gravity=(0.0, 0.0, -30 * 9.81))
    model.fix_nodes(np.flatnonzero(mesh.nodes[:, 0] < 1e-9))
    return model


def test_trust_region_against_the_line_search_newton() -> None:
    """A cantilever sagging under 30 g (large rotation; the line-search path needs load steps): the
    trust-region answer, in one load step, equals the one of the line-search Newton path, to the residual
    tolerance."""
    a = _sagging_block()
    r = static_solve(a, tol=1e-10)
    assert r.residual <= 1e-10 * r.reference_force
    b = _sagging_block()
    state = b.state.copy()
    counts = {"it": 0, "trials": 0, "cg": 0, "factorizations": 0}
    for scale in np.linspace(0.1, 1.0, 10):  # the line search needs load steps here
        ev = b.evaluate(state, {}, True, scale, psd=True)
        state, ev, ok, res = _newton_line_search(b, state, ev, {}, float(scale), 1e-10 * r.reference_force, 100,
                                                 counts)
        assert ok
    assert float((a.mesh.nodes[:, 2] - a.state.x[:, 2]).max()) > 0.02  # a large deflection (> 1/3 of the length)
    # each stops at |f| <= 1e-10 |f0|: to first order each lies within |f| / lambda_min(K) of the exact
    # equilibrium, K the (positive definite) tangent there
    K = a.evaluate(a.state, {}, True).K
    assert K is not None
    lam = float(np.linalg.eigvalsh(K.toarray()).min())
    assert lam > 0
    assert np.linalg.norm(a.state.x - state.x) <= 2.0 * (r.residual + res) / lam + 1e-15


def test_tongue_under_gravity_matches_scikit_fem(artisynth_dir: Path, capfd: pytest.CaptureFixture[str]) -> None:
    """ArtiSynth tongue alone (attachments fixed), Mooney-Rivlin C10 1037, C20 486, kappa 100 C10,
    quadratic bulk term, mean dilatation: max |u| 4.758039 mm under gravity, the value of scikit-fem's
    Q1/P0 solution of the same case."""
    from workbench.anatomy.artisynth import import_artisynth
    from workbench.anatomy.build import build_fe

    fe, _ = build_fe(import_artisynth(artisynth_dir), bones="fixed", material={"bulk_log": 0.0})
    fe.gravity = np.array([0.0, 0.0, -9.81])
    r = static_solve(fe)
    u = float(np.linalg.norm(fe.state.x - fe.mesh.nodes, axis=1).max())
    assert u * 1000 == pytest.approx(4.758039, rel=1e-6)
    assert r.iterations - r.kept_tangents <= 6  # tangent evaluations
    assert r.factorizations <= 2
    assert capfd.readouterr().out == ""


def test_cholesky_of_an_indefinite_matrix_prints_nothing(capfd: pytest.CaptureFixture[str]) -> None:
    A = sp.csr_matrix(np.diag([2.0, -1.0, 3.0]) + 0.1)
    solve = factorize(A)
    assert not getattr(solve, "cholesky", True)
    b = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(A @ solve(b), b, rtol=1e-12)
    assert capfd.readouterr().out == ""


def test_tongue_under_20_g_matches_scikit_fem(artisynth_dir: Path, capfd: pytest.CaptureFixture[str]) -> None:
    """The same tongue under 20 g along the +x axis of ArtiSynth's frame (the model's -y, posterior, in
    RAS): max |u| 86.231164 mm, scikit-fem's value for that case, in at most 35 Newton iterations."""
    from workbench.anatomy.artisynth import import_artisynth, to_ras
    from workbench.anatomy.build import build_fe

    fe, _ = build_fe(import_artisynth(artisynth_dir), bones="fixed", material={"bulk_log": 0.0})
    fe.gravity = to_ras(np.array([20 * 9.81, 0.0, 0.0]))
    np.testing.assert_allclose(fe.gravity, [0.0, -20 * 9.81, 0.0], atol=1e-12)
    r = static_solve(fe)
    u = float(np.linalg.norm(fe.state.x - fe.mesh.nodes, axis=1).max())
    assert u * 1000 == pytest.approx(86.231164, rel=1e-6)
    assert r.iterations <= 35
    assert capfd.readouterr().out == ""
