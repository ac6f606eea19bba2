"""Runs a :class:`~workbench.segmentation.engine.SegmentationModel` in its own thread (the live loop of the
browser app): iterates while started, applies submitted commands between iterations, reports every
iteration to ``on_update(vertices, iteration)``.

Only the loop thread touches the model once the loop has started; other threads talk to it through
:meth:`EngineLoop.submit` and :meth:`EngineLoop.call`, which return futures.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import numpy as np

from workbench.segmentation.engine import SegmentationModel

log = logging.getLogger(__name__)


class EngineLoop:
    """A thread driving ``model``.

    on_update: called in the loop thread after each iteration with (vertices (n, 3) copy, iteration).
    max_rate_hz: cap on iterations per second (None = as fast as possible).
    """

    def __init__(self, model: SegmentationModel, on_update: Callable[[np.ndarray, int], None] | None = None,
                 max_rate_hz: float | None = 60.0) -> None:
        self.model = model
        self.on_update = on_update
        self.max_rate_hz = max_rate_hz
        self._queue: deque[tuple[Callable[[], Any], Future[Any]]] = deque()
        self._cv = threading.Condition()
        self._running = False
        self._stop = False
        self._pending_steps: list[Future[int]] = []
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    @property
    def running(self) -> bool:
        """True while the loop iterates continuously (between start() and pause()/stop())."""
        return self._running

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _ensure_thread(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._main, name="segmentation-loop", daemon=True)
            self._thread.start()

    def start(self) -> None:
        """Starts (or resumes) continuous iteration."""
        with self._cv:
            if self._stop:
                raise RuntimeError("the loop was stopped; create a new EngineLoop")
            self._running = True
            self._cv.notify_all()
        self._ensure_thread()

    def pause(self) -> None:
        with self._cv:
            self._running = False
            self._cv.notify_all()

    def step_once(self) -> Future[int]:
        """Runs one iteration (also while paused); the future gives the iteration number reached."""
        fut: Future[int] = Future()
        with self._cv:
            self._pending_steps.append(fut)
            self._cv.notify_all()
        self._ensure_thread()
        return fut

    def submit(self, name: str, **args: Any) -> Future[Any]:
        """Applies command ``name`` in the loop thread between iterations; the future holds its result or
        the :class:`~workbench.errors.CommandError`."""
        return self.call(lambda m: m.apply(name, **args))

    def call(self, fn: Callable[[SegmentationModel], Any]) -> Future[Any]:
        """Runs ``fn(model)`` in the loop thread (e.g. to read a consistent snapshot or save the session)."""
        fut: Future[Any] = Future()
        with self._cv:
            if self._stop:
                fut.set_exception(RuntimeError("the loop is stopped"))
                return fut
            self._queue.append((lambda: fn(self.model), fut))
            self._cv.notify_all()
        self._ensure_thread()
        return fut

    def stop(self, timeout: float | None = 10.0) -> None:
        """Stops the thread after the current iteration; queued calls still run first."""
        with self._cv:
            self._stop = True
            self._running = False
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)

    # --- the thread ------------------------------------------------------------------------------------------
    def _drain(self) -> None:
        while True:
            with self._cv:
                if not self._queue:
                    return
                job, fut = self._queue.popleft()
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(job())
            except BaseException as exc:  # the caller receives every error through its future
                fut.set_exception(exc)

    def _main(self) -> None:
        period = 1.0 / self.max_rate_hz if self.max_rate_hz else 0.0
        next_time = time.perf_counter()
        try:
            while True:
                self._drain()
                with self._cv:
                    if self._stop and not self._queue:
                        break
                    steps = self._pending_steps
                    self._pending_steps = []
                    if not self._running and not steps and not self._queue and not self._stop:
                        self._cv.wait(0.5)
                        continue
                    do_iterate = self._running or bool(steps)
                if not do_iterate:
                    continue
                if period and self._running and not steps:
                    delay = next_time - time.perf_counter()
                    if delay > 0:
                        with self._cv:
                            self._cv.wait(delay)
                        if self._queue or self._stop:
                            continue
                    next_time = max(next_time + period, time.perf_counter() - period)
                self.model.step(1)
                it = self.model.iteration
                for f in steps:
                    f.set_result(it)
                if self.on_update is not None:
                    try:
                        self.on_update(self.model.vertices, it)
                    except Exception:  # a failing view must not kill the engine
                        log.exception("on_update failed")
        except BaseException as exc:  # pragma: no cover - reported to the owner
            self.error = exc
            log.exception("segmentation loop crashed")
            self._running = False
        finally:
            with self._cv:
                pending = list(self._queue)
                self._queue.clear()
                steps = self._pending_steps
                self._pending_steps = []
            for _, fut in pending:
                if not fut.done():
                    fut.set_exception(RuntimeError("the loop stopped before this call ran"))
            for f in steps:
                if not f.done():
                    f.set_exception(RuntimeError("the loop stopped before this step ran"))
