"""Points the FE core can apply forces at or measure: FE nodes, body-fixed points, world points, markers.

Each point's position is a linear function of the model's nodes or a rigid transform of a body, so its
velocity is ``J u`` for the reduced velocities ``u`` of the model (see ``FEModel.point_jacobian``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NodePoint:
    """FE node ``node`` (index into the mesh nodes)."""

    node: int


@dataclass(frozen=True)
class BodyPoint:
    """A point fixed to rigid body ``body`` (its name); ``local`` (3,) m in the body frame.

    Build with ``model.body_point(body_name, world_xyz)`` to give the point in world coordinates.
    """

    body: str
    local: tuple[float, float, float]


@dataclass(frozen=True)
class FixedPoint:
    """A fixed world point (3,) m."""

    position: tuple[float, float, float]


@dataclass(frozen=True)
class Marker:
    """A point embedded in an element: position ``sum_k weights[k] x[nodes[k]]``.

    element: global element index; natural (3,) natural coordinates in it; nodes (k,) int; weights (k,).
    """

    name: str
    element: int
    natural: tuple[float, float, float]
    nodes: tuple[int, ...]
    weights: tuple[float, ...]

    def position(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.weights) @ x[list(self.nodes)]


Point = NodePoint | BodyPoint | FixedPoint | Marker
