"""The air volume bounded by an airway surface: cutting and closing the surface, meshing it with tetrahedra.

An airway skin is an open surface: its openings are the glottis, the mouth (lips) and possibly others
(e.g. the piriform sinuses of the ArtiSynth skin, cut off at the bottom of the larynx).
:func:`prepare_airway` keeps the surface component at the glottis (other bodies are dropped and
logged), makes the face winding consistent, and cuts the surface by a plane where an opening is not a
clean planar ring: 1 mm above the glottis opening, and at the mouth by the plane normal to the centre
line at the last station that cuts off one closed ring (for a skin that goes on over the face).
:func:`close_airway` caps every opening with a triangulated disk (ear clipping of the loop projected on
its best-fit plane) and labels the faces: ``WALL``, ``GLOTTIS`` (the cap of the opening nearest the
airway's glottis point), ``MOUTH`` (the opening nearest the lips point); other caps are rigid wall.

Meshing uses Gmsh (``pip install gmsh``, GPL-2.0-or-later, imported only when called). By default the
closed surface's own triangulation bounds the mesh (split at edge mid-points until its edges are about
the target size ``h``, so the geometry, and the enclosed volume, are exactly those of the surface) and
Gmsh fills it with tetrahedra (Delaunay) of size ``h``. With ``remesh=True`` (and as a fallback when
sliver faces leave inverted elements) Gmsh first splits the surface into smooth patches, reparametrises
and remeshes them at size ``h`` (better-shaped elements at the boundary, a surface that only
approximates the input). Each boundary triangle of the tetrahedral mesh takes the label of the nearest
face of the closed surface, so the Dirichlet (mouth) and glottis conditions land on the caps. All
lengths in metres.
"""

from __future__ import annotations

import ctypes
import logging
import math
import signal
import threading
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from workbench.acoustics.airway import Airway
from workbench.acoustics.tubemesh import TubeMesh, tet_volumes
from workbench.errors import ConvergenceError, InputError, MissingDependencyError
from workbench.geometry import SurfaceLocator, boundary_faces, triangulate_faces

log = logging.getLogger(__name__)

WALL, GLOTTIS, MOUTH = 0, 1, 2


@dataclass(frozen=True, eq=False)
class ClosedAirway:
    """vertices (n, 3) float m; faces (t, 3) int, outward; labels (t,) int (WALL, GLOTTIS, MOUTH);
    ``caps`` (k,) int: the label of each capped opening (in the order they were found)."""

    vertices: np.ndarray
    faces: np.ndarray
    labels: np.ndarray
    caps: np.ndarray

    @property
    def volume(self) -> float:
        """Enclosed volume (m^3), divergence theorem."""
        p = self.vertices[self.faces]
        return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)

    def cap_area(self, label: int) -> float:
        """Total area (m^2) of the faces with ``label``."""
        p = self.vertices[self.faces[self.labels == label]]
        return float(0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum())


# -- loops and caps --------------------------------------------------------------------------------
def _edges(faces: np.ndarray) -> np.ndarray:
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])


def ordered_boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Boundary loops of a consistently oriented triangle surface, each (k,) vertex ids in the order of
    the boundary edges' direction (faces on the left). Raises :class:`InputError` for a boundary that
    is not a set of simple loops (a non-manifold edge or vertex)."""
    e = _edges(faces)
    key = np.sort(e, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    if np.any(counts > 2):
        raise InputError(f"{int(np.sum(counts > 2))} edges are shared by more than two faces", "airway surface")
    b = e[counts[inv] == 1]
    if b.size == 0:
        return []
    nxt: dict[int, int] = {}
    for a, c in b:
        if int(a) in nxt:
            raise InputError(f"boundary vertex {int(a)} starts two open edges (the openings touch)",
                             "airway surface")
        nxt[int(a)] = int(c)
    loops = []
    seen: set[int] = set()
    for start in nxt:
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        cur = nxt[start]
        while cur != start:
            if cur in seen or cur not in nxt:
                raise InputError("the open edges do not form simple loops", "airway surface")
            loop.append(cur)
            seen.add(cur)
            cur = nxt[cur]
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def _plane_basis(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid (3,), in-plane axes (2, 3) and normal (3,) of the best-fit plane of ``points``."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    return c, vt[:2], vt[2]


def ear_clip(polygon: np.ndarray, forbidden: set[tuple[int, int]] | None = None) -> np.ndarray:
    """Triangles (k - 2, 3) of a simple polygon (k, 2) given counter-clockwise, by ear clipping;
    diagonals listed in ``forbidden`` (sorted local index pairs) are avoided while possible."""
    forbidden = forbidden or set()
    k = polygon.shape[0]
    idx = list(range(k))
    tris: list[tuple[int, int, int]] = []

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    guard = 0
    while len(idx) > 3:
        m = len(idx)
        best, best_q = -1, -np.inf
        pts = polygon[idx]
        for j in range(m):
            i0, i1, i2 = idx[j - 1], idx[j], idx[(j + 1) % m]
            a, b, c = polygon[i0], polygon[i1], polygon[i2]
            area2 = cross(a, b, c)
            if area2 <= 0 or (min(i0, i2), max(i0, i2)) in forbidden:
                continue
            # no other polygon vertex inside the ear (barycentric sign test, vectorised)
            d1 = (b[0] - a[0]) * (pts[:, 1] - a[1]) - (b[1] - a[1]) * (pts[:, 0] - a[0])
            d2 = (c[0] - b[0]) * (pts[:, 1] - b[1]) - (c[1] - b[1]) * (pts[:, 0] - b[0])
            d3 = (a[0] - c[0]) * (pts[:, 1] - c[1]) - (a[1] - c[1]) * (pts[:, 0] - c[0])
            inside = (d1 > 0) & (d2 > 0) & (d3 > 0)
            if np.any(inside):
                continue
            # prefer well-shaped ears: area over squared longest edge
            q = area2 / max(np.sum((a - c) ** 2), np.sum((a - b) ** 2), np.sum((b - c) ** 2))
            if q > best_q:
                best, best_q = j, q
        if best < 0:
            guard += 1
            if guard > 1:
                raise ConvergenceError("cannot triangulate an opening (its projected outline self-intersects)")
            # degenerate (collinear) remainder: drop the flattest vertex
            best = 0
        m = len(idx)
        tris.append((idx[best - 1], idx[best], idx[(best + 1) % m]))
        del idx[best]
    tris.append((idx[0], idx[1], idx[2]))
    return np.asarray(tris, dtype=np.int64)


def cap_loop(vertices: np.ndarray, loop: np.ndarray, existing: set[tuple[int, int]] | None = None) -> np.ndarray:
    """Faces (k - 2, 3) (global vertex ids) closing the boundary ``loop`` (k,) of an outward-oriented
    surface; the cap's normals point out of the enclosed volume. ``existing`` (sorted global id pairs):
    edges of the surface, which the cap must not repeat as diagonals."""
    pts = vertices[loop]
    c, axes, _ = _plane_basis(pts)
    uv = (pts - c) @ axes.T
    x, y = uv[:, 0], uv[:, 1]
    signed = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    order = np.arange(loop.size) if signed > 0 else np.arange(loop.size)[::-1]
    ids = loop[order]
    pos = {int(g): i for i, g in enumerate(ids)}
    forbidden = set()
    for a, b in (existing or set()):
        if a in pos and b in pos:
            i, j = pos[a], pos[b]
            forbidden.add((min(i, j), max(i, j)))
    tri = ear_clip(uv[order], forbidden)
    faces = ids[tri]
    # the boundary runs with the surface on its left; the cap must traverse each edge the other way
    fwd = {(int(a), int(b)) for a, b in zip(loop, np.roll(loop, -1), strict=True)}
    e_all = [(int(f[i]), int(f[(i + 1) % 3])) for f in faces for i in range(3)]
    if any(e in fwd for e in e_all):
        faces = faces[:, [0, 2, 1]]
    return faces


def close_airway(airway: Airway) -> ClosedAirway:
    """The closed surface of the airway's air volume (see the module docstring).

    Raises :class:`InputError` when the surface cannot be made watertight (non-manifold edges, openings
    that touch, or no opening near the glottis and lips points).
    """
    main = _main_component(airway)
    v = np.asarray(main.vertices, dtype=float)
    f = np.asarray(main.faces, dtype=np.int64)
    loops = ordered_boundary_loops(f)
    if len(loops) < 2:
        raise InputError(f"the airway surface has {len(loops)} opening(s); a glottis and a mouth opening are needed",
                         "airway surface")
    cents = np.array([v[lp].mean(axis=0) for lp in loops])
    i_g = int(np.argmin(np.linalg.norm(cents - airway.glottis, axis=1)))
    d_l = np.linalg.norm(cents - airway.lips, axis=1)
    d_l[i_g] = np.inf
    i_m = int(np.argmin(d_l))
    cap_faces, cap_labels, caps = [], [], []
    existing = {(int(a), int(b)) for a, b in np.unique(np.sort(_edges(f), axis=1), axis=0)}
    for k, lp in enumerate(loops):
        cf = cap_loop(v, lp, existing)
        lab = GLOTTIS if k == i_g else (MOUTH if k == i_m else WALL)
        cap_faces.append(cf)
        cap_labels.append(np.full(cf.shape[0], lab))
        caps.append(lab)
    faces = np.concatenate([f, *cap_faces])
    labels = np.concatenate([np.full(f.shape[0], WALL), *cap_labels])
    if ordered_boundary_loops(faces):
        raise InputError("the surface is not watertight after closing its openings", "airway surface")
    _check_orientation(faces)
    if _signed_volume(v, faces) < 0:
        faces = faces[:, [0, 2, 1]]
    return ClosedAirway(v, faces, labels.astype(np.int64), np.asarray(caps, dtype=np.int64))


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    p = v[f]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def _consistent_winding(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """``f`` with a consistent winding (repaired with trimesh when needed)."""
    _, counts = np.unique(_edges(f), axis=0, return_counts=True)
    if not np.any(counts > 1):
        return f
    import trimesh

    mesh = trimesh.Trimesh(v, f, process=False)
    trimesh.repair.fix_winding(mesh)
    f2 = np.asarray(mesh.faces, dtype=np.int64)
    _, counts = np.unique(_edges(f2), axis=0, return_counts=True)
    if np.any(counts > 1):
        raise InputError("the faces cannot be given a consistent orientation (non-orientable surface)",
                         "airway surface")
    log.info("airway surface: face winding repaired")
    return f2


def _check_orientation(faces: np.ndarray) -> None:
    e = _edges(faces)
    _, counts = np.unique(e, axis=0, return_counts=True)
    if np.any(counts > 1):
        raise InputError("the faces are not consistently oriented (an edge is used twice in the same direction)",
                         "airway surface")


# -- cutting at a plane ------------------------------------------------------------------------------
def split_by_plane(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray,
                   normal: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The surface with every triangle that crosses the plane split along it (winding kept).

    Returns ``(vertices (n', 3), faces (t', 3), signed distances (n',))``; the new vertices lie on the
    plane (distance 0). The plane is nudged by up to 1e-9 m so that no old vertex lies on it.
    """
    nrm = np.asarray(normal, dtype=float)
    nrm = nrm / np.linalg.norm(nrm)
    d = (vertices - np.asarray(origin, dtype=float)) @ nrm
    for _ in range(8):
        if np.all(np.abs(d) > 1e-12):
            break
        d = d - 1.1e-10
    side = d > 0
    fs = side[faces]
    cross = fs.any(axis=1) & ~fs.all(axis=1)
    keep = faces[~cross]
    fc = faces[cross]
    sc = fs[cross]
    # rotate each crossing triangle so that its lone vertex comes first
    lone = np.where(sc.sum(axis=1) == 1, np.argmax(sc, axis=1), np.argmin(sc, axis=1))
    rot = (lone[:, None] + np.arange(3)[None, :]) % 3
    tri = np.take_along_axis(fc, rot, axis=1)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    edges = np.concatenate([np.stack([a, b], 1), np.stack([a, c], 1)])
    key = np.sort(edges, axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    t = d[uniq[:, 0]] / (d[uniq[:, 0]] - d[uniq[:, 1]])
    pts = vertices[uniq[:, 0]] + t[:, None] * (vertices[uniq[:, 1]] - vertices[uniq[:, 0]])
    n0 = vertices.shape[0]
    ids = n0 + inv.reshape(-1)
    m = tri.shape[0]
    pab, pac = ids[:m], ids[m:]
    new_faces = np.concatenate([np.stack([a, pab, pac], 1), np.stack([pab, b, c], 1), np.stack([pab, c, pac], 1)])
    verts = np.vstack([vertices, pts])
    dist = np.concatenate([d, np.zeros(pts.shape[0])])
    return verts, np.concatenate([keep, new_faces]).astype(np.int64), dist


def cut_airway(airway: Airway, origin: np.ndarray, normal: np.ndarray, *, radius: float = 0.03,
               keep_point: np.ndarray | None = None) -> tuple[Airway, np.ndarray]:
    """Cut the airway surface by the plane (``origin``, ``normal``) within ``radius`` (m) of ``origin``
    and keep the part connected to ``keep_point`` (default the glottis point).

    Returns ``(airway, opening)``: the cut surface and the vertex ids (k,) of the new opening (the cut
    loop), whose centroid becomes the airway's lips point when the glottis is kept. Raises
    :class:`InputError` when the plane does not separate the surface there.
    """
    o = np.asarray(origin, dtype=float)
    v, f, d = split_by_plane(np.asarray(airway.vertices, float), np.asarray(airway.faces, np.int64), o, normal)
    on = (np.abs(d) <= 1e-15) & (np.linalg.norm(v - o, axis=1) <= radius)
    e = _edges(f)
    cut_edge = on[e[:, 0]] & on[e[:, 1]]
    # face adjacency through shared edges that are not cut edges
    key = np.sort(e, axis=1)
    face_of = np.tile(np.arange(f.shape[0]), 3)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    order = np.argsort(inv, kind="stable")
    inv_s, face_s, cut_s = inv[order], face_of[order], cut_edge[order]
    same = (inv_s[1:] == inv_s[:-1]) & ~cut_s[1:]
    g = sp.coo_matrix((np.ones(int(same.sum())), (face_s[:-1][same], face_s[1:][same])),
                      shape=(f.shape[0], f.shape[0]))
    _, flab = connected_components(g, directed=False)
    kp = airway.glottis if keep_point is None else np.asarray(keep_point, dtype=float)
    cen = v[f].mean(axis=1)
    keep_lab = flab[int(np.argmin(np.linalg.norm(cen - kp, axis=1)))]
    kept = f[flab == keep_lab]
    if kept.shape[0] == f.shape[0]:
        raise InputError("the plane does not separate the surface within the radius", "cut plane")
    used = np.unique(kept)
    remap = -np.ones(v.shape[0], dtype=np.int64)
    remap[used] = np.arange(used.size)
    nv, nf = v[used], remap[kept]
    opening = remap[np.nonzero(on)[0]]
    opening = opening[opening >= 0]
    if opening.size < 3:
        raise InputError("the cut leaves no opening", "cut plane")
    return Airway(nv, nf, airway.glottis.copy(), airway.lips.copy()), opening


def _clean_cut(before: list[np.ndarray], cut: Airway, opening: np.ndarray,
               exactly_one: bool = True) -> list[np.ndarray] | None:
    """The new loops (made only of cut vertices) if no loop mixes cut and old vertices and the cut
    removed exactly one old opening (``exactly_one``) or at least one while keeping at least one;
    None otherwise."""
    on_cut = np.zeros(cut.vertices.shape[0], dtype=bool)
    on_cut[opening] = True
    try:
        remaining = ordered_boundary_loops(cut.faces)
    except InputError:
        return None
    new = [lp for lp in remaining if on_cut[lp].all()]
    mixed = any(on_cut[lp].any() and not on_cut[lp].all() for lp in remaining)
    kept_old = len(remaining) - len(new)
    if not new or mixed or (kept_old != len(before) - 1 if exactly_one else not 1 <= kept_old < len(before)):
        return None
    return new


def _planarity(points: np.ndarray) -> float:
    """Out-of-plane spread over in-plane extent of a point set (0 for a planar loop)."""
    c = points - points.mean(axis=0)
    sv = np.linalg.svd(c, compute_uv=False)
    return float(sv[2] / max(sv[0], 1e-30))


def opening_is_clean(vertices: np.ndarray, faces: np.ndarray, loop: np.ndarray, *, tol: float = 1e-3) -> bool:
    """True when the boundary ``loop`` is planar (within ``tol`` of its extent) and no surface edge
    joins two of its vertices except its own edges (so a flat cap meets no other face)."""
    if _planarity(vertices[loop]) > tol:
        return False
    inloop = np.zeros(vertices.shape[0], dtype=bool)
    inloop[loop] = True
    e = np.unique(np.sort(_edges(faces), axis=1), axis=0)
    return int(np.sum(inloop[e[:, 0]] & inloop[e[:, 1]])) == loop.size


def _nearest_loop(airway: Airway, loops: list[np.ndarray], point: np.ndarray) -> int:
    cents = np.array([airway.vertices[lp].mean(axis=0) for lp in loops])
    return int(np.argmin(np.linalg.norm(cents - point, axis=1)))


def _opening_near(airway: Airway, point: np.ndarray) -> tuple[list[np.ndarray], np.ndarray, bool]:
    """The surface's boundary loops, the one nearest ``point`` (3,) m, and whether it is clean."""
    f = np.asarray(airway.faces, dtype=np.int64)
    loops = ordered_boundary_loops(f)
    if not loops:
        raise InputError("the airway surface has no openings", "airway surface")
    loop = loops[_nearest_loop(airway, loops, point)]
    return loops, loop, opening_is_clean(airway.vertices, f, loop)


def cut_at_mouth(airway: Airway, line: np.ndarray, *, radius: float = 0.03, search: float = 0.35) -> Airway:
    """The airway cut at its mouth opening when that opening is not clean (:func:`opening_is_clean`,
    e.g. a surface that goes on over the face): the plane normal to the centre line ``line`` (k, 3),
    glottis to lips, at the station nearest the lips (within the last ``search`` fraction) where it
    cuts a single closed ring off the surface. The lips point moves to the ring's centroid."""
    loops, mouth, clean = _opening_near(airway, airway.lips)
    if clean:
        return airway
    from workbench.acoustics.tubemesh import transported_frames

    pts = np.asarray(line, dtype=float)
    tang, _, _ = transported_frames(pts)
    k = pts.shape[0]
    for i in range(k - 2, int((1 - search) * k), -1):
        try:
            cut, opening = cut_airway(airway, pts[i], tang[i], radius=radius)
        except InputError:
            continue
        new = _clean_cut(loops, cut, opening)
        if new is not None and len(new) == 1:
            log.info("airway cut at the mouth: centre-line station %d of %d", i, k)
            return Airway(cut.vertices, cut.faces, cut.glottis, cut.vertices[new[0]].mean(axis=0))
    raise InputError("no plane normal to the centre line near the lips cuts a clean mouth opening",
                     "airway surface")


def cut_at_glottis(airway: Airway, *, offset: float = 0.001, radius: float = 0.03) -> Airway:
    """The airway cut by the plane ``offset`` (m) above its glottis opening (parallel to the opening's
    best-fit plane, towards the lips, above the opening's highest point) when that opening is not
    clean; the openings next to it that the plane also cuts (e.g. the piriform sinuses) become separate
    loops. The glottis point moves to the centroid of the new loop nearest it."""
    loops, glottis, clean = _opening_near(airway, airway.glottis)
    if clean:
        return airway
    c, _, n = _plane_basis(airway.vertices[glottis])
    if np.dot(airway.lips - c, n) < 0:
        n = -n
    # clear the whole opening: ``offset`` above its highest point over the best-fit plane
    height = float(np.max((airway.vertices[glottis] - c) @ n)) + offset
    cut, opening = cut_airway(airway, c + height * n, n, radius=radius, keep_point=airway.lips)
    new = _clean_cut(loops, cut, opening, exactly_one=False)
    if not new:
        raise InputError("the plane above the glottis opening cuts no clean ring", "airway surface")
    cents = np.array([cut.vertices[lp].mean(axis=0) for lp in new])
    g = cents[int(np.argmin(np.linalg.norm(cents - c, axis=1)))]
    log.info("airway cut %.1f mm above the glottis opening (%d new openings)", offset * 1e3, len(new))
    return Airway(cut.vertices, cut.faces, g, cut.lips)


def prepare_airway(airway: Airway, line: np.ndarray | None = None) -> Airway:
    """The airway's main surface component, cut where its openings are not clean: 1 mm above the
    glottis opening (:func:`cut_at_glottis`) and at the mouth (:func:`cut_at_mouth`, with ``line`` its
    centre line, computed when None). A surface with clean openings comes back unchanged."""
    from workbench.acoustics.airway import centre_line

    aw = cut_at_glottis(_main_component(airway))
    f = np.asarray(aw.faces, dtype=np.int64)
    loops = ordered_boundary_loops(f)
    mouth = loops[_nearest_loop(aw, loops, aw.lips)]
    if not opening_is_clean(aw.vertices, f, mouth):
        aw = cut_at_mouth(aw, centre_line(aw) if line is None else line)
    return aw


def air_volume_surface(airway: Airway, line: np.ndarray | None = None) -> ClosedAirway:
    """:func:`prepare_airway`, then :func:`close_airway`."""
    return close_airway(prepare_airway(airway, line))


def _main_component(airway: Airway) -> Airway:
    """The airway restricted to the surface component nearest its glottis point (others logged), with
    a consistent face winding."""
    v = np.asarray(airway.vertices, dtype=float)
    f = np.asarray(airway.faces, dtype=np.int64)
    n = v.shape[0]
    e = _edges(f)
    g = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    ncomp, vlab = connected_components(g, directed=False)
    if ncomp == 1 or np.unique(vlab[np.unique(f)]).size == 1:
        return Airway(v, _consistent_winding(v, f), airway.glottis, airway.lips)
    gl = int(np.argmin(np.linalg.norm(v - airway.glottis, axis=1)))
    kf = f[vlab[f[:, 0]] == vlab[gl]]
    log.info("airway surface: kept the component at the glottis; dropped %d face(s) of other components",
             f.shape[0] - kf.shape[0])
    used = np.unique(kf)
    remap = -np.ones(n, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return Airway(v[used], _consistent_winding(v[used], remap[kf]), airway.glottis, airway.lips)


# -- tetrahedral mesh --------------------------------------------------------------------------------
def mesh_air_volume(closed: ClosedAirway, h: float, *, angle_deg: float = 40.0, optimize: bool = True,
                    threads: int = 1, remesh: bool = False) -> TubeMesh:
    """Tetrahedral mesh of the volume enclosed by ``closed`` with target edge length ``h`` (m).

    By default the surface triangulation is kept, split at edge mid-points until its mean edge is at
    most 1.3 ``h``, and the interior is meshed at size ``h`` (Gmsh's Delaunay mesher; if that leaves
    inverted elements, which sliver faces of the surface can cause, the surface is remeshed as with
    ``remesh=True``, with a warning). ``remesh=True``: remesh the surface at size
    ``h`` first (patches split at ``angle_deg``; if Gmsh cannot parametrise them, the angle is raised
    to 60 and 85 degrees; if that fails too, the surface is kept).

    Returns a :class:`~workbench.acoustics.tubemesh.TubeMesh` (nodes (n, 3) m, tets (m, 4) positive
    volume, boundary triangles ``glottis``, ``mouth``, ``wall``). Raises :class:`MissingDependencyError`
    without Gmsh and :class:`ConvergenceError` when Gmsh cannot mesh the surface.
    """
    if not (h > 0 and math.isfinite(h)):
        raise InputError("must be a positive length in metres", "h")
    try:
        import gmsh
    except ImportError as exc:
        raise MissingDependencyError("meshing the airway volume needs Gmsh (pip install gmsh)") from exc
    nodes, tets = _gmsh_tets(gmsh, closed, h, angle_deg, remesh, optimize, threads, algorithm=1)
    n_bad = int(np.sum(tet_volumes(nodes, tets) <= 0))
    if n_bad and not remesh:
        log.warning("Gmsh left %d inverted tetrahedra at sliver faces of the surface; remeshing the surface", n_bad)
        nodes, tets = _gmsh_tets(gmsh, closed, h, angle_deg, True, optimize, threads, algorithm=1)
        n_bad = int(np.sum(tet_volumes(nodes, tets) <= 0))
    if n_bad:
        raise ConvergenceError(f"Gmsh left {n_bad} inverted tetrahedra in the airway volume; try another h")
    return _label_boundary(nodes, tets, closed)


def _restore_sigpipe() -> None:
    """Put back Python's SIGPIPE disposition after ``gmsh.initialize()``.

    Gmsh's initialisation resets SIGPIPE to the default action (terminate the process). Python ignores
    SIGPIPE so that a write to a closed socket or pipe raises :class:`BrokenPipeError`; without this, the
    first such write after meshing (a browser tab closed, a client gone) would kill the whole process.
    """
    if not hasattr(signal, "SIGPIPE"):  # not a POSIX system
        return
    wanted = signal.getsignal(signal.SIGPIPE)  # Python's own record, untouched by Gmsh's C code
    if wanted is None:  # installed outside Python: nothing to go back to
        return
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGPIPE, wanted)
        return
    if wanted == signal.SIG_IGN:  # signal.signal works only on the main thread; the C call does not
        libc = ctypes.CDLL(None)
        libc.signal.restype = ctypes.c_void_p
        libc.signal.argtypes = [ctypes.c_int, ctypes.c_void_p]
        libc.signal(int(signal.SIGPIPE), 1)  # 1 == SIG_IGN in C


def _gmsh_tets(gmsh, closed: ClosedAirway, h: float, angle_deg: float, remesh: bool, optimize: bool,
               threads: int, algorithm: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes (n, 3) and tets (m, 4) (Gmsh's orientation, positive for valid elements) of one Gmsh run."""
    own = not gmsh.isInitialized()
    if own:
        gmsh.initialize(interruptible=False)
        _restore_sigpipe()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", threads)
        gmsh.model.add("air")
        surfaces = _gmsh_surfaces(gmsh, closed, h, angle_deg, remesh)
        loop = gmsh.model.geo.addSurfaceLoop(surfaces)
        gmsh.model.geo.addVolume([loop])
        gmsh.model.geo.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.5 * h)
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 1)
        gmsh.option.setNumber("Mesh.Algorithm", 6)
        gmsh.option.setNumber("Mesh.Algorithm3D", algorithm)
        gmsh.option.setNumber("Mesh.Optimize", 1 if optimize else 0)
        try:
            gmsh.model.mesh.generate(3)
        except Exception as exc:  # gmsh raises a bare Exception with its log message
            raise ConvergenceError(f"Gmsh could not mesh the airway volume: {exc}") from exc
        tags, coords, _ = gmsh.model.mesh.getNodes()
        etypes, _, enodes = gmsh.model.mesh.getElements(3)
        if 4 not in list(etypes):
            raise ConvergenceError("Gmsh produced no tetrahedra for the airway volume")
        tet_nodes = enodes[list(etypes).index(4)]
    finally:
        if own:
            gmsh.finalize()
        else:
            gmsh.model.remove()
    lookup = np.zeros(int(tags.max()) + 1, dtype=np.int64)
    lookup[tags.astype(np.int64)] = np.arange(tags.size)
    tets = lookup[np.asarray(tet_nodes, dtype=np.int64).reshape(-1, 4)]
    nodes = np.asarray(coords, dtype=float).reshape(-1, 3)
    used = np.unique(tets)
    remap = -np.ones(nodes.shape[0], dtype=np.int64)
    remap[used] = np.arange(used.size)
    return nodes[used], remap[tets]


def midpoint_subdivide(vertices: np.ndarray, faces: np.ndarray,
                       labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each triangle split into four at its edge mid-points (the surface itself is unchanged);
    returns ``(vertices, faces, labels)``."""
    e = np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1)  # (t, 3, 2)
    key = np.sort(e.reshape(-1, 2), axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    mid = 0.5 * (vertices[uniq[:, 0]] + vertices[uniq[:, 1]])
    m = (vertices.shape[0] + inv).reshape(-1, 3)  # mid-points of edges 01, 12, 20
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    m01, m12, m20 = m[:, 0], m[:, 1], m[:, 2]
    nf = np.concatenate([np.stack([a, m01, m20], 1), np.stack([m01, b, m12], 1), np.stack([m20, m12, c], 1),
                         np.stack([m01, m12, m20], 1)])
    return np.vstack([vertices, mid]), nf, np.tile(labels, 4)


def _gmsh_surfaces(gmsh, closed: ClosedAirway, h: float, angle_deg: float, remesh: bool) -> list[int]:
    """Load the closed surface into the current Gmsh model; returns the surface tags to bound the volume."""
    def load(v: np.ndarray, f: np.ndarray) -> int:
        s = gmsh.model.addDiscreteEntity(2)
        gmsh.model.mesh.addNodes(2, s, np.arange(1, v.shape[0] + 1), v.ravel())
        gmsh.model.mesh.addElementsByType(s, 2, [], (f + 1).ravel())
        return s

    if remesh:
        for angle in (angle_deg, 60.0, 85.0):
            try:
                load(closed.vertices, closed.faces)
                gmsh.model.mesh.classifySurfaces(math.radians(angle), True, True, math.pi)
                gmsh.model.mesh.createGeometry()
                return [t for _, t in gmsh.model.getEntities(2)]
            except Exception as exc:  # gmsh raises a bare Exception with its message
                log.info("Gmsh could not reparametrise the surface at %.0f degrees (%s)", angle, exc)
                gmsh.model.remove()
                gmsh.model.add("air")
        log.warning("Gmsh could not remesh the airway surface; keeping its triangulation")
    v, f, lab = closed.vertices, closed.faces, closed.labels
    while True:
        p = v[f]
        mean_edge = float(np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2).mean())
        if mean_edge <= 1.3 * h:
            break
        v, f, lab = midpoint_subdivide(v, f, lab)
    return [load(v, f)]


def _label_boundary(nodes: np.ndarray, tets: np.ndarray, closed: ClosedAirway) -> TubeMesh:
    """Boundary triangles of the tet mesh labelled by the closed surface: a face is on a cap when the
    cap is at least as near to its centroid as the wall is, and its normal agrees with the cap's."""
    bf = triangulate_faces(boundary_faces({"tet4": tets})[0])
    q = nodes[bf]
    cen = q.mean(axis=1)
    nrm = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    wall = SurfaceLocator(closed.vertices, closed.faces[closed.labels == WALL])
    edge = float(np.linalg.norm(q - np.roll(q, 1, axis=1), axis=2).max())
    lab = np.full(bf.shape[0], WALL)
    for cap in (GLOTTIS, MOUTH):
        cf = closed.faces[closed.labels == cap]
        if cf.shape[0] == 0:
            continue
        cv = closed.vertices[np.unique(cf)]
        mid = 0.5 * (cv.min(axis=0) + cv.max(axis=0))
        reach = 0.5 * float(np.linalg.norm(cv.max(axis=0) - cv.min(axis=0))) + edge
        near = np.nonzero(np.linalg.norm(cen - mid, axis=1) <= reach)[0]
        if near.size == 0:
            continue
        _, d_cap, tri = SurfaceLocator(closed.vertices, cf).closest(cen[near])
        _, d_wall, _ = wall.closest(cen[near])
        p = closed.vertices[cf[tri]]
        fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)
        on_cap = (d_cap <= d_wall) & (np.einsum("ij,ij->i", nrm[near], fn) > 0.5)
        lab[near[on_cap]] = cap
    return TubeMesh(nodes, tets.astype(np.int64), bf[lab == GLOTTIS], bf[lab == MOUTH], bf[lab == WALL])
