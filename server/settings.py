"""Settings of one backend instance (data folder, limits, executor)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from workbench.errors import InputError

#: Default size limit of one uploaded volume (bytes).
DEFAULT_MAX_UPLOAD_BYTES = 512 * 1024 * 1024
#: Default size limit of one session document or autosave command (bytes).
DEFAULT_MAX_SESSION_BYTES = 8 * 1024 * 1024


def default_data_dir() -> Path:
    """``$WORKBENCH_DATA`` if set, else ``~/.oral-workbench/server``."""
    env = os.environ.get("WORKBENCH_DATA")
    return Path(env).expanduser() if env else Path.home() / ".oral-workbench" / "server"


@dataclass(frozen=True)
class Settings:
    """Configuration of one backend instance.

    Attributes
    ----------
    data_dir:
        Folder holding the token, the SQLite index, uploads, sessions and run artifacts.
    workers:
        Number of worker processes that execute single runs (>= 1).
    dask_scheduler:
        ``"tcp://HOST:PORT"`` of a Dask scheduler for batch runs; ``None`` uses a local process pool.
    max_upload_bytes:
        Largest accepted volume upload; larger ones are answered 413.
    max_session_bytes:
        Largest accepted session document or autosave command.
    cancel_grace_s:
        Seconds a cancelled run may take to stop by itself before its worker is killed.
    start_method:
        ``multiprocessing`` start method of the workers: "forkserver" or "spawn".
    """

    data_dir: Path
    workers: int = 2
    dask_scheduler: str | None = None
    max_upload_bytes: int = DEFAULT_MAX_UPLOAD_BYTES
    max_session_bytes: int = DEFAULT_MAX_SESSION_BYTES
    cancel_grace_s: float = 5.0
    start_method: str = "forkserver"

    def __post_init__(self) -> None:
        object.__setattr__(self, "data_dir", Path(self.data_dir).expanduser().resolve())
        if self.workers < 1:
            raise InputError(f"need at least one worker, got {self.workers}", "workers")
        if self.max_upload_bytes < 1 or self.max_session_bytes < 1:
            raise InputError("size limits must be positive", "max_upload_bytes")
        if self.start_method not in ("forkserver", "spawn"):
            raise InputError(f"start method must be 'forkserver' or 'spawn', got {self.start_method!r}", "start_method")
        if self.dask_scheduler is not None and not self.dask_scheduler.startswith(("tcp://", "tls://", "inproc://")):
            raise InputError(
                f"expected an address like tcp://HOST:PORT, got {self.dask_scheduler!r}", "dask_scheduler"
            )
