"""Cine tracking: a tongue segmentation propagated frame by frame through a cine series, the tissue
motion estimated from it as displacement fields in the inverse module's format, and both measured
against a cine phantom's truth.

- :mod:`~workbench.tracking.cinedata`: reading a cine folder (``workbench phantom cine``) and the
  frame-0 source model;
- :mod:`~workbench.tracking.propagate`: frame 0 segmented by the engine (gestures allowed on any frame),
  each later frame started from the previous frame's result;
- :mod:`~workbench.tracking.motion`: displacement fields from the frame-to-frame surfaces;
- :mod:`~workbench.tracking.tags`: displacement fields from tagged stacks (harmonic phase inside the
  tracked tongue, a divergence-penalised fit), used when the cine has them;
- :mod:`~workbench.tracking.evaluate`: per-frame Dice / MHD and field errors against the truth;
- :mod:`~workbench.tracking.run`: the whole run on a cine folder, written to an output folder.
"""
