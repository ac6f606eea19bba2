"""Turning the implicit oropharynx into a T2-weighted-looking MRI.

Steps (all arrays float32, lengths mm):

1. :func:`paint`: each tissue's signed distance on its bounding box of the voxel grid, a partial-volume
   occupancy ramp one voxel wide, tissues composited in occlusion order; the tissue map and the tongue's
   signed distance come out too.
2. :func:`texture_field` (smooth tissue heterogeneity) and :func:`bias_field` (smooth multiplicative coil
   sensitivity, exp of a random quadratic-plus-cubic polynomial).
3. :func:`acquire_stack`: one 2D multi-slice stack, 0.94 mm in plane and 3 mm thick slices spaced 3 mm,
   simulated by averaging the object over each slice's slab along the slice axis (:func:`slab_average`);
   then :func:`rician` noise on the magnitude.
4. :func:`reconstruct`: isotropic reconstruction from the axial, coronal and sagittal stacks: the mean of
   the stacks interpolated back to the grid, refined by iterative back-projection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from workbench.errors import InputError
from workbench.imaging.phantom.anatomy import SdfFn, Tissue
from workbench.imaging.phantom.sdf import occupancy


@dataclass(frozen=True)
class Grid:
    """A world-axis-aligned voxel grid: ``shape`` (3,), isotropic ``spacing`` mm, ``centre`` (3,) world mm."""

    shape: tuple[int, int, int]
    spacing: float
    centre: tuple[float, float, float]

    @classmethod
    def from_fov(cls, fov_mm: tuple[float, float, float], spacing: float,
                 centre: tuple[float, float, float] = (0.0, 2.0, -12.0)) -> Grid:
        if not spacing > 0 or not np.isfinite(spacing):
            raise InputError(f"voxel spacing must be a positive number of mm, got {spacing!r}", "spacing")
        fov = np.asarray(fov_mm, dtype=np.float64)
        if fov.shape != (3,) or not np.all(fov > 4 * spacing):
            raise InputError(f"field of view must be 3 lengths > 4 voxels, got {fov_mm!r}", "fov_mm")
        shape = [int(v) for v in np.round(fov / spacing)]
        c = (float(centre[0]), float(centre[1]), float(centre[2]))
        return cls((shape[0], shape[1], shape[2]), float(spacing), c)

    @property
    def origin(self) -> np.ndarray:
        """(3,) world position of voxel (0, 0, 0)'s centre."""
        return np.asarray(self.centre) - 0.5 * (np.asarray(self.shape) - 1) * self.spacing

    @property
    def affine(self) -> np.ndarray:
        a = np.eye(4)
        a[:3, :3] *= self.spacing
        a[:3, 3] = self.origin
        return a

    def axes(self) -> list[np.ndarray]:
        """World coordinates (mm) of the voxel centres along x, y, z: three 1D float64 arrays."""
        return [self.origin[d] + self.spacing * np.arange(self.shape[d]) for d in range(3)]

    def box(self, centre_world: np.ndarray, radius: float) -> tuple[slice, slice, slice] | None:
        """Index box of the voxels within ``radius`` (per axis) of ``centre_world``; None when empty."""
        lo = np.floor((centre_world - radius - self.origin) / self.spacing).astype(int)
        hi = np.ceil((centre_world + radius - self.origin) / self.spacing).astype(int) + 1
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, self.shape)
        if np.any(hi <= lo):
            return None
        return (slice(lo[0], hi[0]), slice(lo[1], hi[1]), slice(lo[2], hi[2]))


@dataclass(frozen=True)
class Pose:
    """Rigid map anatomical frame -> world: world = rotation @ anat + translation (mm)."""

    rotation: np.ndarray
    translation: np.ndarray

    def to_anat(self, axes: list[np.ndarray], box: tuple[slice, slice, slice]) -> tuple[np.ndarray, ...]:
        """Anatomical coordinates (three float32 arrays of the box's shape) of the box's voxel centres."""
        return self.grid_to_anat(axes[0][box[0]], axes[1][box[1]], axes[2][box[2]])

    def grid_to_anat(self, xs: np.ndarray, ys: np.ndarray, zs: np.ndarray) -> tuple[np.ndarray, ...]:
        """Anatomical coordinates (three float32 (len(xs), len(ys), len(zs)) arrays) of the grid of world
        points with coordinates ``xs``, ``ys``, ``zs`` (1D, mm)."""
        wx = np.asarray(xs, dtype=np.float64) - self.translation[0]
        wy = np.asarray(ys, dtype=np.float64) - self.translation[1]
        wz = np.asarray(zs, dtype=np.float64) - self.translation[2]
        r = self.rotation  # anat = R^T (w - t): anat_c = sum_r R[r, c] w_r
        out = []
        for c in range(3):
            out.append((r[0, c] * wx[:, None, None] + r[1, c] * wy[None, :, None]
                        + r[2, c] * wz[None, None, :]).astype(np.float32))
        return tuple(out)

    def to_world(self, anat: np.ndarray) -> np.ndarray:
        """(n, 3) anatomical mm -> (n, 3) world mm."""
        return np.asarray(anat) @ self.rotation.T + self.translation


@dataclass
class Painted:
    """Output of :func:`paint`: object intensities (I, J, K) float32 (fat = 1 scale), tissue map (I, J, K)
    uint8, the tongue's signed distance on its box (mm, float32) and that box."""

    obj: np.ndarray
    tissues: np.ndarray
    tongue_sdf: np.ndarray
    tongue_box: tuple[slice, slice, slice]


def banded_sdf(fn: SdfFn, pose: Pose, xs: np.ndarray, ys: np.ndarray, zs: np.ndarray,
               block: int = 4, lipschitz: float = 2.0) -> np.ndarray:
    """A tissue's signed distance on the world grid ``xs`` x ``ys`` x ``zs`` (1D, equally spaced mm).

    The function is first evaluated at the centres of blocks of ``block``^3 voxels; only blocks whose
    centre lies within ``lipschitz`` x (the block's half diagonal) + one voxel of the surface are evaluated
    voxel by voxel. Elsewhere every voxel takes its block centre's value: farther than a voxel from the
    surface with the right sign, which is all the occupancy ramp and the label need. Returns
    (len(xs), len(ys), len(zs)) float32.
    """
    shape = (len(xs), len(ys), len(zs))
    h = float(xs[1] - xs[0]) if len(xs) > 1 else 1.0
    nb = [int(np.ceil(n / block)) for n in shape]
    centre_axes = [a[0] + (np.arange(m) * block + 0.5 * (block - 1)) * h for a, m in zip((xs, ys, zs), nb)]
    dc = np.asarray(fn(*pose.grid_to_anat(*centre_axes)), dtype=np.float32)
    band = lipschitz * np.sqrt(3.0) * 0.5 * (block - 1) * h + h
    d = dc.repeat(block, 0).repeat(block, 1).repeat(block, 2)[: shape[0], : shape[1], : shape[2]].copy()
    near = np.argwhere(np.abs(dc) < band)
    if len(near) == 0:
        return d
    off = np.stack(np.meshgrid(*[np.arange(block)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    idx = (near[:, None, :] * block + off[None, :, :]).reshape(-1, 3)
    idx = idx[np.all(idx < np.asarray(shape), axis=1)]
    i, j, k = idx.T
    wx = xs[i] - pose.translation[0]
    wy = ys[j] - pose.translation[1]
    wz = zs[k] - pose.translation[2]
    r = pose.rotation
    ax, ay, az = ((r[0, c] * wx + r[1, c] * wy + r[2, c] * wz).astype(np.float32) for c in range(3))
    d[i, j, k] = np.asarray(fn(ax, ay, az), dtype=np.float32)
    return d


def paint(tissues: list[Tissue], intensity: dict[str, float], grid: Grid, pose: Pose) -> Painted:
    """Composites ``tissues`` (painting order) on ``grid``; partial volume by a one-voxel occupancy ramp."""
    obj = np.zeros(grid.shape, dtype=np.float32)
    tmap = np.zeros(grid.shape, dtype=np.uint8)
    axes = grid.axes()
    h = grid.spacing
    tongue_sdf: np.ndarray | None = None
    tongue_box: tuple[slice, slice, slice] | None = None
    for t in tissues:
        c_world = pose.to_world(np.asarray(t.centre)[None, :])[0]
        box = grid.box(c_world, t.radius + h)
        if box is None:
            continue
        d = banded_sdf(t.sdf, pose, axes[0][box[0]], axes[1][box[1]], axes[2][box[2]])
        o = occupancy(d, h).astype(np.float32)
        value: np.ndarray | np.float32 = np.float32(intensity[t.intensity_key])
        if t.modulation is not None:  # evaluated where the tissue is present only
            idx = np.nonzero(o > 0)
            w = [axes[a][box[a]][idx[a]] - pose.translation[a] for a in range(3)]
            r = pose.rotation
            x, y, z = ((r[0, c] * w[0] + r[1, c] * w[1] + r[2, c] * w[2]).astype(np.float32) for c in range(3))
            mod = np.ones(d.shape, dtype=np.float32)
            mod[idx] = t.modulation(x, y, z, d[idx])
            value = value * mod
        sub = obj[box]
        sub += o * (value - sub)
        tmap[box][o >= 0.5] = t.code
        if t.name == "tongue":
            tongue_sdf, tongue_box = d, box
    if tongue_sdf is None or tongue_box is None:
        raise InputError("the tongue lies outside the field of view", "fov_mm")
    return Painted(obj, tmap, tongue_sdf, tongue_box)


def texture_field(shape: tuple[int, int, int], spacing: float, seed: int, correlation_mm: float = 4.0) -> np.ndarray:
    """Smooth random field (I, J, K) float32 with zero mean and unit standard deviation.

    Smoothed white noise on a grid ``correlation_mm`` apart, interpolated linearly to the voxels.
    """
    rng = np.random.default_rng(seed)
    step = max(1.0, correlation_mm / spacing)
    coarse_shape = tuple(int(np.ceil(s / step)) + 3 for s in shape)
    field = ndimage.gaussian_filter(rng.standard_normal(coarse_shape, dtype=np.float32), 0.8, mode="wrap")
    for axis in range(3):
        centres = (np.arange(coarse_shape[axis]) - 1.0) * step  # coarse sample positions in voxel indices
        field = upsample(field, axis, centres, shape[axis])
    field -= field.mean()
    field /= max(float(field.std()), 1e-6)
    return field.astype(np.float32)


def bias_field(grid: Grid, strength: float, coefficients: np.ndarray) -> np.ndarray:
    """Multiplicative bias exp(strength * P) (I, J, K) float32, P a random polynomial of unit sd over the grid.

    P = sum of 10 weighted terms of the normalised coordinates (x, y, z, x^2, y^2, z^2, xy, yz, xz, xyz).
    """
    c = np.asarray(coefficients, dtype=np.float64)
    if c.shape != (10,):
        raise InputError(f"bias needs 10 coefficients, got {c.shape}", "bias_coefficients")
    u = [((a - a.mean()) / max(np.ptp(a) / 2.0, 1e-6)).astype(np.float32) for a in grid.axes()]
    x = u[0][:, None, None]
    y = u[1][None, :, None]
    z = u[2][None, None, :]
    p = (c[0] * x + c[1] * y + c[2] * z + c[3] * (x * x - 1 / 3) + c[4] * (y * y - 1 / 3)
         + c[5] * (z * z - 1 / 3) + c[6] * x * y + c[7] * y * z + c[8] * x * z + c[9] * x * y * z)
    p = np.broadcast_to(p, grid.shape).astype(np.float32)
    sd = float(p.std())
    if sd > 0:
        p = p * np.float32(1.0 / sd)
    return np.exp(np.float32(strength) * p).astype(np.float32)


# --- acquisition ------------------------------------------------------------------------------------
def slice_positions(n_voxels: int, spacing: float, slice_spacing: float) -> np.ndarray:
    """Slice centres (fractional voxel indices along the slice axis) of a stack covering the grid, centred."""
    n = max(1, int(np.floor(n_voxels * spacing / slice_spacing)))
    step = slice_spacing / spacing
    return 0.5 * (n_voxels - 1) + (np.arange(n) - 0.5 * (n - 1)) * step


def slab_average(img: np.ndarray, axis: int, centres: np.ndarray, width: float) -> np.ndarray:
    """Mean of ``img`` over slabs along ``axis``.

    Voxel i is a box covering [i - 1/2, i + 1/2] (index units) along ``axis``; slab s covers
    [centres[s] - width/2, centres[s] + width/2]. The exact mean of the piecewise-constant image over
    the slab is a difference of its running integral, which is piecewise linear. Outside the grid the
    image counts as zero. Returns the image with ``axis`` replaced by len(centres), float32.
    """
    a = np.moveaxis(np.asarray(img, dtype=np.float32), axis, -1)
    n = a.shape[-1]
    cum = np.zeros(a.shape[:-1] + (n + 1,), dtype=np.float64)
    np.cumsum(a, axis=-1, dtype=np.float64, out=cum[..., 1:])

    def integral(t: np.ndarray) -> np.ndarray:  # integral from -1/2 to t
        p = np.clip(t + 0.5, 0.0, float(n))
        i0 = np.minimum(np.floor(p).astype(np.intp), n - 1)
        f = (p - i0).astype(np.float64)
        return cum[..., i0] * (1.0 - f) + cum[..., i0 + 1] * f

    c = np.asarray(centres, dtype=np.float64)
    out = (integral(c + 0.5 * width) - integral(c - 0.5 * width)) / width
    return np.moveaxis(out.astype(np.float32), -1, axis)


def upsample(stack: np.ndarray, axis: int, centres: np.ndarray, n_voxels: int) -> np.ndarray:
    """Linear interpolation of a stack from its slice ``centres`` back to voxel indices 0..n_voxels-1 along
    ``axis`` (constant beyond the first and last slices). Transpose of :func:`upsample_adjoint`."""
    a = np.moveaxis(stack, axis, -1)
    idx, w = _interp_weights(centres, n_voxels)
    out = a[..., idx] * (1.0 - w) + a[..., np.minimum(idx + 1, len(centres) - 1)] * w
    return np.moveaxis(out.astype(np.float32), -1, axis)


def _interp_weights(centres: np.ndarray, n_voxels: int) -> tuple[np.ndarray, np.ndarray]:
    c = np.asarray(centres, dtype=np.float64)
    if len(c) == 1:
        return np.zeros(n_voxels, dtype=np.intp), np.zeros(n_voxels, dtype=np.float32)
    step = c[1] - c[0]
    t = np.clip((np.arange(n_voxels) - c[0]) / step, 0.0, len(c) - 1.0)
    idx = np.minimum(np.floor(t).astype(np.intp), len(c) - 2)
    return idx, (t - idx).astype(np.float32)


def rician(signal: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Magnitude of the complex signal plus independent Gaussian noise of ``sigma`` in both channels.

    Where the signal is 0 the result is Rayleigh distributed: mean sigma sqrt(pi/2), sd sigma sqrt(2 - pi/2).
    """
    re = signal + rng.standard_normal(signal.shape, dtype=np.float32) * np.float32(sigma)
    im = rng.standard_normal(signal.shape, dtype=np.float32) * np.float32(sigma)
    return np.sqrt(re * re + im * im).astype(np.float32)


@dataclass
class Stack:
    """One acquired 2D multi-slice stack: data with the slice ``axis`` holding len(centres) slices;
    ``centres`` are the slice positions in fractional indices of the isotropic grid."""

    data: np.ndarray
    axis: int
    centres: np.ndarray
    thickness_vox: float


def acquire_stack(img: np.ndarray, axis: int, spacing: float, slice_thickness: float,
                  slice_spacing: float, sigma: float, rng: np.random.Generator | None) -> Stack:
    """Simulates one stack with slices normal to grid ``axis`` (0 sagittal, 1 coronal, 2 axial).

    In-plane sampling equals the grid's; along ``axis`` each slice averages the object over its slab of
    ``slice_thickness`` mm; Rician noise of ``sigma`` is added when ``rng`` is given.
    """
    centres = slice_positions(img.shape[axis], spacing, slice_spacing)
    width = slice_thickness / spacing
    data = slab_average(img, axis, centres, width)
    if rng is not None and sigma > 0:
        data = rician(data, sigma, rng)
    return Stack(data, axis, centres, width)


def reconstruct(stacks: list[Stack], shape: tuple[int, int, int], iterations: int = 2) -> np.ndarray:
    """Isotropic volume (I, J, K) float32 from orthogonal stacks.

    Start: mean of the stacks interpolated to the grid. Each iteration of back-projection adds the mean
    over the stacks of the interpolated residual (stack - slab average of the estimate); values are kept
    non-negative.
    """
    x = np.zeros(shape, dtype=np.float32)
    for s in stacks:
        x += upsample(s.data, s.axis, s.centres, shape[s.axis])
    x /= np.float32(len(stacks))
    for _ in range(iterations):
        corr = np.zeros(shape, dtype=np.float32)
        for s in stacks:
            resid = s.data - slab_average(x, s.axis, s.centres, s.thickness_vox)
            corr += upsample(resid, s.axis, s.centres, shape[s.axis])
        x += corr / np.float32(len(stacks))
        np.maximum(x, 0.0, out=x)
    return x
