"""The airway of every cine frame: its centre line, area function, formants, and the utterance's audio.

Issue #28, item 5. The same steps run on two inputs per frame, so that the image result is compared with
the truth by the same measure:

* **image**: the frame's cine stack (sagittal, 1.875 mm in-plane, 6 mm slices) resampled trilinearly onto
  the cine's fine isotropic grid, thresholded at :data:`THRESHOLD_FRACTION` of the level half-way between
  air and soft tissue (:func:`workbench.imaging.airway.air_threshold`); its section areas sum the air
  fraction of the voxels (:func:`air_fraction`, against the nearest pure tissue) over the section grown by
  the blur's reach (:data:`PV_REACH` voxel sizes of the stack along each axis,
  :func:`partial_volume_reach`), so that the thick slices' partial volume is counted rather than cut at a
  threshold;
* **truth**: the frame's truth label map (label 5, air) on that grid; its areas are the label's air.

For each: air voxels (:func:`air_mask`), the geodesic path from the lowest air voxel (the glottis end;
the grid cuts the pharynx there) to the most anterior one (the lips) through the air
(:func:`workbench.imaging.airway.segment_tract`, which also keeps the tract between them), the path
smoothed (Gaussian over arc length) and moved to the centroids of the air's sections normal to it
(:func:`refine_centre_line`) into the centre line, then ``n_stations`` planes normal to it
(:func:`section_planes`): the area of each is the air sampled on the plane (0.5 mm grid, trilinear, the
part connected to the centre line within the plane's own slab of the tract only, :func:`plane_sections`),
glottis first (:func:`area_function_of_mask`). The formants F1-F3 of each frame
are the lossy chain-matrix transfer function's peaks of its area function
(:func:`workbench.acoustics.chain.lossy_resonances`). The audio is the time-domain synthesis
(:func:`workbench.acoustics.timedomain.simulate`, two-mass glottis) of the area functions over time,
each resampled to the same number of sections.

What the image side borrows from the truth: nothing but the grid (the extent of the cine's fine label
grid, which cuts the airway at the same height for both) and the cine's frame times.
Lengths in mm for images and masks, SI (m, m^2, Hz) for the acoustics.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage as ndi

from workbench.errors import InputError
from workbench.imaging.volume import Volume
from workbench.types import FloatArray

AIR_LABEL = 5
#: planes of the area function along the centre line
N_STATIONS = 40
#: sections of the time-varying area function of the audio
N_SECTIONS = 36
#: sampling step (mm) and radius (mm) of a section plane
PLANE_STEP_MM = 0.5
PLANE_RADIUS_MM = 35.0
#: the end planes lie this far (mm) inside the centre line's ends
END_INSET_MM = 2.0
#: centre-line refinement: passes, and the spacing (mm) of its section planes
REFINE_ITERATIONS = 3
REFINE_SPACING_MM = 2.0
#: Gaussian smoothing (mm) of the geodesic path into the centre line
LINE_SIGMA_MM = 6.0
#: pure tissue lies this far (mm) from the air (beyond the thick slices' partial volume), when the image's
#: voxel size is not given
TISSUE_MM = 7.0
#: an image section is grown by this much (mm) to take in its partial-volume rim (idem)
GROW_MM = 3.0
#: the reach of the image's blur from the air, in voxel sizes of the acquired image along each axis: a
#: voxel of size h averages over h and trilinear resampling spreads it over h more, so the air's partial
#: volume ends 1.5 h beyond it (9 mm across 6 mm slices, 2.8 mm in a 1.875 mm plane). The image's areas sum
#: the air fraction over the section's part of this reach, and pure tissue lies beyond it
PV_REACH = 1.5
#: the image's air threshold as a fraction of :func:`workbench.imaging.airway.air_threshold` (half-way
#: between air and soft tissue): the darker tissues (tongue, bone) border the air too. Chosen with
#: GROW_MM on frames 0 and 16 of the seed-0 cine (F1 error 0-1 % there, against 8-17 % at 1.0)
THRESHOLD_FRACTION = 0.3
#: margin (mm) kept around the air when the grid is cropped
CROP_MM = 15.0
#: an end point is the centroid of the air within this distance (mm) of the extreme (lowest, most anterior)
END_SLAB_MM = 1.0


@dataclass(frozen=True, eq=False)
class FrameAirway:
    """One frame's airway.

    line: (k, 3) float mm, centre line glottis to lips; stations: (n,) float mm, arc length of the planes;
    areas: (n,) float mm^2; formants: (3,) float Hz (F1-F3); volume_mm3: air voxels of the tract x voxel
    volume; threshold: intensity used (image) or 0.5 (mask); tract: (I, J, K) bool, the tract's voxels on
    the grid (the cine's whole fine grid for :func:`image_airway` and :func:`truth_airway`; None once
    dropped).
    """

    line: FloatArray
    stations: FloatArray
    areas: FloatArray
    formants: FloatArray
    volume_mm3: float
    threshold: float
    tract: np.ndarray | None = None

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(np.diff(self.line, axis=0), axis=1).sum())

    def area_function(self) -> Any:
        """The :class:`~workbench.acoustics.area.AreaFunction` (m, m^2) of the stations."""
        from workbench.acoustics.area import from_samples

        return from_samples(self.stations * 1e-3, np.maximum(self.areas, 1.0) * 1e-6, name="cine frame")


def resample_to(stack: Volume, affine: np.ndarray, shape: tuple[int, int, int]) -> Volume:
    """The stack (any grid) sampled trilinearly at the voxel centres of the grid ``affine``/``shape``
    (edge values outside)."""
    ijk = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), axis=0).reshape(3, -1).astype(float)
    world = (affine[:3, :3] @ ijk).T + affine[:3, 3]
    src = np.linalg.inv(stack.affine)
    sijk = world @ src[:3, :3].T + src[:3, 3]
    data = ndi.map_coordinates(np.asarray(stack.data, dtype=np.float32), sijk.T, order=1, mode="nearest")
    return Volume(data.reshape(shape).astype(np.float32), np.asarray(affine, dtype=float).copy(),
                  {"kind": "resampled cine stack"})


def air_mask(volume: Volume, threshold: float) -> np.ndarray:
    """(I, J, K) bool: voxels darker than ``threshold``, their largest 26-connected component."""
    air = np.asarray(volume.data) < threshold
    lab, n = ndi.label(air, structure=np.ones((3, 3, 3)))
    if n == 0:
        raise InputError("no air in the volume", "airway")
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    return np.asarray(lab == int(np.argmax(sizes)))


def _ends(volume: Volume, mask: np.ndarray, slab_mm: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(glottis, lips) (3,) mm: the centroids of the lowest (min z) and of the most anterior (max y) air
    voxels of ``mask``, those within ``slab_mm`` (default :data:`END_SLAB_MM`) of the extreme: the middle of
    each opening rather than its few outermost voxels."""
    slab = END_SLAB_MM if slab_mm is None else float(slab_mm)
    ijk = np.argwhere(mask).astype(float)
    w = volume.voxel_to_world(ijk)
    low = w[:, 2] <= w[:, 2].min() + slab
    glottis = w[low].mean(axis=0)
    front = w[:, 1] >= w[:, 1].max() - slab
    lips = w[front].mean(axis=0)
    return glottis, lips


def centre_line(path: np.ndarray, sigma_mm: float = LINE_SIGMA_MM, n: int = 120) -> FloatArray:
    """(n, 3) mm: the geodesic ``path`` (k, 3) mm resampled and Gaussian-smoothed over arc length."""
    from workbench.acoustics.airway import smooth_polyline

    return np.asarray(smooth_polyline(np.asarray(path, dtype=float) * 1e-3, sigma_mm * 1e-3, n) * 1e3)


def section_planes(line: np.ndarray, n_stations: int = N_STATIONS, inset_mm: float = END_INSET_MM
                   ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Stations (n,) mm (arc length from the line's first point), their points (n, 3) mm and unit tangents
    (n, 3) of ``n_stations`` planes evenly spaced along ``line`` (k, 3) mm, the end ones ``inset_mm``
    inside its ends."""
    from workbench.acoustics.tubemesh import transported_frames

    line = np.asarray(line, dtype=float)
    s = _arc_length(line)
    if s[-1] <= 2.0 * inset_mm:
        raise InputError(f"the centre line is {s[-1]:.1f} mm long, too short for its end insets", "line")
    stations = np.linspace(inset_mm, s[-1] - inset_mm, n_stations)
    pts = np.column_stack([np.interp(stations, s, line[:, j]) for j in range(3)])
    t_all, _, _ = transported_frames(line)
    tan = np.column_stack([np.interp(stations, s, t_all[:, j]) for j in range(3)])
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    return stations, pts, tan


def _arc_length(line: np.ndarray) -> FloatArray:
    """(k,) mm: cumulative arc length of the polyline (k, 3), 0 at its first point."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])


def _plane_axes(t: np.ndarray) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors (3,) spanning the plane normal to the unit vector ``t`` (3,)."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = ref - t * (ref @ t)
    a /= np.linalg.norm(a)
    return a, np.cross(t, a)


def plane_sections(mask: np.ndarray, affine: np.ndarray, line: np.ndarray, stations: np.ndarray,
                   points: np.ndarray, tangents: np.ndarray, *, fraction: np.ndarray | None = None,
                   reach: np.ndarray | None = None, radius_mm: float = PLANE_RADIUS_MM,
                   step_mm: float = PLANE_STEP_MM, slab_mm: float | None = None
                   ) -> tuple[FloatArray, FloatArray]:
    """Areas (n,) mm^2 and centroids (n, 3) mm of the sections of the air ``mask`` (I, J, K) bool on
    ``affine`` by the planes through ``points`` (n, 3) mm normal to ``tangents`` (n, 3), at arc lengths
    ``stations`` (n,) mm along ``line`` (k, 3) mm.

    Each plane is sampled on a square grid (``step_mm``, within ``radius_mm``) by trilinear interpolation.
    Only the plane's own slab of the tract is kept: the samples whose nearest point of ``line`` lies within
    ``slab_mm`` (default: the stations' spacing) of the station along the line, so that at a bend a plane
    does not run on into another stretch of the tract, nor into a branch leaving along the line. The
    section is the 2D component of the mask (> 0.5) in the slab nearest the station's point; its centroid
    is the mask-weighted mean of its samples. Its area is the mask's sum over it times the sample area or,
    with ``fraction`` (I, J, K) float (the air fraction of every voxel), the sum of ``fraction`` over the
    2D component of ``reach`` (I, J, K) bool (> 0.5, in the slab) holding the section: the partial-volume
    rim round the air in which the fraction is counted. No section: area 0, centroid the station's point.
    """
    from scipy.spatial import cKDTree

    line = np.asarray(line, dtype=float)
    s_line = _arc_length(line)
    n_dense = max(int(np.ceil(s_line[-1] / (0.25 * step_mm))), 2)
    s_dense = np.linspace(0.0, s_line[-1], n_dense)
    dense = np.column_stack([np.interp(s_dense, s_line, line[:, j]) for j in range(3)])
    tree = cKDTree(dense)
    stations = np.asarray(stations, dtype=float)
    if slab_mm is None:
        slab_mm = float(np.median(np.diff(stations))) if stations.size > 1 else float(s_line[-1])
    g = np.arange(-radius_mm, radius_mm + 1e-9, step_mm)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    centre = len(g) // 2
    inv = np.linalg.inv(affine)
    field = mask.astype(np.float32)
    frac = None if fraction is None else np.asarray(fraction, dtype=np.float32)
    rfield = None if reach is None else np.asarray(reach, dtype=np.float32)
    areas = np.zeros(stations.size)
    cents = np.asarray(points, dtype=float).copy()
    cell = step_mm**2
    for i, (s_i, p, t) in enumerate(zip(stations, points, tangents, strict=True)):
        a, b = _plane_axes(np.asarray(t, dtype=float))
        world = p + uu[..., None] * a + vv[..., None] * b
        flat = world.reshape(-1, 3)
        ijk = (flat @ inv[:3, :3].T + inv[:3, 3]).T
        val = ndi.map_coordinates(field, ijk, order=1, mode="constant", cval=0.0).reshape(uu.shape)
        rv = None
        if frac is not None and rfield is not None:
            rv = ndi.map_coordinates(rfield, ijk, order=1, mode="constant", cval=0.0).reshape(uu.shape)
        cand = (val > 0.5) if rv is None else (val > 0.5) | (rv > 0.5)
        slab = np.zeros(uu.shape, dtype=bool)
        if cand.any():
            near_s = s_dense[tree.query(flat[cand.ravel()])[1]]
            slab[cand] = np.abs(near_s - s_i) <= slab_mm
        lab, n = ndi.label((val > 0.5) & slab)
        if n == 0:
            continue
        where = np.argwhere(lab > 0)
        pick = where[int(np.argmin(np.sum((where - centre) ** 2, axis=1)))]
        comp = lab == lab[pick[0], pick[1]]
        w = val[comp]
        cents[i] = (world[comp] * w[:, None]).sum(axis=0) / w.sum()
        if frac is None:
            areas[i] = float(w.sum() * cell)
            continue
        region = comp
        if rv is not None:
            rlab, _ = ndi.label(((rv > 0.5) & slab) | comp)
            region = rlab == rlab[pick[0], pick[1]]
        fv = ndi.map_coordinates(frac, ijk, order=1, mode="constant", cval=0.0).reshape(uu.shape)
        areas[i] = float(fv[region].sum() * cell)
    return areas, cents


def refine_centre_line(mask: np.ndarray, affine: np.ndarray, line: np.ndarray, *,
                       iterations: int = REFINE_ITERATIONS, spacing_mm: float = REFINE_SPACING_MM,
                       sigma_mm: float = LINE_SIGMA_MM, n: int = 120) -> FloatArray:
    """(n, 3) mm: ``line`` (k, 3) mm moved to the middle of the air ``mask`` (I, J, K) bool on ``affine``:
    ``iterations`` times, the centroids of the sections normal to the line every ``spacing_mm``
    (:func:`plane_sections`) become its inner points, the ends kept, and the result is smoothed
    (Gaussian over arc length, ``sigma_mm``). A geodesic path hugs the inner side of every bend; the planes
    normal to it cut the tube obliquely there, and the centroids pull it back to the middle."""
    from workbench.acoustics.airway import smooth_polyline

    cur = np.asarray(line, dtype=float)
    for _ in range(iterations):
        length = float(_arc_length(cur)[-1])
        k = max(int(round(length / spacing_mm)) + 1, 3)
        stations, pts, tan = section_planes(cur, k, inset_mm=0.0)
        areas, cents = plane_sections(mask, affine, cur, stations[1:-1], pts[1:-1], tan[1:-1])
        inner = np.where((areas > 0)[:, None], cents, pts[1:-1])
        new = np.vstack([cur[:1], inner, cur[-1:]])
        cur = np.asarray(smooth_polyline(new * 1e-3, sigma_mm * 1e-3, n) * 1e3)
    return cur


def area_function_of_mask(tract: np.ndarray, affine: np.ndarray, line: np.ndarray, n_stations: int = N_STATIONS,
                          fraction: np.ndarray | None = None, grow_mm: float = 0.0,
                          reach: np.ndarray | None = None) -> tuple[FloatArray, FloatArray]:
    """Stations (n,) mm (arc length from the glottis end, the end planes :data:`END_INSET_MM` inside the
    line's ends) and areas (n,) mm^2 of the air ``tract`` (I, J, K) bool on ``affine`` cut by ``n_stations``
    planes normal to ``line`` (k, 3) mm (:func:`plane_sections`, each plane's own slab of the tract). With
    ``fraction`` (I, J, K) float 0..1 the areas sum it over the component of ``reach`` holding each section
    or, without ``reach``, over the section grown by ``grow_mm``."""
    stations, pts, tan = section_planes(line, n_stations)
    if fraction is not None and reach is None and grow_mm > 0:
        reach = ndi.binary_dilation(tract, iterations=max(int(round(grow_mm / abs(affine[0, 0]))), 1))
    areas, _ = plane_sections(tract, affine, line, stations, pts, tan, fraction=fraction, reach=reach)
    return stations, areas


def partial_volume_reach(mask: np.ndarray, affine: np.ndarray, reach_mm: np.ndarray) -> np.ndarray:
    """(I, J, K) bool: the voxels of the grid ``affine`` within the ellipsoid of semi-axes ``reach_mm``
    (3,) mm (along the world axes) of some voxel of ``mask`` (I, J, K) bool: the air grown by the reach of
    the image's blur."""
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    scaled = spacing / np.maximum(np.abs(np.asarray(reach_mm, dtype=float)), 1e-9)
    return np.asarray(ndi.distance_transform_edt(~mask, sampling=scaled) <= 1.0)


def air_fraction(volume: Volume, mask: np.ndarray, tissue_mm: float | np.ndarray = TISSUE_MM, smooth_mm: float = 2.0,
                 clip_low: float = 0.0) -> FloatArray:
    """(I, J, K) float: the air fraction of every voxel, 1 - I / I_tissue, clipped to [``clip_low``, 1],
    with I_tissue the intensity of the nearest pure-tissue voxel, smoothed (Gaussian, ``smooth_mm``). Pure
    tissue is beyond the partial volume of the air ``mask``: farther than ``tissue_mm`` from it, a distance
    (mm) or (3,) ellipsoid semi-axes (mm, world axes) for an anisotropic blur (thick slices)."""
    spacing = np.linalg.norm(volume.affine[:3, :3], axis=0)
    data = np.asarray(volume.data, dtype=np.float32)
    support = np.broadcast_to(np.asarray(tissue_mm, dtype=float), (3,))
    far = ~partial_volume_reach(mask, volume.affine, support)
    # nearest pure-tissue voxel of every voxel
    _, near = ndi.distance_transform_edt(~far, sampling=spacing, return_indices=True)
    ref = data[near[0], near[1], near[2]]
    ref = ndi.gaussian_filter(ref, smooth_mm / spacing)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(ref > 0, 1.0 - data / ref, 0.0)
    return np.asarray(np.clip(frac, clip_low, 1.0), dtype=np.float32)


def frame_airway(volume: Volume, threshold: float, *, n_stations: int = N_STATIONS,
                 partial_volume: bool = False, voxel_mm: np.ndarray | None = None, refine: bool = True
                 ) -> FrameAirway:
    """The airway of one volume (intensities, air darker than ``threshold``; see the module docstring).

    The centre line is the geodesic path smoothed and then moved to the sections' centroids of all the
    air connected to the ends (:func:`refine_centre_line`, unless ``refine`` is False). Without
    ``partial_volume`` the areas are the sections of that air (a label map: exact air, no blur). With it
    (an image) they sum the air fraction (:func:`air_fraction`) over each section of the tract between the
    ends (:func:`workbench.imaging.airway.segment_tract`: the threshold's leaks into dark tissue beside
    the air end there as side branches) grown by the blur's reach, :data:`PV_REACH` voxel sizes
    ``voxel_mm`` (3,) mm of the acquired image along the world axes (:func:`partial_volume_reach`;
    without ``voxel_mm``, :data:`GROW_MM` and :data:`TISSUE_MM`)."""
    from workbench.acoustics.area import from_samples
    from workbench.acoustics.chain import lossy_resonances
    from workbench.imaging.airway import segment_tract

    mask = air_mask(volume, threshold)
    glottis, lips = _ends(volume, mask)
    seg = segment_tract(volume, lips, glottis, threshold=threshold)
    tract = np.asarray(seg.label.data) > 0
    air = np.asarray(seg.air)
    line = centre_line(seg.path)
    if refine:
        line = refine_centre_line(air, volume.affine, line)
    if not partial_volume:
        stations, areas = area_function_of_mask(air, volume.affine, line, n_stations)
    elif voxel_mm is not None:
        support = PV_REACH * np.asarray(voxel_mm, dtype=float)
        reach = partial_volume_reach(tract, volume.affine, support)
        frac = air_fraction(volume, tract, support)
        stations, areas = area_function_of_mask(tract, volume.affine, line, n_stations, frac, reach=reach)
    else:
        frac = air_fraction(volume, mask)
        stations, areas = area_function_of_mask(tract, volume.affine, line, n_stations, frac, GROW_MM)
    af = from_samples(stations * 1e-3, np.maximum(areas, 1.0) * 1e-6)
    formants = np.asarray(lossy_resonances(af, 3), dtype=float)
    vox = float(abs(np.linalg.det(volume.affine[:3, :3])))
    return FrameAirway(line, stations, areas, formants, float(tract.sum() * vox), float(threshold), tract)


def sub_grid(points: np.ndarray, affine: np.ndarray, shape: tuple[int, int, int], margin_mm: float
             ) -> tuple[np.ndarray, tuple[int, int, int]]:
    """Affine and shape of the part of the grid (``affine``, ``shape``) covering ``points`` (n, 3) mm with
    ``margin_mm`` around (the same voxels, cropped)."""
    inv = np.linalg.inv(affine)
    ijk = np.asarray(points, dtype=float) @ inv[:3, :3].T + inv[:3, 3]
    step = np.linalg.norm(affine[:3, :3], axis=0)
    lo = np.maximum(np.floor(ijk.min(axis=0) - margin_mm / step).astype(int), 0)
    hi = np.minimum(np.ceil(ijk.max(axis=0) + margin_mm / step).astype(int) + 1, np.asarray(shape))
    sub = np.asarray(affine, dtype=float).copy()
    sub[:3, 3] = affine[:3, :3] @ lo + affine[:3, 3]
    return sub, (int(hi[0] - lo[0]), int(hi[1] - lo[1]), int(hi[2] - lo[2]))


def image_airway(stack: Volume, grid_affine: np.ndarray, grid_shape: tuple[int, int, int],
                 threshold: float | None = None) -> FrameAirway:
    """The airway of a cine stack, on the fine grid (see the module docstring); the grid is cropped to
    the stack's air (with :data:`CROP_MM` around) first."""
    from workbench.imaging.airway import air_threshold

    thr = THRESHOLD_FRACTION * air_threshold(stack) if threshold is None else float(threshold)
    air = air_mask(stack, 0.5 * air_threshold(stack))
    voxel = np.abs(stack.affine[:3, :3]).sum(axis=1)
    margin = CROP_MM + PV_REACH * float(voxel.max())
    aff, shape = sub_grid(stack.voxel_to_world(np.argwhere(air).astype(float)), grid_affine, grid_shape, margin)
    vol = resample_to(stack, aff, shape)
    out = frame_airway(vol, thr, partial_volume=True, voxel_mm=voxel)
    return _on_grid(out, aff, grid_affine, grid_shape)


def truth_airway(labels: Volume) -> FrameAirway:
    """The airway of a truth label map (label :data:`AIR_LABEL`), the grid cropped as the image's."""
    air = np.asarray(labels.data) == AIR_LABEL
    if not air.any():
        raise InputError("the label map has no air", "labels")
    ijk = np.argwhere(air)
    lo = np.maximum(ijk.min(axis=0) - int(np.ceil(CROP_MM / abs(labels.affine[0, 0]))), 0)
    hi = np.minimum(ijk.max(axis=0) + int(np.ceil(CROP_MM / abs(labels.affine[0, 0]))) + 1, np.asarray(air.shape))
    sub = air[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    aff = np.asarray(labels.affine, dtype=float).copy()
    aff[:3, 3] = labels.affine[:3, :3] @ lo + labels.affine[:3, 3]
    data = np.where(sub, 0.0, 1.0).astype(np.float32)
    out = frame_airway(Volume(data, aff, {"kind": "truth air"}), 0.5)
    return _on_grid(out, aff, labels.affine, air.shape)  # type: ignore[arg-type]


def _on_grid(airway: FrameAirway, sub_affine: np.ndarray, affine: np.ndarray, shape: tuple[int, int, int]
             ) -> FrameAirway:
    """``airway`` with its tract mask (on the cropped grid ``sub_affine``) placed on the whole grid."""
    from dataclasses import replace

    if airway.tract is None:
        return airway
    step = np.linalg.norm(affine[:3, :3], axis=0)
    lo = np.rint((sub_affine[:3, 3] - affine[:3, 3]) / step).astype(int)
    full = np.zeros(shape, dtype=bool)
    n = airway.tract.shape
    full[lo[0]:lo[0] + n[0], lo[1]:lo[1] + n[1], lo[2]:lo[2] + n[2]] = airway.tract
    return replace(airway, tract=full)


def utterance_audio(airways: list[FrameAirway], times: np.ndarray, *, fs: int = 22050,
                    n_sections: int = N_SECTIONS) -> tuple[FloatArray, int]:
    """Audio (n,) float in [-1, 1] at ``fs`` Hz of the area functions over time (frame ``k`` at
    ``times[k]`` s): every frame's area function resampled to ``n_sections`` equal sections over its own
    length; the sections' lengths are the frames' mean (one tube, its areas moving)."""
    from workbench.acoustics.area import AreaFunction
    from workbench.acoustics.timedomain import simulate

    if len(airways) != len(times) or len(airways) < 1:
        raise InputError("one airway per frame time is needed", "airways")
    afs = [a.area_function().resample(n_sections) for a in airways]
    lengths = np.mean([af.lengths for af in afs], axis=0)
    areas = np.array([af.areas for af in afs])
    t = np.asarray(times, dtype=float)
    if len(afs) == 1:
        af = AreaFunction(lengths, areas[0])
        duration = 0.3
    else:
        af = AreaFunction(lengths, areas, times=t - t[0])
        duration = float(t[-1] - t[0])
    res = simulate(af, max(duration, 0.1), fs=fs)
    return np.asarray(res.audio, dtype=float), int(fs)


def formant_errors(image: FloatArray, truth: FloatArray) -> FloatArray:
    """(F, 3) float %: 100 (image - truth) / truth per frame and formant."""
    return np.asarray(100.0 * (np.asarray(image) - np.asarray(truth)) / np.asarray(truth))


def run_airways(frames: list[tuple[Volume, Volume]], grid: tuple[np.ndarray, tuple[int, int, int]],
                progress: Callable[[float, str], None] | None = None) -> tuple[list[FrameAirway], list[FrameAirway]]:
    """Image and truth airways of every frame ((stack, labels) pairs; ``grid`` the fine grid's affine
    and shape)."""
    report = progress or (lambda f, m: None)
    img, tru = [], []
    for k, (stack, labels) in enumerate(frames):
        img.append(image_airway(stack, *grid))
        tru.append(truth_airway(labels))
        report((k + 1) / len(frames), f"airway frame {k}")
    return img, tru
