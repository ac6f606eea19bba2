"""The Segment tab: one *Segment* button with progress, the editing tool, undo, and an *Advanced* fold.

*Segment* runs the whole automatic sequence as recorded engine commands (mutual-information alignment of
the source onto the target, the rigid initialisation, the deformation, each to convergence), then leaves
the deformation mode with the *Boundary point* tool, so a click on a slice is a boundary point; each
gesture then runs the loop live until the surface has settled (``SETTLE_ITERATIONS``). The individual modes, the loop controls and the parameters are under *Advanced*; a mode
change takes effect when it is chosen. Moving the whole template is a tool the user picks on purpose.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import viser

from workbench.app.panels.base import PanelActions
from workbench.errors import CommandError, WorkbenchError
from workbench.segmentation.params import PRESET_PREALIGN

if TYPE_CHECKING:
    from workbench.app.view import WorkbenchApp

log = logging.getLogger(__name__)

#: the editing tools: what a plain click (or drag) on a 2D pane does
TOOLS = ("Boundary point", "Cursor", "Move whole template")
TOOL_HINT = ("Boundary point: a click marks where the true boundary is, a drag from the contour to the "
             "boundary pulls that part of the surface there. Cursor: a click moves the other panes' slices "
             "through that point. Move whole template: a click pulls the whole template toward it "
             "(initialisation mode only).")
MODES = {"init": "Initialisation (whole template, rigid)", "deform": "Deformation (local, shape matching)"}
#: the ``prealign`` method of *Segment*'s first stage: the validated preset's global start, which searches
#: rotations and positions over the whole image and so assumes no shared frame with the source
SEGMENT_PREALIGN = PRESET_PREALIGN["validated"]
#: iterations of the initialisation stage of *Segment*
INIT_ITERATIONS = 60
#: after *Segment*, a gesture runs the loop until the surface converges or for at most this many
#: iterations (the simulated expert's protocol converges at most 40 iterations after each click)
SETTLE_ITERATIONS = 40
#: share of the progress bar of each stage of *Segment*
STAGES = (("Aligning the source image onto the target", 0.15), ("Initialisation (rigid)", 0.25),
          ("Clustering the surface", 0.05), ("Deformation", 0.55))


@dataclass(frozen=True)
class ParamSpec:
    """How one engine parameter is shown: label in words with units, one-line hover help, step, and
    whether it is in view (``main``) or under *Advanced*."""

    name: str
    label: str
    hint: str
    step: float
    main: bool = False


PARAMS = (
    ParamSpec("spring_stiffness", "Pull of a click (0-1)", "Fraction of the gap between a boundary point "
              "and the surface closed per iteration.", 0.05, True),
    ParamSpec("spring_brush_mm", "Patch moved by a click (mm)", "Radius of the surface patch a boundary "
              "point pulls along with its vertex (0 = the vertex alone).", 1.0, True),
    ParamSpec("alpha_e", "Image pull (0-2)", "How strongly image edges pull the surface: fraction of the "
              "best match's shift applied per iteration.", 0.05, True),
    ParamSpec("clusters", "Local patches (count)", "Number of overlapping patches the deformation matches "
              "the template's shape in; more patches = more local freedom.", 10, True),
    ParamSpec("radius_mm", "Patch radius (mm)", "Radius of each shape-matching patch.", 0.5),
    ParamSpec("alpha_i", "Shape stiffness (0-1)", "How strongly each patch is pulled back to the "
              "template's shape per iteration.", 0.05),
    ParamSpec("search_range", "Edge search (samples)", "How many profile samples inward and outward the "
              "image match looks for the boundary.", 1),
    ParamSpec("spring_hysteresis_mm", "Click keeps its vertex within (mm)", "A boundary point keeps "
              "pulling the same vertex while another is nearer by less than this; stops the surface "
              "streaming through the point.", 0.5),
    ParamSpec("prior_blend", "Shape prior weight (0-1)", "Where the image shows no boundary, how far the "
              "surface is pulled toward the statistical shape prior (no effect without a prior).", 0.05),
    ParamSpec("prior_outlier_mm", "Leak distance (mm)", "With a prior: surface farther than this outside "
              "the prior's fit is treated as a leak into a neighbour and pulled back (0 = off).", 0.5),
)


def input_bounds(params: Any, name: str) -> tuple[float | None, float | None, str]:
    """(lowest, highest, the rule in words) an input of parameter ``name`` offers, from the bounds its
    field declares (:func:`workbench.segmentation.params.bounds_text`); an open bound is offered as the
    closed one and the engine refuses the value itself with its reason. (None, None, "") for fields
    without declared bounds."""
    from workbench.segmentation.params import bounds_text

    meta = next((f.metadata for f in dataclasses.fields(params) if f.name == name), None)
    if not meta:
        return None, None, ""
    lo = meta.get("ge", meta.get("gt"))
    hi = meta.get("le", meta.get("lt"))
    return (None if lo is None else float(lo)), (None if hi is None else float(hi)), bounds_text(meta)


class SegmentPanel(PanelActions):
    """The Segment tab of a :class:`~workbench.app.view.WorkbenchApp` (``app.state`` is the engine)."""

    ACTION = "segment panel action"

    def __init__(self, app: WorkbenchApp) -> None:
        self.app = app
        self.last_error: str | None = None
        self.param_inputs: dict[str, viser.GuiNumberHandle[Any]] = {}
        self._segment_thread: threading.Thread | None = None
        #: (stage, fraction done in [0, 1]) of the running or last *Segment*
        self.progress_state: tuple[str, float] = ("", 0.0)

    # --- GUI ---------------------------------------------------------------------------------------
    def build(self, gui: viser.GuiApi) -> SegmentPanel:
        self.segment_button = gui.add_button(
            "Segment", icon=viser.Icon.WAND,
            hint="Align, initialise and deform the template automatically; then click on the slices to repair.")
        self.segment_button.on_click(lambda ev: self._guard(self.segment, ev.client))
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.message = gui.add_markdown("Load a target and a source, then press **Segment**.")
        self.tool = gui.add_dropdown("Tool", TOOLS, initial_value="Boundary point", hint=TOOL_HINT)
        self.tool_help = gui.add_markdown(self._tool_text("Boundary point"))
        self.tool.on_update(lambda ev: self._tool_changed())
        self.undo_button = gui.add_button("Undo", icon=viser.Icon.ARROW_BACK_UP, hint="Ctrl+Z")
        self.redo_button = gui.add_button("Redo", icon=viser.Icon.ARROW_FORWARD_UP, hint="Ctrl+Y or Ctrl+Shift+Z")
        self.undo_button.on_click(lambda ev: self._guard(self.app.state.undo, ev.client))
        self.redo_button.on_click(lambda ev: self._guard(self.app.state.redo, ev.client))
        self.main_params = gui.add_folder("Parameters")
        with self.main_params:
            self.param_hint = gui.add_markdown("Parameters appear when a model is built.")
        with gui.add_folder("Advanced", expand_by_default=False):
            self.mode = gui.add_dropdown("Mode", tuple(MODES.values()), initial_value=MODES["init"],
                                         hint="Takes effect when chosen. Initialisation moves the whole "
                                              "template; deformation moves it locally.")
            self.mode.on_update(lambda ev: self._guard(self.mode_chosen, ev.client))
            self.align_button = gui.add_button(
                "Auto-align (mutual information)",
                hint="Rigid + uniform-scale registration of the source image onto the target around the tongue.")
            self.align_button.on_click(lambda ev: self._guard(
                lambda: self.app.state.submit("prealign", method="similarity"), ev.client))
            self.start_button = gui.add_button("Start", icon=viser.Icon.PLAYER_PLAY,
                                               hint="Run the registration continuously.")
            self.pause_button = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.step_button = gui.add_button("Step", icon=viser.Icon.PLAYER_TRACK_NEXT, hint="One iteration.")
            self.start_button.on_click(lambda ev: self._guard(self.app.state.start, ev.client))
            self.pause_button.on_click(lambda ev: self._guard(self.app.state.pause, ev.client))
            self.step_button.on_click(lambda ev: self._guard(self.app.state.step_once, ev.client))
            self.release_drag = gui.add_button("Release the template",
                                               hint="Remove the spring the Move-whole-template tool placed.")
            self.release_drag.on_click(lambda ev: self._guard(
                lambda: self.app.state.submit("set_drag", point=None), ev.client))
            self.advanced_params = gui.add_folder("More parameters", expand_by_default=False)
            self.spring_list = gui.add_dropdown("Gestures", ("(none)",), initial_value="(none)",
                                                hint="Boundary points, drags and side points, by id.")
            self.spring_list.on_update(lambda ev: self.app._select_spring())
            self.remove_spring_button = gui.add_button("Remove the selected gesture", icon=viser.Icon.TRASH)
            self.remove_spring_button.on_click(lambda ev: self._guard(self.app.remove_selected_spring, ev.client))
        return self

    def _tool_text(self, tool: str) -> str:
        return {
            "Boundary point": "Click: boundary point. Drag from the contour: pull it to the boundary. "
                              "Shift+click: outside. Ctrl+click: inside.",
            "Cursor": "Click or drag: move the linked cursor (the other panes follow).",
            "Move whole template": "Click: pull the whole template toward the point (initialisation mode).",
        }[tool]

    def _tool_changed(self) -> None:
        self.tool_help.content = self._tool_text(str(self.tool.value))

    def set_tool(self, tool: str) -> None:
        if tool not in TOOLS:
            raise WorkbenchError(f"no tool {tool!r}; tools: {', '.join(TOOLS)}")
        self.tool.value = tool  # type: ignore[misc]  # (viser's setter; runs _tool_changed)

    # --- status ------------------------------------------------------------------------------------
    def say(self, text: str, error: bool = False) -> None:
        """The panel's own status line (a refused action says why here, as well as in a notification)."""
        self.message.content = ("**Not done:** " + text) if error else text
        if error:
            self.last_error = text

    def _notify(self, client: Any, title: str, body: str, error: bool = False) -> None:
        if error:
            self.say(body, error=True)
        super()._notify(client, title, body, error=error)

    def _report(self, fut: Future, client: Any) -> None:
        exc = fut.exception()
        if exc is not None:
            self._notify(client, "Command rejected", str(exc), error=True)
            self.build_params(self.app.state.params)  # a refused parameter shows the model's value again

    # --- modes -------------------------------------------------------------------------------------
    def mode_chosen(self) -> Future | None:
        """The Mode dropdown changed: switch the engine's mode now (the deformation's clusters come from
        the parameters)."""
        label = str(self.mode.value)
        mode = next(k for k, v in MODES.items() if v == label)
        f = self.app.state.frame
        if f is None:
            self.app._set_quiet(self.mode, MODES["init"])
            raise WorkbenchError("no segmentation model yet: load a target and a source first")
        if f.mode == mode:
            return None
        self.say(f"Mode: {label}.")
        return self.app.state.submit("set_mode", mode=mode)

    def show_mode(self, mode: str) -> None:
        """Reflect the engine's mode in the dropdown (without re-sending it)."""
        if mode in MODES and self.mode.value != MODES[mode]:
            self.app._set_quiet(self.mode, MODES[mode])

    # --- Segment -----------------------------------------------------------------------------------
    @property
    def segmenting(self) -> bool:
        t = self._segment_thread
        return t is not None and t.is_alive()

    def segment(self) -> threading.Thread:
        """Start the automatic sequence in a worker thread (returns it; ``join`` waits for the end)."""
        state = self.app.state
        if state.model is None:
            raise WorkbenchError("no segmentation model yet: load a target and a source first (Load tab)")
        if self.segmenting:
            raise WorkbenchError("Segment is already running")
        self.segment_button.disabled = True
        self.progress.value = 0.0  # type: ignore[misc]
        self.progress.visible = True
        t = threading.Thread(target=self._segment_worker, name="segment", daemon=True)
        self._segment_thread = t
        t.start()
        return t

    def _set_progress(self, stage: str, fraction: float) -> None:
        fraction = min(max(fraction, 0.0), 1.0)
        self.progress_state = (stage, fraction)
        self.progress.value = 100.0 * fraction  # type: ignore[misc]
        self.message.content = f"**Segment:** {stage} ({100 * fraction:.0f} %)"

    def _segment_worker(self) -> None:
        state = self.app.state
        t0 = time.monotonic()
        try:
            state.pause()
            model = state.model
            done = 0.0
            plan: list[tuple[str, dict[str, Any], int | None]] = [
                ("prealign", {"method": SEGMENT_PREALIGN}, None),
                ("set_mode", {"mode": "init"}, None),
                ("converge", {"max_iterations": INIT_ITERATIONS}, INIT_ITERATIONS),
                ("set_mode", {"mode": "deform"}, None),
                ("converge", {"max_iterations": None}, int(state.params.max_iterations)),
            ]
            stage_of = (0, 1, 1, 2, 3)
            for (name, args, cap), si in zip(plan, stage_of, strict=True):
                label, share = STAGES[si]
                start = done if name != "converge" else done
                self._set_progress(label, start)
                it0 = int(model.iteration)
                fut = state.submit(name, **args)
                while not fut.done():
                    if cap:
                        frac = (int(model.iteration) - it0) / max(cap, 1)
                        self._set_progress(label, start + share * min(frac, 1.0))
                    time.sleep(0.1)
                fut.result()
                if name in ("prealign", "converge") or (name == "set_mode" and args["mode"] == "deform"):
                    done += share
            self._set_progress("done", 1.0)
            self.app.set_tool("Boundary point")
            # from now on each gesture runs the loop until the surface has settled, then it pauses
            state.settle_iterations = SETTLE_ITERATIONS
            self.say(f"Segmented in {time.monotonic() - t0:.0f} s. Now in the deformation mode: "
                     "click on a slice where the boundary really is.")
        except (WorkbenchError, CommandError) as exc:
            self._notify(None, "Segment stopped", str(exc), error=True)
        except Exception as exc:  # pragma: no cover - reported, not raised in a worker thread
            log.exception("Segment failed")
            self._notify(None, "Segment failed", f"{type(exc).__name__}: {exc}", error=True)
        finally:
            self.segment_button.disabled = False
            self.progress.visible = False

    # --- parameters --------------------------------------------------------------------------------
    def build_params(self, params: Any) -> None:
        """The parameter inputs for the model's EngineParams (once; later calls refresh their values)."""
        if params is None:
            return
        if self.param_inputs:
            for name, handle in self.param_inputs.items():
                self.app._set_quiet(handle, getattr(params, name))
            return
        names = {f.name for f in dataclasses.fields(params)} if dataclasses.is_dataclass(params) else set()
        gui = self.app.server.gui
        for spec in PARAMS:
            if spec.name not in names:
                continue
            value = getattr(params, spec.name)
            if value is None or isinstance(value, bool):
                continue
            lo, hi, rule = input_bounds(params, spec.name)
            hint = f"{spec.hint} ({rule})" if rule else spec.hint
            with self.main_params if spec.main else self.advanced_params:
                h: viser.GuiNumberHandle[Any]
                if isinstance(value, int):
                    h = gui.add_number(spec.label, int(value), step=int(spec.step),
                                       min=None if lo is None else math.ceil(lo),
                                       max=None if hi is None else math.floor(hi), hint=hint)
                else:
                    h = gui.add_number(spec.label, float(value), step=float(spec.step), min=lo, max=hi, hint=hint)
            h.on_update(self._param_callback(spec.name))
            self.param_inputs[spec.name] = h
        self.param_hint.visible = False

    def _param_callback(self, name: str) -> Any:
        def cb(ev: Any) -> None:
            self._guard(lambda: self.apply_param(name), getattr(ev, "client", None))

        return cb

    def apply_param(self, name: str) -> Future | None:
        """Send one changed parameter as a ``set_params`` command (it takes effect at once)."""
        params = self.app.state.params
        if params is None:
            raise WorkbenchError("no model yet")
        old = getattr(params, name)
        new = type(old)(self.param_inputs[name].value)
        if new == old:
            return None
        spec = next(s for s in PARAMS if s.name == name)
        self.say(f"{spec.label}: {new}.")
        return self.app.state.submit("set_params", **{name: new})
