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
