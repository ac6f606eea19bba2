"""Orthogonal slices (axial, coronal, sagittal) through any world point, with pixel <-> world mapping.

Slices are world-aligned planes (see ``workbench/CONVENTIONS.md``), whatever the volume's own axes:
an oblique or flipped volume is sampled on a world-aligned pixel grid. Orientation of the 2D image
``(rows, cols)``:

=========  ===========  ==========================  ==========================
axis       normal       rows run (top -> bottom)    columns run (left -> right)
=========  ===========  ==========================  ==========================
axial      +z (const z) anterior -> posterior (-y)  subject's right -> left (-x)
coronal    +y (const y) superior -> inferior (-z)   subject's right -> left (-x)
sagittal   +x (const x) superior -> inferior (-z)   anterior -> posterior (-y)
=========  ===========  ==========================  ==========================

The pixel size along each world axis is, by default, the spacing of the voxel axis most aligned
with it; the pixel grid spans the world bounding box of the voxel centres, so for a volume whose axes
are aligned with the world its pixel centres are voxel centres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.errors import InputError
from workbench.imaging.volume import Volume, sample_voxels
from workbench.imaging.window import apply_window, default_window
from workbench.types import BoolArray, FloatArray, IntArray, Points

__all__ = ["AXES", "Slice", "apply_window", "default_window", "extract_orthogonal", "extract_slice", "world_axis_spacing"]

#: Largest slice image extracted (pixels).
MAX_PIXELS = 16_000_000

#: axis name -> (normal world axis, unit step per row, unit step per column), world RAS+.
AXES: dict[str, tuple[int, tuple[float, float, float], tuple[float, float, float]]] = {
    "axial": (2, (0.0, -1.0, 0.0), (-1.0, 0.0, 0.0)),
    "coronal": (1, (0.0, 0.0, -1.0), (-1.0, 0.0, 0.0)),
    "sagittal": (0, (0.0, 0.0, -1.0), (0.0, -1.0, 0.0)),
}


@dataclass(frozen=True, eq=False)
class Slice:
    """A 2D world-aligned slice of a volume.

    Attributes
    ----------
    image: (rows, cols) float64 intensities (``fill`` outside the volume).
    inside: (rows, cols) bool, pixels whose centre lies inside the volume.
    axis: "axial", "coronal" or "sagittal".
    position: world coordinate (mm) of the plane along its normal (z, y or x).
    origin: (3,) world mm of the centre of pixel (0, 0).
    row_step, col_step: (3,) world mm moved by one row down / one column right.
    world_point: (3,) world mm the slice was asked to pass through.
    """

    image: FloatArray
    inside: BoolArray
    axis: str
    position: float
    origin: FloatArray
    row_step: FloatArray
    col_step: FloatArray
    world_point: FloatArray

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.image.shape[0]), int(self.image.shape[1])

    @property
    def pixel_spacing(self) -> tuple[float, float]:
        """(row, column) pixel size in mm."""
        return float(np.linalg.norm(self.row_step)), float(np.linalg.norm(self.col_step))

    @property
    def normal(self) -> FloatArray:
        """(3,) unit normal of the plane (+z, +y or +x)."""
        n = np.zeros(3)
        n[AXES[self.axis][0]] = 1.0
        return n

    def pixel_to_world(self, rows: np.ndarray, cols: np.ndarray) -> Points:
        """Fractional pixel coordinates (n,), (n,) -> (n, 3) world mm on the plane."""
        r = np.atleast_1d(np.asarray(rows, dtype=np.float64)).reshape(-1)
        c = np.atleast_1d(np.asarray(cols, dtype=np.float64)).reshape(-1)
        if r.shape != c.shape:
            raise InputError(f"rows and cols differ in length ({r.size} vs {c.size})", "pixels")
        return self.origin + r[:, None] * self.row_step + c[:, None] * self.col_step

    def world_to_pixel(self, xyz: np.ndarray) -> FloatArray:
        """(n, 3) world mm -> (n, 2) fractional (row, col), projecting along the normal."""
        p = np.atleast_2d(np.asarray(xyz, dtype=np.float64)) - self.origin
        r = p @ self.row_step / (self.row_step @ self.row_step)
        c = p @ self.col_step / (self.col_step @ self.col_step)
        return np.stack([r, c], axis=1)

    def pixel_to_voxel(self, volume: Volume, rows: np.ndarray, cols: np.ndarray) -> IntArray:
        """(n,) rows, (n,) cols (e.g. a click) -> (n, 3) index of the voxel containing each point.

        Raises InputError if a point lies outside the volume (no voxel under the click).
        """
        world = self.pixel_to_world(rows, cols)
        ijk = volume.world_to_voxel(world)
        inside = np.all((ijk >= -0.5) & (ijk <= np.asarray(volume.shape) - 0.5), axis=1)
        if not inside.all():
            bad = int(np.flatnonzero(~inside)[0])
            raise InputError(
                f"pixel ({float(np.ravel(rows)[bad]):.2f}, {float(np.ravel(cols)[bad]):.2f}) of the {self.axis} slice "
                f"maps to world {np.round(world[bad], 3).tolist()} mm, outside the volume",
                "click",
            )
        return np.clip(np.rint(ijk), 0, np.asarray(volume.shape) - 1).astype(np.int64)

    def windowed(self, level: float, width: float) -> FloatArray:
        """(rows, cols) image mapped to [0, 1] by the window."""
        return apply_window(self.image, level, width)


def world_axis_spacing(volume: Volume) -> FloatArray:
    """(3,) mm: for each world axis x, y, z the spacing of the voxel axis most aligned with it."""
    a = volume.affine[:3, :3]
    sp = np.linalg.norm(a, axis=0)
    cos = np.abs(a / sp)
    return sp[np.argmax(cos, axis=1)]


def _grid_axis(lo: float, hi: float, step: float, sign: float) -> tuple[float, int]:
    n = int(np.floor((hi - lo) / step + 1e-6)) + 1
    start = hi if sign < 0 else lo
    return start, max(n, 1)


def _sample(volume: Volume, world: np.ndarray, order: int, fill: float) -> tuple[FloatArray, BoolArray]:
    ijk = volume.world_to_voxel(world)
    shape = np.asarray(volume.shape)
    inside = np.all((ijk >= -0.5) & (ijk <= shape - 0.5), axis=1)
    values = np.full(len(world), fill, dtype=np.float64)
    if inside.any():
        q = np.clip(ijk[inside], 0, shape - 1)  # the half-voxel rim repeats the edge voxels
        snap = np.rint(q)
        q = np.where(np.abs(q - snap) < 1e-7, snap, q)  # pixel centres on voxel centres read them exactly
        if order == 0:
            idx = np.rint(q).astype(np.intp)
            values[inside] = volume.data[idx[:, 0], idx[:, 1], idx[:, 2]]
        else:
            values[inside] = sample_voxels(volume.data, q, fill)
    return values, inside


def extract_slice(
    volume: Volume,
    axis: str,
    world_point: np.ndarray,
    *,
    pixel_mm: float | tuple[float, float] | None = None,
    order: int = 1,
    fill: float = 0.0,
) -> Slice:
    """The ``axis`` slice of ``volume`` through ``world_point`` (3,) mm.

    Parameters
    ----------
    axis: "axial", "coronal" or "sagittal".
    world_point: (3,) world RAS+ mm; only its coordinate along the slice normal matters.
    pixel_mm: pixel size (one value, or (row, col)); default: the volume's spacing along those world axes.
    order: 1 = trilinear (images), 0 = nearest voxel (label maps).
    fill: value of pixels outside the volume.
    """
    if axis not in AXES:
        raise InputError(f"unknown slice axis {axis!r}; choose axial, coronal or sagittal", "axis")
    if order not in (0, 1):
        raise InputError(f"order must be 0 (nearest) or 1 (trilinear), got {order}", "order")
    point = np.asarray(world_point, dtype=np.float64).reshape(-1)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise InputError(f"world point must be 3 finite numbers, got {world_point!r}", "world_point")
    normal_axis, row_unit, col_unit = AXES[axis]
    row_u, col_u = np.asarray(row_unit), np.asarray(col_unit)
    row_w, col_w = int(np.argmax(np.abs(row_u))), int(np.argmax(np.abs(col_u)))
    lo, hi = volume.bounds()
    half = 0.5 * world_axis_spacing(volume)
    if not (lo[normal_axis] - half[normal_axis] - 1e-9 <= point[normal_axis] <= hi[normal_axis] + half[normal_axis] + 1e-9):
        name = "xyz"[normal_axis]
        raise InputError(
            f"the {axis} plane {name} = {point[normal_axis]:.3f} mm lies outside the volume "
            f"({name} from {lo[normal_axis] - half[normal_axis]:.3f} to {hi[normal_axis] + half[normal_axis]:.3f} mm)",
            "world_point",
        )
    spacing = world_axis_spacing(volume)
    if pixel_mm is None:
        row_mm, col_mm = float(spacing[row_w]), float(spacing[col_w])
    else:
        pm = np.broadcast_to(np.asarray(pixel_mm, dtype=np.float64), (2,))
        if not np.all(np.isfinite(pm)) or np.any(pm <= 0):
            raise InputError(f"pixel size must be positive, got {pixel_mm!r}", "pixel_mm")
        row_mm, col_mm = float(pm[0]), float(pm[1])
    r0, n_rows = _grid_axis(lo[row_w], hi[row_w], row_mm, row_u[row_w])
    c0, n_cols = _grid_axis(lo[col_w], hi[col_w], col_mm, col_u[col_w])
    if n_rows * n_cols > MAX_PIXELS:
        raise InputError(
            f"a {n_rows} x {n_cols} slice is too large (limit {MAX_PIXELS} pixels); use a larger pixel size", "pixel_mm"
        )
    origin = np.zeros(3)
    origin[normal_axis] = point[normal_axis]
    origin[row_w] = r0
    origin[col_w] = c0
    row_step = row_u * row_mm
    col_step = col_u * col_mm
    rr, cc = np.meshgrid(np.arange(n_rows), np.arange(n_cols), indexing="ij")
    world = origin + rr.reshape(-1, 1) * row_step + cc.reshape(-1, 1) * col_step
    values, inside = _sample(volume, world, order, fill)
    return Slice(
        image=values.reshape(n_rows, n_cols),
        inside=inside.reshape(n_rows, n_cols),
        axis=axis,
        position=float(point[normal_axis]),
        origin=origin,
        row_step=row_step,
        col_step=col_step,
        world_point=point.copy(),
    )


def extract_orthogonal(volume: Volume, world_point: np.ndarray, **options: object) -> dict[str, Slice]:
    """The axial, coronal and sagittal slices through ``world_point`` (options as :func:`extract_slice`)."""
    return {a: extract_slice(volume, a, world_point, **options) for a in AXES}  # type: ignore[arg-type]


def save_orthogonal_png(
    volume: Volume,
    path: str,
    world_point: np.ndarray | None = None,
    *,
    window: tuple[float, float] | None = None,
    labels: Volume | None = None,
    title: str = "",
    dpi: int = 110,
) -> str:
    """Writes a PNG of the axial, coronal and sagittal slices through ``world_point`` (default: centre).

    ``window`` is (level, width), default :func:`default_window`; ``labels`` (a label map, any grid)
    is drawn as contours (red for 1, further labels in other colours). Axes show world RAS+ mm, in the
    orientation of this module's table. Written atomically; returns the path.
    """
    from matplotlib.figure import Figure  # no pyplot: leaves the caller's backend alone

    from workbench.imaging.io import atomic_output

    lo, hi = volume.bounds()
    point = 0.5 * (lo + hi) if world_point is None else np.asarray(world_point, dtype=np.float64)
    level, width = default_window(volume) if window is None else window
    fig = Figure(figsize=(12, 4.4))
    axes = fig.subplots(1, 3)
    colours = ["red", "yellow", "cyan", "lime", "magenta"]
    for ax, axis in zip(axes, AXES):
        s = extract_slice(volume, axis, point)
        rows, cols = s.shape
        rw = int(np.argmax(np.abs(s.row_step)))
        cw = int(np.argmax(np.abs(s.col_step)))
        xs = s.origin[cw] + np.arange(cols) * s.col_step[cw]  # world coordinate of each column, mm
        ys = s.origin[rw] + np.arange(rows) * s.row_step[rw]
        extent = (
            xs[0] - 0.5 * s.col_step[cw], xs[-1] + 0.5 * s.col_step[cw],
            ys[-1] + 0.5 * s.row_step[rw], ys[0] - 0.5 * s.row_step[rw],
        )
        ax.imshow(s.windowed(level, width), cmap="gray", vmin=0, vmax=1, extent=extent, interpolation="nearest")
        if labels is not None:
            world = s.pixel_to_world(*[g.ravel() for g in np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")])
            lab, _ = _sample(labels, world, 0, 0.0)
            lab = lab.reshape(rows, cols)
            for n, value in enumerate(v for v in np.unique(lab) if v != 0):
                ax.contour(xs, ys, (lab == value).astype(float), levels=[0.5], colors=colours[n % len(colours)],
                           linewidths=1.2)
        ax.set_xlabel(f"{'xyz'[cw]} (mm)")
        ax.set_ylabel(f"{'xyz'[rw]} (mm)")
        name = "xyz"[AXES[axis][0]]
        ax.set_title(f"{axis} ({name} = {s.position:.1f} mm)")
        left, right = {"axial": ("R", "L"), "coronal": ("R", "L"), "sagittal": ("A", "P")}[axis]
        top, bottom = {"axial": ("A", "P"), "coronal": ("S", "I"), "sagittal": ("S", "I")}[axis]
        for text, xy in ((left, (0.01, 0.5)), (right, (0.97, 0.5)), (top, (0.5, 0.97)), (bottom, (0.5, 0.01))):
            ax.text(*xy, text, transform=ax.transAxes, color="orange", fontsize=10, ha="center", va="center")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return str(path)
