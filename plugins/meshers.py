"""Built-in FE mesher: the mixed-element (hex, wedge, pyramid, tet) mesher of ``workbench.meshing``."""

from __future__ import annotations

from typing import Any

import numpy as np


class MixedElementMesher:
    """Hexahedral grid with conforming mixed-element boundary patterns (``workbench.meshing.mixed``)."""

    name = "mixed"

    def mesh(self, vertices: np.ndarray, faces: np.ndarray, element_size: float, **options: Any) -> Any:
        from workbench.meshing.mixed import mesh_surface

        return mesh_surface(vertices, faces, element_size, **options).mesh


MIXED_ELEMENT_MESHER = MixedElementMesher()
