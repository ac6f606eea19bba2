"""Airway surfaces, their centre line from glottis to lips, and area functions from cross-sections.

Positions are metres in the world frame (RAS+). The ArtiSynth airway skins (OBJ, metres, ArtiSynth's
frame with +x posterior) are mapped by (x, y, z)_RAS = (y_A, -x_A, z_A) (``workbench/CONVENTIONS.md``),
no translation added.

Centre line: start from the shortest path over the surface's edges between the glottis and lips
openings, then repeat: cut the airway by planes normal to the current line at equally spaced stations,
move each station to the centroid of its cross-section, smooth. Areas of the plane-airway intersections
at N (default 20) planes give A(s); curvature comes from the final line.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from workbench.acoustics.area import MIN_AREA, AreaFunction, from_samples
from workbench.acoustics.tubemesh import transported_frames
from workbench.errors import ConvergenceError, FormatError, InputError

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Airway:
    """vertices (n, 3) float m RAS+; faces (t, 3) int; glottis and lips (3,) float m: points at the
    openings (or inside the tract near them)."""

    vertices: np.ndarray
    faces: np.ndarray
    glottis: np.ndarray
    lips: np.ndarray


# -- reading --------------------------------------------------------------------------------------
def read_obj(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) and triangles (t, 3) of a Wavefront OBJ (polygons fanned into triangles)."""
    path = Path(path)
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    try:
        with path.open(encoding="utf-8", errors="replace") as fh:
            for lineno, line in enumerate(fh, start=1):
                if line.startswith("v "):
                    parts = line.split()
                    if len(parts) < 4:
                        raise FormatError(f"line {lineno}: vertex needs 3 coordinates", path)
                    verts.append([float(parts[1]), float(parts[2]), float(parts[3])])
                elif line.startswith("f "):
                    ids = [int(tok.split("/")[0]) for tok in line.split()[1:]]
                    if len(ids) < 3:
                        raise FormatError(f"line {lineno}: face needs 3 vertices", path)
                    ids = [i - 1 if i > 0 else len(verts) + i for i in ids]
                    faces.extend([ids[0], ids[j], ids[j + 1]] for j in range(1, len(ids) - 1))
    except FileNotFoundError as exc:
        raise FormatError("file not found", path) from exc
    except ValueError as exc:
        raise FormatError(f"not a valid OBJ ({exc})", path) from exc
    v = np.asarray(verts, dtype=float).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if v.shape[0] == 0 or f.shape[0] == 0:
        raise FormatError("no vertices or faces", path)
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise FormatError("face index out of range", path)
    return v, f


def artisynth_to_ras(points: np.ndarray) -> np.ndarray:
    """(n, 3) ArtiSynth frame (+x posterior, metres) -> RAS+ metres: (y, -x, z)."""
    p = np.asarray(points, dtype=float)
    return np.column_stack([p[:, 1], -p[:, 0], p[:, 2]])


def boundary_loops(faces: np.ndarray, n_vertices: int) -> list[np.ndarray]:
    """Vertex ids of each boundary (open edge) component of a triangle surface."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    b = uniq[counts == 1]
    if b.size == 0:
        return []
    g = sp.coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(n_vertices, n_vertices))
    _, lab = connected_components(g, directed=False)
    ids = np.unique(b)
    return [ids[lab[ids] == k] for k in np.unique(lab[ids])]


def load_airway(path: str | Path, *, frame: str = "artisynth", glottis: np.ndarray | None = None,
                lips: np.ndarray | None = None) -> Airway:
    """Reads an airway surface (OBJ in metres; ``frame`` "artisynth" or "ras"). The glottis and lips
    points default to the centroids of the boundary openings: the glottis = the lowest opening nearest
    the mid-sagittal plane, the lips = the most anterior one."""
    v, f = read_obj(path)
    if frame == "artisynth":
        v = artisynth_to_ras(v)
    elif frame != "ras":
        raise InputError(f"unknown frame {frame!r}; use artisynth or ras", "frame")
    if glottis is None or lips is None:
        loops = boundary_loops(f, v.shape[0])
        if len(loops) < 2 and (glottis is None or lips is None):
            raise FormatError("cannot find glottis and lips openings; pass glottis= and lips= points", path)
        cents = np.array([v[lp].mean(axis=0) for lp in loops])
        if glottis is None:
            low = cents[:, 2] < cents[:, 2].min() + 0.005
            cand = np.nonzero(low)[0]
            glottis = cents[cand[np.argmin(np.abs(cents[cand, 0]))]]
        if lips is None:
            lips = cents[np.argmax(cents[:, 1])]
    return Airway(v, f, np.asarray(glottis, dtype=float), np.asarray(lips, dtype=float))


# -- built-in airway -------------------------------------------------------------------------------
def default_centre_line(n: int = 200, *, glottis: tuple[float, float, float] = (0.0, -0.125, 0.045),
                        pharynx: float = 0.065, bend_radius: float = 0.025, oral: float = 0.065) -> np.ndarray:
    """(n, 3) float m: vertical pharynx from ``glottis`` up (+z), a quarter bend forward (+y), then the
    oral cavity to the lips; 0.065 + 0.039 + 0.065 = 0.169 m by default."""
    g = np.asarray(glottis, dtype=float)
    arc = 0.5 * np.pi * bend_radius
    total = pharynx + arc + oral
    s = np.linspace(0.0, total, n)
    pts = np.empty((n, 3))
    pts[:, 0] = g[0]
    for i, si in enumerate(s):
        if si <= pharynx:
            pts[i, 1:] = g[1], g[2] + si
        elif si <= pharynx + arc:
            phi = (si - pharynx) / bend_radius
            pts[i, 1:] = g[1] + bend_radius * (1 - np.cos(phi)), g[2] + pharynx + bend_radius * np.sin(phi)
        else:
            pts[i, 1:] = g[1] + bend_radius + (si - pharynx - arc), g[2] + pharynx + bend_radius
    return pts


def _neutral_area(s: np.ndarray) -> np.ndarray:
    """Neutral-vowel areas (m^2) along arc length ``s`` (m) from the glottis."""
    return (1.5 + 2.0 * np.clip(s / 0.03, 0, 1) - 0.5 * np.exp(-(((s - 0.12) / 0.02) ** 2))) * 1e-4


def tube_surface(centre: np.ndarray, area: np.ndarray, aspect: np.ndarray | float = 1.4,
                 n_around: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Open tube surface around ``centre`` (k, 3) m with elliptic sections of ``area`` (k,) m^2, the
    long axis (``aspect`` x the short one) left-right (x). Returns ``(vertices (k n_around, 3), faces)``,
    faces outward."""
    centre = np.asarray(centre, dtype=float)
    k = centre.shape[0]
    t, _, _ = transported_frames(centre)
    lateral = np.array([1.0, 0.0, 0.0])
    nn = np.cross(t, lateral)
    nn /= np.linalg.norm(nn, axis=1, keepdims=True)
    ratio = np.broadcast_to(np.asarray(aspect, dtype=float), (k,))
    bsemi = np.sqrt(np.asarray(area) / (np.pi * ratio))
    asemi = ratio * bsemi
    th = 2 * np.pi * np.arange(n_around) / n_around
    verts = (centre[:, None, :] + asemi[:, None, None] * np.cos(th)[None, :, None] * lateral[None, None, :]
             + bsemi[:, None, None] * np.sin(th)[None, :, None] * nn[:, None, :]).reshape(-1, 3)
    i = np.arange(k - 1)[:, None] * n_around
    j = np.arange(n_around)[None, :]
    a0 = i + j
    a1 = i + (j + 1) % n_around
    faces = np.concatenate([np.stack([a0, a1, a1 + n_around], -1).reshape(-1, 3),
                            np.stack([a0, a1 + n_around, a0 + n_around], -1).reshape(-1, 3)])
    cen = verts[faces].mean(axis=1)
    nrm = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    ring = faces[:, 0] // n_around
    if np.mean(np.einsum("ij,ij->i", nrm, cen - centre[ring])) < 0:
        faces = faces[:, [0, 2, 1]]
    return verts, faces.astype(np.int64)


def default_airway(n_rings: int = 80, n_around: int = 24, area_function: AreaFunction | None = None,
                   centre: np.ndarray | None = None,
                   aspect: float | Callable[[np.ndarray], np.ndarray] = 1.4) -> Airway:
    """A procedural vocal tract (open tube surface, glottis to lips) in RAS+ metres.

    Default centre line: :func:`default_centre_line` (about 17 cm, placed where the ArtiSynth airway lies
    after its RAS mapping); ``centre`` (k, 3) gives another one. Cross-sections are ellipses, ``aspect``
    times wider left-right than front-back, with the areas of ``area_function`` (default a neutral
    vowel, 1.5 cm^2 larynx widening to 3-4 cm^2); ``aspect`` may be a function of arc length (m).
    """
    line = default_centre_line(n_rings) if centre is None else _resample_polyline(np.asarray(centre, float), n_rings)
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if area_function is None:
        area = _neutral_area(s)
    else:
        c = area_function.centres * (s[-1] / area_function.length)
        area = np.interp(s, c, np.maximum(area_function.static_areas(), MIN_AREA))
    asp = aspect(s) if callable(aspect) else aspect
    verts, faces = tube_surface(line, area, asp, n_around)
    return Airway(verts, faces, line[0].copy(), line[-1].copy())


def airway_for_model(model, *, length: float = 0.17, n_rings: int = 80, n_around: int = 24) -> Airway:
    """The built-in airway fitted to a tongue-jaw model (e.g. ``workbench.anatomy.generic.default_model()``).

    The centre line (a smooth curve through control points) runs up the pharynx 8 mm behind the tongue
    base (mid-sagittal nodes), over the dorsum 6 mm above its highest point, and out between the incisors (landmarks
    ``upper_incisor`` / ``lower_incisor`` when present) to 1 cm in front of them; the glottis is placed
    so that the line is ``length`` long. Sections are neutral-vowel areas, round-ish in the pharynx
    (aspect 1.4) and flat in the mouth (aspect 3).
    """
    from scipy.interpolate import CubicSpline

    nodes = np.asarray(model.mesh.nodes, dtype=float)
    mid = np.abs(nodes[:, 0]) < 0.1 * (nodes[:, 0].max() - nodes[:, 0].min())
    y_back = float(nodes[mid, 1].min()) - 0.008
    z_top = float(nodes[mid, 2].max()) + 0.006
    marks = getattr(model, "landmarks", {}) or {}
    if "upper_incisor" in marks and "lower_incisor" in marks:
        inc = 0.5 * (np.asarray(marks["upper_incisor"][1]) + np.asarray(marks["lower_incisor"][1]))
    else:
        tip = nodes[np.argmax(nodes[:, 1])]
        inc = np.array([0.0, tip[1] + 0.005, tip[2] + 0.005])
    y_front, z_front = float(inc[1]), float(inc[2])
    ctrl_upper = np.array([
        [0.0, y_back, z_top - 0.035],
        [0.0, y_back + 0.006, z_top - 0.008],
        [0.0, 0.5 * (y_back + y_front) - 0.015, z_top],
        [0.0, y_front - 0.015, 0.5 * (z_top + z_front) + 0.003],
        [0.0, y_front, z_front],
        [0.0, y_front + 0.01, z_front],
    ])

    def curve(z_glottis: float) -> np.ndarray:
        pts = np.vstack([[0.0, y_back, z_glottis], ctrl_upper])
        u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        spline = CubicSpline(u, pts, bc_type="natural")
        return spline(np.linspace(0, u[-1], 400))

    def excess(z_glottis: float) -> float:
        c = curve(z_glottis)
        return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum() - length)

    from scipy.optimize import brentq

    z_hi = z_top - 0.045
    z_lo = z_hi - 0.2
    if excess(z_hi) > 0:
        raise InputError(f"the model's mouth needs a tract longer than {length} m", "length")
    z_g = brentq(excess, z_lo, z_hi, xtol=1e-6)
    line = curve(z_g)
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s_all = np.concatenate([[0.0], np.cumsum(seg)])
    s_bend = float(s_all[np.argmin(np.abs(line[:, 2] - z_top))])

    def aspect(s: np.ndarray) -> np.ndarray:
        return 1.4 + 1.6 / (1.0 + np.exp(-(s - s_bend) / 0.01))

    return default_airway(n_rings, n_around, centre=line, aspect=aspect)


def attach_airway(model, airway: Airway, *, falloff: float = 0.004, k: int = 32):
    """Skin (:class:`workbench.acoustics.skin.Skin`) of ``airway`` to the model's tongue nodes and rigid
    bodies, plus a fixed frame for the posterior pharyngeal wall (the airway vertices behind the centre
    line in the pharynx). Frames are in the order of ``model.bodies`` followed by ``"pharynx_wall"``;
    their rest poses are identities (the bodies' rest positions define the frame)."""
    from workbench.acoustics.skin import Skin

    v = airway.vertices
    # posterior pharyngeal wall: vertices behind the glottis point, below the lowest tongue-dorsum height
    z_mid = 0.5 * (airway.glottis[2] + airway.lips[2])
    wall = v[(v[:, 1] < airway.glottis[1]) & (v[:, 2] < z_mid)]
    if wall.shape[0] == 0:
        wall = airway.glottis[None, :]
    surfaces = [np.asarray(b.vertices, dtype=float) for b in model.bodies] + [wall]
    frames = np.repeat(np.eye(4)[None], len(surfaces), axis=0)
    return Skin.attach(v, airway.faces, points=np.asarray(model.mesh.nodes, dtype=float), frames=frames,
                       frame_surfaces=surfaces, k=k, falloff=falloff)


# -- sections ----------------------------------------------------------------------------------------
def surface_index(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Face centroids (t, 3) and bounding radii (t,) used to find the faces a plane can cut."""
    p = vertices[faces]
    cent = p.mean(axis=1)
    rad = np.linalg.norm(p - cent[:, None, :], axis=2).max(axis=1) * (1 + 1e-9)
    return cent, rad


def plane_section(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray, normal: np.ndarray,
                  *, max_distance: float | None = None,
                  index: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[float, np.ndarray]:
    """Area (m^2) and centroid (3,) of the cross-section loop of the surface by the plane through
    ``origin`` with ``normal``: the loop enclosing ``origin`` (else the nearest). Open chains (at mesh
    openings) are closed by a straight segment. ``max_distance`` ignores triangles farther away; ``index`` = :func:`surface_index` (computed if None)."""
    nrm = np.asarray(normal, dtype=float)
    nrm = nrm / np.linalg.norm(nrm)
    o = np.asarray(origin, dtype=float)
    if index is None:
        index = surface_index(vertices, faces)
    cent, rad = index
    rel = cent - o
    cand = np.abs(rel @ nrm) <= rad
    if max_distance is not None:
        cand &= np.einsum("ij,ij->i", rel, rel) < max_distance**2
    cand_faces = faces[cand]
    s_f = (vertices[cand_faces] - o) @ nrm
    pos = s_f > 0
    crossing = pos.any(axis=1) & (~pos).any(axis=1)
    faces = cand_faces
    fc = faces[crossing]
    if fc.shape[0] == 0:
        return 0.0, o.copy()
    sc = s_f[crossing]
    # the two crossing edges of each triangle, as sorted vertex-id pairs
    edges = np.stack([fc[:, [0, 1]], fc[:, [1, 2]], fc[:, [2, 0]]], axis=1)  # (m, 3, 2)
    es = np.stack([sc[:, [0, 1]], sc[:, [1, 2]], sc[:, [2, 0]]], axis=1)
    cut = (es[..., 0] > 0) != (es[..., 1] > 0)  # (m, 3), exactly two per row
    sel = np.nonzero(cut)
    e_pairs = edges[sel].reshape(-1, 2, 2)
    s_pairs = es[sel].reshape(-1, 2, 2)
    keys = np.sort(e_pairs, axis=2)
    wgt = s_pairs[..., 0] / (s_pairs[..., 0] - s_pairs[..., 1])
    pts = vertices[e_pairs[..., 0]] + wgt[..., None] * (vertices[e_pairs[..., 1]] - vertices[e_pairs[..., 0]])
    flat = keys.reshape(-1, 2)
    uniq, inv = np.unique(flat, axis=0, return_inverse=True)
    inv = inv.reshape(-1, 2)
    node_pts = np.zeros((uniq.shape[0], 3))
    node_pts[inv.ravel()] = pts.reshape(-1, 3)
    m = uniq.shape[0]
    g = sp.coo_matrix((np.ones(inv.shape[0]), (inv[:, 0], inv[:, 1])), shape=(m, m))
    g = g + g.T
    ncomp, lab = connected_components(g, directed=False)
    # in-plane basis
    ref = np.array([1.0, 0.0, 0.0]) if abs(nrm[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - nrm * (ref @ nrm)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(nrm, e1)
    adj = g.tocsr()
    best: tuple[float, float, np.ndarray] | None = None  # (score, area, centroid)
    for comp in range(ncomp):
        members = np.nonzero(lab == comp)[0]
        if members.size < 3:
            continue
        deg = np.diff(adj.indptr)[members]
        start = members[np.argmin(deg)] if np.any(deg == 1) else members[0]
        order = [int(start)]
        seen = {int(start)}
        cur = int(start)
        while True:
            nbrs = adj.indices[adj.indptr[cur]:adj.indptr[cur + 1]]
            nxt = [int(x) for x in nbrs if int(x) not in seen]
            if not nxt:
                break
            cur = nxt[0]
            seen.add(cur)
            order.append(cur)
        poly = node_pts[order] - o
        x, y = poly @ e1, poly @ e2
        cross = x * np.roll(y, -1) - np.roll(x, -1) * y
        area = 0.5 * cross.sum()
        if abs(area) < 1e-14:
            continue
        cx = ((x + np.roll(x, -1)) * cross).sum() / (6 * area)
        cy = ((y + np.roll(y, -1)) * cross).sum() / (6 * area)
        # winding number of the origin (0, 0)
        ang = np.arctan2(y, x)
        wind = abs(np.sum(np.angle(np.exp(1j * (np.roll(ang, -1) - ang))))) / (2 * np.pi)
        inside = wind > 0.5
        dist = float(np.hypot(cx, cy))
        score = (0.0 if inside else 1.0) + dist * (1e-3 if inside else 1.0)
        if best is None or score < best[0]:
            best = (score, abs(area), o + cx * e1 + cy * e2)
    if best is None:
        return 0.0, o.copy()
    return best[1], best[2]


def _resample_polyline(pts: np.ndarray, n: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(t, s, pts[:, j]) for j in range(3)])


def _surface_path(airway: Airway) -> np.ndarray:
    v, f = airway.vertices, airway.faces
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    w = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    n = v.shape[0]
    g = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    g = g.maximum(g.T)
    i0 = int(np.argmin(np.linalg.norm(v - airway.glottis, axis=1)))
    i1 = int(np.argmin(np.linalg.norm(v - airway.lips, axis=1)))
    dist, pred = dijkstra(g, indices=i0, return_predecessors=True)
    if not np.isfinite(dist[i1]):
        raise ConvergenceError("the glottis and lips are not connected on the airway surface")
    path = [i1]
    while path[-1] != i0:
        path.append(int(pred[path[-1]]))
    pts = v[path[::-1]]
    return np.vstack([airway.glottis, pts, airway.lips])


def centre_line(airway: Airway, *, n_points: int = 60, iterations: int = 8, smoothing: float = 0.5) -> np.ndarray:
    """(n_points, 3) float m: centre line from glottis to lips (see the module docstring)."""
    line = _resample_polyline(_surface_path(airway), n_points)
    scale = float(np.linalg.norm(airway.lips - airway.glottis))
    index = surface_index(airway.vertices, airway.faces)
    for _ in range(iterations):
        t, _, _ = transported_frames(line)
        new = line.copy()
        for i in range(1, n_points - 1):
            area, cen = plane_section(airway.vertices, airway.faces, line[i], t[i], max_distance=0.5 * scale,
                                      index=index)
            if area > 0:
                new[i] = cen
        new[1:-1] = (1 - smoothing) * new[1:-1] + smoothing * 0.5 * (new[:-2] + new[2:])
        new[0], new[-1] = airway.glottis, airway.lips
        line = _resample_polyline(new, n_points)
    return line


def _gaussian_kernel(s: np.ndarray, sigma: float) -> np.ndarray:
    ker = np.exp(-0.5 * ((s[:, None] - s[None, :]) / sigma) ** 2)
    return ker / ker.sum(axis=1, keepdims=True)


def smooth_polyline(pts: np.ndarray, sigma: float = 0.008, n: int = 200) -> np.ndarray:
    """(n, 3) float: ``pts`` resampled to n points and Gaussian-smoothed over arc length (``sigma`` m),
    end points kept."""
    dense = _resample_polyline(np.asarray(pts, dtype=float), n)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    out = _gaussian_kernel(s, sigma) @ dense
    out[0], out[-1] = dense[0], dense[-1]
    return out


def polyline_curvature(pts: np.ndarray) -> np.ndarray:
    """(k,) float 1/m: discrete curvature |dT/ds| of a polyline (k, 3)."""
    d1 = np.gradient(pts, axis=0)
    ds = np.linalg.norm(d1, axis=1)
    t = d1 / ds[:, None]
    dt = np.gradient(t, axis=0)
    return np.linalg.norm(dt, axis=1) / ds


def area_function_from_airway(airway: Airway, *, n_planes: int = 20, line: np.ndarray | None = None,
                              **centre_options) -> tuple[AreaFunction, np.ndarray, np.ndarray]:
    """Area function from ``n_planes`` cross-sections normal to the centre line, glottis to lips.

    Returns ``(area_function, plane_origins (n_planes, 3) m, plane_normals (n_planes, 3))``; the first
    and last planes are moved 2 % of the length inside the tract so they cut the walls.
    """
    if n_planes < 3:
        raise InputError("must be >= 3", "n_planes")
    cl = centre_line(airway, **centre_options) if line is None else np.asarray(line, dtype=float)
    dense = _resample_polyline(cl, 400)
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    stations = np.linspace(0.02 * s[-1], 0.98 * s[-1], n_planes)
    t, _, _ = transported_frames(dense)
    ker = _gaussian_kernel(s, 0.008)  # smooth over about 2 cm before differentiating twice
    kap = polyline_curvature(ker @ dense)
    origins = np.column_stack([np.interp(stations, s, dense[:, j]) for j in range(3)])
    normals = np.column_stack([np.interp(stations, s, t[:, j]) for j in range(3)])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    areas = np.empty(n_planes)
    scale = float(s[-1])
    index = surface_index(airway.vertices, airway.faces)
    for i in range(n_planes):
        areas[i], _ = plane_section(airway.vertices, airway.faces, origins[i], normals[i], max_distance=0.4 * scale,
                                    index=index)
    if np.any(areas <= 0):
        bad = np.nonzero(areas <= 0)[0].tolist()
        log.warning("planes %s did not cut a closed section; areas interpolated", bad)
        good = areas > 0
        if good.sum() < 2:
            raise ConvergenceError("fewer than two planes cut the airway; check the glottis and lips points")
        areas[~good] = np.interp(stations[~good], stations[good], areas[good])
    kap = ker @ kap
    curv = np.interp(stations, s, kap)
    positions = stations - stations[0]
    # extend the ends to the full centre-line length
    positions = positions * (s[-1] / positions[-1])
    return from_samples(positions, areas, curvature=curv, name="airway"), origins, normals


def skinned_area_functions(airway: Airway, frames_vertices: list[np.ndarray], times: np.ndarray, *,
                           n_planes: int = 20) -> AreaFunction:
    """Time-varying area function from deformed airway vertex sets (one (n, 3) array per time); the
    centre line is refitted for each frame, section lengths are those of the first frame."""
    if len(frames_vertices) != len(times) or len(times) < 1:
        raise InputError("one vertex set per time", "frames_vertices")
    areas = []
    first = None
    for verts in frames_vertices:
        aw = Airway(np.asarray(verts, dtype=float), airway.faces, airway.glottis, airway.lips)
        af, _, _ = area_function_from_airway(aw, n_planes=n_planes)
        first = first or af
        areas.append(af.areas)
    assert first is not None
    if len(times) == 1:
        return first
    return AreaFunction(first.lengths, np.array(areas), np.asarray(times, dtype=float), first.curvature, "airway")
