"""Helmholtz resonances of the air volume by P1 finite elements (Aalto et al. 2014), SI units.

For the velocity potential Phi in the air volume: c^2 lap(Phi) + lambda^2 Phi = 0; Phi = 0 at the mouth
opening; hard walls dPhi/dnu = 0; at the glottis plane either dPhi/dnu = 0 (``glottis="closed"``) or the
dissipative lambda Phi + c dPhi/dnu = 0 (``glottis="absorbing"``). The closed problem
K Phi = (w / c)^2 M Phi is solved with ``scipy.sparse.linalg.eigsh`` in shift-invert mode; the
absorbing one, K + (lambda / c) B + (lambda / c)^2 M = 0 with B the glottis boundary mass matrix, is
projected on the closed modes (modal Galerkin) and solved as a small quadratic eigenproblem.
Resonances are Im(lambda) / (2 pi).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh

from workbench.acoustics.chain import C_SOUND
from workbench.acoustics.tubemesh import TubeMesh, tet_volumes
from workbench.errors import InputError

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class HelmholtzResult:
    """frequencies (n,) Hz; damping (n,) 1/s; modes (nodes, n) float potentials (closed problem; zero at
    the mouth); n_tets, n_dofs."""

    frequencies: np.ndarray
    damping: np.ndarray
    modes: np.ndarray
    n_tets: int
    n_dofs: int


def assemble_p1(nodes: np.ndarray, tets: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Stiffness K and consistent mass M (n, n) of P1 tetrahedra (vectorised over elements)."""
    p = nodes[tets]  # (m, 4, 3)
    vol = tet_volumes(nodes, tets)
    if np.any(vol <= 0):
        raise InputError(f"{int(np.sum(vol <= 0))} tetrahedra have non-positive volume", "mesh")
    jac = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=1)  # rows = edges
    inv = np.linalg.inv(jac)  # (m, 3, 3): columns are grads of barycentric 1..3
    g = np.concatenate([-inv.sum(axis=2, keepdims=True), inv], axis=2)  # (m, 3, 4)
    ke = np.einsum("mki,mkj->mij", g, g) * vol[:, None, None]
    me = (np.ones((4, 4)) + np.eye(4))[None] * (vol / 20.0)[:, None, None]
    rows = np.repeat(tets, 4, axis=1).ravel()
    cols = np.tile(tets, (1, 4)).ravel()
    n = nodes.shape[0]
    k_mat = sp.coo_matrix((ke.ravel(), (rows, cols)), shape=(n, n)).tocsr()
    m_mat = sp.coo_matrix((me.ravel(), (rows, cols)), shape=(n, n)).tocsr()
    return k_mat, m_mat


def boundary_mass(nodes: np.ndarray, tris: np.ndarray) -> sp.csr_matrix:
    """Consistent P1 mass matrix (n, n) of a set of boundary triangles (k, 3)."""
    p = nodes[tris]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    me = (np.ones((3, 3)) + np.eye(3))[None] * (area / 12.0)[:, None, None]
    rows = np.repeat(tris, 3, axis=1).ravel()
    cols = np.tile(tris, (1, 3)).ravel()
    n = nodes.shape[0]
    return sp.coo_matrix((me.ravel(), (rows, cols)), shape=(n, n)).tocsr()


def helmholtz_resonances(mesh: TubeMesh, n: int = 4, *, c: float = C_SOUND,
                         glottis: Literal["closed", "absorbing"] = "closed", n_modal: int | None = None) -> HelmholtzResult:
    """The ``n`` lowest resonances of the air volume meshed by ``mesh``."""
    if n < 1:
        raise InputError("must be >= 1", "n")
    if glottis not in ("closed", "absorbing"):
        raise InputError(f"unknown glottis condition {glottis!r}; use closed or absorbing", "glottis")
    k_mat, m_mat = assemble_p1(mesh.nodes, mesh.tets)
    nn = mesh.nodes.shape[0]
    dirichlet = np.zeros(nn, dtype=bool)
    dirichlet[np.unique(mesh.mouth)] = True
    free = np.nonzero(~dirichlet)[0]
    kf = k_mat[free][:, free].tocsc()
    mf = m_mat[free][:, free].tocsc()
    n_eig = n if glottis == "closed" else max(n_modal or 4 * n, n + 4)
    n_eig = min(n_eig, free.size - 2)
    vals, vecs = eigsh(kf, k=n_eig, M=mf, sigma=0.0, which="LM")
    order = np.argsort(vals)
    vals, vecs = vals[order], vecs[:, order]
    omega = c * np.sqrt(np.maximum(vals, 0.0))
    modes = np.zeros((nn, vals.size))
    modes[free] = vecs
    if glottis == "closed":
        freqs = omega[:n] / (2 * np.pi)
        return HelmholtzResult(freqs, np.zeros(n), modes[:, :n], mesh.tets.shape[0], free.size)
    b = boundary_mass(mesh.nodes, mesh.glottis)[free][:, free]
    # modes are M-orthonormal: (k^2 I) + (lambda / c) Bm + (lambda / c)^2 I = 0, with mu = lambda / c
    bm = vecs.T @ (b @ vecs)
    q = vals.size
    a_big = np.block([[np.zeros((q, q)), np.eye(q)], [-np.diag(vals), -bm]])
    mu = sla.eigvals(a_big)
    lam = mu * c
    lam = lam[lam.imag > 1.0]
    lam = lam[np.argsort(lam.imag)][:n]
    return HelmholtzResult(lam.imag / (2 * np.pi), -lam.real, modes[:, : min(n, q)], mesh.tets.shape[0], free.size)
