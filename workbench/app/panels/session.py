"""The Session tab: save the recorded session, replay one, export the surface and the label map. Each
action says in the tab what it wrote, or why it could not."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import viser

from workbench.app.panels.base import PanelActions
from workbench.errors import WorkbenchError

if TYPE_CHECKING:
    from workbench.app.view import WorkbenchApp


class SessionPanel(PanelActions):
    """The Session tab of a :class:`~workbench.app.view.WorkbenchApp`."""

    ACTION = "session panel action"

    def __init__(self, app: WorkbenchApp) -> None:
        self.app = app
        self.last_error: str | None = None

    def build(self, gui: viser.GuiApi) -> SessionPanel:
        work = self.app.work_dir
        self.message = gui.add_markdown("")
        self.session_path = gui.add_text("Session file", initial_value=str(work / "session.json"),
                                         hint="JSON file of the recorded commands; it replays headlessly.")
        self.save_button = gui.add_button("Save session", icon=viser.Icon.DEVICE_FLOPPY)
        self.load_session_button = gui.add_button("Load session (replay)")
        self.save_button.on_click(lambda ev: self._guard(self.save_session, ev.client, busy="saving the session"))
        self.load_session_button.on_click(lambda ev: self._guard(self.load_session, ev.client,
                                                                 busy="replaying the session"))
        self.surface_path = gui.add_text("Surface file", initial_value=str(work / "tongue.stl"),
                                         hint="STL, PLY or OBJ, millimetres.")
        self.labels_path = gui.add_text("Label map file", initial_value=str(work / "labels.nii.gz"),
                                        hint="NIfTI on the target's grid: 1 inside the surface, 0 outside.")
        self.export_surface_button = gui.add_button("Export surface")
        self.export_labels_button = gui.add_button("Export label map")
        self.export_surface_button.on_click(lambda ev: self._guard(self.export_surface, ev.client,
                                                                   busy="writing the surface"))
        self.export_labels_button.on_click(lambda ev: self._guard(self.export_labels, ev.client,
                                                                  busy="rasterising and writing the label map"))
        return self

    def _path(self, text: str, what: str) -> str:
        if not str(text).strip():
            raise WorkbenchError(f"type the path of the {what} first")
        return str(text)

    def save_session(self) -> Path:
        p = self.app.state.save_session(self._path(self.session_path.value, "session file"))
        self._done("Session saved", str(p))
        return p

    def load_session(self) -> None:
        path = self._path(self.session_path.value, "session file")
        if not Path(path).is_file():
            raise WorkbenchError(f"no session file at {path}")
        self.app.state.load_session(path)
        self._done("Session replayed", path)

    def export_surface(self) -> Path:
        p = self.app.state.export_surface(self._path(self.surface_path.value, "surface file"))
        self._done("Surface exported", str(p))
        return p

    def export_labels(self) -> Path:
        p = self.app.state.export_labels(self._path(self.labels_path.value, "label map file"))
        self._done("Label map exported", str(p))
        return p

    def _done(self, title: str, path: str) -> None:
        self.app.notify(None, title, path)
        self.say(f"{title}: `{path}`")
