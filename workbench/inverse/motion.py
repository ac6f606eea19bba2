"""Tissue-motion input for inverse simulation: displacement fields per frame and point trajectories.

Tagged-MRI motion estimators export, for every time frame n, a displacement field u_n relative to the
first frame on a voxel grid: a material point at X (frame 1) is at ``X + u_n(X)`` in frame n. Here:

* :class:`DisplacementSeries` holds such fields (T, I, J, K, 3) in mm, with the grid's voxel-to-world
  affine (RAS+ mm) and the frame times (s); read from NPZ or from 5D NIfTI vector images
  (I, J, K, T, 3) / a folder of 4D (I, J, K, 1, 3) ones.
* :func:`invert_field` inverts a field by the fixed-point iteration v(x) = -u(x + v(x)) (Chen et al. 2008),
  so motion from frame n to n + 1 at the frame-n positions is ``u_{n+1}(x + v_n(x)) + v_n(x)``.
* :meth:`DisplacementSeries.sample` averages a field in a sphere around each point (spatial averaging).
* :class:`PointTrajectories` holds point paths (T, P, 3) with cubic interpolation between frames;
  read from CSV (``point,frame,x,y,z`` or ``point,time,x,y,z``, mm).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline

from workbench.errors import FormatError, InputError
from workbench.imaging.volume import sample_voxels
from workbench.types import FloatArray, StrPath


def _sphere_offsets(radius: float, spacing: float) -> FloatArray:
    """(k, 3) offsets of a cubic lattice of step ``spacing`` inside a ball of ``radius`` (mm)."""
    if radius <= 0:
        return np.zeros((1, 3))
    n = int(np.ceil(radius / spacing))
    g = np.arange(-n, n + 1) * spacing
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    return pts[np.linalg.norm(pts, axis=1) <= radius + 1e-9]


@dataclass(frozen=True, eq=False)
class DisplacementSeries:
    """Displacement fields relative to frame 0.

    Attributes
    ----------
    fields: (T, I, J, K, 3) float, mm, world (RAS+) components; fields[0] is (near) zero.
    affine: (4, 4) voxel -> world mm of the field grid.
    times: (T,) float, s.
    """

    fields: np.ndarray
    affine: np.ndarray
    times: np.ndarray

    def __post_init__(self) -> None:
        f = np.asarray(self.fields, dtype=np.float64)
        if f.ndim != 5 or f.shape[-1] != 3:
            raise InputError(f"displacement fields must be (T, I, J, K, 3), got {f.shape}", "fields")
        t = np.asarray(self.times, dtype=np.float64)
        if t.shape != (f.shape[0],):
            raise InputError(f"{f.shape[0]} frames but {t.size} times", "times")
        if f.shape[0] > 1 and np.any(np.diff(t) <= 0):
            raise InputError("frame times must increase", "times")
        if not np.all(np.isfinite(f)):
            raise InputError("displacement fields contain NaN or infinite values", "fields")
        object.__setattr__(self, "fields", f)
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "affine", np.asarray(self.affine, dtype=np.float64))

    @property
    def n_frames(self) -> int:
        return int(self.fields.shape[0])

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        return tuple(int(s) for s in self.fields.shape[1:4])  # type: ignore[return-value]

    def check(self, n_frames: int | None = None, grid_shape: tuple[int, int, int] | None = None) -> None:
        """Raise InputError if the series does not have the stated frame count or grid."""
        if n_frames is not None and n_frames != self.n_frames:
            raise InputError(f"expected {n_frames} frames, the fields have {self.n_frames}", "fields")
        if grid_shape is not None and tuple(grid_shape) != self.grid_shape:
            raise InputError(f"expected a {tuple(grid_shape)} grid, the fields are on {self.grid_shape}", "fields")

    def _ijk(self, points: np.ndarray) -> FloatArray:
        inv = np.linalg.inv(self.affine)
        return np.asarray(points, dtype=np.float64) @ inv[:3, :3].T + inv[:3, 3]

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(n,) bool: points within the field grid."""
        ijk = self._ijk(np.atleast_2d(points))
        return np.all((ijk >= 0) & (ijk <= np.asarray(self.grid_shape) - 1), axis=1)

    def sample_field(self, field: np.ndarray, points: np.ndarray, radius: float = 0.0) -> FloatArray:
        """Trilinear samples (n, 3) of one field (I, J, K, 3) at world points, averaged over a sphere."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        spacing = float(np.min(np.linalg.norm(self.affine[:3, :3], axis=0)))
        offs = _sphere_offsets(radius, spacing / 2.0)
        q = (pts[:, None, :] + offs[None]).reshape(-1, 3)
        ijk = self._ijk(q)
        out = np.stack([sample_voxels(field[..., c], ijk, np.nan) for c in range(3)], axis=1)
        out = out.reshape(len(pts), len(offs), 3)
        with np.errstate(invalid="ignore"):
            mean = np.nanmean(out, axis=1) if np.isnan(out).any() else out.mean(axis=1)
        return mean

    def sample(self, frame: int, points: np.ndarray, radius: float = 0.0) -> FloatArray:
        """u_frame at the frame-0 positions ``points`` (n, 3) mm, averaged in a sphere of ``radius`` mm."""
        pts = np.atleast_2d(points)
        if not np.all(self.inside(pts)):
            raise InputError(f"{int(np.sum(~self.inside(pts)))} point(s) lie outside the displacement grid", "points")
        return self.sample_field(self.fields[frame], pts, radius)

    def trajectories(self, points0: np.ndarray, radius: float = 0.0) -> PointTrajectories:
        """Paths of material points given at frame 0: x_n = X + u_n(X) (sphere-averaged)."""
        p0 = np.atleast_2d(np.asarray(points0, dtype=np.float64))
        paths = np.stack([p0 + self.sample(n, p0, radius) for n in range(self.n_frames)])
        return PointTrajectories(paths, self.times.copy())

    def inverse_field(self, frame: int, iterations: int = 30) -> np.ndarray:
        """The inverse displacement v of frame ``frame`` on the same grid (see :func:`invert_field`)."""
        return invert_field(self.fields[frame], self.affine, iterations)

    def frame_to_frame(self, frame: int, points: np.ndarray, radius: float = 0.0, inverse: np.ndarray | None = None
                       ) -> FloatArray:
        """Displacement from frame ``frame`` to ``frame + 1`` of points given at their frame-``frame`` positions."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        v = self.inverse_field(frame) if inverse is None else inverse
        back = self.sample_field(v, pts, radius)  # X - x_n
        x0 = pts + back
        return x0 + self.sample_field(self.fields[frame + 1], x0, radius) - pts


def invert_field(u: np.ndarray, affine: np.ndarray, iterations: int = 30, tol: float = 1e-6) -> np.ndarray:
    """Inverse of a displacement field by fixed-point iteration (Chen et al. 2008).

    Parameters
    ----------
    u: (I, J, K, 3) float mm, world components: the map is x = X + u(X).
    affine: (4, 4) voxel -> world of the grid.

    Returns
    -------
    (I, J, K, 3) float v with X = x + v(x) on the grid points x; iteration v <- -u(x + v).
    Converges when the map is a contraction perturbation (|grad u| < 1).
    """
    u = np.asarray(u, dtype=np.float64)
    shape = u.shape[:3]
    ijk = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), axis=-1).reshape(-1, 3).astype(float)
    x = ijk @ affine[:3, :3].T + affine[:3, 3]
    inv = np.linalg.inv(affine)
    v = -u.reshape(-1, 3).copy()
    flat = [u[..., c] for c in range(3)]
    for _ in range(iterations):
        q = x + v
        qi = q @ inv[:3, :3].T + inv[:3, 3]
        qi = np.clip(qi, 0, np.asarray(shape) - 1)  # clamp to the grid (edge extension)
        new = -np.stack([sample_voxels(flat[c], qi) for c in range(3)], axis=1)
        delta = np.max(np.abs(new - v))
        v = new
        if delta < tol:
            break
    return v.reshape(u.shape)


@dataclass(frozen=True, eq=False)
class PointTrajectories:
    """Paths (T, P, 3) mm of P points at frame times (T,) s, with cubic interpolation."""

    positions: np.ndarray
    times: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.positions, dtype=np.float64)
        t = np.asarray(self.times, dtype=np.float64)
        if p.ndim != 3 or p.shape[2] != 3 or p.shape[0] != t.size:
            raise InputError(f"trajectories must be (T, P, 3) with T times, got {p.shape} and {t.size}", "trajectories")
        if t.size > 1 and np.any(np.diff(t) <= 0):
            raise InputError("frame times must increase", "times")
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "_spline", CubicSpline(t, p, axis=0) if t.size >= 2 else None)

    @property
    def n_points(self) -> int:
        return int(self.positions.shape[1])

    def at(self, t: float | np.ndarray) -> FloatArray:
        """Positions (P, 3) at time t (or (len(t), P, 3)), cubic between frames, clamped outside."""
        tt = np.clip(np.asarray(t, dtype=np.float64), self.times[0], self.times[-1])
        if self._spline is None:  # type: ignore[attr-defined]
            return np.broadcast_to(self.positions[0], (*tt.shape, *self.positions.shape[1:])).copy()
        return self._spline(tt)  # type: ignore[attr-defined,no-any-return]

    def velocity(self, t: float) -> FloatArray:
        """(P, 3) mm/s, derivative of the cubic interpolant."""
        if self._spline is None:  # type: ignore[attr-defined]
            return np.zeros(self.positions.shape[1:])
        tt = float(np.clip(t, self.times[0], self.times[-1]))
        return self._spline(tt, 1)  # type: ignore[attr-defined,no-any-return]

    def to_csv(self, path: StrPath) -> Path:
        path = Path(path)
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["point", "time", "x", "y", "z"])
            for n, t in enumerate(self.times):
                for p in range(self.n_points):
                    w.writerow([p, f"{t:.6f}", *(f"{c:.6f}" for c in self.positions[n, p])])
        return path


def read_trajectories_csv(path: StrPath, frame_interval: float | None = None) -> PointTrajectories:
    """Read ``point,frame,x,y,z`` (needs ``frame_interval`` s) or ``point,time,x,y,z`` rows (mm)."""
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise FormatError(f"cannot read: {exc}", path) from None
    if not rows:
        raise FormatError("no rows", path)
    cols = set(rows[0])
    if not {"point", "x", "y", "z"} <= cols or not ({"time"} & cols or {"frame"} & cols):
        raise FormatError("columns must be point, time (or frame), x, y, z", path)
    try:
        pts = sorted({int(r["point"]) for r in rows})
        if "time" in cols:
            keys = sorted({float(r["time"]) for r in rows})
            key = "time"
        else:
            if frame_interval is None:
                raise FormatError("frame numbers need a frame interval (s)", path)
            keys = sorted({int(r["frame"]) for r in rows})
            key = "frame"
        pos = np.full((len(keys), len(pts), 3), np.nan)
        ki = {k: i for i, k in enumerate(keys)}
        pi = {p: i for i, p in enumerate(pts)}
        for r in rows:
            k = float(r["time"]) if key == "time" else int(r["frame"])
            pos[ki[k], pi[int(r["point"])]] = [float(r["x"]), float(r["y"]), float(r["z"])]
    except (KeyError, ValueError) as exc:
        raise FormatError(f"bad value: {exc}", path) from None
    if np.isnan(pos).any():
        raise FormatError("some points are missing in some frames", path)
    times = np.asarray(keys, dtype=float)
    if key == "frame":
        times = times * float(frame_interval or 0.0)
    return PointTrajectories(pos, times)


def save_series_npz(series: DisplacementSeries, path: StrPath) -> Path:
    path = Path(path)
    np.savez_compressed(path, fields=series.fields.astype(np.float32), affine=series.affine, times=series.times)
    return path


def read_series(path: StrPath, frame_interval: float | None = None) -> DisplacementSeries:
    """Read displacement fields: NPZ (``fields`` (T,I,J,K,3), ``affine``, ``times``) or 5D NIfTI (I,J,K,T,3)."""
    path = Path(path)
    if not path.exists():
        raise FormatError("file not found", path)
    name = path.name.lower()
    if name.endswith(".npz"):
        try:
            with np.load(path, allow_pickle=False) as z:
                return DisplacementSeries(z["fields"], z["affine"], z["times"])
        except (KeyError, ValueError, OSError) as exc:
            raise FormatError(f"not a displacement NPZ (needs fields, affine, times): {exc}", path) from None
    if name.endswith((".nii", ".nii.gz")):
        import nibabel as nib

        img: Any
        try:
            img = nib.load(str(path))
            data = np.asarray(img.dataobj, dtype=np.float64)
        except Exception as exc:  # nibabel raises several types on corrupt files
            raise FormatError(f"cannot read NIfTI: {exc}", path) from None
        if data.ndim == 4 and data.shape[3] == 3:
            data = data[:, :, :, None, :]
        if data.ndim != 5 or data.shape[4] != 3:
            raise FormatError(f"a displacement NIfTI is (I, J, K, T, 3), got {data.shape}", path)
        dt = frame_interval
        if dt is None:
            zooms = img.header.get_zooms()
            dt = float(zooms[3]) if len(zooms) > 3 and zooms[3] > 0 else None
        if dt is None:
            raise FormatError("the frame interval is unknown: pass frame_interval", path)
        fields = np.moveaxis(data, 3, 0)
        return DisplacementSeries(fields, img.affine, np.arange(fields.shape[0]) * dt)
    raise FormatError("unknown displacement format (use .npz or .nii/.nii.gz)", path)
