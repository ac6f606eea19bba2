"""What every panel shares: notifications to the browser, the panel's own status line, guarded GUI actions."""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from workbench.errors import WorkbenchError

log = logging.getLogger(__name__)


def set_quiet(handle: Any, value: Any) -> None:
    """Set a GUI handle's value without running its callbacks (they run once afterwards, on purpose)."""
    impl = handle._impl
    cbs = impl.update_cb
    impl.update_cb = []
    try:
        handle.value = value
    finally:
        impl.update_cb = cbs


class PanelActions:
    """Mixin: ``_notify`` shows a message to one browser client; ``_guard`` runs a GUI action so that a
    workbench error becomes a notification and a returned Future reports through ``_report``.

    Subclasses set ``app`` (the WorkbenchApp), ``last_error`` and ``ACTION`` (used in log lines), and
    define ``_report(future, client)``. A panel with a status line (a markdown handle in ``message``) also
    shows there why an action was refused, and what a long action (``_guard(..., busy=...)``) is doing.
    """

    ACTION = "panel action"
    app: Any
    last_error: str | None

    def say(self, text: str, error: bool = False) -> None:
        """The panel's own status line (``message``, if it has one); an error is kept in ``last_error``."""
        if error:
            self.last_error = text
        message = getattr(self, "message", None)
        if message is not None:
            message.content = ("**Not done:** " + text) if error else text

    def _notify(self, client: Any, title: str, body: str, error: bool = False) -> None:
        if error:
            self.say(body, error=True)
        notify = getattr(self.app, "notify", None)
        if notify is not None:
            notify(client, title, body, error=error)

    def _guard(self, fn: Callable[[], Any], client: Any = None, busy: str | None = None) -> Any:
        """Run ``fn``; ``busy``: what it does, shown in the status line and as a loading notification while
        it runs, then "Done."."""
        note = None
        working = None if busy is None else busy[0].upper() + busy[1:] + " ..."
        if working is not None:
            self.say(working)
            if client is not None:
                try:
                    note = client.add_notification("Working", busy, loading=True, with_close_button=False)
                except Exception:
                    note = None
        try:
            out = fn()
        except WorkbenchError as exc:
            self._notify(client, "Not done", str(exc), error=True)
            return None
        except Exception as exc:
            log.exception("%s failed", self.ACTION)
            self._notify(client, "Error", f"{type(exc).__name__}: {exc}", error=True)
            return None
        finally:
            if note is not None:
                note.remove()
        message = getattr(self, "message", None)
        if working is not None and (message is None or message.content == working):
            self.say("Done.")
        if isinstance(out, Future):
            out.add_done_callback(lambda f: self._report(f, client))
        return out

    def _report(self, fut: Future, client: Any) -> None:
        """A command the panel sent was refused: say why."""
        exc = fut.exception()
        if exc is not None:
            self._notify(client, "Command rejected", str(exc), error=True)
