"""Tongue-jaw-hyoid models: the model description and its file format, the ArtiSynth importer, the built-in
generic model, the FE build and forward simulation (SI units, RAS+; see ``workbench/CONVENTIONS.md``).

Public API: ``TongueJawModel`` (``workbench.anatomy.model``), ``default_model()`` (``.generic``),
``import_artisynth(path)`` (``.artisynth``), ``build_fe(model, bones=..., muscles=...)`` (``.build``),
``workbench.anatomy.simulate.simulate(model, activations, mode=..., bones=...)``, plots in ``.plots``.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "TongueJawModel": "workbench.anatomy.model",
    "RigidBodySpec": "workbench.anatomy.model",
    "TMJSpec": "workbench.anatomy.model",
    "default_model": "workbench.anatomy.generic",
    "import_artisynth": "workbench.anatomy.artisynth",
    "build_fe": "workbench.anatomy.build",
    "FEHandles": "workbench.anatomy.build",
    "SimulationResult": "workbench.anatomy.simulate",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'workbench.anatomy' has no attribute {name!r}")
