"""Type aliases used across the workbench. Shapes and units are stated in each docstring that uses them."""

from __future__ import annotations

from os import PathLike
from typing import TypeAlias

import numpy as np
import numpy.typing as npt

FloatArray: TypeAlias = npt.NDArray[np.float64]
IntArray: TypeAlias = npt.NDArray[np.int64]
BoolArray: TypeAlias = npt.NDArray[np.bool_]
Points: TypeAlias = FloatArray  #: (n, 3) float, world coordinates (mm unless the docstring says SI)
Faces: TypeAlias = IntArray  #: (m, 3) int, triangle vertex indices, counter-clockwise seen from outside
Affine: TypeAlias = FloatArray  #: (4, 4) float, voxel index (i, j, k, 1) -> world RAS+ mm
StrPath: TypeAlias = str | PathLike[str]
