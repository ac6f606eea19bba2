"""Type aliases used across the workbench. Shapes and units are stated in each docstring that uses them."""

from __future__ import annotations

from os import PathLike
from typing import Any, TypeAlias

import numpy.typing as npt

# Array aliases name the intended dtype for readers; the type checker sees any ndarray (numpy's dtype
# inference through arithmetic is too weak to check dtypes usefully).
FloatArray: TypeAlias = npt.NDArray[Any]  #: float64 by convention
IntArray: TypeAlias = npt.NDArray[Any]  #: int64 by convention
BoolArray: TypeAlias = npt.NDArray[Any]  #: bool
Points: TypeAlias = FloatArray  #: (n, 3) float, world coordinates (mm unless the docstring says SI)
Faces: TypeAlias = IntArray  #: (m, 3) int, triangle vertex indices, counter-clockwise seen from outside
Affine: TypeAlias = FloatArray  #: (4, 4) float, voxel index (i, j, k, 1) -> world RAS+ mm
StrPath: TypeAlias = str | PathLike[str]
