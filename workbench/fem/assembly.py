"""Vectorised assembly of energy, internal forces and tangent stiffness over elements x quadrature points.

Global nodal dofs are node-major: dof ``3 i + c`` is component c of node i. Index arrays that scatter
element matrices into one CSR matrix are computed once per mesh; each assembly is then a ``bincount``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from workbench.errors import ConvergenceError, InputError
from workbench.fem.actuators import BlemkerFibre
from workbench.fem.elements import QUADRATURE, shape_functions
from workbench.fem.materials import VOIGT_I, VOIGT_J, bulk_energy, det3, inv3, invariant_kernel
from workbench.fem.mesh import CELL_TYPES, Mesh


class InvertedElementError(ConvergenceError):
    """An element has a non-positive Jacobian (or volume) in the configuration tried."""

    def __init__(self, elements: np.ndarray) -> None:
        self.elements = np.asarray(elements)
        super().__init__(f"{len(self.elements)} element(s) inverted, e.g. element {int(self.elements[0])}")


@dataclass
class ElementBlock:
    """All elements of one type.

    conn (m, k) int; elements (m,) global element indices; N (q, k) shape values at the quadrature points;
    G (m, q, k, 3) reference gradients dN/dX (1/m); wJ (m, q) quadrature weight x det(dX/ds) (m^3);
    dofs (m, 3k) global dofs; scatter (m, 3k * 3k) positions in the CSR data array.
    """

    cell_type: str
    conn: np.ndarray
    elements: np.ndarray
    N: np.ndarray
    G: np.ndarray
    wJ: np.ndarray
    dofs: np.ndarray
    scatter: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.int64))

    @property
    def volume(self) -> np.ndarray:
        return self.wJ.sum(axis=1)


@dataclass
class FibreSet:
    """A fibre family on a subset of elements: per block, local element rows and directions (r, q, 3)."""

    law: BlemkerFibre
    rows: dict[str, np.ndarray]
    directions: dict[str, np.ndarray]
    activation: float = 0.0


@dataclass
class Evaluation:
    energy: float
    gradient: np.ndarray  #: (3n,) dE/dx (N)
    stiffness: sp.csr_matrix | None  #: (3n, 3n) d2E/dx2 (N/m)
    #: (3n, 3n) the tangent with every element matrix projected on the PSD cone (``psd=True`` only)
    stiffness_psd: sp.csr_matrix | None = None
    #: (E,) current element volumes (m^3), mean dilatation only
    volumes: np.ndarray | None = None
    #: per block (m, 3k) gradients of the element volumes (m^2), mean dilatation only
    volume_gradients: list[np.ndarray] = field(default_factory=list)


class Assembler:
    """Precomputed element data of a mesh (reference configuration = ``mesh.nodes``)."""

    def __init__(self, mesh: Mesh) -> None:
        self.mesh = mesh
        self.n_nodes = mesh.n_nodes
        self.blocks: list[ElementBlock] = []
        X = mesh.nodes
        slices = mesh.element_slices()
        for t in CELL_TYPES:
            conn = mesh.cells.get(t)
            if conn is None or not len(conn):
                continue
            rule = QUADRATURE[t]
            N, dN = shape_functions(t, rule.points)  # (q, k), (q, k, 3)
            Xe = X[conn]  # (m, k, 3)
            Jac = np.einsum("mki,qkj->mqij", Xe, dN)  # dX/ds
            det = np.linalg.det(Jac)
            bad = np.flatnonzero((det <= 0).any(axis=1))
            if len(bad):
                raise InputError(
                    f"{len(bad)} {t} element(s) have a non-positive reference Jacobian (e.g. local {bad[0]}); "
                    "check the VTK node order", "mesh")
            G = np.einsum("qkj,mqji->mqki", dN, np.linalg.inv(Jac))
            k = CELL_TYPES[t]
            dofs = (3 * conn[:, :, None] + np.arange(3)).reshape(len(conn), 3 * k)
            self.blocks.append(ElementBlock(t, conn, np.arange(slices[t].start, slices[t].stop), N, G,
                                            det * rule.weights, dofs))
        self._build_pattern()
        self._fibre_cache: dict[tuple, tuple] = {}
        #: threads of the element kernel (numba). 1 runs it serially: on the 740-hex tongue a serial
        #: tangent took 11 ms of CPU and 16 ms of wall time against 16 and 24 ms on 2 threads (the start-up
        #: of the parallel region), on the shared 2-core machine; 0 uses numba's thread count.
        self.threads = 1

    def _build_pattern(self) -> None:
        nd = 3 * self.n_nodes
        keys = []
        for b in self.blocks:
            r = np.repeat(b.dofs, b.dofs.shape[1], axis=1)
            c = np.tile(b.dofs, (1, b.dofs.shape[1]))
            keys.append((r * nd + c).ravel())
        allk = np.concatenate(keys) if keys else np.zeros(0, np.int64)
        uniq, inv = np.unique(allk, return_inverse=True)
        start = 0
        for b, kk in zip(self.blocks, keys, strict=True):
            b.scatter = inv[start:start + len(kk)].reshape(len(b.conn), -1)
            start += len(kk)
        rows, cols = uniq // nd, uniq % nd
        self.indices = cols.astype(np.int32)
        self.indptr = np.searchsorted(rows, np.arange(nd + 1)).astype(np.int32)
        self.nnz = len(uniq)

    def block_of(self, cell_type: str) -> ElementBlock | None:
        for b in self.blocks:
            if b.cell_type == cell_type:
                return b
        return None

    def element_volumes(self) -> np.ndarray:
        """Reference volumes (m,) m^3 in the global element order."""
        v = np.zeros(self.mesh.n_elements)
        for b in self.blocks:
            v[b.elements] = b.volume
        return v

    def lumped_mass(self, density: np.ndarray) -> np.ndarray:
        """Row-sum lumped nodal masses (n,) kg for per-element densities (m,) kg/m^3."""
        m = np.zeros(self.n_nodes)
        for b in self.blocks:
            me = density[b.elements][:, None] * np.einsum("mq,qk->mk", b.wJ, b.N)
            np.add.at(m, b.conn.ravel(), me.ravel())
        return m

    def csr(self, data: np.ndarray) -> sp.csr_matrix:
        nd = 3 * self.n_nodes
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(nd, nd))

    def deformation_gradients(self, block: ElementBlock, x: np.ndarray) -> np.ndarray:
        """F (m, q, 3, 3) of one block at node positions x (n, 3)."""
        xe = x[block.conn]  # (m, k, 3)
        return np.matmul(xe.transpose(0, 2, 1)[:, None], block.G)

    def evaluate(
        self,
        x: np.ndarray,
        coef: np.ndarray,
        kappa: np.ndarray,
        bulk_log: np.ndarray,
        fibres: list[FibreSet],
        mean_dilatation: bool = True,
        need_tangent: bool = True,
        backend: str = "numba",
        theta: np.ndarray | None = None,
        psd: bool = False,
    ) -> Evaluation:
        """Elastic energy (J), gradient and tangent at node positions x (n, 3).

        coef (E, 5) Mooney-Rivlin coefficients, kappa (E,) Pa and bulk_log (E,) bool per element.
        ``backend``: "numba" (compiled kernel) or "numpy" (vectorised reference; same results).
        ``theta`` (E,): carried element dilatations of a mixed (u-p) Newton iteration (mean dilatation,
        numba only): the tangent then takes the pressure U'(theta) and the gradient the linearised
        pressure U'(theta) + U''(theta) (v/V - theta); the energy stays the displacement energy.
        ``psd``: also assemble ``stiffness_psd`` (numba only).
        """
        if backend == "numpy":
            if theta is not None or psd:
                raise InputError("theta and psd need the numba backend", "backend")
            return self._evaluate_numpy(x, coef, kappa, bulk_log, fibres, mean_dilatation, need_tangent)
        from numba import get_num_threads

        from workbench.fem.kernels import element_kernel

        if theta is not None and not mean_dilatation:
            raise InputError("theta needs the mean-dilatation formulation", "theta")
        nd = 3 * self.n_nodes
        grad = np.zeros(nd)
        data = np.zeros(self.nnz if need_tangent else 0)
        data_psd = np.zeros(self.nnz if need_tangent and psd else 0)
        volumes = np.zeros(self.mesh.n_elements) if mean_dilatation else None
        dvols: list[np.ndarray] = []
        mode = (3 if theta is not None else 1) if mean_dilatation else 2
        energy = 0.0
        projected = 0
        unprojected: list[np.ndarray] = []
        x = np.ascontiguousarray(x, dtype=np.float64)
        fpar = np.array([[fs.activation, fs.law.sigma_max, fs.law.lambda_opt, fs.law.lambda_star / fs.law.lambda_opt,
                          fs.law.p1, fs.law.p2, fs.law.p3, fs.law.p4] for fs in fibres]).reshape(len(fibres), 8)
        for b in self.blocks:
            el = b.elements
            fptr, fidx, fdir = self._pack_fibres(b, fibres)
            m = len(el)
            th = np.ascontiguousarray(theta[el], dtype=np.float64) if theta is not None else np.zeros(0)
            vol = np.zeros(m if mean_dilatation else 0)
            dvol = np.zeros((m, b.dofs.shape[1]) if mean_dilatation else (0, b.dofs.shape[1]))
            # with several blocks and the projection, each block's tangent is kept apart: a block with
            # no indefinite element matrix leaves data_psd untouched and adds its tangent there later
            part = np.zeros(self.nnz) if psd and need_tangent and len(self.blocks) > 1 else data
            # a force evaluation is cheap next to thread start-up on a shared machine: always one thread
            en, bad, nproj = element_kernel(x, b.conn, b.G, b.wJ, np.ascontiguousarray(coef[el]), kappa[el],
                                            bulk_log[el], mode, fptr, fidx, fdir, fpar,
                                            need_tangent, b.dofs, b.scatter, grad, part, th, vol, dvol, data_psd,
                                            (self.threads or get_num_threads()) if need_tangent else 1)
            if bad >= 0:
                raise InvertedElementError(el[bad:bad + 1])
            if part is not data:
                data += part
                if not nproj:
                    unprojected.append(part)
            projected += nproj
            energy += en
            if volumes is not None:
                volumes[el] = vol
                dvols.append(dvol)
        K = self.csr(data) if need_tangent else None
        Kp = None
        if need_tangent and psd:  # the tangent itself when no element matrix was indefinite
            for part in unprojected if projected else []:
                data_psd += part
            Kp = self.csr(data_psd) if projected else K
        return Evaluation(energy, grad, K, Kp, volumes, dvols)

    def volume_change(self, ev: Evaluation, dx: np.ndarray) -> np.ndarray:
        """Linearised change (E,) m^3 of the element volumes for node displacements dx (n, 3) at the
        configuration of ``ev`` (a mean-dilatation evaluation of the numba backend)."""
        out = np.zeros(self.mesh.n_elements)
        d = np.asarray(dx, dtype=np.float64).ravel()
        for b, dv in zip(self.blocks, ev.volume_gradients, strict=True):
            out[b.elements] = np.einsum("me,me->m", dv, d[b.dofs])
        return out

    def _pack_fibres(self, b: ElementBlock, fibres: list[FibreSet]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per element fibre families of a block: fptr (m+1,), fidx (e,) rows of fibres, fdir (e, q, 3)."""
        key = (b.cell_type, tuple(id(f) for f in fibres))
        cache = self._fibre_cache.get(key)
        if cache is not None and cache[0] == [id(f.directions.get(b.cell_type)) for f in fibres]:
            return cache[1]
        m, q = b.G.shape[:2]
        rows, fam, dirs = [], [], []
        for j, fs in enumerate(fibres):
            r = fs.rows.get(b.cell_type)
            if r is None or not len(r):
                continue
            rows.append(r)
            fam.append(np.full(len(r), j))
            dirs.append(fs.directions[b.cell_type])
        if rows:
            rr, ff, dd = np.concatenate(rows), np.concatenate(fam), np.concatenate(dirs)
            order = np.argsort(rr, kind="stable")
            rr, ff, dd = rr[order], ff[order], dd[order]
            fptr = np.searchsorted(rr, np.arange(m + 1)).astype(np.int64)
            packed = (fptr, ff.astype(np.int64), np.ascontiguousarray(dd, dtype=np.float64))
        else:
            packed = (np.zeros(m + 1, np.int64), np.zeros(0, np.int64), np.zeros((0, q, 3)))
        self._fibre_cache[key] = ([id(f.directions.get(b.cell_type)) for f in fibres], packed)
        return packed

    def _evaluate_numpy(
        self,
        x: np.ndarray,
        coef: np.ndarray,
        kappa: np.ndarray,
        bulk_log: np.ndarray,
        fibres: list[FibreSet],
        mean_dilatation: bool,
        need_tangent: bool,
    ) -> Evaluation:
        grad = np.zeros(3 * self.n_nodes)
        data = np.zeros(self.nnz) if need_tangent else None
        energy = 0.0
        for b in self.blocks:
            m, q, k = b.G.shape[:3]
            F = self.deformation_gradients(b, x)
            detF = det3(F)
            bad = (detF <= 0).any(axis=1)
            if bad.any():
                raise InvertedElementError(b.elements[bad])
            Ff = F.reshape(m * q, 3, 3)
            c = np.repeat(coef[b.elements], q, axis=0)
            bk = None if mean_dilatation else np.repeat(kappa[b.elements], q)
            bl = None if mean_dilatation else np.repeat(bulk_log[b.elements], q)
            W, S, CC = invariant_kernel(Ff, c, bk, bl, None, need_tangent)
            energy += float(np.sum(W.reshape(m, q) * b.wJ))
            self._scatter_stress(b, np.arange(m), F, S, CC, b.wJ, grad, data)
            if mean_dilatation:
                energy += self._mean_dilatation(b, F, detF, kappa[b.elements], bulk_log[b.elements], grad, data)
        for fs in fibres:
            if fs.activation == 0.0 and fs.law.sigma_max == 0.0:
                continue
            for b in self.blocks:
                rows = fs.rows.get(b.cell_type)
                if rows is None or not len(rows):
                    continue
                F = np.matmul(x[b.conn[rows]].transpose(0, 2, 1)[:, None], b.G[rows])
                if (det3(F) <= 0).any():
                    raise InvertedElementError(b.elements[rows])
                r, q = F.shape[:2]
                a0 = fs.directions[b.cell_type].reshape(r * q, 3)
                act = np.full(r * q, fs.activation)
                law = fs.law

                def fen(lb: np.ndarray, act: np.ndarray = act, law: BlemkerFibre = law) -> tuple[
                        np.ndarray, np.ndarray, np.ndarray]:
                    return law.energy(lb, act)

                W, S, CC = invariant_kernel(F.reshape(r * q, 3, 3), None, None, None, (a0, fen), need_tangent)
                wJ = b.wJ[rows]
                energy += float(np.sum(W.reshape(r, q) * wJ))
                self._scatter_stress(b, rows, F, S, CC, wJ, grad, data)
        K = self.csr(data) if data is not None else None
        return Evaluation(energy, grad, K)

    def _scatter_stress(self, b: ElementBlock, rows: np.ndarray, F: np.ndarray, S: np.ndarray,
                        CC: np.ndarray | None, wJ: np.ndarray, grad: np.ndarray, data: np.ndarray | None) -> None:
        r, q = F.shape[:2]
        k = b.G.shape[2]
        G = b.G[rows]
        S = S.reshape(r, q, 3, 3)
        P = np.matmul(F, S) * wJ[:, :, None, None]  # first Piola-Kirchhoff x weight
        fe = np.matmul(G.transpose(0, 2, 1, 3).reshape(r, k, 3 * q),
                       P.transpose(0, 1, 3, 2).reshape(r, 3 * q, 3))  # (r, k, 3)
        np.add.at(grad, b.dofs[rows].ravel(), fe.ravel())
        if data is None or CC is None:
            return
        D = CC.reshape(r * q, 6, 6)
        Fp = F.reshape(r * q, 3, 3)
        Gp = G.reshape(r * q, k, 3)
        # B (p, 6, k, 3): dE_v / dx_ai with engineering shear
        FI = Fp[:, :, VOIGT_I].transpose(0, 2, 1)[:, :, None, :]  # (p, 6, 1, 3)
        GJ = Gp[:, :, VOIGT_J].transpose(0, 2, 1)[:, :, :, None]  # (p, 6, k, 1)
        B = FI * GJ
        B[:, 3:] += (Fp[:, :, VOIGT_J[3:]].transpose(0, 2, 1)[:, :, None, :]
                     * Gp[:, :, VOIGT_I[3:]].transpose(0, 2, 1)[:, :, :, None])
        B = B.reshape(r * q, 6, 3 * k)
        DB = np.matmul(D, B) * wJ.reshape(r * q)[:, None, None]
        Bt = B.reshape(r, q * 6, 3 * k)
        Ke = np.matmul(Bt.transpose(0, 2, 1), DB.reshape(r, q * 6, 3 * k)).reshape(r, k, 3, k, 3)
        GS = np.matmul(Gp, S.reshape(r * q, 3, 3)) * wJ.reshape(r * q)[:, None, None]  # (p, k, 3)
        geo = np.matmul(GS.reshape(r, q, k, 3).transpose(0, 2, 1, 3).reshape(r, k, 3 * q),
                        Gp.reshape(r, q, k, 3).transpose(0, 1, 3, 2).reshape(r, 3 * q, k))
        Ke += geo[:, :, None, :, None] * np.eye(3)[None, None, :, None, :]
        data += np.bincount(b.scatter[rows].ravel(), Ke.reshape(r, -1).ravel(), minlength=len(data))

    def _mean_dilatation(self, b: ElementBlock, F: np.ndarray, detF: np.ndarray, kappa: np.ndarray,
                         bulk_log: np.ndarray, grad: np.ndarray, data: np.ndarray | None) -> float:
        m = F.shape[0]
        V0 = b.volume
        wd = b.wJ * detF  # (m, q) current volume weights
        V = wd.sum(axis=1)
        if (V <= 0).any():
            raise InvertedElementError(b.elements[V <= 0])
        Finv = inv3(F, detF)
        g = np.matmul(b.G, Finv)  # spatial gradients (m, q, k, 3)
        dV = np.einsum("mq,mqai->mai", wd, g, optimize=True)  # (m, k, 3)
        jbar = V / V0
        u, du, ddu = bulk_energy(jbar, kappa, bulk_log)
        np.add.at(grad, b.dofs.ravel(), (du[:, None, None] * dV).ravel())
        if data is not None:
            k = dV.shape[1]
            q = g.shape[1]
            dVf = dV.reshape(m, 3 * k)
            Ke = (ddu / V0)[:, None, None] * dVf[:, :, None] * dVf[:, None, :]
            gw = (g * wd[:, :, None, None]).reshape(m, q, 3 * k)
            X = np.matmul(gw.transpose(0, 2, 1), g.reshape(m, q, 3 * k)).reshape(m, k, 3, k, 3)
            d2 = X - X.transpose(0, 1, 4, 3, 2)
            Ke += du[:, None, None] * d2.reshape(m, 3 * k, 3 * k)
            data += np.bincount(b.scatter.ravel(), Ke.ravel(), minlength=len(data))
        return float(np.sum(V0 * u))
