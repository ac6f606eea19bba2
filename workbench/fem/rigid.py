"""Rigid bodies: mass and inertia of a closed triangle surface and a density (divergence theorem)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from workbench.errors import InputError


def mass_properties(vertices: np.ndarray, faces: np.ndarray, density: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass (kg), centre of mass (3,) m and inertia (3, 3) kg m^2 about the centre of mass.

    vertices (n, 3) m, faces (m, 3) int, closed and outward-oriented. Sums signed tetrahedra from the
    origin to every face (the divergence theorem).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise InputError("need vertices (n, 3) and faces (m, 3)", "surface")
    ref = v.mean(axis=0)  # integrate about a nearby point to limit cancellation
    a, b, c = v[f[:, 0]] - ref, v[f[:, 1]] - ref, v[f[:, 2]] - ref
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    V = float(vol.sum())
    if not V > 0:
        raise InputError(f"surface encloses a non-positive volume {V:.3g} m^3 (open or inward faces?)", "surface")
    com = ((a + b + c) * vol[:, None]).sum(axis=0) / (4.0 * V)
    s = a + b + c
    cov = (np.einsum("t,ti,tj->ij", vol, a, a) + np.einsum("t,ti,tj->ij", vol, b, b)
           + np.einsum("t,ti,tj->ij", vol, c, c) + np.einsum("t,ti,tj->ij", vol, s, s)) / 20.0
    cov_c = density * (cov - V * np.outer(com, com))
    inertia = np.trace(cov_c) * np.eye(3) - cov_c
    return density * V, com + ref, inertia


@dataclass
class RigidBody:
    """A rigid body; its frame origin is the centre of mass, its initial orientation the world axes.

    mass kg; inertia (3, 3) kg m^2 in the body frame; position (3,) m; vertices (k, 3) m in the body frame
    (for display); dynamic False = fixed in space (e.g. the maxilla); damping (linear N s/m, angular N m s).
    """

    name: str
    mass: float
    inertia: np.ndarray
    position: np.ndarray
    vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int64))
    dynamic: bool = True
    damping: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        self.inertia = np.asarray(self.inertia, dtype=np.float64).reshape(3, 3)
        self.position = np.asarray(self.position, dtype=np.float64).reshape(3)
        if not self.mass > 0:
            raise InputError(f"mass must be > 0, got {self.mass}", self.name)

    @classmethod
    def from_surface(cls, name: str, vertices: np.ndarray, faces: np.ndarray, density: float = 2000.0,
                     dynamic: bool = True) -> RigidBody:
        """Body of uniform ``density`` kg/m^3 enclosed by a closed surface (vertices (n, 3) m)."""
        m, com, inertia = mass_properties(vertices, faces, density)
        return cls(name, m, inertia, com, np.asarray(vertices, float) - com, np.asarray(faces, np.int64), dynamic)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices (..., 3, 3) of vectors (..., 3)."""
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def rotation(theta: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of the rotation vector theta (3,) rad (Rodrigues)."""
    t = float(np.linalg.norm(theta))
    if t < 1e-14:
        return np.eye(3) + skew(theta)
    k = skew(np.asarray(theta) / t)
    return np.eye(3) + np.sin(t) * k + (1.0 - np.cos(t)) * (k @ k)
