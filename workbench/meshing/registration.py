"""FE registration of a generic volumetric mesh to a target surface, with repair (thesis 3.1.1).

After Mesh-Match-and-Repair (Bucki et al. 2010), reimplemented from its description:

1. landmark alignment: a least-squares similarity transform from landmark pairs, or (without landmarks)
   from the centroids, volumes and principal axes of the two surfaces (the rotation nearest the identity,
   since both live in the RAS+ frame), refined by similarity ICP;
2. multi-scale elastic registration: the source is embedded in cubic B-spline lattices of halving spacing
   (coarse to fine). Per lattice and iteration, closest-point pairs in both directions (source surface to
   target, target to source) define a quadratic energy; its minimiser with a membrane regulariser gives
   the control displacements, clamped to the injectivity bound so every level is invertible and the
   composition does not fold;
3. repair: gradient ascent of E_R = sum phi_k(J) over the elements' corner Jacobians (phi_k(t) =
   1 - exp(-k t)) until every Jacobian is positive, then of E_Q = sum psi_k(JR) until every Jacobian
   ratio reaches JR_min = 1/30; each step moves no node more than ``max_step`` (0.1 mm), at most 50 steps.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from workbench.errors import InputError
from workbench.fem.mesh import Mesh
from workbench.meshing.ffd import INJECTIVE_BOUND, Lattice
from workbench.meshing.quality import CORNERS, jacobian_ratio

log = logging.getLogger(__name__)


@dataclass
class RegistrationResult:
    """The registered mesh and its report (distances in the mesh's unit)."""

    mesh: Mesh
    similarity: np.ndarray  #: (4, 4) landmark / principal-axes alignment
    surface_distance_mean: float  #: mean symmetric distance between the registered boundary and the target
    surface_distance_max: float
    repair_steps: int
    min_jacobian_ratio: float
    inverted_before_repair: int
    history: list[dict[str, float]] = field(default_factory=list)


def boundary_triangles(mesh: Mesh) -> np.ndarray:
    """(m, 3) int outward triangles of the mesh's outer boundary (quads split in two)."""
    from workbench.geometry import boundary_faces, triangulate_faces

    faces, over = boundary_faces(mesh.cells)
    if over:
        raise InputError(f"the mesh is not conforming: {over} faces are shared by more than two elements", "mesh")
    return triangulate_faces(faces)


def similarity_from_landmarks(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(4, 4) least-squares similarity (rotation, uniform scale, translation) mapping src (n,3) onto dst (n,3)."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.shape[0] < 3:
        raise InputError("landmarks need at least three matching pairs of (x, y, z)", "landmarks")
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    u, sig, vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(u @ vt))
    s_fix = np.diag([1.0, 1.0, d])
    r = u @ s_fix @ vt
    scale = float(np.trace(np.diag(sig) @ s_fix) / np.sum(a * a))
    t = np.eye(4)
    t[:3, :3] = scale * r
    t[:3, 3] = md - scale * r @ ms
    return t


def apply_transform(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Points (n, 3) mapped by a (4, 4) transform."""
    return p @ t[:3, :3].T + t[:3, 3]


def _principal_alignment(src_v, src_f, dst_v, dst_f) -> np.ndarray:
    """Similarity aligning centroids, principal axes (the rotation nearest the identity) and volumes.

    Both shapes are measured alike: by their enclosed volume and its centre of mass when both surfaces
    are closed and consistently oriented, else both by their vertices' mean and spread (a volume measured
    one way and a spread the other would give a wrong scale).
    """
    import trimesh

    meshes = (trimesh.Trimesh(src_v, src_f, process=False), trimesh.Trimesh(dst_v, dst_f, process=False))
    solid = all(m.is_volume for m in meshes)

    def frame(v, m):
        c = m.center_mass if solid else v.mean(0)
        cov = np.cov((v - c).T)
        w, e = np.linalg.eigh(cov)
        e = e[:, ::-1]
        if np.linalg.det(e) < 0:
            e[:, 2] *= -1
        vol = abs(m.volume) if solid else float(np.prod(np.sqrt(np.maximum(w, 1e-12))))
        return c, e, vol

    cs, es, vs = frame(src_v, meshes[0])
    cd, ed, vd = frame(dst_v, meshes[1])
    # principal axes have no intrinsic sign: both shapes live in the RAS+ world frame, so take the proper
    # rotation (over the sign choices) closest to the identity
    best, r = -np.inf, np.eye(3)
    for signs in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)):
        cand = (ed * np.asarray(signs, float)) @ es.T
        if np.trace(cand) > best:
            best, r = float(np.trace(cand)), cand
    scale = (vd / vs) ** (1.0 / 3.0)
    t = np.eye(4)
    t[:3, :3] = scale * r
    t[:3, 3] = cd - scale * r @ cs
    return t


def _icp_similarity(src_pts, target, iterations: int = 20) -> np.ndarray:
    """Similarity ICP of points to a surface (:class:`~workbench.geometry.SurfaceLocator`); returns the
    (4, 4) increment."""
    total = np.eye(4)
    p = src_pts.copy()
    for _ in range(iterations):
        q, _, _ = target.closest(p)
        t = similarity_from_landmarks(p, q)
        p = apply_transform(t, p)
        total = t @ total
        if np.abs(t - np.eye(4)).max() < 1e-6:
            break
    return total


def _membrane_regulariser(lat: Lattice) -> sp.csr_matrix:
    """Sum of squared differences of neighbouring control displacements (per component), as L^T L."""
    shape = lat.shape
    idx = np.arange(lat.n_control).reshape(shape)
    rows = []
    for axis in range(3):
        a = np.take(idx, np.arange(shape[axis] - 1), axis=axis).ravel()
        b = np.take(idx, np.arange(1, shape[axis]), axis=axis).ravel()
        rows.append((a, b))
    a = np.concatenate([r[0] for r in rows])
    b = np.concatenate([r[1] for r in rows])
    n = len(a)
    d = sp.csr_matrix(
        (np.concatenate([np.ones(n), -np.ones(n)]), (np.tile(np.arange(n), 2), np.concatenate([a, b]))),
        shape=(n, lat.n_control),
    )
    return (d.T @ d).tocsr()


def register_mesh(
    mesh: Mesh,
    target_vertices: np.ndarray,
    target_faces: np.ndarray,
    *,
    landmarks: tuple[np.ndarray, np.ndarray] | None = None,
    spacings: tuple[float, ...] | None = None,
    iterations: int = 8,
    smoothness: float = 0.05,
    repair: bool = True,
    progress=None,
) -> RegistrationResult:
    """Register a volumetric ``mesh`` (e.g. the generic tongue, mm) to a closed target surface (mm).

    Parameters
    ----------
    mesh: source mesh; its outer boundary is matched to the target.
    target_vertices, target_faces: (n, 3) float, (m, 3) int closed surface.
    landmarks: optional (source (k, 3), target (k, 3)) pairs for the initial alignment.
    spacings: lattice spacings, coarse to fine (default: 1/2, 1/4, 1/8, 1/16 of the target's extent).
    iterations: closest-point iterations per lattice.
    smoothness: weight of the membrane regulariser relative to the data term.
    repair: run the Jacobian repair afterwards.
    progress: optional callable ``progress(fraction, message)``.
    """
    from workbench.geometry import SurfaceLocator

    report = progress or (lambda frac, msg: None)
    target = SurfaceLocator(np.asarray(target_vertices, float), np.asarray(target_faces, int))
    tris = boundary_triangles(mesh)
    surf_nodes = np.unique(tris)
    x = mesh.nodes.copy()
    # 1. alignment
    report(0.02, "landmark alignment")
    if landmarks is not None:
        sim = similarity_from_landmarks(*landmarks)
    else:
        sim = _principal_alignment(x[surf_nodes], _local_faces(tris, surf_nodes), target.vertices, target.faces)
    x = apply_transform(sim, x)
    inc = _icp_similarity(x[surf_nodes], target)
    sim = inc @ sim
    x = apply_transform(inc, x)
    # 2. multi-scale elastic registration
    extent = float(np.max(target.vertices.max(0) - target.vertices.min(0)))
    if spacings is None:
        spacings = tuple(extent / d for d in (2.0, 4.0, 8.0, 16.0))
    history: list[dict[str, float]] = []
    tgt_v = target.vertices
    for level, s in enumerate(spacings):
        lo = np.minimum(x.min(0), tgt_v.min(0)) - s
        hi = np.maximum(x.max(0), tgt_v.max(0)) + s
        lat = Lattice.covering(lo, hi, s)
        reg = _membrane_regulariser(lat)
        for it in range(iterations):
            ws = lat.weights(x[surf_nodes])
            q, _, _ = target.closest(x[surf_nodes])  # source -> target pairs
            # target -> source pairs: nearest boundary node of the current source
            from scipy.spatial import cKDTree

            tree = cKDTree(x[surf_nodes])
            _, nn = tree.query(tgt_v)
            wt = lat.weights(x[surf_nodes][nn])
            a = sp.vstack([ws, wt]).tocsr()
            rhs = np.vstack([q - x[surf_nodes], tgt_v - x[surf_nodes][nn]])
            lam = smoothness * a.shape[0] / max(lat.n_control, 1)
            lhs = (a.T @ a + lam * reg + 1e-8 * sp.identity(lat.n_control)).tocsr()
            diag = lhs.diagonal()
            precond = spla.LinearOperator(lhs.shape, matvec=lambda r, d=diag: r / d)
            c = np.stack(
                [spla.cg(lhs, a.T @ rhs[:, k], rtol=1e-7, maxiter=400, M=precond)[0] for k in range(3)], axis=1
            )
            c = np.clip(c, -INJECTIVE_BOUND * s * 0.999, INJECTIVE_BOUND * s * 0.999)
            x = x + lat.weights(x) @ c
            d = np.linalg.norm(rhs[: len(surf_nodes)], axis=1).mean()
            history.append({"level": level, "spacing": s, "iteration": it, "mean_distance": float(d)})
            report(0.1 + 0.7 * (level + (it + 1) / iterations) / len(spacings), f"lattice {s:.1f}, iteration {it + 1}")
    registered = mesh.with_nodes(x)
    inverted = _count_inverted(registered)
    steps = 0
    if repair:
        report(0.85, "repair")
        registered, steps = repair_mesh(registered, fixed=None)
    dmean, dmax = symmetric_surface_distance(registered, target)
    jr = min(float(jacobian_ratio(registered.nodes, c, t).min()) for t, c in registered.cells.items() if t != "tet4") \
        if any(t != "tet4" for t in registered.cells) else 1.0
    report(1.0, "done")
    return RegistrationResult(registered, sim, dmean, dmax, steps, jr, inverted, history)


def _local_faces(tris: np.ndarray, surf_nodes: np.ndarray) -> np.ndarray:
    remap = -np.ones(int(tris.max()) + 1, dtype=np.int64)
    remap[surf_nodes] = np.arange(len(surf_nodes))
    return remap[tris]


def symmetric_surface_distance(mesh: Mesh, target) -> tuple[float, float]:
    """Mean and max of the symmetric point-to-surface distances between the mesh boundary and ``target``
    (a surface with ``vertices`` (n, 3) and ``faces`` (m, 3), e.g. a trimesh, or a ``SurfaceLocator``)."""
    from workbench.geometry import SurfaceLocator

    tris = boundary_triangles(mesh)
    loc = target if isinstance(target, SurfaceLocator) else SurfaceLocator(target.vertices, target.faces)
    _, d1, _ = loc.closest(mesh.nodes[np.unique(tris)])
    _, d2, _ = SurfaceLocator(mesh.nodes, tris).closest(target.vertices)
    d = np.concatenate([d1, d2])
    return float(d.mean()), float(d.max())


def _count_inverted(mesh: Mesh) -> int:
    from workbench.meshing.quality import corner_jacobians

    return int(sum(np.sum(corner_jacobians(mesh.nodes, c, t).min(1) <= 0) for t, c in mesh.cells.items()))


def _corner_terms(mesh_nodes: np.ndarray, cells: dict[str, np.ndarray]):
    """Per element type: corner edge matrices and their node indices (for Jacobians and gradients)."""
    out = []
    for t, conn in cells.items():
        c = CORNERS[t]
        nodes = conn[:, c]  # (m, corners, 4)
        x = mesh_nodes[nodes]  # (m, corners, 4, 3)
        e = np.stack([x[:, :, 1] - x[:, :, 0], x[:, :, 2] - x[:, :, 0], x[:, :, 3] - x[:, :, 0]], axis=-1)
        out.append((t, nodes, e))
    return out


def _energy_gradient(x: np.ndarray, cells: dict[str, np.ndarray], mode: str, k: float, jr_min: float,
                     scale: float) -> tuple[float, np.ndarray]:
    """E_R (mode 'R') or E_Q (mode 'Q') and its gradient with respect to the node positions."""
    grad = np.zeros_like(x)
    energy = 0.0
    for t, nodes, e in _corner_terms(x, cells):
        det = np.linalg.det(e) / scale  # (m, corners)
        # d det / d e = cofactor matrix: columns = cross products of the other two edge vectors
        e1, e2, e3 = e[..., 0], e[..., 1], e[..., 2]
        g1 = np.cross(e2, e3) / scale
        g2 = np.cross(e3, e1) / scale
        g3 = np.cross(e1, e2) / scale
        if mode == "R":
            energy += float(np.sum(1 - np.exp(-k * det)))
            w = k * np.exp(-k * det)  # dE/d det
        else:
            if t == "tet4":
                continue
            imin = np.argmin(det, axis=1)
            imax = np.argmax(det, axis=1)
            rows = np.arange(len(det))
            jmin, jmax = det[rows, imin], det[rows, imax]
            jr = jmin / np.maximum(jmax, 1e-300)
            energy += float(np.sum(1 - np.exp(-k * (jr - jr_min))))
            dpsi = k * np.exp(-k * (jr - jr_min))
            w = np.zeros_like(det)
            w[rows, imin] += dpsi / np.maximum(jmax, 1e-300)
            w[rows, imax] -= dpsi * jmin / np.maximum(jmax, 1e-300) ** 2
        # chain rule onto the 4 nodes of each corner: det depends on x_a - x_0, x_b - x_0, x_c - x_0
        ga, gb, gc = w[..., None] * g1, w[..., None] * g2, w[..., None] * g3
        g0 = -(ga + gb + gc)
        for col, g in ((0, g0), (1, ga), (2, gb), (3, gc)):
            np.add.at(grad, nodes[..., col].ravel(), g.reshape(-1, 3))
    return energy, grad


def repair_mesh(
    mesh: Mesh,
    *,
    fixed: np.ndarray | None = None,
    k: float = 5.0,
    jr_min: float = 1.0 / 30.0,
    max_steps: int = 50,
    max_step: float = 0.1,
) -> tuple[Mesh, int]:
    """Restore positive corner Jacobians, then Jacobian ratios >= ``jr_min``, with bounded node motion.

    The repair is local: only the nodes of elements that need it move, and the energy is summed over the
    elements around those nodes (so well-shaped elements elsewhere are left alone, and the neighbours of a
    repaired element resist being spoiled). Each step moves along the energy gradient, scaled so no node
    moves more than ``max_step`` (mesh units; 0.1 mm for tongue meshes), and is kept only if the energy
    increases. At most ``max_steps`` steps in all. Returns the repaired mesh and the number of steps.
    """
    x = mesh.nodes.copy()
    free = np.ones(len(x), dtype=bool) if fixed is None else ~np.asarray(fixed, dtype=bool)
    ext = np.ptp(x, axis=0).max() if len(x) else 1.0
    scale = float((ext**3) / max(mesh.n_elements, 1))  # element size scale: corner Jacobians O(1)
    steps = 0
    for mode in ("R", "Q"):
        while steps < max_steps:
            bad = _bad_elements(mesh.with_nodes(x), mode, jr_min)
            if not any(len(v) for v in bad.values()):
                break
            movable = np.zeros(len(x), dtype=bool)
            for t, idx in bad.items():
                movable[mesh.cells[t][idx].ravel()] = True
            movable &= free
            if not movable.any():
                break
            local = {t: c[movable[c].any(axis=1)] for t, c in mesh.cells.items()}
            local = {t: c for t, c in local.items() if len(c)}
            e0, g = _energy_gradient(x, local, mode, k, jr_min, scale)
            g[~movable] = 0.0
            gmax = np.linalg.norm(g, axis=1).max()
            if gmax <= 0:
                break
            step = g * (max_step / gmax)
            accepted = False
            for frac in (1.0, 0.5, 0.25, 0.125):
                cand = x + frac * step
                e1, _ = _energy_gradient(cand, local, mode, k, jr_min, scale)
                if e1 > e0 and (mode == "R" or _count_inverted(mesh.with_nodes(cand)) == 0):
                    x = cand
                    accepted = True
                    break
            steps += 1
            if not accepted:
                break
    return mesh.with_nodes(x), steps


def _bad_elements(mesh: Mesh, mode: str, jr_min: float) -> dict[str, np.ndarray]:
    """Element type -> indices of elements that need repair (inverted, or JR below ``jr_min``)."""
    from workbench.meshing.quality import corner_jacobians

    out = {}
    for t, c in mesh.cells.items():
        if mode == "R":
            out[t] = np.flatnonzero(corner_jacobians(mesh.nodes, c, t).min(axis=1) <= 0)
        elif t != "tet4":
            out[t] = np.flatnonzero(jacobian_ratio(mesh.nodes, c, t) < jr_min)
    return out
