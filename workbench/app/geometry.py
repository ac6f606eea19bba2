"""Geometry of the browser view: slice planes in the 3D scene, click rays, mesh cross-sections, cameras.

Everything here is plain numpy (no viser, no engine) so that it is tested without a browser.
World coordinates are RAS+ millimetres (see ``workbench/CONVENTIONS.md``).

A slice image is drawn by viser as a rectangle in its node's local x-y plane, column index growing
along local +x and row index along local +y, visible from local +z only (checked in headless
Chromium). :class:`SlicePlane` holds the mapping pixel -> world and gives the node's pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.types import FloatArray

AXES = ("axial", "coronal", "sagittal")
#: World axis held constant by each slice orientation (axial = z, coronal = y, sagittal = x).
AXIS_INDEX = {"axial": 2, "coronal": 1, "sagittal": 0}


@dataclass(frozen=True)
class SlicePlane:
    """The world placement of a 2D slice image.

    Attributes
    ----------
    axis: "axial" | "coronal" | "sagittal".
    origin: (3,) float, mm, world position of the centre of pixel (row 0, col 0).
    col_step: (3,) float, mm, world step from one column to the next.
    row_step: (3,) float, mm, world step from one row to the next.
    shape: (rows, cols) of the image.
    """

    axis: str
    origin: FloatArray
    col_step: FloatArray
    row_step: FloatArray
    shape: tuple[int, int]

    @property
    def normal(self) -> FloatArray:
        """(3,) unit normal = col direction x row direction (the side the front image faces)."""
        n = np.cross(self.col_step, self.row_step)
        return n / np.linalg.norm(n)

    @property
    def center(self) -> FloatArray:
        """(3,) mm, world centre of the image rectangle."""
        rows, cols = self.shape
        return self.origin + 0.5 * (cols - 1) * self.col_step + 0.5 * (rows - 1) * self.row_step

    @property
    def size(self) -> tuple[float, float]:
        """(width, height) in mm of the drawn rectangle (pixel edges, not centres)."""
        rows, cols = self.shape
        return float(cols * np.linalg.norm(self.col_step)), float(rows * np.linalg.norm(self.row_step))

    def rotation(self, back: bool = False) -> FloatArray:
        """(3, 3) rotation local -> world of the image node; ``back`` gives the copy seen from behind.

        The back copy is turned half a turn about the row direction; its image must be mirrored
        left-right (see :func:`mirror_for_back`) to land on the same world points.
        """
        x = self.col_step / np.linalg.norm(self.col_step)
        y = self.row_step / np.linalg.norm(self.row_step)
        if back:
            x = -x
        z = np.cross(x, y)
        return np.column_stack([x, y, z])

    def pixel_to_world(self, rows: np.ndarray, cols: np.ndarray) -> FloatArray:
        """(n,) fractional rows and cols -> (n, 3) world mm."""
        rows = np.asarray(rows, dtype=np.float64)[..., None]
        cols = np.asarray(cols, dtype=np.float64)[..., None]
        return self.origin + cols * self.col_step + rows * self.row_step

    def world_to_pixel(self, points: np.ndarray) -> tuple[FloatArray, FloatArray]:
        """(n, 3) world mm -> fractional (rows (n,), cols (n,)) of their projection onto the plane."""
        d = np.atleast_2d(np.asarray(points, dtype=np.float64)) - self.origin
        cols = d @ self.col_step / float(self.col_step @ self.col_step)
        rows = d @ self.row_step / float(self.row_step @ self.row_step)
        return rows, cols

    def contains_pixel(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """(n,) bool: fractional pixel coordinates inside the drawn rectangle."""
        r, c = self.shape
        rows = np.asarray(rows)
        cols = np.asarray(cols)
        return (rows >= -0.5) & (rows <= r - 0.5) & (cols >= -0.5) & (cols <= c - 0.5)

    def intersect_ray(
        self, ray_origin: np.ndarray, ray_direction: np.ndarray
    ) -> tuple[float, FloatArray] | None:
        """Where a ray hits the image rectangle: ``(distance along the ray, point (3,) mm)`` or None.

        A ray parallel to the plane, pointing away from it, or hitting it outside the rectangle gives None.
        """
        o = np.asarray(ray_origin, dtype=np.float64)
        d = np.asarray(ray_direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        n = self.normal
        denom = float(d @ n)
        if abs(denom) < 1e-9:
            return None
        t = float((self.origin - o) @ n) / denom
        if t <= 0:
            return None
        p = o + t * d
        rows, cols = self.world_to_pixel(p)
        if not bool(self.contains_pixel(rows, cols)[0]):
            return None
        return t, p


def mirror_for_back(image: np.ndarray) -> np.ndarray:
    """The image of the back copy of a slice: columns reversed. (rows, cols, ...) -> same shape."""
    return np.ascontiguousarray(image[:, ::-1])


def rotation_to_wxyz(r: np.ndarray) -> FloatArray:
    """(3, 3) rotation matrix -> (4,) unit quaternion (w, x, y, z), w >= 0."""
    m = np.asarray(r, dtype=np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = np.empty(4)
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def wxyz_to_rotation(q: np.ndarray) -> FloatArray:
    """(4,) quaternion (w, x, y, z) -> (3, 3) rotation matrix."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def plane_section(
    vertices: np.ndarray, faces: np.ndarray, point: np.ndarray, normal: np.ndarray
) -> FloatArray:
    """Cross-section of a triangle surface with a plane, as line segments.

    Parameters
    ----------
    vertices: (n, 3) float, mm.
    faces: (m, 3) int.
    point, normal: (3,) a point of the plane and its normal.

    Returns
    -------
    (k, 2, 3) float, mm: one segment per triangle the plane cuts (triangles lying in the plane and
    single-vertex touches give none).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = np.asarray(normal, dtype=np.float64)
    d = (v - np.asarray(point, dtype=np.float64)) @ n
    # Vertices exactly on the plane count as above it, so each cut edge is counted once.
    above = d >= 0
    fa = above[f]
    count = fa.sum(axis=1)
    cut = (count == 1) | (count == 2)
    if not cut.any():
        return np.zeros((0, 2, 3))
    fc = f[cut]
    ac = fa[cut]
    # The vertex alone on its side: the one whose flag differs from the other two.
    lone = np.where(ac.sum(axis=1) == 1, np.argmax(ac, axis=1), np.argmin(ac, axis=1))
    rows = np.arange(fc.shape[0])
    a = fc[rows, lone]
    b = fc[rows, (lone + 1) % 3]
    c = fc[rows, (lone + 2) % 3]
    out = np.empty((fc.shape[0], 2, 3))
    for slot, other in ((0, b), (1, c)):
        da, do = d[a], d[other]
        t = da / (da - do)
        out[:, slot] = v[a] + t[:, None] * (v[other] - v[a])
    return out


def project_points(
    points: np.ndarray,
    camera_position: np.ndarray,
    camera_wxyz: np.ndarray,
    fov: float,
    aspect: float,
    width: float,
    height: float,
) -> FloatArray:
    """Pixel coordinates of world points in a viser client's view.

    Parameters
    ----------
    points: (n, 3) world.
    camera_position, camera_wxyz: the camera pose (camera -> world, OpenCV axes: +z forward, +y down).
    fov: vertical field of view, radians.
    aspect: width / height as the client reports it (checked against the canvas size).
    width, height: canvas size in pixels.

    Returns
    -------
    (n, 2) float pixel (x right, y down) from the canvas' top-left corner; NaN behind the camera.
    """
    if abs(aspect - width / height) > 0.05 * aspect:
        raise ValueError(f"camera aspect {aspect:.3f} does not match the canvas {width}x{height}")
    r = wxyz_to_rotation(camera_wxyz)
    pc = (np.atleast_2d(points) - np.asarray(camera_position)) @ r  # world -> camera frame
    z = pc[:, 2]
    fy = 0.5 * height / np.tan(0.5 * fov)
    fx = fy  # square pixels
    with np.errstate(divide="ignore", invalid="ignore"):
        x = 0.5 * width + fx * pc[:, 0] / z
        y = 0.5 * height + fy * pc[:, 1] / z
    out = np.column_stack([x, y])
    out[z <= 0] = np.nan
    return out


def snapped_camera(
    axis: str, center: np.ndarray, extent: float, fov: float = np.pi / 6
) -> dict[str, FloatArray]:
    """Camera pose looking straight at a slice, as radiologists read it.

    Axial is seen from below (feet) with anterior up, coronal from the front with superior up, both
    with the subject's right on the screen's left; sagittal from the subject's left with superior up
    and anterior on the screen's left.

    Returns a dict with ``position``, ``look_at``, ``up`` (3,) arrays; the distance fits ``extent`` mm
    in the vertical field of view ``fov``.
    """
    c = np.asarray(center, dtype=np.float64)
    dist = 0.5 * extent / np.tan(0.5 * fov) * 1.1
    view = {
        "axial": (np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])),
        "coronal": (np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])),
        "sagittal": (np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])),
    }
    forward, up = view[axis]
    return {"position": c - dist * forward, "look_at": c.copy(), "up": up}


def window_to_rgb(image: np.ndarray, level: float, width: float) -> np.ndarray:
    """Grey values -> (rows, cols, 3) uint8 through a window (level = centre, width > 0)."""
    width = max(float(width), 1e-9)
    lo = level - 0.5 * width
    g = np.clip((np.asarray(image, dtype=np.float32) - lo) * (255.0 / width), 0, 255).astype(np.uint8)
    return np.repeat(g[:, :, None], 3, axis=2)
