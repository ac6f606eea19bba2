"""Centre line, area function and resonances of an airway segmented from images, and its figure.

From a :class:`~workbench.imaging.airway.TractSegmentation`: the open surface
(:func:`~workbench.imaging.airway.open_tract_surface`), its centre line
(:func:`~workbench.imaging.airway.tract_centre_line`), the area function of the sections normal to it
(:func:`workbench.acoustics.airway.area_function_from_airway`), the 1D Webster resonances of that area
function (:func:`workbench.acoustics.webster.webster_resonances`, curvature corrected) and the 3D
Helmholtz resonances of the air volume itself (:func:`workbench.acoustics.airvolume.close_airway`,
:func:`~workbench.acoustics.airvolume.mesh_air_volume`,
:func:`workbench.acoustics.helmholtz.helmholtz_resonances`), both with the glottis end closed (rigid) and
absorbing, the mouth end open. Acoustic quantities are SI; the summary gives lengths in mm and areas in
cm^2 as well.

The pharynx is the part of the centre line from its lower end up to the first station where the line
turns more than 45 degrees away from vertical (towards the mouth).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from workbench.errors import InputError
from workbench.imaging.airway import TractSegmentation, open_tract_surface, tract_centre_line
from workbench.imaging.volume import Volume


@dataclass(frozen=True, eq=False)
class TractAcoustics:
    """Acoustic description of one segmented tract.

    airway: the open surface (:class:`workbench.acoustics.airway.Airway`, m); line: (k, 3) float m, its
    centre line glottis to lips; area_function: :class:`workbench.acoustics.area.AreaFunction` (m, m^2);
    stations: (n,) float m, arc length of each section's plane; areas: (n,) float m^2 at the stations;
    pharynx: (n,) bool, stations in the pharynx; helmholtz, webster: dict glottis condition -> (n_res,)
    float Hz; surface_volume: m^3 enclosed by the closed surface; n_tets; seconds: wall clock of the
    whole analysis.
    """

    airway: Any
    line: np.ndarray
    area_function: Any
    stations: np.ndarray
    areas: np.ndarray
    pharynx: np.ndarray
    helmholtz: dict[str, np.ndarray]
    webster: dict[str, np.ndarray]
    surface_volume: float
    n_tets: int
    seconds: float

    @property
    def length(self) -> float:
        """Centre-line length, m."""
        return float(np.linalg.norm(np.diff(self.line, axis=0), axis=1).sum())

    @property
    def pharynx_length(self) -> float:
        """Arc length (m) from the lower end to the top of the pharynx."""
        return float(self.stations[self.pharynx].max()) if self.pharynx.any() else 0.0

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (mm, cm^2, Hz)."""
        ph = self.areas[self.pharynx] if self.pharynx.any() else np.array([np.nan])
        return {
            "centre_line_length_mm": self.length * 1e3,
            "pharynx_length_mm": self.pharynx_length * 1e3,
            "pharynx_area_cm2": {"min": float(ph.min() * 1e4), "max": float(ph.max() * 1e4)},
            "tract_area_cm2": {"min": float(self.areas.min() * 1e4), "max": float(self.areas.max() * 1e4)},
            "surface_volume_mm3": self.surface_volume * 1e9,
            "area_function": {"position_mm": (self.stations * 1e3).tolist(), "area_cm2": (self.areas * 1e4).tolist()},
            "helmholtz_hz": {k: v.tolist() for k, v in self.helmholtz.items()},
            "webster_hz": {k: v.tolist() for k, v in self.webster.items()},
            "n_tets": self.n_tets,
            "seconds": self.seconds,
        }


def _pharynx(line: np.ndarray, stations: np.ndarray) -> np.ndarray:
    """(n,) bool: the stations below the first point where the line's tangent is more than 45 degrees
    from vertical (after it has been within 45 degrees)."""
    from workbench.acoustics.tubemesh import transported_frames

    t, _, _ = transported_frames(line)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    up = np.abs(t[:, 2]) >= np.cos(np.pi / 4)
    if not up.any():
        return np.zeros(stations.size, dtype=bool)
    first = int(np.argmax(up))
    after = np.nonzero(~up[first:])[0]
    top = s[first + after[0]] if after.size else s[-1]
    return stations <= top


def tract_acoustics(seg: TractSegmentation, image: Volume, *, h: float = 0.003, n: int = 4,
                    n_planes: int = 30) -> TractAcoustics:
    """Centre line, area function and resonances of a segmented tract (see the module docstring).

    ``h``: tetrahedron size (m) of the air-volume mesh; ``n``: resonances per model; ``n_planes``:
    section planes of the area function.
    """
    from workbench.acoustics.airvolume import close_airway, mesh_air_volume
    from workbench.acoustics.airway import area_function_from_airway
    from workbench.acoustics.helmholtz import helmholtz_resonances
    from workbench.acoustics.webster import webster_resonances

    if n < 1:
        raise InputError(f"must be >= 1, got {n}", "n")
    t0 = time.perf_counter()
    airway = open_tract_surface(seg, image)
    line = tract_centre_line(seg, airway)
    af, origins, _ = area_function_from_airway(airway, n_planes=n_planes, line=line)
    s_line = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    stations = np.array([s_line[int(np.argmin(np.linalg.norm(line - o, axis=1)))] for o in origins])
    edges = np.concatenate([[0.0], np.cumsum(af.lengths)])
    areas = np.interp(stations, 0.5 * (edges[:-1] + edges[1:]), af.areas)
    closed = close_airway(airway)
    mesh = mesh_air_volume(closed, h)
    helm, web = {}, {}
    for gl in ("closed", "absorbing"):
        helm[gl] = helmholtz_resonances(mesh, n, glottis=gl).frequencies  # type: ignore[arg-type]
        web[gl] = webster_resonances(af, n, glottis=gl).frequencies  # type: ignore[arg-type]
    return TractAcoustics(airway, line, af, stations, areas, _pharynx(line, stations), helm, web,
                          closed.volume, int(mesh.tets.shape[0]), time.perf_counter() - t0)


def plot_tract(image: Volume, seg: TractSegmentation, ac: TractAcoustics, path: str | Path, *,
               title: str = "") -> Path:
    """PNG: the image's sagittal slice through the tract with the label outline, the geodesic path and
    the centre line; an axial slice through the oropharynx; the area function; the resonances of both
    models. Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    data = np.asarray(image.data, dtype=float)
    lab = np.asarray(seg.label.data) > 0
    ijk_line = image.world_to_voxel(ac.line * 1e3)
    ijk_path = image.world_to_voxel(seg.path)
    i0 = int(np.clip(np.rint(np.median(ijk_line[:, 0])), 0, image.shape[0] - 1))
    sp = np.linalg.norm(image.affine[:3, :3], axis=0)
    vmax = float(np.percentile(data, 99.0))
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.6), gridspec_kw={"width_ratios": [1.25, 1.0, 1.2, 1.0]})
    ax = axes[0]
    ext = (-0.5 * sp[1], (image.shape[1] - 0.5) * sp[1], -0.5 * sp[2], (image.shape[2] - 0.5) * sp[2])
    ax.imshow(data[i0].T, origin="lower", cmap="gray", vmin=0, vmax=vmax, extent=ext)
    ax.contour(np.arange(image.shape[1]) * sp[1], np.arange(image.shape[2]) * sp[2], lab[i0].T.astype(float),
               [0.5], colors="r", linewidths=1)
    ax.plot(ijk_path[:, 1] * sp[1], ijk_path[:, 2] * sp[2], "y.", ms=2, label="geodesic path")
    ax.plot(ijk_line[:, 1] * sp[1], ijk_line[:, 2] * sp[2], "c-", lw=1.5, label="centre line")
    ax.set_xlabel("j x spacing (mm; anterior left, posterior right)")
    ax.set_ylabel("z (mm)")
    ax.set_title(f"sagittal slice i = {i0}: tract label (red)", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    ax = axes[1]
    ph = np.nonzero(ac.pharynx)[0]
    k_st = ph[len(ph) // 2] if ph.size else len(ac.stations) // 2
    z_mm = float(np.interp(ac.stations[k_st], np.concatenate([[0.0], np.cumsum(np.linalg.norm(
        np.diff(ac.line, axis=0), axis=1))]), ac.line[:, 2]) * 1e3)
    k0 = int(np.clip(np.rint(image.world_to_voxel(np.array([[0.0, 0.0, z_mm]]))[0, 2]), 0, image.shape[2] - 1))
    ax.imshow(data[:, :, k0].T, cmap="gray", vmin=0, vmax=vmax)
    ax.contour(lab[:, :, k0].T.astype(float), [0.5], colors="r", linewidths=1)
    ax.set_title(f"axial slice k = {k0} (z = {k0 * sp[2]:.0f} mm)", fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    ax = axes[2]
    ax.step(np.concatenate([[0.0], np.cumsum(ac.area_function.lengths)]) * 1e3,
            np.concatenate([ac.area_function.areas[:1], ac.area_function.areas]) * 1e4, where="pre", color="k",
            label="area function (sections)")
    ax.plot(ac.stations * 1e3, ac.areas * 1e4, "o", ms=3, color="C0", label="plane sections")
    if ph.size:
        ax.axvspan(0, ac.pharynx_length * 1e3, color="C1", alpha=0.15, label="pharynx")
    ax.set_xlabel("distance from the lower end (mm)")
    ax.set_ylabel("area (cm$^2$)")
    ax.set_title(f"area function, centre line {ac.length * 1e3:.0f} mm", fontsize=9)
    ax.legend(fontsize=7)
    ax = axes[3]
    n = len(ac.helmholtz["closed"])
    x = np.arange(1, n + 1)
    for dx, (name, vals, col) in zip((-0.3, -0.1, 0.1, 0.3), (
            ("3D Helmholtz, closed", ac.helmholtz["closed"], "C0"), ("Webster, closed", ac.webster["closed"], "C1"),
            ("3D Helmholtz, absorbing", ac.helmholtz["absorbing"], "C2"),
            ("Webster, absorbing", ac.webster["absorbing"], "C3")), strict=True):
        ax.bar(x + dx, vals, width=0.2, color=col, label=name)
    ax.set_xticks(x, [f"R{k}" for k in x])
    ax.set_ylabel("Hz")
    ax.set_title("resonances (glottis end closed / absorbing)", fontsize=9)
    ax.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
