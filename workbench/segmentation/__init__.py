"""Shape-matching tongue segmentation (thesis Section 3.2), headless: the source model, the engine with
its recorded commands, metrics, the simulated expert and the evaluation protocol.

Public API: :class:`SourceModel`, :class:`EngineParams`, :class:`SegmentationModel`, :class:`Spring`,
:mod:`workbench.segmentation.metrics`, :class:`workbench.segmentation.loop.EngineLoop`,
:mod:`workbench.segmentation.oracle`, :mod:`workbench.segmentation.protocol`.
"""

from workbench.segmentation.engine import Drag, SegmentationModel, Spring
from workbench.segmentation.params import EngineParams
from workbench.segmentation.source import SourceModel

__all__ = ["Drag", "EngineParams", "SegmentationModel", "SourceModel", "Spring"]
