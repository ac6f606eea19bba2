"""The vocal-tract airway of a CT or MRI volume by a plain threshold-plus-connectivity method.

Steps (all lengths in mm, world frame RAS+):

1. **Air.** Voxels darker than a threshold: by default half-way between the air level (the 2nd
   percentile of the volume) and the soft-tissue level (the histogram mode above that half of the range),
   which puts the wall at the half-maximum of the air-tissue edge.
2. **Inside the body.** Air that is not enclosed by tissue in its own axial slice (the air around the
   head, and the nostrils and lips where they open to it) is dropped: the body is the non-air set with its
   holes filled slice by slice.
3. **Connected to the seeds.** The 26-connected component holding the glottis seed (the seeds snap to
   the nearest air voxel of that set).
4. **The tract between the seeds.** Geodesic distances inside the component from each seed (glottis,
   optional via points, lips; Dijkstra over the 26-neighbour voxel graph, an edge costing its length in
   mm times 1 + darkness (I / threshold)^2 so that paths keep to the dark middle of the airway). For each
   leg between consecutive seeds, with ``d_a``, ``d_b`` the distances from its two seeds and
   ``L = d_a(b)``, the tract keeps the voxels with ``d_a + d_b <= L + detour``. A side branch (the nasal
   cavity and sinuses above an open velum, pockets by the teeth, streak artefacts) costs about twice its
   depth past the tract's wall in detour and falls off; the tract's own cross-sections stay.

:func:`label_surface` gives the tract's closed surface: the image's iso-surface at the threshold inside
the label (sub-voxel wall) or marching cubes of the label itself. :func:`open_tract_surface` cuts it by
planes normal to the geodesic path just inside the end seeds, so that the glottis and mouth openings are
clean planar rings, and returns the open airway surface the acoustics take
(:class:`workbench.acoustics.airway.Airway`, metres); :func:`tract_centre_line` its centre line.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
from scipy import ndimage as ndi
from scipy.sparse.csgraph import dijkstra

from workbench.errors import InputError
from workbench.imaging.volume import Volume

if TYPE_CHECKING:
    from workbench.acoustics.airway import Airway


@dataclass(frozen=True, eq=False)
class TractSegmentation:
    """The airway of one volume.

    label: uint8 Volume, 1 = tract air (same grid as the input). air: bool (I, J, K), every inside-body
    air voxel of the seeds' component (before the detour limit). path: (k, 3) float mm, the geodesic
    path glottis to lips through voxel centres. threshold: the intensity used. glottis, lips: (3,) float
    mm, the seeds after snapping to air. length_mm: geodesic length of the path.
    """

    label: Volume
    air: np.ndarray
    path: np.ndarray
    threshold: float
    glottis: np.ndarray
    lips: np.ndarray
    length_mm: float

    @property
    def volume_mm3(self) -> float:
        """Tract volume (mm^3): voxel count times voxel volume."""
        return float(self.label.data.astype(bool).sum() * abs(np.linalg.det(self.label.affine[:3, :3])))


def air_threshold(volume: Volume) -> float:
    """Half-way between the air level (2nd percentile) and the soft-tissue level (mode of the histogram
    above the middle of the air-to-99th-percentile range), in the volume's own units."""
    d = np.asarray(volume.data, dtype=float)
    lo, hi = np.percentile(d, [2.0, 99.0])
    if not hi > lo:
        raise InputError("the volume has no contrast (its 2nd and 99th percentiles are equal)", "volume")
    upper = d[(d > 0.5 * (lo + hi)) & (d <= hi)]
    counts, edges = np.histogram(upper, bins=64)
    k = int(np.argmax(counts))
    tissue = 0.5 * (edges[k] + edges[k + 1])
    return float(0.5 * (lo + tissue))


def inside_air(volume: Volume, threshold: float) -> np.ndarray:
    """(I, J, K) bool: voxels below ``threshold`` enclosed by tissue in their own axial slice."""
    data = np.asarray(volume.data, dtype=float)
    air = data < threshold
    axis = int(np.argmax(np.abs(volume.affine[2, :3])))  # the voxel axis closest to world z
    body = np.moveaxis(~air, axis, -1)
    filled = np.empty_like(body)
    for k in range(body.shape[-1]):
        filled[..., k] = ndi.binary_fill_holes(body[..., k])
    return air & np.moveaxis(filled, -1, axis)


def _voxel_graph(mask: np.ndarray, spacing: np.ndarray,
                 cost: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """26-neighbour graph (n, n) of the mask's voxels, each edge its length (mm) times the mean ``cost``
    (I, J, K) of its two voxels, and the voxel index (I, J, K) int map (-1 outside)."""
    ids = -np.ones(mask.shape, dtype=np.int64)
    where = np.nonzero(mask)
    ids[where] = np.arange(where[0].size)
    rows, cols, wts = [], [], []
    shape = np.array(mask.shape)
    pts = np.column_stack(where)
    for off in np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij")).reshape(3, -1).T:
        if not np.any(off) or tuple(off) < (0, 0, 0):
            continue
        q = pts + off
        ok = np.all((q >= 0) & (q < shape), axis=1)
        j = np.full(pts.shape[0], -1)
        j[ok] = ids[q[ok, 0], q[ok, 1], q[ok, 2]]
        good = j >= 0
        rows.append(np.nonzero(good)[0])
        cols.append(j[good])
        c = cost[pts[good, 0], pts[good, 1], pts[good, 2]] + cost[q[good, 0], q[good, 1], q[good, 2]]
        wts.append(0.5 * c * float(np.linalg.norm(off * spacing)))
    r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
    n = pts.shape[0]
    g = sp.coo_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))), shape=(n, n))
    return g.tocsr(), ids


def _snap(mask: np.ndarray, volume: Volume, point: np.ndarray, name: str, reach_mm: float) -> tuple[int, int, int]:
    """The mask voxel nearest the world point (mm); :class:`InputError` when none lies within reach."""
    ijk = np.column_stack(np.nonzero(mask))
    if ijk.shape[0] == 0:
        raise InputError("no air inside the body at this threshold", "threshold")
    world = volume.voxel_to_world(ijk)
    d = np.linalg.norm(world - np.asarray(point, dtype=float), axis=1)
    k = int(np.argmin(d))
    if d[k] > reach_mm:
        raise InputError(f"no air voxel within {reach_mm:g} mm of the {name} seed {np.round(point, 1).tolist()} mm "
                         f"(nearest {d[k]:.1f} mm away)", name)
    return int(ijk[k, 0]), int(ijk[k, 1]), int(ijk[k, 2])


def lowest_air_point(volume: Volume, air: np.ndarray) -> np.ndarray:
    """(3,) mm: a default glottis seed, the centroid of the most posterior blob of inside air in the
    lowest axial slice that has any (the airway enters the field of view from below behind the tongue)."""
    axis = int(np.argmax(np.abs(volume.affine[2, :3])))
    a = np.moveaxis(air, axis, -1)
    up = volume.affine[2, axis] > 0
    order = range(a.shape[-1]) if up else range(a.shape[-1] - 1, -1, -1)
    for k in order:
        if not a[..., k].any():
            continue
        blobs, n = ndi.label(a[..., k])
        best, best_y = None, np.inf
        for b in range(1, n + 1):
            ij = np.column_stack(np.nonzero(blobs == b))
            idx = np.zeros((ij.shape[0], 3))
            idx[:, [d for d in range(3) if d != axis]] = ij
            idx[:, axis] = k
            w = volume.voxel_to_world(idx).mean(axis=0)
            if w[1] < best_y:
                best, best_y = w, w[1]
        assert best is not None
        return best
    raise InputError("no air inside the body at this threshold", "threshold")


def segment_tract(volume: Volume, lips: np.ndarray, glottis: np.ndarray | None = None, *,
                  via: list[np.ndarray] | None = None, threshold: float | None = None, detour_mm: float = 12.0,
                  reach_mm: float = 10.0, darkness: float = 4.0) -> TractSegmentation:
    """The tract between the seeds (see the module docstring).

    ``lips``, ``glottis``: (3,) world points (mm) at the two ends of the tract (``glottis`` defaults to
    :func:`lowest_air_point`); ``via``: (3,) points the path must pass, in order from the glottis (each leg
    between consecutive seeds keeps its own voxels); ``threshold`` in the volume's units (default
    :func:`air_threshold`); ``detour_mm``: the longest detour a voxel of the tract may add to the geodesic
    of its leg; ``reach_mm``: how far a seed may lie from the nearest air voxel; ``darkness``: an edge
    costs its length times 1 + darkness (I / threshold)^2 (mean of its voxels, I clipped to [0, threshold]),
    so that paths keep to the dark middle of the airway rather than partial-volume rims and streaks.
    """
    if not (detour_mm > 0 and np.isfinite(detour_mm)):
        raise InputError(f"must be a positive length in mm, got {detour_mm}", "detour_mm")
    if not (darkness >= 0 and np.isfinite(darkness)):
        raise InputError(f"must be >= 0, got {darkness}", "darkness")
    thr = air_threshold(volume) if threshold is None else float(threshold)
    air = inside_air(volume, thr)
    g_pt = lowest_air_point(volume, air) if glottis is None else np.asarray(glottis, dtype=float)
    gi = _snap(air, volume, g_pt, "glottis", reach_mm)
    comp, _ = ndi.label(air, structure=np.ones((3, 3, 3)))
    mask = comp == comp[gi]
    names = ["glottis"] + [f"via {k + 1}" for k in range(len(via or []))] + ["lips"]
    seeds = [gi] + [_snap(mask, volume, np.asarray(p, dtype=float), n, reach_mm)
                    for p, n in zip([*(via or []), lips], names[1:], strict=True)]
    spacing = np.linalg.norm(volume.affine[:3, :3], axis=0)
    rel = np.clip(np.asarray(volume.data, dtype=float) / thr, 0.0, 1.0)
    graph, ids = _voxel_graph(mask, spacing, 1.0 + darkness * rel**2)
    nodes = [int(ids[s]) for s in seeds]
    dist, pred = dijkstra(graph, indices=nodes, return_predecessors=True)
    keep = np.zeros(graph.shape[0], dtype=bool)
    chain: list[int] = [nodes[0]]
    length = 0.0
    for a in range(len(nodes) - 1):
        leg = float(dist[a, nodes[a + 1]])
        if not np.isfinite(leg):
            raise InputError(f"the {names[a + 1]} seed is not connected to the {names[a]} seed through air",
                             names[a + 1])
        keep |= dist[a] + dist[a + 1] <= leg + detour_mm
        length += leg
        back = [nodes[a + 1]]
        while back[-1] != nodes[a]:
            back.append(int(pred[a, back[-1]]))
        chain.extend(back[::-1][1:])
    where = np.column_stack(np.nonzero(mask))
    data = np.zeros(mask.shape, dtype=np.uint8)
    sel = where[keep]
    data[sel[:, 0], sel[:, 1], sel[:, 2]] = 1
    path = volume.voxel_to_world(where[chain].astype(float))
    label = Volume(data, volume.affine.copy(), {"kind": "airway label", "threshold": thr})
    ends = volume.voxel_to_world(np.array([seeds[0], seeds[-1]], dtype=float))
    return TractSegmentation(label, mask, path, thr, ends[0], ends[1], float(np.sum(
        np.linalg.norm(np.diff(path, axis=0), axis=1))))


def staircase(ijk: np.ndarray) -> np.ndarray:
    """(m, 3) int: the voxels (k, 3) int of a 26-connected chain with, between two voxels that touch only at
    an edge or a corner, the voxels that step one axis at a time from the first to the second (so the
    chain is face-connected)."""
    ijk = np.asarray(ijk, dtype=np.int64)
    out = [ijk[:1]]
    for a, b in zip(ijk[:-1], ijk[1:], strict=True):
        cur = a.copy()
        for ax in np.nonzero(b != a)[0]:
            cur = cur.copy()
            cur[ax] = b[ax]
            out.append(cur[None])
    return np.unique(np.concatenate(out), axis=0)


def label_surface(label: Volume, image: Volume | None = None, threshold: float | None = None, *,
                  smoothing: int = 4, upsample: int = 2,
                  path: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Closed surface of a label's voxels, vertices (n, 3) float mm (world) and faces (t, 3) int64 outward.

    With ``image`` and ``threshold``: the iso-surface of the image at the threshold (the wall at the
    half-maximum of the air-tissue edge, to sub-voxel precision) inside the label grown by one voxel, the
    image raised to twice the threshold outside it and at air voxels the label left out (so side branches
    end where the label does),
    interpolated trilinearly on a grid ``upsample`` times finer. ``path`` (k, 3) mm, the geodesic through
    the tract: its voxels and their face-connected :func:`staircase` count as air (at half the threshold)
    so that a channel whose voxels touch only at edges stays one surface.
    Without: marching cubes at 0.5 of the mask. Then ``smoothing`` Taubin iterations; the largest
    connected piece is kept.
    """
    import trimesh
    from skimage.measure import marching_cubes

    mask = np.asarray(label.data) > 0
    if not mask.any():
        raise InputError("the label is empty", "label")
    if image is not None and threshold is not None:
        if image.shape != label.shape:
            raise InputError(f"image shape {image.shape} differs from the label's {label.shape}", "image")
        grown = ndi.binary_dilation(mask, structure=np.ones((3, 3, 3)))
        data = np.asarray(image.data, dtype=float)
        # outside the grown label, and air the label left out (side branches), count as tissue
        field = np.where(grown & (mask | (data >= threshold)), data, 2.0 * threshold)
        if path is not None:
            st = staircase(np.rint(label.world_to_voxel(np.asarray(path, dtype=float))).astype(np.int64))
            field[st[:, 0], st[:, 1], st[:, 2]] = np.minimum(field[st[:, 0], st[:, 1], st[:, 2]], 0.5 * threshold)
        field = np.pad(field, 1, constant_values=2.0 * threshold)
        # trilinear up-sampling joins voxels that touch at edges or corners (thin, oblique channels)
        # (n - 1) up + 1 samples per axis: the coarse samples are kept and the new ones lie on the lines
        # between them (a plain factor-up zoom would shift the samples off the coarse grid)
        fine = ndi.zoom(field, [((n - 1) * upsample + 1) / n for n in field.shape], order=1, grid_mode=False)
        verts, faces, _, _ = marching_cubes(-fine, -threshold)
        verts = verts * (np.array(field.shape) - 1) / (np.array(fine.shape) - 1)
    else:
        verts, faces, _, _ = marching_cubes(np.pad(mask, 1).astype(np.float32), 0.5)
    world = label.voxel_to_world(verts - 1.0)
    mesh = trimesh.Trimesh(world, faces, process=True)
    pieces = mesh.split(only_watertight=False)
    if len(pieces) > 1:
        mesh = max(pieces, key=lambda m: abs(m.volume))
    if mesh.volume < 0:
        mesh.invert()
    if smoothing > 0:
        trimesh.smoothing.filter_taubin(mesh, lamb=0.5, nu=0.53, iterations=smoothing)
    return np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64)


def _tangent(path: np.ndarray, at: float) -> tuple[np.ndarray, np.ndarray]:
    """Point and unit tangent (3,) of the polyline ``path`` (k, 3) at arc length ``at`` (negative: from
    the far end), the tangent from a chord of 10 mm about it."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = at if at >= 0 else s[-1] + at
    p = np.array([np.interp(t, s, path[:, j]) for j in range(3)])
    a = np.array([np.interp(max(t - 5.0, 0.0), s, path[:, j]) for j in range(3)])
    b = np.array([np.interp(min(t + 5.0, s[-1]), s, path[:, j]) for j in range(3)])
    d = b - a
    return p, d / np.linalg.norm(d)


def open_tract_surface(seg: TractSegmentation, image: Volume | None = None, *, inset_mm: float = 3.0,
                       smoothing: int = 4, radius_mm: float = 30.0) -> Airway:
    """The tract's open airway surface in metres (:class:`workbench.acoustics.airway.Airway`): the
    label's closed surface (:func:`label_surface`, the iso-surface of ``image`` when given) cut by the
    planes normal to the geodesic path ``inset_mm`` inside each end (within ``radius_mm`` of the path);
    the glottis and lips points are the centroids of the two cut rings."""
    from workbench.acoustics.airvolume import cut_airway, ordered_boundary_loops
    from workbench.acoustics.airway import Airway

    verts, faces = label_surface(seg.label, image, seg.threshold if image is not None else None,
                                 smoothing=smoothing, path=seg.path)
    g0, gn = _tangent(seg.path, inset_mm)
    l0, ln = _tangent(seg.path, -inset_mm)
    g0, l0 = g0 * 1e-3, l0 * 1e-3
    aw = Airway(verts * 1e-3, faces, seg.path[0] * 1e-3, seg.path[-1] * 1e-3)
    aw, _ = cut_airway(aw, g0, gn, radius=radius_mm * 1e-3, keep_point=l0)
    aw, _ = cut_airway(Airway(aw.vertices, aw.faces, g0, l0), l0, ln, radius=radius_mm * 1e-3, keep_point=g0)
    loops = ordered_boundary_loops(np.asarray(aw.faces))
    cents = np.array([aw.vertices[lp].mean(axis=0) for lp in loops])
    glottis = cents[int(np.argmin(np.linalg.norm(cents - g0, axis=1)))]
    lips = cents[int(np.argmin(np.linalg.norm(cents - l0, axis=1)))]
    return Airway(aw.vertices, aw.faces, glottis, lips)


def tract_centre_line(seg: TractSegmentation, airway: Airway, *, sigma_mm: float = 6.0, n_points: int = 60,
                      iterations: int = 3) -> np.ndarray:
    """(n_points, 3) float m: the centre line glottis to lips of the opened ``airway`` (metres): the
    geodesic path smoothed over arc length (Gaussian, ``sigma_mm``), then ``iterations`` times each inner
    station moved to the centroid of the airway's section by the plane normal to the line there
    (:func:`workbench.acoustics.airway.plane_section`, sections farther than 15 mm ignored) and smoothed
    again. The ends are the airway's glottis and lips points."""
    from workbench.acoustics.airway import plane_section, smooth_polyline, surface_index
    from workbench.acoustics.tubemesh import transported_frames

    pts = np.vstack([airway.glottis, seg.path[1:-1] * 1e-3, airway.lips])
    line = smooth_polyline(pts, sigma_mm * 1e-3, n_points)
    index = surface_index(airway.vertices, airway.faces)
    for _ in range(iterations):
        t, _, _ = transported_frames(line)
        new = line.copy()
        for i in range(1, n_points - 1):
            area, cen = plane_section(airway.vertices, airway.faces, line[i], t[i], max_distance=0.015, index=index)
            if area > 0 and np.linalg.norm(cen - line[i]) < 0.01:
                new[i] = cen
        new[0], new[-1] = airway.glottis, airway.lips
        line = smooth_polyline(new, sigma_mm * 1e-3, n_points)
    return line
