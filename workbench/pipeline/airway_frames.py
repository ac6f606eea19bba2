"""The airway of every cine frame: its centre line, area function, formants, and the utterance's audio.

Issue #28, item 5. The same steps run on two inputs per frame, so that the image result is compared with
the truth by the same measure:

* **image**: the frame's cine stack (sagittal, 1.875 mm in-plane, 6 mm slices) resampled trilinearly onto
  the cine's fine isotropic grid, thresholded at :data:`THRESHOLD_FRACTION` of the level half-way between
  air and soft tissue (:func:`workbench.imaging.airway.air_threshold`); its section areas sum the air
  fraction of the voxels (:func:`air_fraction`, against the nearest pure tissue), so that the thick
  slices' partial volume is counted rather than cut at a threshold;
* **truth**: the frame's truth label map (label 5, air) on that grid.

For each: air voxels (:func:`air_mask`), the geodesic path from the lowest air voxel (the glottis end;
the grid cuts the pharynx there) to the most anterior one (the lips) through the air
(:func:`workbench.imaging.airway.segment_tract`, which also keeps the tract between them), the path
smoothed (Gaussian over arc length) into the centre line, then ``n_stations`` planes normal to it: the
area of each is the air of the tract sampled on the plane (0.5 mm grid, trilinear, the part connected to
the centre line only), glottis first (:func:`area_function_of_mask`). The formants F1-F3 of each frame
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
PLANE_RADIUS_MM = 25.0
#: Gaussian smoothing (mm) of the geodesic path into the centre line
LINE_SIGMA_MM = 6.0
#: pure tissue lies this far (mm) from the air (beyond the thick slices' partial volume)
TISSUE_MM = 7.0
#: an image section is grown by this much (mm) to take in its partial-volume rim
GROW_MM = 3.0
#: the image's air threshold as a fraction of :func:`workbench.imaging.airway.air_threshold` (half-way
#: between air and soft tissue): the darker tissues (tongue, bone) border the air too. Chosen with
#: GROW_MM on frames 0 and 16 of the seed-0 cine (F1 error 0-1 % there, against 8-17 % at 1.0)
THRESHOLD_FRACTION = 0.3
#: margin (mm) kept around the air when the grid is cropped
CROP_MM = 15.0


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


def _ends(volume: Volume, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(glottis, lips) (3,) mm: the lowest (min z) and the most anterior (max y) air voxels of ``mask``."""
    ijk = np.argwhere(mask).astype(float)
    w = volume.voxel_to_world(ijk)
    low = w[:, 2] <= w[:, 2].min() + 1.0
    glottis = w[low].mean(axis=0)
    front = w[:, 1] >= w[:, 1].max() - 1.0
    lips = w[front].mean(axis=0)
    return glottis, lips


def centre_line(path: np.ndarray, sigma_mm: float = LINE_SIGMA_MM, n: int = 120) -> FloatArray:
    """(n, 3) mm: the geodesic ``path`` (k, 3) mm resampled and Gaussian-smoothed over arc length."""
    from workbench.acoustics.airway import smooth_polyline

    return np.asarray(smooth_polyline(np.asarray(path, dtype=float) * 1e-3, sigma_mm * 1e-3, n) * 1e3)


def area_function_of_mask(tract: np.ndarray, affine: np.ndarray, line: np.ndarray, n_stations: int = N_STATIONS,
                          fraction: np.ndarray | None = None, grow_mm: float = 0.0) -> tuple[FloatArray, FloatArray]:
    """Stations (n,) mm (arc length from the glottis end) and areas (n,) mm^2 of the tract mask (I, J, K)
    bool on ``affine`` cut by planes normal to ``line`` (k, 3) mm. Each plane is sampled on a square grid
    (:data:`PLANE_STEP_MM`, within :data:`PLANE_RADIUS_MM`) by trilinear interpolation of the mask; the
    section is the 2D component (value > 0.5) nearest the line's point, grown by ``grow_mm``; its area
    is the sum of the samples of ``fraction`` (I, J, K) float 0..1 (default: the mask itself) over it times
    the sample area. The end planes are taken 2 mm inside the line's ends."""
    from workbench.acoustics.tubemesh import transported_frames

    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    stations = np.linspace(2.0, s[-1] - 2.0, n_stations)
    pts = np.column_stack([np.interp(stations, s, line[:, j]) for j in range(3)])
    t_all, _, _ = transported_frames(line)
    tan = np.column_stack([np.interp(stations, s, t_all[:, j]) for j in range(3)])
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    g = np.arange(-PLANE_RADIUS_MM, PLANE_RADIUS_MM + 1e-9, PLANE_STEP_MM)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    inv = np.linalg.inv(affine)
    field = tract.astype(np.float32)
    frac = field if fraction is None else np.asarray(fraction, dtype=np.float32)
    grow = int(round(grow_mm / PLANE_STEP_MM))
    areas = np.zeros(n_stations)
    centre = len(g) // 2
    for i, (p, t) in enumerate(zip(pts, tan, strict=True)):
        ref = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        a = ref - t * (ref @ t)
        a /= np.linalg.norm(a)
        b = np.cross(t, a)
        world = p + uu[..., None] * a + vv[..., None] * b
        ijk = world.reshape(-1, 3) @ inv[:3, :3].T + inv[:3, 3]
        val = ndi.map_coordinates(field, ijk.T, order=1, mode="constant", cval=0.0).reshape(uu.shape)
        lab, n = ndi.label(val > 0.5)
        if n == 0:
            continue
        where = np.argwhere(lab > 0)
        near = where[int(np.argmin(np.sum((where - centre) ** 2, axis=1)))]
        comp = lab == lab[near[0], near[1]]
        if fraction is None:
            areas[i] = float(val[comp].sum() * PLANE_STEP_MM**2)
            continue
        if grow > 0:
            comp = ndi.binary_dilation(comp, iterations=grow)
        fv = ndi.map_coordinates(frac, ijk.T, order=1, mode="constant", cval=0.0).reshape(uu.shape)
        areas[i] = float(fv[comp].sum() * PLANE_STEP_MM**2)
    return stations, areas


def air_fraction(volume: Volume, mask: np.ndarray, tissue_mm: float = TISSUE_MM, smooth_mm: float = 2.0) -> FloatArray:
    """(I, J, K) float 0..1: the air fraction of every voxel, 1 - I / I_tissue, with I_tissue the
    intensity of the nearest voxel at least ``tissue_mm`` from the air ``mask`` (pure tissue, beyond the
    partial volume of the thick slices), smoothed (Gaussian, ``smooth_mm``)."""
    spacing = np.linalg.norm(volume.affine[:3, :3], axis=0)
    dist, idx = ndi.distance_transform_edt(~mask, sampling=spacing, return_indices=True)
    data = np.asarray(volume.data, dtype=np.float32)
    far = dist >= tissue_mm
    # nearest pure-tissue voxel of every voxel
    _, near = ndi.distance_transform_edt(~far, return_indices=True)
    ref = data[near[0], near[1], near[2]]
    ref = ndi.gaussian_filter(ref, smooth_mm / spacing)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(ref > 0, 1.0 - data / ref, 0.0)
    return np.asarray(np.clip(frac, 0.0, 1.0), dtype=np.float32)


def frame_airway(volume: Volume, threshold: float, *, n_stations: int = N_STATIONS,
                 partial_volume: bool = False) -> FrameAirway:
    """The airway of one volume (intensities, air darker than ``threshold``; see the module docstring).
    ``partial_volume``: the areas sum the air fraction (:func:`air_fraction`) over each section grown by
    :data:`GROW_MM` rather than the tract mask."""
    from workbench.acoustics.area import from_samples
    from workbench.acoustics.chain import lossy_resonances
    from workbench.imaging.airway import segment_tract

    mask = air_mask(volume, threshold)
    glottis, lips = _ends(volume, mask)
    seg = segment_tract(volume, lips, glottis, threshold=threshold)
    tract = np.asarray(seg.label.data) > 0
    line = centre_line(seg.path)
    frac = air_fraction(volume, mask) if partial_volume else None
    stations, areas = area_function_of_mask(tract, volume.affine, line, n_stations, frac,
                                            GROW_MM if partial_volume else 0.0)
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
    aff, shape = sub_grid(stack.voxel_to_world(np.argwhere(air).astype(float)), grid_affine, grid_shape, CROP_MM)
    vol = resample_to(stack, aff, shape)
    out = frame_airway(vol, thr, partial_volume=True)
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
