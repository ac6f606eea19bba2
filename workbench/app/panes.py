"""The expert's layout: axial, sagittal and coronal slices side by side, straight on, beside a 3D pane.

viser draws one scene through one camera per browser. The layout is a flat *board* in that scene: a 2 x 2
grid of cells facing a fixed camera. Three cells hold the 2D panes (the slice image at one image pixel
per voxel, the current surface's contour, the linked cursor's crosshair, the springs on that slice); the
fourth holds a small 3D copy of the surface and the three slice planes, turned to an oblique view.
Because the board is perpendicular to the camera's axis, a pinhole camera images it without distortion.

:class:`BoardGeometry` is plain numpy (tested without a browser): world <-> board mapping per pane and
the camera pose. :class:`BoardPanes` owns the viser scene nodes. World coordinates are RAS+ millimetres;
board coordinates (u, v) are millimetres to the right and up on the board from its centre.

Display convention (stated in each pane): radiological by default, the subject's right on the screen's
left in the axial and coronal panes; the sagittal pane shows anterior on the left, superior up.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import viser

from workbench.app import geometry as geo
from workbench.app import slicing
from workbench.imaging.volume import Volume
from workbench.types import FloatArray

#: pane -> (column, row) of its cell (row 0 at the top): axial top-left, sagittal top-right,
#: coronal bottom-left, 3D bottom-right
CELLS = {"axial": (0, 0), "sagittal": (1, 0), "coronal": (0, 1), "3D": (1, 1)}
PANES_2D = ("axial", "sagittal", "coronal")
#: world directions of the board's right, up and the side facing the camera
BOARD_RIGHT = np.array([1.0, 0.0, 0.0])
BOARD_UP = np.array([0.0, 0.0, 1.0])
BOARD_NORMAL = np.cross(BOARD_RIGHT, BOARD_UP)  # (0, -1, 0): the camera looks along +y
#: how far in front of the board (mm, toward the camera) overlays are drawn, by layer
LAYER_MM = {"image": 0.0, "contour": 0.4, "cursor": 0.6, "marks": 0.8, "label": 1.0}
#: fraction of the canvas width the board may use (the GUI panel covers the right of the canvas)
BOARD_CANVAS_FRACTION = 0.66
CONTOUR_COLOR = (255, 230, 40)
CURSOR_COLOR = (80, 160, 255)
SPRING_COLOR = (60, 220, 255)
DRAG_COLOR = (120, 255, 120)
OUTSIDE_COLOR = (255, 80, 80)
INSIDE_COLOR = (80, 255, 120)
#: the gesture selected in the Segment panel's list
SELECTED_COLOR = (255, 60, 200)
#: every colour a mark can have: each 2D pane gets a (hidden) point cloud of each when it is made, so a
#: gesture only ever changes the points and the visibility of clouds the browser already has
MARK_COLORS = (SPRING_COLOR, DRAG_COLOR, OUTSIDE_COLOR, INSIDE_COLOR, SELECTED_COLOR)
MESH_COLOR = (235, 120, 90)
#: a point drawn on the panes: (world position (3,) mm, RGB colour)
Mark = tuple[np.ndarray, tuple[int, int, int]]


def screen_axes(axis: str, radiological: bool = True) -> tuple[FloatArray, FloatArray]:
    """World directions (3,) shown to the screen's right and up in the pane of ``axis``."""
    if axis == "axial":
        right, up = np.array([-1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    elif axis == "coronal":
        right, up = np.array([-1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    elif axis == "sagittal":
        right, up = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    else:
        raise ValueError(f"no 2D pane {axis!r}")
    if not radiological and axis in ("axial", "coronal"):
        right = -right
    return right, up


#: (world axis, sign) -> anatomical letter of that direction (RAS+: +x points to the subject's right)
DIRECTION_LETTER = {(0, 1): "R", (0, -1): "L", (1, 1): "A", (1, -1): "P", (2, 1): "S", (2, -1): "I"}


def edge_letters(axis: str, radiological: bool = True) -> dict[str, str]:
    """Anatomical letter at each edge of a pane: {"left", "right", "top", "bottom"} -> R/L/A/P/S/I."""
    right, up = screen_axes(axis, radiological)

    def letter(d: FloatArray) -> str:
        k = int(np.argmax(np.abs(d)))
        return DIRECTION_LETTER[(k, 1 if d[k] > 0 else -1)]

    return {"right": letter(right), "left": letter(-right), "top": letter(up), "bottom": letter(-up)}


@dataclass(frozen=True)
class BoardGeometry:
    """Where the panes lie on the board and the board in the world.

    centre: (3,) mm, the volume's centre (drawn at each 2D pane's centre).
    cell: mm, edge of one square cell (fits the largest slice); gap: mm between cells.
    origin: (3,) mm, world position of the board's centre.
    radiological: display convention of the axial and coronal panes.
    """

    centre: FloatArray
    cell: float
    gap: float
    origin: FloatArray
    radiological: bool = True

    @classmethod
    def for_volume(cls, volume: Volume, radiological: bool = True) -> BoardGeometry:
        """A board whose cells fit the volume's largest slice, placed clear of the volume (in front of it,
        at -y), so scene content at world positions does not cover it."""
        lo, hi = volume.bounds()
        spacing = np.asarray(volume.spacing, dtype=np.float64)
        extent = (hi - lo) + spacing  # pixel edges
        cell = float(np.max(extent)) * 1.04
        centre = 0.5 * (lo + hi)
        origin = centre + BOARD_NORMAL * (2.0 * float(np.max(extent)))
        return cls(centre, cell, 0.03 * cell, origin, radiological)

    def cell_centre(self, pane: str) -> FloatArray:
        """(2,) board mm of a cell's centre."""
        col, row = CELLS[pane]
        pitch = self.cell + self.gap
        return np.array([(col - 0.5) * pitch, (0.5 - row) * pitch])

    def board_to_scene(self, uv: np.ndarray, layer: str = "image") -> FloatArray:
        """(..., 2) board mm -> (..., 3) world mm of the board surface (lifted by the layer's offset)."""
        uv = np.asarray(uv, dtype=np.float64)
        return (self.origin + uv[..., :1] * BOARD_RIGHT + uv[..., 1:2] * BOARD_UP
                + LAYER_MM[layer] * BOARD_NORMAL)

    def scene_to_board(self, points: np.ndarray) -> FloatArray:
        """(..., 3) world mm on (or near) the board -> (..., 2) board mm."""
        d = np.asarray(points, dtype=np.float64) - self.origin
        return np.stack([d @ BOARD_RIGHT, d @ BOARD_UP], axis=-1)

    def world_to_pane(self, pane: str, points: np.ndarray) -> FloatArray:
        """(..., 3) anatomy mm -> (..., 2) board mm of their projection into a 2D pane."""
        right, up = screen_axes(pane, self.radiological)
        d = np.asarray(points, dtype=np.float64) - self.centre
        return self.cell_centre(pane) + np.stack([d @ right, d @ up], axis=-1)

    def pane_to_world(self, pane: str, uv: np.ndarray, through: np.ndarray) -> FloatArray:
        """(..., 2) board mm in a 2D pane -> (..., 3) anatomy mm on the pane's slice, the slice through
        ``through`` (3,) mm (its coordinate along the pane's normal axis is kept)."""
        right, up = screen_axes(pane, self.radiological)
        d = np.asarray(uv, dtype=np.float64) - self.cell_centre(pane)
        p = self.centre + d[..., :1] * right + d[..., 1:2] * up
        k = geo.AXIS_INDEX[pane]
        p[..., k] = float(np.asarray(through)[k])
        return p

    def pane_at(self, uv: np.ndarray) -> str | None:
        """The pane whose cell holds board point (2,) mm, or None (between cells, off the board)."""
        for pane in CELLS:
            c = self.cell_centre(pane)
            if np.all(np.abs(np.asarray(uv, dtype=np.float64) - c) <= 0.5 * self.cell):
                return pane
        return None

    def intersect_ray(self, ray_origin: np.ndarray, ray_direction: np.ndarray) -> FloatArray | None:
        """(2,) board mm where a click ray meets the board plane, or None (parallel, behind)."""
        o = np.asarray(ray_origin, dtype=np.float64)
        d = np.asarray(ray_direction, dtype=np.float64)
        denom = float(d @ BOARD_NORMAL)
        if abs(denom) < 1e-12:
            return None
        t = float((self.origin - o) @ BOARD_NORMAL) / denom
        if t <= 0:
            return None
        return self.scene_to_board(o + t * d)

    @property
    def size(self) -> tuple[float, float]:
        """(width, height) mm of the board."""
        side = 2.0 * self.cell + self.gap
        return side, side

    def camera_pose(self, fov: float, aspect: float, fraction: float = BOARD_CANVAS_FRACTION
                    ) -> dict[str, FloatArray]:
        """Camera straight on to the board with the board filling the left ``fraction`` of the canvas.

        fov: vertical field of view, radians; aspect: canvas width / height.
        Returns ``position``, ``look_at``, ``up`` (3,) world mm.
        """
        w, h = self.size
        tan = float(np.tan(0.5 * fov))
        dist = max(0.5 * h / 0.96 / tan, 0.5 * w / (0.96 * fraction * aspect * tan))
        half_width = dist * tan * aspect
        # the board's centre at the centre of the left ``fraction`` of the canvas
        shift = (1.0 - fraction) * half_width
        look_at = self.origin + shift * BOARD_RIGHT
        return {"position": look_at + dist * BOARD_NORMAL, "look_at": look_at, "up": BOARD_UP.copy()}


def display_image(view: slicing.SliceView, pane: str, radiological: bool = True
                  ) -> tuple[np.ndarray, FloatArray, tuple[float, float]]:
    """A slice's grey image turned so its columns run to the screen's right and its rows up.

    Returns (image (rows, cols) with row 0 at the bottom, the centre (3,) mm of the slice in anatomy
    coordinates, (width, height) mm). No resampling: one image pixel per voxel of the slice.
    """
    right, up = screen_axes(pane, radiological)
    img = np.asarray(view.image)
    cs, rs = view.plane.col_step, view.plane.row_step
    if abs(float(cs @ right)) < abs(float(cs @ up)):  # columns run up the screen: transpose
        img = img.T
        cs, rs = rs, cs
    if float(cs @ right) < 0:
        img = img[:, ::-1]
    if float(rs @ up) < 0:
        img = img[::-1, :]
    rows, cols = img.shape
    size = (float(cols * np.linalg.norm(cs)), float(rows * np.linalg.norm(rs)))
    return np.ascontiguousarray(img), view.plane.center, size


@dataclass
class PaneNodes:
    """viser nodes of one 2D pane and what they show.

    marks: one point cloud per mark colour, made when that colour is first drawn in the pane. Each has a
    single colour that never changes: the browser makes a point cloud's material anew whenever its colours
    change (and, under software WebGL, compiles its shader again, for 0.1-0.3 s), so a gesture only
    changes the points of a cloud it adds to.
    """

    image: viser.ImageHandle
    view: slicing.SliceView
    shown: np.ndarray  # the displayed image (rows, cols, 3) uint8, row 0 at the bottom
    marks: dict[tuple[int, int, int], viser.PointCloudHandle] = field(default_factory=dict)
    #: the pane's contour as drawn: (k, 2, 3) float32 scene points (the board's one contour node draws every
    #: pane's, see :attr:`BoardPanes.contour_lines`)
    contour: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3), np.float32))


@dataclass
class View3DNodes:
    """viser nodes of the 3D pane: a turned, scaled frame holding the surface and the slice planes."""

    frame: viser.FrameHandle
    planes: dict[str, viser.ImageHandle] = field(default_factory=dict)
    mesh: viser.MeshHandle | None = None


#: the 3D pane's view: seen from the subject's front-left, a little from above
VIEW3D_AZIMUTH_DEG = -35.0
VIEW3D_ELEVATION_DEG = 20.0


def view3d_rotation(azimuth_deg: float = VIEW3D_AZIMUTH_DEG, elevation_deg: float = VIEW3D_ELEVATION_DEG
                    ) -> FloatArray:
    """(3, 3) rotation anatomy -> board frame of the 3D pane: the subject turned so the fixed camera sees
    it from the front-left (azimuth about +z) and from above (elevation about the board's right)."""
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    # the board's camera looks along +y with +z up; an anterior (+y) face should turn toward it (-y)
    face = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(e), -np.sin(e)], [0.0, np.sin(e), np.cos(e)]])
    return rx @ rz @ face


class BoardPanes:
    """The board's scene nodes on one viser server: draw slices, contours, cursor, marks and the 3D pane.

    Call :meth:`show_volume` when a target is loaded, then :meth:`render` (slices through the cursor),
    :meth:`update_surface` with each new vertex array and :meth:`update_marks` with the springs.
    """

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self.geometry: BoardGeometry | None = None
        self.volume: Volume | None = None
        self.cursor = np.zeros(3)
        self.panes: dict[str, PaneNodes] = {}
        self.view3d: View3DNodes | None = None
        self.cursor_lines: viser.LineSegmentsHandle | None = None
        #: one line-segments node draws the three panes' contours (one draw call and one message per
        #: surface update, instead of one per pane)
        self.contour_lines: viser.LineSegmentsHandle | None = None
        self.level = 0.5
        self.width = 1.0
        self.show_contours = True
        self.mesh_opacity = 0.8
        self._vertices: FloatArray | None = None
        self._faces: np.ndarray | None = None
        self._labels: dict[str, list[viser.LabelHandle]] = {}
        #: the marks last drawn with :meth:`update_marks` (a preview adds to them without keeping its own)
        self._marks: list[Mark] = []
        #: size of the 3D pane's content per anatomy mm
        self.view3d_scale = 1.0
        #: called with (pane, image handle) whenever a 2D pane's image node is (re)created
        self.on_image: Callable[[str, viser.ImageHandle], None] | None = None
        #: muscle fibres shown where they cross each 2D pane's slice (:meth:`set_fibres`)
        self._fibre_segments: FloatArray | None = None
        self._fibre_colors: np.ndarray | None = None
        self._fibre_nodes: dict[str, viser.PointCloudHandle] = {}

    # --- volume and slices -------------------------------------------------------------------------
    def show_volume(self, volume: Volume, radiological: bool = True) -> None:
        """Lay out the board for ``volume`` (cursor at its centre); drops the previous board's nodes."""
        self.clear()
        self.volume = volume
        self.geometry = BoardGeometry.for_volume(volume, radiological)
        self.cursor = self._on_voxels(slicing.center_point(volume))
        g = self.geometry
        scene = self.server.scene
        # the 3D pane: a frame turned to the oblique view; its content is drawn at view3d_scale x the
        # anatomy's offsets from the volume's centre, so it fits its cell
        lo, hi = volume.bounds()
        self.view3d_scale = 0.9 * g.cell / float(np.linalg.norm(hi - lo))
        frame = scene.add_frame("/board/view3d", show_axes=False, wxyz=geo.rotation_to_wxyz(view3d_rotation()),
                                position=g.board_to_scene(g.cell_centre("3D")))
        self.view3d = View3DNodes(frame)
        for pane in PANES_2D:
            self._add_labels(pane)
        self._add_label("3D", "3D", g.cell_centre("3D") + np.array([-0.48, 0.48]) * g.cell, "top-left")
        self.render()

    def clear(self) -> None:
        """Remove every node of the board."""
        for fh in self._fibre_nodes.values():
            fh.remove()
        self._fibre_nodes.clear()
        for node in self.panes.values():
            for h in (node.image, *node.marks.values()):
                h.remove()
        self.panes.clear()
        if self.contour_lines is not None:
            self.contour_lines.remove()
            self.contour_lines = None
        for labels in self._labels.values():
            for lab in labels:
                lab.remove()
        self._labels.clear()
        if self.view3d is not None:
            for plane in self.view3d.planes.values():
                plane.remove()
            if self.view3d.mesh is not None:
                self.view3d.mesh.remove()
            self.view3d.frame.remove()
            self.view3d = None
        if self.cursor_lines is not None:
            self.cursor_lines.remove()
            self.cursor_lines = None
        self.geometry = None

    def _add_label(self, pane: str, text: str, uv: np.ndarray, anchor: str) -> viser.LabelHandle:
        assert self.geometry is not None
        labels = self._labels.setdefault(pane, [])
        h = self.server.scene.add_label(f"/board/labels/{pane}/{len(labels)}", text,
                                        position=self.geometry.board_to_scene(uv, "label"),
                                        anchor=anchor, font_screen_scale=1.1)  # type: ignore[arg-type]
        labels.append(h)
        return h

    def _add_labels(self, pane: str) -> None:
        assert self.geometry is not None
        g = self.geometry
        c = g.cell_centre(pane)
        half = 0.49 * g.cell
        letters = edge_letters(pane, g.radiological)
        conv = "" if pane == "sagittal" else (" (radiological)" if g.radiological else " (neurological)")
        self._add_label(pane, pane.capitalize() + conv, c + np.array([-half, half]), "top-left")
        self._add_label(pane, letters["left"], c + np.array([-half, 0.0]), "center-left")
        self._add_label(pane, letters["right"], c + np.array([half, 0.0]), "center-right")
        self._add_label(pane, letters["top"], c + np.array([0.0, half]), "top-center")
        self._add_label(pane, letters["bottom"], c + np.array([0.0, -half]), "bottom-center")

    def _on_voxels(self, point: np.ndarray) -> FloatArray:
        """(3,) mm clamped into the volume and rounded to voxel centres along each axis (a slice is one
        voxel layer)."""
        assert self.volume is not None
        lo, hi = self.volume.bounds()
        p = np.clip(np.asarray(point, dtype=np.float64).reshape(3), lo, hi)
        for axis in PANES_2D:
            a, _, step = slicing.slider_range(self.volume, axis)
            k = geo.AXIS_INDEX[axis]
            p[k] = a + np.rint((p[k] - a) / step) * step
        return p

    def set_cursor(self, point: np.ndarray) -> FloatArray:
        """Move the linked cursor (clamped into the volume, on voxel centres) and redraw the slices."""
        p = self._on_voxels(point)
        self.cursor = p
        self.render()
        return p

    def step_slice(self, pane: str, steps: int) -> FloatArray:
        """Move the cursor ``steps`` slices along a 2D pane's normal (its slice scrolls)."""
        assert self.volume is not None
        _, _, step = slicing.slider_range(self.volume, pane)
        p = self.cursor.copy()
        p[geo.AXIS_INDEX[pane]] += steps * step
        return self.set_cursor(p)

    def render(self, panes: tuple[str, ...] = PANES_2D) -> None:
        """Redraw the slice images through the cursor, their contours, the crosshair and the 3D planes."""
        if self.volume is None or self.geometry is None:
            return
        with self.server.atomic():
            for pane in panes:
                self._render_pane(pane)
            self._send_contours()
            self._render_cursor()

    def _rgb(self, grey: np.ndarray) -> np.ndarray:
        return geo.window_to_rgb(grey, self.level, self.width)

    def _render_pane(self, pane: str) -> None:
        assert self.volume is not None and self.geometry is not None and self.view3d is not None
        g = self.geometry
        view = slicing.extract(self.volume, pane, self.cursor)
        grey, centre, (w, h) = display_image(view, pane, g.radiological)
        rgb = self._rgb(grey)
        pos = g.board_to_scene(g.world_to_pane(pane, centre))
        rot = geo.rotation_to_wxyz(np.column_stack([BOARD_RIGHT, BOARD_UP, BOARD_NORMAL]))
        node = self.panes.get(pane)
        scene = self.server.scene
        if node is None or node.shown.shape != rgb.shape:
            if node is not None:
                node.image.remove()
            image = scene.add_image(f"/board/{pane}/image", rgb, w, h, format="png", wxyz=rot, position=pos,
                                    cast_shadow=False, receive_shadow=False)
            if node is None:
                node = PaneNodes(image, view, rgb)
                self.panes[pane] = node
                self._add_mark_clouds(pane, node)
            else:
                node.image = image
            if self.on_image is not None:
                self.on_image(pane, image)
        else:
            node.image.image = rgb
            node.image.position = pos
        node.view = view
        node.shown = rgb
        self._render_plane3d(pane, view)
        self._update_contour(pane)  # sent by render() with the other panes'
        self._update_fibres(pane)

    def _render_plane3d(self, pane: str, view: slicing.SliceView) -> None:
        """The slice as a plane in the 3D pane, at anatomy coordinates. One image node shows both faces:
        viser draws images double-sided, and the face seen from behind shows each voxel at its own world
        point (a copy turned to face the other way, with its columns mirrored, would cover the same points
        with the same pixels, for twice the draw calls)."""
        assert self.view3d is not None
        rgb = self._rgb(view.image)
        plane = view.plane
        w, h = (self.view3d_scale * x for x in plane.size)
        node = self.view3d.planes.get(pane)
        if node is None or node.render_width != w or node.render_height != h:
            if node is not None:
                node.remove()
            node = self.server.scene.add_image(f"/board/view3d/{pane}/plane", rgb, w, h, format="jpeg",
                                               jpeg_quality=80, cast_shadow=False, receive_shadow=False)
            self.view3d.planes[pane] = node
        else:
            node.image = rgb
        node.wxyz = geo.rotation_to_wxyz(plane.rotation())
        node.position = self._local3d(plane.center)

    def _local3d(self, points: np.ndarray) -> FloatArray:
        """Anatomy mm (..., 3) -> coordinates in the 3D pane's frame."""
        assert self.geometry is not None
        return self.view3d_scale * (np.asarray(points, dtype=np.float64) - self.geometry.centre)

    def restyle(self) -> None:
        """Re-window every slice image (after a level/width change)."""
        self.render()

    def _render_cursor(self) -> None:
        """The crosshair: in each 2D pane, a horizontal and a vertical line through the cursor."""
        assert self.geometry is not None
        g = self.geometry
        segs = []
        for pane in PANES_2D:
            c = g.cell_centre(pane)
            half = 0.5 * g.cell
            u, v = g.world_to_pane(pane, self.cursor)
            segs.append([[c[0] - half, v], [c[0] + half, v]])
            segs.append([[u, c[1] - half], [u, c[1] + half]])
        pts = g.board_to_scene(np.asarray(segs, dtype=np.float64), "cursor").astype(np.float32)
        if self.cursor_lines is None:
            self.cursor_lines = self.server.scene.add_line_segments("/board/cursor", pts, CURSOR_COLOR,
                                                                    thickness=1.0)
        else:
            self.cursor_lines.points = pts

    # --- surface -----------------------------------------------------------------------------------
    def set_surface(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        """A new surface (new faces): the 3D pane's mesh and every contour."""
        assert self.view3d is not None
        self._faces = np.asarray(faces, dtype=np.int64)
        self._vertices = np.asarray(vertices, dtype=np.float64)
        if self.view3d.mesh is not None:
            self.view3d.mesh.remove()
        self.view3d.mesh = self.server.scene.add_mesh_simple(
            "/board/view3d/mesh", self._local3d(self._vertices).astype(np.float32), self._faces, color=MESH_COLOR,
            opacity=self.mesh_opacity, side="double", cast_shadow=False, receive_shadow=False)
        self._update_contours()

    def update_surface(self, vertices: np.ndarray) -> bool:
        """New vertex positions (n, 3) mm of the same surface; False if the vertex count differs."""
        if self.view3d is None or self.view3d.mesh is None or self._faces is None:
            return False
        v = np.asarray(vertices, dtype=np.float64)
        if self._vertices is None or v.shape != self._vertices.shape:
            return False
        self._vertices = v
        self.view3d.mesh.vertices = self._local3d(v).astype(np.float32)
        self._update_contours()
        return True

    def contour(self, pane: str) -> FloatArray:
        """(k, 2, 3) anatomy mm: the surface cut by a pane's slice plane (empty without a surface)."""
        node = self.panes.get(pane)
        if node is None or self._vertices is None or self._faces is None:
            return np.zeros((0, 2, 3))
        k = geo.AXIS_INDEX[pane]
        normal = np.zeros(3)
        normal[k] = 1.0
        return geo.plane_section(self._vertices, self._faces, node.view.plane.origin, normal)

    def _update_contour(self, pane: str) -> None:
        """Cut the surface by one pane's slice and keep the drawn segments (:meth:`_send_contours` sends
        them)."""
        node = self.panes.get(pane)
        if node is None or self.geometry is None:
            return
        seg = self.contour(pane)
        if seg.shape[0] == 0:
            node.contour = np.zeros((0, 2, 3), np.float32)
            return
        pts = self.geometry.board_to_scene(self.geometry.world_to_pane(pane, seg), "contour")
        node.contour = pts.astype(np.float32)

    def _update_contours(self) -> None:
        """Every pane's contour, sent as one update."""
        for pane in self.panes:
            self._update_contour(pane)
        self._send_contours()

    def _send_contours(self) -> None:
        """Draw the panes' kept contours with the board's one contour node (made on first use)."""
        parts = [node.contour for node in self.panes.values() if node.contour.shape[0]]
        if not parts:
            if self.contour_lines is not None:
                self.contour_lines.visible = False
            return
        pts = np.concatenate(parts) if len(parts) > 1 else parts[0]
        if self.contour_lines is None:
            self.contour_lines = self.server.scene.add_line_segments(
                "/board/contours", pts, CONTOUR_COLOR, thickness=3.0, visible=self.show_contours)
        else:
            self.contour_lines.points = pts
            self.contour_lines.visible = self.show_contours

    def drawn_contour(self, pane: str) -> FloatArray:
        """(k, 2, 3) scene mm of a pane's contour as the board's contour node draws it (empty if the
        contours are hidden or the pane has none)."""
        node = self.panes.get(pane)
        if node is None or self.contour_lines is None or not self.contour_lines.visible:
            return np.zeros((0, 2, 3))
        drawn = np.asarray(self.contour_lines.points, dtype=np.float64).reshape(-1, 2, 3)
        start = 0
        for name, other in self.panes.items():
            if name == pane:
                return drawn[start:start + other.contour.shape[0]]
            start += other.contour.shape[0]
        return np.zeros((0, 2, 3))

    def set_style(self, show_contours: bool, mesh_opacity: float) -> None:
        self.show_contours = bool(show_contours)
        self.mesh_opacity = float(mesh_opacity)
        if self.view3d is not None and self.view3d.mesh is not None:
            self.view3d.mesh.opacity = self.mesh_opacity
        self._update_contours()

    # --- fibres ------------------------------------------------------------------------------------
    def set_fibres(self, segments: np.ndarray | None, colors: np.ndarray | None = None) -> None:
        """Muscle fibres to show in the 2D panes as the points where they cross each pane's slice.

        segments (k, 2, 3) world mm (the fibre polylines cut into segments), colors (k, 3) uint8 (each
        segment's bundle colour); None hides them.
        """
        if segments is None or len(segments) == 0:
            self._fibre_segments = self._fibre_colors = None
        else:
            self._fibre_segments = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 3)
            cols = np.zeros((len(self._fibre_segments), 3), np.uint8) if colors is None else colors
            self._fibre_colors = np.asarray(cols, dtype=np.uint8).reshape(-1, 3)
        for pane in self.panes:
            self._update_fibres(pane)

    def fibre_crossings(self, pane: str) -> tuple[FloatArray, np.ndarray]:
        """Crossing points (m, 3) world mm of the fibres with a pane's slice and their colours (m, 3)."""
        from workbench.modelling.crossings import plane_crossings

        if self._fibre_segments is None or self._fibre_colors is None:
            return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
        k = geo.AXIS_INDEX[pane]
        pts, idx = plane_crossings(self._fibre_segments, k, float(self.cursor[k]))
        return pts, self._fibre_colors[idx]

    def _update_fibres(self, pane: str) -> None:
        if self.geometry is None or self.volume is None or pane not in self.panes:
            return
        pts, cols = self.fibre_crossings(pane)
        node = self._fibre_nodes.get(pane)
        if not len(pts):
            if node is not None:
                node.visible = False
            return
        uv = self.geometry.board_to_scene(self.geometry.world_to_pane(pane, pts), "marks").astype(np.float32)
        size = float(1.2 * np.min(self.volume.spacing))
        if node is None:
            self._fibre_nodes[pane] = self.server.scene.add_point_cloud(
                f"/board/{pane}/fibres", uv, cols, point_size=size, point_shape="diamond", precision="float32")
        else:
            node.points = uv
            node.colors = cols
            node.visible = True

    # --- marks -------------------------------------------------------------------------------------
    def _mark_size(self) -> float:
        assert self.volume is not None
        return float(1.5 * np.min(self.volume.spacing))

    def _add_mark_clouds(self, pane: str, node: PaneNodes) -> None:
        """A hidden point cloud of each colour of :data:`MARK_COLORS` in a new pane (making a scene node
        costs the browser more than changing one: it is done once, with the pane)."""
        assert self.geometry is not None
        at = self.geometry.board_to_scene(self.geometry.cell_centre(pane), "marks").astype(np.float32)[None]
        for colour in MARK_COLORS:
            if colour not in node.marks:
                node.marks[colour] = self.server.scene.add_point_cloud(
                    "/board/{}/marks-{:02x}{:02x}{:02x}".format(pane, *colour), at, colour,
                    point_size=self._mark_size(), point_shape="circle", precision="float32", visible=False)

    def update_marks(self, marks: list[Mark], keep: bool = True) -> None:
        """Points (world mm, colour) drawn in each 2D pane whose slice they lie on (within half a voxel).

        keep: remember them as the marks a :meth:`preview` adds to (False for the preview itself).
        """
        if keep:
            self._marks = list(marks)
        if self.volume is None or self.geometry is None:
            return
        size = self._mark_size()
        for pane, node in self.panes.items():
            k = geo.AXIS_INDEX[pane]
            half = 0.5 * slicing.slider_range(self.volume, pane)[2]
            by_colour: dict[tuple[int, int, int], list[np.ndarray]] = {}
            for p, c in marks:
                if abs(float(p[k]) - float(self.cursor[k])) <= half + 1e-6:
                    colour = (int(c[0]), int(c[1]), int(c[2]))
                    by_colour.setdefault(colour, []).append(np.asarray(p, dtype=np.float64))
            for colour in sorted(set(node.marks) | set(by_colour)):
                handle = node.marks.get(colour)
                if colour not in by_colour:
                    if handle is not None:
                        handle.visible = False
                    continue
                pts = self.geometry.board_to_scene(self.geometry.world_to_pane(pane, np.array(by_colour[colour])),
                                                   "marks").astype(np.float32)
                if handle is None:
                    node.marks[colour] = self.server.scene.add_point_cloud(
                        "/board/{}/marks-{:02x}{:02x}{:02x}".format(pane, *colour), pts, colour, point_size=size,
                        point_shape="circle", precision="float32")
                else:
                    handle.points = pts
                    handle.point_size = size
                    handle.visible = True

    def marks_drawn(self, pane: str) -> dict[tuple[int, int, int], FloatArray]:
        """The marks a 2D pane shows now: colour -> their scene points (k, 3) mm, in the order given to
        :meth:`update_marks`."""
        node = self.panes.get(pane)
        if node is None:
            return {}
        return {c: np.asarray(h.points, dtype=np.float64) for c, h in node.marks.items() if h.visible}

    def preview_mark(self, mark: Mark) -> None:
        """Draw a gesture's mark at once beside the kept ones (only the marks' point clouds change); the
        next :meth:`update_marks` replaces it."""
        with self.server.atomic():
            self.update_marks([*self._marks, mark], keep=False)

    def preview(self, mark: Mark, vertices: np.ndarray | None = None) -> None:
        """Draw a gesture at once, before the engine has it: its mark beside the kept ones and, if given,
        provisional vertex positions (n, 3) mm of the surface (its contours and the 3D mesh); the next
        :meth:`update_surface` and :meth:`update_marks` replace both."""
        with self.server.atomic():
            if vertices is not None:
                self.update_surface(vertices)
            self.update_marks([*self._marks, mark], keep=False)

    # --- picking -----------------------------------------------------------------------------------
    def pick(self, ray_origin: np.ndarray, ray_direction: np.ndarray) -> tuple[str, FloatArray] | None:
        """The 2D pane a click ray hits and the anatomy point (3,) mm under it, or None (3D pane, between
        panes, off the image)."""
        if self.geometry is None or self.volume is None:
            return None
        uv = self.geometry.intersect_ray(ray_origin, ray_direction)
        return None if uv is None else self.pick_board(uv)

    def pick_board(self, uv: np.ndarray) -> tuple[str, FloatArray] | None:
        """As :meth:`pick`, from a board point (2,) mm."""
        if self.geometry is None or self.volume is None:
            return None
        pane = self.geometry.pane_at(uv)
        if pane is None or pane == "3D":
            return None
        p = self.geometry.pane_to_world(pane, uv, self.cursor)
        if not bool(self.volume.contains(p[None])[0]):
            return None
        return pane, p

    def board_point(self, pane: str, world_point: np.ndarray) -> FloatArray:
        """(3,) scene mm where an anatomy point is drawn in a 2D pane (for tests and screenshots)."""
        assert self.geometry is not None
        return self.geometry.board_to_scene(self.geometry.world_to_pane(pane, np.asarray(world_point)))
