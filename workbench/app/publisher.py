"""A rate-limited, latest-wins publisher: the engine thread offers states, a UI thread pushes them.

The engine's loop thread must never wait for the browser. It calls :meth:`LatestPublisher.offer`,
which only stores the item (replacing one not yet pushed) and returns. A daemon thread pushes the
newest item at most ``max_rate_hz`` times a second, and not before a time set with
:meth:`LatestPublisher.hold_until` (the view holds heavy updates back while the browser draws a cheap
one).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")
log = logging.getLogger(__name__)


class LatestPublisher(Generic[T]):
    """Push the newest offered item through ``push`` at most ``max_rate_hz`` times a second.

    Attributes ``offered``, ``pushed`` and ``replaced`` count items (replaced = offered but superseded
    before being pushed).
    """

    def __init__(self, push: Callable[[T], None], max_rate_hz: float = 60.0, name: str = "publisher") -> None:
        if max_rate_hz <= 0:
            raise ValueError("max_rate_hz must be positive")
        self._push = push
        self._period = 1.0 / max_rate_hz
        self._cond = threading.Condition()
        self._item: T | None = None
        self._has_item = False
        self._busy = False
        self._closed = False
        self.offered = 0
        self.pushed = 0
        self.replaced = 0
        self._last_push = 0.0
        self._not_before = 0.0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def max_rate_hz(self) -> float:
        """The highest push rate (1/s); setting it takes effect from the next push."""
        return 1.0 / self._period

    @max_rate_hz.setter
    def max_rate_hz(self, hz: float) -> None:
        if hz <= 0:
            raise ValueError("max_rate_hz must be positive")
        with self._cond:
            self._period = 1.0 / float(hz)
            self._cond.notify_all()

    def hold_until(self, t: float) -> None:
        """Push nothing before monotonic time ``t`` (s); offers meanwhile are kept, the newest wins and is
        pushed at ``t``. A later call replaces an earlier one; ``t`` in the past releases the hold."""
        with self._cond:
            self._not_before = float(t)
            self._cond.notify_all()

    def offer(self, item: T) -> None:
        """Store ``item`` for pushing (never blocks for long; replaces an unsent item)."""
        with self._cond:
            if self._has_item:
                self.replaced += 1
            self._item = item
            self._has_item = True
            self.offered += 1
            self._cond.notify_all()

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until every offered item was pushed or replaced; True if that happened in time."""
        end = time.monotonic() + timeout
        with self._cond:
            while self._has_item or self._busy:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def close(self) -> None:
        """Stop the pushing thread (an unsent item is dropped)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._has_item and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                wait = max(self._last_push + self._period, self._not_before) - time.monotonic()
                if wait > 0:
                    # Sleep out the rate limit (or the hold); a newer offer during it replaces the item.
                    self._cond.wait(wait)
                    continue
                item = self._item
                self._item = None
                self._has_item = False
                self._busy = True
                self._last_push = time.monotonic()
            try:
                self._push(item)  # type: ignore[arg-type]
            except Exception:  # a failing view must not kill the publisher
                log.exception("pushing an update to the browser failed")
            finally:
                with self._cond:
                    self.pushed += 1
                    self._busy = False
                    self._cond.notify_all()
