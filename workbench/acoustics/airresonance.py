"""3D Helmholtz resonances of an airway's own air volume, beside the 1D Webster resonances of the same
airway's area function and the length-scaled comparison SR (Aalto et al. 2014; thesis chapter 5).

Pipeline: :func:`~workbench.acoustics.airvolume.prepare_airway` (cut at the glottis and the mouth where
the openings are not clean), :func:`~workbench.acoustics.airvolume.close_airway`,
:func:`~workbench.acoustics.airvolume.mesh_air_volume` (Gmsh tetrahedra),
:func:`~workbench.acoustics.helmholtz.helmholtz_resonances` (Dirichlet at the mouth cap, rigid walls,
the glottis cap closed or absorbing), and for the same cut surface
:func:`~workbench.acoustics.airway.area_function_from_airway` then
:func:`~workbench.acoustics.webster.webster_resonances` and
:func:`~workbench.acoustics.webster.scaled_resonances`. SI units.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from workbench.acoustics.airvolume import ClosedAirway, close_airway, mesh_air_volume, prepare_airway
from workbench.acoustics.airway import Airway, area_function_from_airway, centre_line
from workbench.acoustics.area import AreaFunction
from workbench.acoustics.chain import C_SOUND
from workbench.acoustics.helmholtz import HelmholtzResult, helmholtz_resonances
from workbench.acoustics.tubemesh import TubeMesh
from workbench.acoustics.webster import scaled_resonances, webster_resonances
from workbench.errors import ConvergenceError, InputError


@dataclass(frozen=True, eq=False)
class AirwayResonances:
    """Helmholtz (3D) and Webster (1D) resonances (Hz) of one airway.

    helmholtz: (n,) Hz; damping (n,) 1/s; webster (n,) Hz (same glottis condition); sr_factor and sr (n,) Hz
    (Webster after scaling the centre-line length so that F1-F3 match Helmholtz on average; NaN if no
    factor in [0.5, 2] does); surface_volume and mesh_volume m^3; mouth_area and glottis_area m^2 (caps of
    the closed surface); area_function of the same cut surface; n_tets, n_dofs; mesh_seconds and
    solve_seconds (wall clock); modes (nodes, n) potentials of the closed-glottis problem on ``mesh``.
    """

    helmholtz: np.ndarray
    damping: np.ndarray
    webster: np.ndarray
    sr_factor: float
    sr: np.ndarray
    surface_volume: float
    mesh_volume: float
    mouth_area: float
    glottis_area: float
    area_function: AreaFunction
    n_tets: int
    n_dofs: int
    mesh_seconds: float
    solve_seconds: float
    mesh: TubeMesh
    closed: ClosedAirway
    modes: np.ndarray

    def as_dict(self) -> dict:
        """JSON-ready summary (no arrays of the mesh)."""
        return {
            "helmholtz_hz": self.helmholtz.tolist(), "damping_per_s": self.damping.tolist(),
            "webster_hz": self.webster.tolist(), "sr_factor": self.sr_factor, "sr_hz": self.sr.tolist(),
            "surface_volume_m3": self.surface_volume, "mesh_volume_m3": self.mesh_volume,
            "mouth_area_m2": self.mouth_area, "glottis_area_m2": self.glottis_area,
            "tract_length_m": self.area_function.length, "n_tets": self.n_tets, "n_dofs": self.n_dofs,
            "mesh_seconds": self.mesh_seconds, "solve_seconds": self.solve_seconds,
        }


def airway_resonances(airway: Airway, h: float = 0.002, n: int = 4, *, c: float = C_SOUND,
                      glottis: Literal["closed", "absorbing"] = "absorbing", n_planes: int = 20,
                      prepared: Airway | None = None, remesh: bool = False) -> AirwayResonances:
    """Resonances of the air volume of ``airway`` meshed at size ``h`` (m), and of its area function.

    ``glottis``: "absorbing" is the digest's condition (lambda Phi + c dPhi/dnu = 0 on the glottis cap;
    Webster lambda Phi - c Phi' = 0 at s = 0), "closed" a rigid glottis in both models. ``prepared``: the
    already cut surface (:func:`prepare_airway`), to mesh one airway at several sizes. ``remesh``: see
    :func:`~workbench.acoustics.airvolume.mesh_air_volume`.
    """
    if n < 3:
        raise InputError("must be >= 3 (SR matches the three lowest resonances)", "n")
    cut = prepare_airway(airway) if prepared is None else prepared
    closed = close_airway(cut)
    t0 = time.perf_counter()
    mesh = mesh_air_volume(closed, h, remesh=remesh)
    t1 = time.perf_counter()
    res: HelmholtzResult = helmholtz_resonances(mesh, n, c=c, glottis=glottis)
    t2 = time.perf_counter()
    line = centre_line(cut)
    af, _, _ = area_function_from_airway(cut, n_planes=n_planes, line=line)
    web = webster_resonances(af, n, c=c, glottis=glottis).frequencies
    try:
        factor, sr = scaled_resonances(af, res.frequencies, n=n, c=c, glottis=glottis)
    except ConvergenceError:
        factor, sr = float("nan"), np.full(n, np.nan)
    from workbench.acoustics.airvolume import GLOTTIS, MOUTH

    return AirwayResonances(res.frequencies, res.damping, web, float(factor), np.asarray(sr), closed.volume,
                            mesh.volume, closed.cap_area(MOUTH), closed.cap_area(GLOTTIS), af, res.n_tets,
                            res.n_dofs, t1 - t0, t2 - t1, mesh, closed, res.modes)
