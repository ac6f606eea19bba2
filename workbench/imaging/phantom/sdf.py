"""Implicit shapes: approximate signed distance functions (mm, negative inside) on coordinate arrays.

Every function takes the three coordinate arrays ``x, y, z`` (any common broadcastable shape, float32
or float64, mm, in the shape's own frame) and returns an array of that shape. The values are exact or
first-order approximations of the Euclidean signed distance near the zero level set, which is all the
partial-volume ramp (:func:`occupancy`) and the surface extraction need.
"""

from __future__ import annotations

import numpy as np

Array = np.ndarray


def ellipsoid(x: Array, y: Array, z: Array, centre: tuple[float, float, float],
              semi: tuple[float, float, float]) -> Array:
    """Axis-aligned ellipsoid with ``semi`` axes (3,) mm about ``centre`` (3,) mm.

    Uses the ratio k0 (k0 - 1) / k1 with k0 = |p / r| and k1 = |p / r^2|, exact on the surface's
    normal direction to first order and well behaved inside.
    """
    a, b, c = (float(s) for s in semi)
    px = (x - centre[0]) / a
    py = (y - centre[1]) / b
    pz = (z - centre[2]) / c
    k0 = np.sqrt(px * px + py * py + pz * pz)
    k1 = np.sqrt((px / a) ** 2 + (py / b) ** 2 + (pz / c) ** 2)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-6)


def rotated(x: Array, y: Array, z: Array, centre: tuple[float, float, float],
            rotation: np.ndarray) -> tuple[Array, Array, Array]:
    """Coordinates of the points in a frame centred at ``centre`` whose axes are the columns of ``rotation`` (3, 3)."""
    dx = x - centre[0]
    dy = y - centre[1]
    dz = z - centre[2]
    r = np.asarray(rotation, dtype=np.float64)
    u = r[0, 0] * dx + r[1, 0] * dy + r[2, 0] * dz
    v = r[0, 1] * dx + r[1, 1] * dy + r[2, 1] * dz
    w = r[0, 2] * dx + r[1, 2] * dy + r[2, 2] * dz
    return u, v, w


def oriented_ellipsoid(x: Array, y: Array, z: Array, centre: tuple[float, float, float],
                       semi: tuple[float, float, float], rotation: np.ndarray) -> Array:
    """Ellipsoid whose semi axes lie along the columns of ``rotation`` (3, 3)."""
    u, v, w = rotated(x, y, z, centre, rotation)
    return ellipsoid(u, v, w, (0.0, 0.0, 0.0), semi)


def segment_distance_2d(u: Array, v: Array, a: tuple[float, float], b: tuple[float, float]) -> Array:
    """Distance (mm) in the plane from points (u, v) to the segment a-b."""
    ax, ay = a
    bx, by = b
    ex, ey = bx - ax, by - ay
    pu = u - ax
    pv = v - ay
    t = np.clip((pu * ex + pv * ey) / (ex * ex + ey * ey), 0.0, 1.0)
    du = pu - t * ex
    dv = pv - t * ey
    return np.sqrt(du * du + dv * dv)


def arch_distance(x: Array, y: Array, y_centre: float, radius: float,
                  back: tuple[float, float]) -> Array:
    """In-plane distance to a U-shaped curve (dental arch, hyoid).

    The curve is the anterior half circle of ``radius`` about (0, ``y_centre``) (the part with
    y >= y_centre) continued by two straight segments from (+-radius, y_centre) to
    (+-back[0], back[1]), which may diverge (a mandible widens towards its angles).
    """
    rho = np.sqrt(x * x + (y - y_centre) ** 2)
    d_circle = np.where(y >= y_centre, np.abs(rho - radius), np.inf)
    ax = np.abs(x)  # both sides share one segment by symmetry
    d_side = segment_distance_2d(ax, y, (radius, y_centre), back)
    return np.minimum(d_circle, d_side)


def tube_section(d_plane: Array, dz: Array, half_width: float, half_height: float) -> Array:
    """Signed distance of a tube with elliptical cross-section, from the in-plane distance to its axis curve.

    ``d_plane`` (>= 0) is the distance from the axis curve within the curve's plane and ``dz`` the
    height above that plane; the section's half-width lies in the plane, its half-height along z.
    """
    a = float(half_width)
    c = float(half_height)
    pa = d_plane / a
    pc = dz / c
    k0 = np.sqrt(pa * pa + pc * pc)
    k1 = np.sqrt((pa / a) ** 2 + (pc / c) ** 2)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-6)


def smooth_union(a: Array, b: Array, k: float) -> Array:
    """Polynomial smooth minimum of two distances with blending radius ``k`` mm (k = 0: plain union)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def intersection(a: Array, b: Array) -> Array:
    """Points inside both shapes."""
    return np.maximum(a, b)


def subtraction(a: Array, b: Array) -> Array:
    """Points inside ``a`` and outside ``b``."""
    return np.maximum(a, -b)


def half_space(coord: Array, level: float, inside_below: bool = True) -> Array:
    """The half space coord <= level (``inside_below``) or coord >= level, as a signed distance."""
    return coord - level if inside_below else level - coord


def occupancy(d: Array, width: float) -> Array:
    """Fraction of a voxel inside a shape from its signed distance ``d`` (mm) at the voxel centre.

    The linear ramp 0.5 - d / width clipped to [0, 1] is the exact volume fraction of a cube of side
    ``width`` cut by a plane parallel to one face; it is 0.5 on the surface itself.
    """
    return np.clip(0.5 - d / width, 0.0, 1.0)


def rotation_x(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +x (right-handed)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_y(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +y."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_z(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
