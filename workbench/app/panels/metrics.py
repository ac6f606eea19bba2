"""The Metrics tab: iteration, Dice and MHD against the ground truth, and two plots (convergence, accuracy)."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import numpy as np
import viser

from workbench.app.panels.base import PanelActions

if TYPE_CHECKING:
    from workbench.app.view import WorkbenchApp

log = logging.getLogger(__name__)


class MetricsPanel(PanelActions):
    """The Metrics tab of a :class:`~workbench.app.view.WorkbenchApp`; :meth:`refresh` runs at most once a
    second (the app's metrics publisher)."""

    ACTION = "metrics panel action"

    def __init__(self, app: WorkbenchApp) -> None:
        self.app = app
        self.last_error: str | None = None
        #: (iteration, Dice, MHD mm) of every refresh with a ground truth since the model was built
        self.log: list[tuple[int, float, float]] = []

    def build(self, gui: viser.GuiApi) -> MetricsPanel:
        self.metrics_text = gui.add_markdown("No model yet.")
        x = np.array([0.0, 1.0])
        self.convergence_plot = gui.add_uplot(
            (x, np.array([np.nan, np.nan])),
            ({"label": "iteration"}, {"label": "mean displacement (mm)", "stroke": "#1c7ed6", "width": 2}),
            title="Convergence",
            aspect=1.6,
            scales={"x": {"time": False}},
        )
        self.accuracy_plot = gui.add_uplot(
            (x, np.array([np.nan, np.nan]), np.array([np.nan, np.nan])),
            (
                {"label": "iteration"},
                {"label": "Dice", "stroke": "#2f9e44", "width": 2, "scale": "dice"},
                {"label": "MHD (mm)", "stroke": "#e8590c", "width": 2, "scale": "mm"},
            ),
            title="Against ground truth",
            aspect=1.6,
            scales={"x": {"time": False}, "dice": {"auto": False, "range": (0.0, 1.0)}, "mm": {"auto": True}},
            axes=({}, {"scale": "dice"}, {"scale": "mm", "side": 1}),
        )
        return self

    def reset(self) -> None:
        """A new model: the accuracy plot starts again."""
        self.log.clear()

    def refresh(self) -> None:
        """Recompute the figures of the newest frame and redraw the text and the plots."""
        state = self.app.state
        if state.model is None:
            self.metrics_text.content = "No model yet."
            return
        try:
            m = state.metrics()
        except Exception:
            log.exception("metrics failed")
            return
        lines = [f"**Iteration** {m.iteration}"]
        if m.dice is not None:
            lines.append(f"**Dice** {m.dice:.3f}")
        if m.mhd is not None:
            lines.append(f"**MHD** {m.mhd:.2f} mm (between vertex sets)")
        if m.dice is None and m.mhd is None:
            lines.append("No ground truth for this image.")
        self.app.set_if_changed(self.metrics_text, "content", "  \n".join(lines))
        disp = m.history.get("mean_displacement", [])
        if len(disp) >= 2:
            y = np.asarray(disp, dtype=np.float64)
            self.convergence_plot.data = (np.arange(1, y.size + 1, dtype=np.float64), y)
        if m.dice is not None or m.mhd is not None:
            self.log.append((m.iteration, np.nan if m.dice is None else m.dice, np.nan if m.mhd is None else m.mhd))
            if len(self.log) >= 2:
                a = np.asarray(self.log, dtype=np.float64)
                self.accuracy_plot.data = (a[:, 0], a[:, 1], a[:, 2])
