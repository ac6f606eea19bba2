"""Airway surfaces and their area functions by name, shared by the command line and the backend.

An airway is named ``"default"`` (the built-in airway, :func:`~workbench.acoustics.airway.default_airway`),
``"model"`` (the built-in airway fitted to the generic tongue-jaw model) or by the path of an OBJ surface.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from workbench.acoustics.area import AreaFunction
from workbench.types import FloatArray


def airway_surface(name: str) -> Any:
    """The :class:`~workbench.acoustics.airway.Airway` (m) called ``name``: "default", "model" or a path."""
    from workbench.acoustics.airway import airway_for_model, default_airway, load_airway

    if name == "default":
        return default_airway()
    if name == "model":
        from workbench.anatomy.generic import default_model

        return airway_for_model(default_model())
    return load_airway(Path(name))


def airway_area(name: str) -> tuple[AreaFunction, FloatArray]:
    """The area function (20 planes, SI) of the airway ``name`` and its smoothed centre line (k, 3) m.

    The surface is first cut where its glottis or mouth opening is not a clean planar ring
    (:func:`~workbench.acoustics.airvolume.prepare_airway`).
    """
    from workbench.acoustics.airvolume import prepare_airway
    from workbench.acoustics.airway import area_function_from_airway, centre_line, smooth_polyline

    airway = prepare_airway(airway_surface(name))
    line = centre_line(airway)
    af, _, _ = area_function_from_airway(airway, line=line)
    return af, smooth_polyline(line)


def bent_along(af: AreaFunction, centre: FloatArray) -> AreaFunction:
    """``af`` with the curvature (1/m) of the centre line ``centre`` (k, 3) m, scaled to the tract's length,
    at its section centres (what Webster's equation needs for a bent tube); ``af`` itself if it already has
    a curvature."""
    from workbench.acoustics.airway import polyline_curvature

    if af.curvature is not None:
        return af
    seg = np.linalg.norm(np.diff(centre, axis=0), axis=1)
    scale = af.length / seg.sum()
    arc = np.concatenate([[0.0], np.cumsum(seg)]) * scale
    kappa = polyline_curvature(centre) / scale
    return AreaFunction(af.lengths, af.areas, af.times, np.interp(af.centres, arc, kappa), af.name)
