"""Headless state of one browser workbench: the loaded images, the engine, its loop and listeners.

:class:`WorkbenchState` holds no UI. The viser view (``workbench.app.view``) calls its methods from
GUI callbacks; tests call the same methods directly. Every change to the segmentation goes through
the engine's recorded commands (``EngineLoop.submit``), so a session made in the browser replays
headlessly with :func:`workbench.sessions.replay`.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from workbench.errors import CommandError, InputError
from workbench.imaging.volume import Volume
from workbench.types import FloatArray, StrPath

log = logging.getLogger(__name__)

EventListener = Callable[[str], None]


@dataclass(frozen=True)
class Frame:
    """A consistent snapshot of the model, taken in the engine's loop thread.

    vertices (n, 3) float64 mm; springs: the engine's ``Spring`` records; drag: its ``Drag`` or None.
    """

    vertices: FloatArray
    iteration: int
    mode: str
    springs: tuple[Any, ...]
    drag: Any
    can_undo: bool
    can_redo: bool
    #: the engine's drag gestures (``DragHandle``) and outside / inside points (``SidePoint``), if it has them
    drags: tuple[Any, ...] = ()
    sides: tuple[Any, ...] = ()

    @property
    def gesture_ids(self) -> tuple[int, ...]:
        """Ids of every boundary point, drag and side point in this frame."""
        return tuple(int(g.id) for g in (*self.springs, *self.drags, *self.sides))


UpdateListener = Callable[[Frame], None]


@dataclass
class GroundTruth:
    """Reference segmentation of the target (for the metrics panel): labels and/or surface (mm)."""

    labels: Volume | None = None
    vertices: FloatArray | None = None
    faces: np.ndarray | None = None


@dataclass
class ClickResult:
    """Where a click landed: voxel index (3,) int and the voxel centre (3,) mm."""

    voxel: tuple[int, int, int]
    point: FloatArray
    axis: str = ""


@dataclass
class Metrics:
    """Figures for the metrics panel (None where there is no ground truth)."""

    iteration: int
    dice: float | None = None
    mhd: float | None = None
    history: dict[str, list[float]] = field(default_factory=dict)


class WorkbenchState:
    """The target image, the source model and the running engine of one workbench.

    Parameters
    ----------
    max_rate_hz:
        Highest rate at which the engine loop reports vertex arrays (the browser gets at most this).
    autosave_dir:
        If given, every model's command log is appended and flushed to ``autosave-<n>.jsonl`` there as
        the user works (:func:`workbench.sessions.replay` reads it), so a crash loses at most one command.
    """

    def __init__(self, max_rate_hz: float = 60.0, autosave_dir: StrPath | None = None) -> None:
        self.max_rate_hz = float(max_rate_hz)
        #: Folder of the autosave logs (JSON lines, flushed after every command); None = no autosave.
        self.autosave_dir = Path(autosave_dir) if autosave_dir is not None else None
        self.autosave_path: Path | None = None
        self.target: Volume | None = None
        self.target_name = ""
        self.target_origin: dict[str, Any] = {}
        self.truth: GroundTruth | None = None
        self.source: Any = None  # workbench.segmentation.SourceModel
        self.source_name = ""
        self.model: Any = None  # workbench.segmentation.SegmentationModel
        self.loop: Any = None  # workbench.segmentation.loop.EngineLoop
        self.params: Any = None  # workbench.segmentation.EngineParams
        self._lock = threading.RLock()
        self._update_listeners: list[UpdateListener] = []
        self._event_listeners: list[EventListener] = []
        self.clicks: list[ClickResult] = []
        #: spring id -> orientation of the slice it was clicked on (for drawing its marker)
        self.spring_axes: dict[int, str] = {}
        #: The newest snapshot of the model (None before a model exists).
        self.frame: Frame | None = None
        #: after a gesture made while the loop is paused, the loop runs until the surface has converged or
        #: for at most this many iterations, then pauses (None = gestures do not start the loop)
        self.settle_iterations: int | None = None
        self._settle_until: int | None = None

    # --- listeners ---------------------------------------------------------------------------------
    def on_update(self, fn: UpdateListener) -> UpdateListener:
        """Register ``fn(frame)``, called from the engine's loop thread after each iteration and command."""
        self._update_listeners.append(fn)
        return fn

    def on_event(self, fn: EventListener) -> EventListener:
        """Register ``fn(kind)`` for state changes ("target", "source", "model", "command", "run")."""
        self._event_listeners.append(fn)
        return fn

    def _emit(self, kind: str) -> None:
        for fn in list(self._event_listeners):
            try:
                fn(kind)
            except Exception:
                log.exception("state listener failed on %s", kind)

    @staticmethod
    def snapshot(model: Any, vertices: np.ndarray | None = None) -> Frame:
        """A :class:`Frame` of ``model`` (call in the thread that owns the model)."""
        return Frame(
            np.asarray(model.vertices if vertices is None else vertices, dtype=np.float64),
            int(model.iteration),
            str(model.mode),
            tuple(model.springs),
            model.drag,
            bool(model.can_undo),
            bool(model.can_redo),
            tuple(getattr(model, "drags", ())),
            tuple(getattr(model, "sides", ())),
        )

    def _publish_frame(self, model: Any, vertices: np.ndarray | None = None) -> None:
        if model is not self.model:
            return  # a model that was replaced meanwhile
        frame = self.snapshot(model, vertices)
        self.frame = frame
        for fn in list(self._update_listeners):
            try:
                fn(frame)
            except Exception:
                log.exception("update listener failed")

    def _on_loop_update(self, model: Any) -> Callable[[np.ndarray, int], None]:
        def update(vertices: np.ndarray, iteration: int) -> None:
            self._publish_frame(model, vertices)
            self._settle_check(model, iteration)

        return update

    def _settle_check(self, model: Any, iteration: int) -> None:
        """Loop thread, after an iteration: pause once a gesture's surface has settled (converged, or
        ``settle_iterations`` run)."""
        until = self._settle_until
        if until is None or model is not self.model or self.loop is None:
            return
        hist = model.history[-1] if model.history else {}
        converged = float(hist.get("mean_displacement", np.inf)) < float(model.params.tolerance_mm)
        if iteration >= until or converged:
            self._settle_until = None
            self.loop.pause()
            self._emit("run")

    def _settle_after(self, fut: Future) -> Future:
        """After a gesture's command: let the surface follow it (see ``settle_iterations``)."""
        if self.settle_iterations is None or self.loop is None:
            return fut
        if self.running and self._settle_until is None:
            return fut  # the user runs the loop: it goes on
        start = self.frame.iteration if self.frame is not None else 0
        self._settle_until = start + int(self.settle_iterations)
        self.loop.start()
        self._emit("run")
        return fut

    # --- loading -----------------------------------------------------------------------------------
    def set_target(
        self,
        volume: Volume,
        name: str = "",
        truth: GroundTruth | None = None,
        origin: dict[str, Any] | None = None,
    ) -> None:
        """Use ``volume`` as the image to segment (stops and drops a running model).

        ``origin`` describes where it came from for session files (``{"path": ...}`` or
        ``{"generator": ...}``), so that a saved session replays headlessly.
        """
        if not isinstance(volume, Volume):
            raise InputError("the target must be a Volume", "target")
        with self._lock:
            self._drop_model()
            self.target = volume
            self.target_name = name
            self.target_origin = dict(origin or {})
            self.truth = truth
        self._emit("target")

    def set_source(self, source: Any, name: str = "") -> None:
        """Use ``source`` (a ``SourceModel``: image + template surface) as the template."""
        with self._lock:
            self._drop_model()
            self.source = source
            self.source_name = name
        self._emit("source")

    def build_model(self, params: Any = None) -> None:
        """Create the segmentation model and its loop (paused) from the target and the source."""
        from workbench.segmentation import SegmentationModel
        from workbench.segmentation.loop import EngineLoop
        from workbench.segmentation.params import preset_params

        with self._lock:
            if self.target is None:
                raise InputError("load a target image first", "target")
            if self.source is None:
                raise InputError("choose a source model first", "source")
            self._drop_model()
            self.params = params if params is not None else preset_params("validated")
            inputs = dict(getattr(self.source, "origin", None) or {})
            if self.target_origin:
                inputs["target"] = dict(self.target_origin)
            model = SegmentationModel(self.source, self.target, self.params, inputs=inputs)
            self._start_autosave(model)
            self.model = model
            self.loop = EngineLoop(model, on_update=self._on_loop_update(model), max_rate_hz=self.max_rate_hz)
            self._publish_frame(model)
        self._emit("model")

    def adopt_model(self, model: Any) -> None:
        """Show an existing model (e.g. replayed from a session) and give it a loop."""
        from workbench.segmentation.loop import EngineLoop

        with self._lock:
            self._drop_model()
            self._start_autosave(model)
            self.model = model
            self.params = getattr(model, "params", self.params)
            self.loop = EngineLoop(model, on_update=self._on_loop_update(model), max_rate_hz=self.max_rate_hz)
            self._publish_frame(model)
        self._emit("model")

    def _start_autosave(self, model: Any) -> None:
        """Start the model's autosave log (before its loop thread runs, so this thread may touch it)."""
        if self.autosave_dir is None:
            return
        self.autosave_dir.mkdir(parents=True, exist_ok=True)
        n = 1 + sum(1 for _ in self.autosave_dir.glob("autosave-*.jsonl"))
        path = self.autosave_dir / f"autosave-{n}.jsonl"
        model.start_autosave(path)
        self.autosave_path = path

    def _drop_model(self) -> None:
        if self.loop is not None:
            try:
                self.loop.stop()
            except Exception:
                log.exception("stopping the engine loop failed")
        if self.model is not None and self.autosave_path is not None:
            try:
                self.model.stop_autosave()  # the loop thread has ended: writes the final state
            except Exception:
                log.exception("closing the autosave log failed")
        self.loop = None
        self.model = None
        self.frame = None
        self.spring_axes.clear()

    def close(self) -> None:
        """Stop the engine loop."""
        with self._lock:
            self._drop_model()

    # --- running -----------------------------------------------------------------------------------
    def _need_loop(self) -> Any:
        if self.loop is None:
            raise CommandError("no segmentation model yet: load a target and a source, then build the model")
        return self.loop

    @property
    def running(self) -> bool:
        return bool(self.loop is not None and self.loop.running)

    def start(self) -> None:
        """Run the registration continuously in the loop thread (until paused)."""
        self._need_loop().start()
        self._settle_until = None
        self._emit("run")

    def pause(self) -> None:
        """Pause the loop after the current iteration."""
        self._settle_until = None
        if self.loop is not None:
            self.loop.pause()
        self._emit("run")

    def step_once(self) -> Future:
        """Run exactly one iteration (also while paused); the Future gives the iteration reached."""

        def one(m: Any) -> int:
            m.step(1)
            self._publish_frame(m)
            return int(m.iteration)

        fut = self._need_loop().call(one)
        fut.add_done_callback(lambda f: self._emit("run"))
        return fut

    def submit(self, name: str, **args: Any) -> Future:
        """Send an engine command to the loop thread; the Future holds its result or its error.

        Right after the command, still in the loop thread, a new frame is published (so springs, undo
        and parameter changes show at once, also while paused). The model's ``params`` are mirrored.
        """
        return self._submit(name, args)

    def _submit(
        self, name: str, args: dict[str, Any], on_result: Callable[[Any], None] | None = None
    ) -> Future:
        loop = self._need_loop()

        def run(m: Any) -> Any:
            try:
                result = m.apply(name, **args)
                if on_result is not None:
                    on_result(result)
                return result
            finally:
                self.params = m.params
                self._publish_frame(m)

        fut = loop.call(run)
        fut.add_done_callback(lambda f: self._emit("command"))
        return fut

    def call(self, fn: Callable[[Any], Any]) -> Future:
        """Run ``fn(model)`` in the loop thread (reads and saves that need a consistent model)."""
        return self._need_loop().call(fn)

    def command(self, name: str, timeout: float = 30.0, **args: Any) -> Any:
        """Submit a command and wait for its result (raises the engine's CommandError)."""
        return self.submit(name, **args).result(timeout=timeout)

    # --- clicks ------------------------------------------------------------------------------------
    def locate_click(self, point: np.ndarray, axis: str = "") -> ClickResult:
        """The voxel a world point (3,) mm on a slice falls in; InputError outside the target volume."""
        if self.target is None:
            raise InputError("no image loaded", "click")
        p = np.asarray(point, dtype=np.float64).reshape(3)
        if not bool(self.target.contains(p[None])[0]):
            raise InputError(
                f"the click at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm is outside the image volume", "click"
            )
        ijk = np.rint(self.target.world_to_voxel(p[None])[0]).astype(np.int64)
        ijk = np.clip(ijk, 0, np.asarray(self.target.shape) - 1)
        centre = self.target.voxel_to_world(ijk[None].astype(np.float64))[0]
        return ClickResult((int(ijk[0]), int(ijk[1]), int(ijk[2])), centre, axis)

    def click(self, point: np.ndarray, axis: str = "", drag: bool = False) -> tuple[ClickResult, Future]:
        """A click on a slice: add a boundary spring at that voxel (or move the drag spring).

        Returns the located click and the Future of the engine command.
        """
        hit = self.locate_click(point, axis)
        self.clicks.append(hit)
        if drag:
            fut = self.submit("set_drag", point=hit.point.tolist())
        else:

            def remember(sid: Any) -> None:
                self.spring_axes[int(sid)] = axis

            fut = self._submit("add_spring", {"point": hit.point.tolist()}, remember if axis else None)
        return hit, self._settle_after(fut)

    def drag(self, start: np.ndarray, end: np.ndarray, axis: str = "") -> tuple[ClickResult, Future]:
        """A drag on a slice from ``start`` (a point of the contour) to ``end`` (the true boundary), (3,) mm.

        With the engine's ``add_drag`` command: that command (the surface patch at ``start`` follows to
        ``end``). Without it: a boundary point (``add_spring``) at ``end``. Returns the located end and
        the Future of the command (it gives the gesture's id).
        """
        from workbench.segmentation import SegmentationModel

        hit = self.locate_click(end, axis)
        self.locate_click(start, axis)  # both ends inside the image
        self.clicks.append(hit)
        s = [float(c) for c in np.asarray(start, dtype=np.float64).reshape(3)]
        if "add_drag" in SegmentationModel.COMMANDS:
            return hit, self._settle_after(self.submit("add_drag", start=s, end=hit.point.tolist()))

        def remember(sid: Any) -> None:
            self.spring_axes[int(sid)] = axis

        fut = self._submit("add_spring", {"point": hit.point.tolist()}, remember if axis else None)
        return hit, self._settle_after(fut)

    def side(self, point: np.ndarray, side: str, axis: str = "") -> tuple[ClickResult, Future]:
        """Mark a point (3,) mm as ``side`` "outside" or "inside" the tongue (the engine's ``add_side``).

        Raises CommandError, with the reason, if the engine has no such command. The Future gives its id.
        """
        from workbench.segmentation import SegmentationModel

        if side not in ("outside", "inside"):
            raise InputError(f"side must be 'outside' or 'inside', not {side!r}", "side")
        if "add_side" not in SegmentationModel.COMMANDS:
            raise CommandError("marking a point outside or inside needs the engine's add_side command, "
                               "which this version does not have; use a boundary point instead")
        hit = self.locate_click(point, axis)
        self.clicks.append(hit)
        return hit, self._settle_after(self.submit("add_side", point=hit.point.tolist(), side=side))

    # --- history -----------------------------------------------------------------------------------
    def undo(self) -> Future:
        return self.submit("undo")

    def redo(self) -> Future:
        return self.submit("redo")

    # --- files -------------------------------------------------------------------------------------
    def save_session(self, path: StrPath) -> Path:
        """Write the engine's session file (the recorded commands) to ``path``."""
        p = Path(path)
        self._need_model()
        self.call(lambda m: m.save_session(p)).result(timeout=60.0)
        return p

    def load_session(self, path: StrPath) -> None:
        """Replay a session file headlessly and show the resulting model."""
        from workbench.sessions import replay

        model = replay(Path(path))
        self.adopt_model(model)

    def export_surface(self, path: StrPath) -> Path:
        """Write the current surface (mm) as STL / PLY / OBJ."""
        from workbench.imaging.io import write_surface

        v, f = self.call(lambda m: (m.vertices, m.faces)).result(timeout=60.0)
        write_surface(v, f, Path(path))
        return Path(path)

    def export_labels(self, path: StrPath) -> Path:
        """Write the label map (uint8, 1 = inside the current surface) on the target's grid as NIfTI."""
        from workbench.imaging.io import write_volume
        from workbench.segmentation.metrics import rasterize

        v, f = self.call(lambda m: (m.vertices, m.faces)).result(timeout=60.0)
        assert self.target is not None
        write_volume(rasterize(v, f, self.target), Path(path))
        return Path(path)

    def _faces(self, model: Any) -> np.ndarray:
        cached = getattr(self, "_faces_cache", None)
        if cached is None or cached[0] is not model:
            cached = (model, np.asarray(model.faces))
            self._faces_cache = cached
        return cached[1]

    def _need_model(self) -> Any:
        if self.model is None:
            raise CommandError("no segmentation model yet")
        return self.model

    # --- metrics -----------------------------------------------------------------------------------
    def metrics(self) -> Metrics:
        """Iteration, Dice / MHD against the ground truth (when there is one) and the per-iteration history."""
        model = self._need_model()
        frame = self.frame
        if frame is None:
            raise CommandError("no frame yet")
        vertices = frame.vertices
        faces = self._faces(model)
        out = Metrics(frame.iteration)
        hist = list(model.history)  # appended by the loop thread; a list copy is atomic
        keys = sorted(
            {k for h in hist for k, v in h.items() if isinstance(v, int | float) and k != "iteration"}
        )
        out.history = {k: [float(h.get(k, np.nan)) for h in hist] for k in keys}
        if self.truth is not None:
            from workbench.segmentation import metrics as m

            if self.truth.vertices is not None:
                # vertex-to-vertex form (a KD-tree query): cheap enough to refresh while the loop runs
                out.mhd = float(m.mhd(vertices, self.truth.vertices))
            if self.truth.labels is not None:
                lab = m.rasterize(vertices, faces, self.truth.labels)
                out.dice = float(m.dice(lab.data, self.truth.labels.data))
        return out
