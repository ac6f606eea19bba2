"""Headless modelling: an editable subject FE tongue model, its fibre edits, fibre-set files and comparisons.

* :mod:`~workbench.modelling.editable` - :class:`EditableModel`: mesh (mm), muscle fibres under a
  recorded, undoable :class:`~workbench.muscles.editing.FibreEditor`, attachments and material; its
  static deformation under muscle activations.
* :mod:`~workbench.modelling.build` - building one: from a closed surface by the subject pipeline
  (the same :func:`workbench.meshing.subject.build_subject_model` as ``workbench mesh subject``), from a
  saved subject model folder, or from a tongue model description such as the built-in generic model.
* :mod:`~workbench.modelling.picking` - distances from a view ray to fibres (picking).
* :mod:`~workbench.modelling.fibre_files` - fibre sets as files: the workbench JSON and ArtiSynth's
  ``Fibers.mac``, checked against the mesh they are loaded onto.
* :mod:`~workbench.modelling.compare` - the same activation before and after edits.

The browser's Model tab (:mod:`workbench.app.panels.modelling`) and the command line
(``workbench model compare``) are views of this package.
"""

from workbench.modelling.build import build_model, from_subject, from_tongue_model, load_editable
from workbench.modelling.editable import EditableModel, group_of
from workbench.modelling.picking import ray_fibre_distances, ray_segment_distances

__all__ = [
    "EditableModel",
    "build_model",
    "from_subject",
    "from_tongue_model",
    "group_of",
    "load_editable",
    "ray_fibre_distances",
    "ray_segment_distances",
]
