"""The reused factorisation gives the direct solution of each new matrix."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from workbench.fem.linear import ReusedFactorization


def test_reused_factorization_solves_drifting_matrices() -> None:
    rng = np.random.default_rng(0)
    n = 200
    base = sp.random(n, n, density=0.03, random_state=1)
    A0 = (base @ base.T + sp.eye(n) * 2.0).tocsr()
    lin = ReusedFactorization(rtol=1e-10)
    for k in range(12):
        pert = sp.diags(1.0 + 0.02 * k * rng.random(n))
        A = (pert @ A0 @ pert).tocsr()
        b = rng.normal(size=(n, 2)) if k % 3 == 0 else rng.normal(size=n)
        x = lin.solver(A)(b)
        ref = spla.spsolve(A.tocsc(), b)
        np.testing.assert_allclose(x, ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())
    assert lin.factorizations < 12  # the factors were reused for some of the matrices


def test_factorize_with_lu_and_for_indefinite_matrices() -> None:
    import workbench.fem.linear as lin

    rng = np.random.default_rng(2)
    n = 60
    base = sp.random(n, n, density=0.1, random_state=3)
    spd = (base @ base.T + sp.eye(n)).tocsc()
    indefinite = (spd - 3.0 * sp.eye(n)).tocsc()
    b = rng.normal(size=n)
    for A in (spd, indefinite):
        x = lin.factorize(A)(b)
        np.testing.assert_allclose(A @ x, b, atol=1e-9)
    assert lin.factorize(spd).cholesky is True  # type: ignore[attr-defined]
    assert lin.factorize(indefinite).cholesky is False  # type: ignore[attr-defined]
    solve = lin.factorize(spd, cholesky=False)
    assert solve.cholesky is False  # type: ignore[attr-defined]
    np.testing.assert_allclose(spd @ solve(b), b, atol=1e-9)


def test_supernodal_cholesky_against_spsolve_and_kept_factors() -> None:
    """The supernodal backend (cvxopt's CHOLMOD) solves as scipy's spsolve does; factors of matrices of
    one pattern stay valid while later ones of the same pattern are made (the symbolic parts are
    shared only through factors that were dropped)."""
    import pytest

    import workbench.fem.linear as lin

    cvx = lin._cvxopt()
    if cvx is None:
        pytest.skip("the supernodal backend is not in use (cvxopt is optional)")
    rng = np.random.default_rng(4)
    n = 300
    base = sp.random(n, n, density=0.02, random_state=5)
    A0 = (base @ base.T + sp.eye(n)).tocsr()
    mats = [(sp.diags(1.0 + 0.5 * rng.random(n)) @ A0 @ sp.diags(1.0 + 0.5 * rng.random(n))).tocsr()
            for _ in range(3)]
    mats = [((A + A.T) * 0.5).tocsr() for A in mats]
    B = rng.normal(size=(n, 3))
    kept = []
    for A in mats:
        f = lin._supernodal(A, cvx)
        assert f is not None and f.cholesky is True
        kept.append(f)
        ref = spla.spsolve(A.tocsc(), B)
        np.testing.assert_allclose(f(B), ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
        np.testing.assert_allclose(f(B[:, 0]), ref[:, 0], rtol=1e-10, atol=1e-12 * np.abs(ref).max())
    for A, f in zip(mats, kept, strict=True):  # still the factors of their own matrices
        np.testing.assert_allclose(A @ f(B), B, atol=1e-10)
    del kept, f
    again = lin._supernodal(mats[0], cvx)  # a dropped factor's symbolic part, refactorised
    assert again is not None
    np.testing.assert_allclose(mats[0] @ again(B), B, atol=1e-10)
    indefinite = (mats[0] - 2.0 * sp.eye(n)).tocsr()
    assert lin._supernodal(indefinite, cvx) is None
    assert lin.factorize(indefinite).cholesky is False  # type: ignore[attr-defined]
    np.testing.assert_allclose(indefinite @ lin.factorize(indefinite)(B[:, 0]), B[:, 0], atol=1e-9)
