"""The View tab: the linked cursor's status line, one slice slider per 2D pane, window/level (presets,
sliders, a right-button drag on a pane), the contours, the 3D surface's opacity, the display convention
and how the mouse wheel acts."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from workbench.app import geometry as geo
from workbench.app import slicing
from workbench.app.panels.base import PanelActions
from workbench.app.panes import PANES_2D
from workbench.errors import WorkbenchError

if TYPE_CHECKING:
    from workbench.app.view import WorkbenchApp

#: window/level presets: name -> (low, high) percentiles of the volume's grey values (None = the
#: imaging package's rule for the modality)
WL_PRESETS: dict[str, tuple[float, float] | None] = {
    "Auto (T2 MRI)": None,
    "Full range": (0.0, 100.0),
    "Soft tissue (2-98 %)": (2.0, 98.0),
    "High contrast (20-80 %)": (20.0, 80.0),
}
#: window/level drag: fraction of the grey range per screen fraction dragged
WL_DRAG_GAIN = 1.0
SLICE_LABELS = {"axial": "Axial slice, z (mm)", "coronal": "Coronal slice, y (mm)",
                "sagittal": "Sagittal slice, x (mm)"}


class DisplayPanel(PanelActions):
    """The View tab of a :class:`~workbench.app.view.WorkbenchApp`."""

    ACTION = "view panel action"

    def __init__(self, app: WorkbenchApp) -> None:
        self.app = app
        self.last_error: str | None = None
        self._wl_drag: tuple[float, float, float, float] | None = None

    def build(self, gui: viser.GuiApi) -> DisplayPanel:
        app = self.app
        self.reset_view_button = gui.add_button("Reset view", icon=viser.Icon.FOCUS_CENTERED,
                                                hint="The camera straight on to the four panes again (key R).")
        self.reset_view_button.on_click(lambda ev: app.camera.snap(ev.client))
        self.cursor_text = gui.add_markdown("Cursor: no image.")
        self.message = gui.add_markdown("")
        self.slice_sliders: dict[str, viser.GuiSliderHandle[float]] = {}
        for axis in PANES_2D:
            s = gui.add_slider(SLICE_LABELS[axis], 0.0, 1.0, 0.01, 0.5, disabled=True,
                               hint="Where this pane's slice cuts the volume. The mouse wheel, Page Up/Down "
                                    "and the arrow keys step the pane clicked last by one slice.")
            s.on_update(self._slice_callback(axis))
            self.slice_sliders[axis] = s
        self.wheel_scrolls = gui.add_checkbox(
            "Wheel scrolls slices", True,
            hint="On: the mouse wheel steps the pane clicked last by one slice per notch. Off: it zooms.")
        self.wheel_scrolls.on_update(lambda ev: setattr(app.camera, "wheel_scrolls", bool(self.wheel_scrolls.value)))
        self.wl_preset = gui.add_dropdown("Window preset", tuple(WL_PRESETS), initial_value="Auto (T2 MRI)",
                                          hint="Grey-value window of the slices; a right-button drag on a "
                                               "pane adjusts it (sideways: width, up/down: level).")
        self.wl_preset.on_update(lambda ev: self._guard(self.apply_wl_preset, ev.client))
        self.level = gui.add_slider("Level (grey value)", 0.0, 1.0, 0.001, 0.5, disabled=True,
                                    hint="Centre of the grey-value window.")
        self.width = gui.add_slider("Window width (grey value)", 0.001, 1.0, 0.001, 1.0, disabled=True,
                                    hint="Range of grey values from black to white.")
        self.level.on_update(lambda ev: self.window_changed())
        self.width.on_update(lambda ev: self.window_changed())
        self.show_contours = gui.add_checkbox("Show contours", True,
                                              hint="The current surface cut by each slice (yellow).")
        self.mesh_opacity = gui.add_slider("Surface opacity (3D pane)", 0.1, 1.0, 0.05, 0.8,
                                           hint="0.1: nearly see-through, 1: opaque.")
        self.radiological = gui.add_checkbox(
            "Radiological convention", True,
            hint="Axial and coronal panes show the subject's right on the screen's left (off: neurological).")
        self.show_contours.on_update(lambda ev: app.restyle())
        self.mesh_opacity.on_update(lambda ev: app.restyle())
        self.radiological.on_update(lambda ev: app.show_target())
        return self

    def _slice_callback(self, axis: str) -> Callable[[viser.GuiEvent[Any]], None]:
        def cb(ev: viser.GuiEvent[Any]) -> None:
            app = self.app
            if app.state.target is None:
                return
            p = app.panes.cursor.copy()
            p[geo.AXIS_INDEX[axis]] = float(self.slice_sliders[axis].value)
            app.active_pane = axis
            self._guard(lambda: app.set_cursor(p), ev.client)

        return cb

    # --- the volume's ranges -----------------------------------------------------------------------
    def show_volume(self) -> None:
        """Slider ranges and the default window for the target just loaded."""
        vol = self.app.state.target
        if vol is None:
            return
        lo, hi = slicing.intensity_range(vol)
        level, width = slicing.default_window(vol)
        step = (hi - lo) / 1000.0
        with self.app.server.atomic():
            self.level.min, self.level.max, self.level.step = lo, hi, step
            self.width.min, self.width.max, self.width.step = step, hi - lo, step
            self.level.disabled = self.width.disabled = False
        quiet = self.app.set_quiet
        quiet(self.level, float(np.clip(level, lo, hi)))
        quiet(self.width, float(np.clip(width, step, hi - lo)))
        quiet(self.wl_preset, "Auto (T2 MRI)")
        for axis in PANES_2D:
            a, b, st = slicing.slider_range(vol, axis)
            s = self.slice_sliders[axis]
            s.min, s.max, s.step = a, b, st
            s.disabled = False

    def cursor_moved(self, cursor: np.ndarray) -> None:
        """Sliders and the status line after the linked cursor moved to ``cursor`` (3,) mm."""
        vol = self.app.state.target
        if vol is None:
            return
        p = np.asarray(cursor, dtype=np.float64)
        for axis in PANES_2D:
            self.app.set_quiet(self.slice_sliders[axis], float(p[geo.AXIS_INDEX[axis]]))
        ijk = np.clip(np.rint(vol.world_to_voxel(p[None])[0]).astype(int), 0, np.asarray(vol.shape) - 1)
        grey = float(np.asarray(vol.data)[tuple(ijk)])
        self.cursor_text.content = (f"Cursor: voxel ({ijk[0]}, {ijk[1]}, {ijk[2]}) · "
                                    f"({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm · grey value {grey:.3g} · "
                                    f"wheel and keys scroll the {self.app.active_pane} pane")

    # --- window / level ----------------------------------------------------------------------------
    def window_changed(self) -> None:
        self.app.set_window(float(self.level.value), float(self.width.value))

    def apply_wl_preset(self) -> None:
        """Set level and width from the chosen preset."""
        vol = self.app.state.target
        if vol is None:
            raise WorkbenchError("no image loaded: load a target first (Load tab)")
        pct = WL_PRESETS[str(self.wl_preset.value)]
        if pct is None:
            level, width = slicing.default_window(vol)
        else:
            level, width = slicing.percentile_window(vol, *pct)
        self.app.set_quiet(self.level, float(np.clip(level, self.level.min, self.level.max)))
        self.app.set_quiet(self.width, float(np.clip(width, self.width.min, self.width.max)))
        self.window_changed()
        self.say(f"Window: {self.wl_preset.value}.")

    def on_wl_drag(self, ev: viser.SceneNodeDragEvent[Any]) -> None:
        """Right-button drag on a pane: sideways changes the window width, up/down the level."""
        if ev.phase == "start":
            self._wl_drag = (float(ev.end_screen_pos[0]), float(ev.end_screen_pos[1]),
                             float(self.level.value), float(self.width.value))
            return
        if self._wl_drag is None:
            return
        x0, y0, level0, width0 = self._wl_drag
        span = float(self.level.max - self.level.min)
        dx = float(ev.end_screen_pos[0]) - x0
        dy = float(ev.end_screen_pos[1]) - y0
        self.app.set_quiet(self.level, float(np.clip(level0 - WL_DRAG_GAIN * dy * span, self.level.min,
                                                     self.level.max)))
        self.app.set_quiet(self.width, float(np.clip(width0 + WL_DRAG_GAIN * dx * span, self.width.min,
                                                     self.width.max)))
        self.window_changed()
        if ev.phase == "end":
            self._wl_drag = None
