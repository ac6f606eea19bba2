"""What every panel shares: notifications to the browser and guarded GUI actions."""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from workbench.errors import WorkbenchError

log = logging.getLogger(__name__)


class PanelActions:
    """Mixin: ``_notify`` shows a message to one browser client; ``_guard`` runs a GUI action so that a
    workbench error becomes a notification and a returned Future reports through ``_report``.

    Subclasses set ``app`` (the WorkbenchApp), ``last_error`` and ``ACTION`` (used in log lines), and
    define ``_report(future, client)``.
    """

    ACTION = "panel action"
    app: Any
    last_error: str | None

    def _notify(self, client: Any, title: str, body: str, error: bool = False) -> None:
        if error:
            self.last_error = body
        notify = getattr(self.app, "notify", None)
        if notify is not None:
            notify(client, title, body, error=error)

    def _guard(self, fn: Callable[[], Any], client: Any = None) -> Any:
        try:
            out = fn()
        except WorkbenchError as exc:
            self._notify(client, "Not done", str(exc), error=True)
            return None
        except Exception as exc:
            log.exception("%s failed", self.ACTION)
            self._notify(client, "Error", f"{type(exc).__name__}: {exc}", error=True)
            return None
        if isinstance(out, Future):
            out.add_done_callback(lambda f: self._report(f, client))
        return out

    def _report(self, fut: Future, client: Any) -> None:  # pragma: no cover - overridden
        raise NotImplementedError
