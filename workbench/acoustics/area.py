"""Area functions: the vocal tract as a chain of cylindrical sections from the glottis to the lips.

Inside the workbench everything is SI (m, m^2). Area-function CSV files use cm and cm^2, the field's
habit, and are converted on read and write.

CSV layouts (a header row names the columns; ``#`` lines are comments):

- ``length_cm,area_cm2``: one row per tube section, glottis first (a tube table).
- ``position_cm,area_cm2``: areas sampled at positions along the centre line (e.g. cross-section
  planes); the tract runs from the first position (glottis) to the last (lips) and each section between
  two consecutive positions gets the mean of their areas.
- An optional leading ``time_s`` column makes a time-varying area function: the rows of one time form
  one frame, every frame has the same positions or lengths.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from workbench.errors import FormatError, InputError
from workbench.outputs import atomic_path
from workbench.units import CM, CM2

#: Smallest area the solvers accept (m^2); closures are clipped to it.
MIN_AREA = 1e-7


@dataclass(frozen=True, eq=False)
class AreaFunction:
    """A piecewise-constant tube, glottis first.

    Attributes
    ----------
    lengths: (n,) float, m, section lengths (all > 0).
    areas: (n,) float m^2 for a static tract, or (frames, n) for a time-varying one.
    times: (frames,) float, s, increasing; ``None`` for a static tract.
    curvature: (n,) float, 1/m, centre-line curvature at each section (0 for a straight tube).
    name: free label.
    """

    lengths: np.ndarray
    areas: np.ndarray
    times: np.ndarray | None = None
    curvature: np.ndarray | None = None
    name: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        lengths = np.asarray(self.lengths, dtype=float).reshape(-1)
        areas = np.asarray(self.areas, dtype=float)
        if lengths.size < 1:
            raise InputError("an area function needs at least one section", "lengths")
        if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
            raise InputError("section lengths must be finite and > 0", "lengths")
        if areas.ndim == 1:
            if areas.shape != lengths.shape:
                raise InputError(f"areas has shape {areas.shape}, expected ({lengths.size},)", "areas")
        elif areas.ndim == 2:
            if areas.shape[1] != lengths.size:
                raise InputError(f"areas has shape {areas.shape}, expected (frames, {lengths.size})", "areas")
        else:
            raise InputError("areas must be (n,) or (frames, n)", "areas")
        if not np.all(np.isfinite(areas)) or np.any(areas < 0):
            raise InputError("areas must be finite and >= 0", "areas")
        times = None
        if self.times is not None:
            times = np.asarray(self.times, dtype=float).reshape(-1)
            if areas.ndim != 2 or times.size != areas.shape[0]:
                raise InputError("times needs one value per frame of areas (frames, n)", "times")
            if times.size > 1 and np.any(np.diff(times) <= 0):
                raise InputError("times must increase", "times")
        elif areas.ndim == 2:
            if areas.shape[0] == 1:
                areas = areas[0]
            else:
                raise InputError("a time-varying area function needs times", "times")
        curv = None
        if self.curvature is not None:
            curv = np.asarray(self.curvature, dtype=float).reshape(-1)
            if curv.shape != lengths.shape or not np.all(np.isfinite(curv)):
                raise InputError(f"curvature must be finite with shape ({lengths.size},)", "curvature")
        object.__setattr__(self, "lengths", lengths)
        object.__setattr__(self, "areas", areas)
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "curvature", curv)

    # -- geometry -----------------------------------------------------------------------------
    @property
    def n_sections(self) -> int:
        return int(self.lengths.size)

    @property
    def length(self) -> float:
        """Total tract length (m)."""
        return float(self.lengths.sum())

    @property
    def edges(self) -> np.ndarray:
        """(n + 1,) float, m: section boundaries, 0 at the glottis."""
        return np.concatenate([[0.0], np.cumsum(self.lengths)])

    @property
    def centres(self) -> np.ndarray:
        """(n,) float, m: section mid-points."""
        e = self.edges
        return 0.5 * (e[:-1] + e[1:])

    @property
    def is_static(self) -> bool:
        return self.areas.ndim == 1

    def static_areas(self, time: float | None = None) -> np.ndarray:
        """(n,) float, m^2: the areas at ``time`` (linear between frames; the first frame if None)."""
        if self.is_static:
            return self.areas.copy()
        assert self.times is not None
        if time is None:
            return self.areas[0].copy()
        t = float(np.clip(time, self.times[0], self.times[-1]))
        k = int(np.clip(np.searchsorted(self.times, t) - 1, 0, self.times.size - 2))
        w = (t - self.times[k]) / (self.times[k + 1] - self.times[k])
        return (1 - w) * self.areas[k] + w * self.areas[k + 1]

    def at(self, time: float | None = None) -> AreaFunction:
        """The static area function at ``time``."""
        return AreaFunction(self.lengths, self.static_areas(time), curvature=self.curvature, name=self.name)

    def resample(self, n_sections: int) -> AreaFunction:
        """The same tract on ``n_sections`` equal sections, each area the length-weighted mean of the
        original over it (tract volume preserved)."""
        if n_sections < 1:
            raise InputError("n_sections must be >= 1", "n_sections")
        old = self.edges
        new = np.linspace(0.0, old[-1], n_sections + 1)
        # overlap matrix (new x old)
        lo = np.maximum(new[:-1, None], old[None, :-1])
        hi = np.minimum(new[1:, None], old[None, 1:])
        w = np.clip(hi - lo, 0.0, None)
        w /= w.sum(axis=1, keepdims=True)
        areas = self.areas @ w.T if self.areas.ndim == 2 else w @ self.areas
        curv = None if self.curvature is None else w @ self.curvature
        return AreaFunction(np.diff(new), areas, self.times, curv, self.name)

    def scaled(self, length_factor: float) -> AreaFunction:
        """The tract with every section length multiplied by ``length_factor`` (curvature divided)."""
        curv = None if self.curvature is None else self.curvature / length_factor
        return AreaFunction(self.lengths * length_factor, self.areas, self.times, curv, self.name)


def uniform_tube(length: float = 0.175, area: float = 3e-4, n_sections: int = 40) -> AreaFunction:
    """A straight uniform tube: ``length`` m, ``area`` m^2, ``n_sections`` equal sections."""
    if length <= 0 or area <= 0:
        raise InputError("length and area must be > 0", "uniform_tube")
    return AreaFunction(np.full(n_sections, length / n_sections), np.full(n_sections, area), name="uniform")


def from_samples(positions: np.ndarray, areas: np.ndarray, *, times: np.ndarray | None = None,
                 curvature: np.ndarray | None = None, name: str = "") -> AreaFunction:
    """Area function from areas sampled at centre-line positions (m, m^2); glottis = first position.

    ``areas`` (k,) or (frames, k); each of the k - 1 sections between consecutive samples gets the mean
    area of its two ends (and the mean curvature).
    """
    s = np.asarray(positions, dtype=float).reshape(-1)
    a = np.asarray(areas, dtype=float)
    if s.size < 2:
        raise InputError("need at least two sample positions", "positions")
    if np.any(np.diff(s) <= 0):
        raise InputError("positions must increase from glottis to lips", "positions")
    if a.shape[-1] != s.size:
        raise InputError(f"areas has {a.shape[-1]} samples, positions {s.size}", "areas")
    mid = 0.5 * (a[..., :-1] + a[..., 1:])
    curv = None
    if curvature is not None:
        k = np.asarray(curvature, dtype=float).reshape(-1)
        curv = 0.5 * (k[:-1] + k[1:])
    return AreaFunction(np.diff(s), mid, times, curv, name)


# -- CSV ---------------------------------------------------------------------------------------
_LENGTH_COLS = ("length_cm", "area_cm2")
_POSITION_COLS = ("position_cm", "area_cm2")


def load_area_csv(path: str | Path) -> AreaFunction:
    """Reads an area-function CSV (layouts in the module docstring); returns SI units.

    Raises :class:`FormatError` naming the file, line and problem for anything malformed.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise FormatError("file not found", path) from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(f"cannot read: {exc}", path) from exc
    rows: list[tuple[int, list[str]]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        rows.append((lineno, [c.strip() for c in next(csv.reader([stripped]))]))
    if not rows:
        raise FormatError("empty area-function file", path)
    header = [h.lower() for h in rows[0][1]]
    timed = bool(header) and header[0] == "time_s"
    cols = tuple(header[1:] if timed else header)
    if cols not in (_LENGTH_COLS, _POSITION_COLS):
        raise FormatError(
            f"header {','.join(rows[0][1])!r} not understood; expected 'length_cm,area_cm2' or "
            "'position_cm,area_cm2', optionally after 'time_s'", path)
    values = []
    for lineno, cells in rows[1:]:
        if len(cells) != len(header):
            raise FormatError(f"line {lineno}: {len(cells)} values, expected {len(header)}", path)
        try:
            values.append([float(c) for c in cells])
        except ValueError as exc:
            raise FormatError(f"line {lineno}: not a number ({exc})", path) from exc
    if not values:
        raise FormatError("no data rows", path)
    data = np.asarray(values)
    if not np.all(np.isfinite(data)):
        raise FormatError("non-finite value", path)
    if timed:
        times, inverse = np.unique(data[:, 0], return_inverse=True)
        counts = np.bincount(inverse)
        if np.any(counts != counts[0]):
            raise FormatError("every time frame must have the same number of rows", path)
        order = np.argsort(inverse, kind="stable")
        frames = data[order].reshape(times.size, counts[0], data.shape[1])
        geo = frames[0, :, 1]
        if not np.allclose(frames[:, :, 1], geo[None, :]):
            raise FormatError("positions/lengths must be the same in every time frame", path)
        areas = frames[:, :, 2] * CM2
    else:
        times = None
        geo = data[:, 0]
        areas = data[:, 1] * CM2
    try:
        if cols == _LENGTH_COLS:
            return AreaFunction(geo * CM, areas, times, name=path.stem)
        return from_samples(geo * CM, areas, times=times, name=path.stem)
    except InputError as exc:
        raise FormatError(exc.problem, path) from exc


def area_csv_text(area_function: AreaFunction) -> str:
    """The CSV text (``length_cm,area_cm2`` layout, with ``time_s`` when time-varying)."""
    af = area_function
    buf = io.StringIO()
    buf.write("# vocal-tract area function, glottis first\n")
    if af.is_static:
        buf.write("length_cm,area_cm2\n")
        for length, area in zip(af.lengths, af.areas, strict=True):
            buf.write(f"{length / CM:.6g},{area / CM2:.6g}\n")
    else:
        assert af.times is not None
        buf.write("time_s,length_cm,area_cm2\n")
        for t, frame in zip(af.times, af.areas, strict=True):
            for length, area in zip(af.lengths, frame, strict=True):
                buf.write(f"{t:.6g},{length / CM:.6g},{area / CM2:.6g}\n")
    return buf.getvalue()


def save_area_csv(area_function: AreaFunction, path: str | Path) -> None:
    """Writes the CSV atomically (temporary file + rename)."""
    path = Path(path)
    text = area_csv_text(area_function)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
