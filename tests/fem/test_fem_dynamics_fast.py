"""The fast parts of the linearised dynamics step, each against a second method: the kept-factorisation
CG solver and the pattern-cached step-matrix sum against direct sparse solves and scipy sums, and whole
steps (tongue-like block; a block hanging from a body on a spring, with a one-sided joint) against the
step equations solved directly."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import trimesh

from workbench.fem import (
    BlemkerFibre,
    CurveConstraint,
    FEModel,
    FixedPoint,
    LinearSpring,
    MooneyRivlin,
    RigidBody,
    step,
    structured_hex_mesh,
)
from workbench.fem.model import ForceEvaluation
from workbench.fem.rigid import skew
from workbench.fem.solvers import (
    PatternSum,
    StaleFactorSolver,
    implicit_step_system,
    solve_constrained,
    step_solver,
)


def _laplacian(n: int) -> sp.csr_matrix:
    """A 3D grid Laplacian (n^3, n^3), positive definite after a diagonal shift."""
    d = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n))
    eye = sp.identity(n)
    return sp.csr_matrix(sp.kron(sp.kron(d, eye), eye) + sp.kron(sp.kron(eye, d), eye) + sp.kron(sp.kron(eye, eye), d))


def test_stale_factor_solver_matches_direct_solves_over_a_matrix_sequence() -> None:
    rng = np.random.default_rng(3)
    L = _laplacian(7)
    n = L.shape[0]
    solver = StaleFactorSolver(rtol=1e-12, refactor_after=6)
    for k in range(8):  # slowly drifting positive definite matrices, one and several right-hand sides
        A = sp.csr_matrix(L + sp.diags(0.2 + 0.05 * k + 0.01 * rng.random(n)))
        solve = solver.solver(A)
        b = rng.normal(size=n)
        B = rng.normal(size=(n, 3))
        x, X = solve(b), solve(B)
        ref = spla.spsolve(sp.csc_matrix(A), np.column_stack([b, B]))
        assert np.abs(x - ref[:, 0]).max() <= 1e-9 * np.abs(ref[:, 0]).max()
        assert np.abs(X - ref[:, 1:]).max() <= 1e-9 * np.abs(ref[:, 1:]).max()
        assert np.linalg.norm(A @ x - b) <= 1e-11 * np.linalg.norm(b)
    assert solver.factorizations < 8  # the factorisation was kept over matrices
    assert solver.iterations > 0


def test_stale_factor_solver_refreshes_by_counted_cost() -> None:
    """The refresh is decided on counted work, not on the clock: the same sequence gives the same
    factorisations and bit-identical answers twice; a factorisation priced beyond any solve is kept
    throughout, one priced at nothing is refreshed as soon as a matrix's solves cost more than the mean
    (every second matrix here: the exact solve after a refresh costs one column, CG on the next more)."""
    L = _laplacian(7)
    n = L.shape[0]

    def run(**kw: float) -> tuple[int, np.ndarray]:
        rng = np.random.default_rng(5)
        solver = StaleFactorSolver(rtol=1e-12, refactor_after=1000, **kw)
        xs = []
        for k in range(6):
            A = sp.csr_matrix(L + sp.diags(0.2 + 0.1 * k + 0.01 * rng.random(n)))
            xs.append(solver.solver(A)(rng.normal(size=n)))
        return solver.factorizations, np.concatenate(xs)

    f1, x1 = run()
    f2, x2 = run()
    assert f1 == f2 and np.array_equal(x1, x2)
    cheap, dear = run(factor_cost=0.0)[0], run(factor_cost=1e12)[0]
    assert dear == 1
    assert cheap == 3 and dear <= f1 <= cheap


def test_stale_factor_solver_handles_an_indefinite_matrix() -> None:
    """CG cannot solve an indefinite matrix: the solver factorises it (LU) and solves directly."""
    L = _laplacian(5)
    n = L.shape[0]
    solver = StaleFactorSolver()
    solver.solver(sp.csr_matrix(L + sp.identity(n)))  # a positive definite one first
    A = sp.csr_matrix(L - 1.5 * sp.identity(n))  # a few negative eigenvalues
    b = np.linspace(1.0, 2.0, n)
    x = solver.solver(A)(b)
    assert np.linalg.norm(A @ x - b) <= 1e-10 * np.linalg.norm(b)


def test_pattern_sum_matches_the_sparse_sum_when_patterns_repeat_and_change() -> None:
    rng = np.random.default_rng(1)
    ps = PatternSum()
    for seed in (0, 0, 4, 4, 7):  # the same patterns (reused) then new ones (rebuilt)
        mats = [sp.random(60, 60, density=0.08, random_state=seed + j, format="csr") for j in range(3)]
        for m in mats:
            m.data = rng.normal(size=len(m.data))
        coefs = [1.0, -0.3, 2.5]
        got = ps(list(zip(coefs, mats, strict=True)))
        ref = sum((c * m for c, m in zip(coefs, mats, strict=True)), sp.csr_matrix((60, 60)))
        assert abs(got - ref).max() <= 1e-15 * abs(ref).max()


def test_skew_is_the_cross_product_matrix() -> None:
    v = np.random.default_rng(0).normal(size=(4, 2, 3))
    w = np.array([0.3, -1.0, 2.0])
    np.testing.assert_allclose(skew(v) @ w, np.cross(v, w), rtol=0, atol=1e-15)
    assert skew(np.array([1.0, 2.0, 3.0])).shape == (3, 3)


def _direct_velocities(model: FEModel, h: float, ctl: dict[str, float]) -> np.ndarray:
    """The step's velocities from its equations built with scipy sums and solved by SuperLU."""
    _, rhs, evaluation, rows = implicit_step_system(model, h, ctl)
    assert isinstance(evaluation, ForceEvaluation)
    ev = evaluation
    assert ev.K is not None and ev.K_fe is not None
    alpha, beta = model.rayleigh
    _, Dv = model.velocity_forces(model.state)
    A = sp.csc_matrix(ev.M + h * (alpha * ev.M_fe + beta * ev.K_fe + Dv) + (h * h) * ev.K)
    lu = spla.splu(A)
    u, _ = solve_constrained(lambda b: lu.solve(np.asarray(b, dtype=np.float64)), rhs, rows)
    return u


def _check_steps(model: FEModel, ctl: dict[str, float], n: int, h: float = 0.01) -> None:
    for _ in range(n):
        ref = _direct_velocities(model, h, ctl)
        step(model, h, ctl)
        u = model.reduced_velocity(model.state)
        assert np.abs(u - ref).max() <= 1e-8 * max(np.abs(ref).max(), 1e-12)


def test_linearised_step_on_kept_factors_matches_direct_solves() -> None:
    """A tongue-like block with a fibre bundle: 12 steps, each against the step solved directly; the
    factorisation is kept over most of them."""
    mesh = structured_hex_mesh((0.03, 0.02, 0.02), (5, 3, 3))
    model = FEModel(mesh, MooneyRivlin(c10=1037.0, c20=486.0), density=1040.0, rayleigh=(40.0, 0.03))
    model.fix_nodes(np.flatnonzero(mesh.nodes[:, 2] < 1e-9))
    el = np.arange(0, mesh.n_elements, 2)
    model.add_bundle("GG", el, np.tile([1.0, 0.0, 0.5], (len(el), 1)), BlemkerFibre())
    _check_steps(model, {"GG": 0.05}, 12, h=0.005)
    assert step_solver(model).factorizations < 12


def test_coupled_step_with_body_spring_and_joint_matches_direct_solves() -> None:
    """A soft block hanging from a body on a spring, with a one-sided curve joint under the body: the
    step matrix's general (pattern-cached) sum, joint rows and body coupling against a direct solve."""
    mesh = structured_hex_mesh((0.02, 0.02, 0.02), (2, 2, 2), origin=(-0.01, -0.01, -0.02))
    model = FEModel(mesh, MooneyRivlin(c10=5000.0, c20=0.0), density=1000.0, gravity=(0.0, 0.0, -9.81))
    plate = trimesh.creation.box(extents=(0.02, 0.02, 0.004))
    model.add_rigid_body(RigidBody.from_surface("plate", plate.vertices + [0, 0, 0.002], plate.faces, 1000.0))
    model.attach_nodes(np.flatnonzero(mesh.nodes[:, 2] > -1e-12), "plate")
    model.add_axial_muscle("spring", FixedPoint((0.0, 0.0, 0.1)), model.body_point("plate", (0.0, 0.0, 0.004)),
                           LinearSpring(50.0, 0.05))
    s = np.linspace(-0.03, 0.03, 31)
    curve = np.column_stack([np.zeros_like(s), s, -0.0005 + 2.0 * s**2])
    model.add_constraint(CurveConstraint("tmj", model.body_point("plate", (0.0, 0.0, 0.0)), curve,
                                         axis=np.array([1.0, 0.0, 0.0])))
    _check_steps(model, {}, 8, h=0.005)
