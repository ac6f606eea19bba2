"""Oral workbench: subject-specific biomechanical modelling of the mouth and airway.

Domain packages (no UI or web imports inside them): ``imaging``, ``anatomy``, ``segmentation``,
``meshing``, ``muscles``, ``fem``, ``inverse``, ``acoustics``, ``sessions``. The browser app lives in
``workbench.app``; the REST backend in the top-level ``server`` package; built-in plugins in ``plugins``.
Units, frames and array conventions: ``workbench/CONVENTIONS.md``.
"""

__version__ = "0.1.0"
