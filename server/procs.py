"""Starting worker processes safely from any program.

With the "spawn" and "forkserver" start methods, a child re-imports the parent's ``__main__`` script
unless it is guarded by ``if __name__ == "__main__":``. Workers of the backend never need the main
script, so :func:`main_hidden` hides it while a worker starts: a script that calls
``start_background()`` at top level then works as well as a guarded one.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

_LOCK = threading.RLock()
_MISSING = object()


@contextmanager
def main_hidden() -> Iterator[None]:
    """Within the block, ``__main__`` shows neither ``__file__`` nor ``__spec__`` (restored after)."""
    with _LOCK:
        main = sys.modules.get("__main__")
        if main is None:
            yield
            return
        saved = {k: main.__dict__.get(k, _MISSING) for k in ("__file__", "__spec__")}
        main.__dict__.pop("__file__", None)
        main.__dict__["__spec__"] = None
        try:
            yield
        finally:
            for k, v in saved.items():
                if v is _MISSING:
                    main.__dict__.pop(k, None)
                else:
                    main.__dict__[k] = v
