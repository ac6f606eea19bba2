"""Autosave: an append-only JSON-lines log, flushed and synced to disk after every record.

Line 1 is the session header (``{"type": "header", ...}`` = the session file without commands), each
further line one command (``{"type": "command", ...}``) or the final state (``{"type": "final", ...}``).
A crash can at worst cut the last line; :func:`read_autosave` drops an incomplete last line and
returns everything before it as a :class:`~workbench.sessions.format.SessionFile`.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from pathlib import Path
from typing import Any

from workbench.errors import FormatError
from workbench.sessions.format import CommandRecord, FinalState, SessionFile, validate_session
from workbench.types import StrPath

log = logging.getLogger(__name__)


class AutosaveLog:
    """Appends session records to ``path`` (created with the header; an existing file is replaced)."""

    def __init__(self, path: StrPath, header: SessionFile) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._fh = open(self.path, "w", encoding="utf-8")  # noqa: SIM115 - kept open for appends
        head = header.model_dump(mode="json")
        head.pop("commands", None)
        head.pop("final", None)
        self._write({"type": "header", **head})
        for c in header.commands:
            self.append_command(c)

    def _write(self, obj: dict[str, Any]) -> None:
        line = json.dumps(obj, allow_nan=False, separators=(",", ":")) + "\n"
        with self._lock:
            if self._fh.closed:
                raise FormatError("autosave log is closed", self.path)
            self._fh.write(line)
            self._fh.flush()
            os.fsync(self._fh.fileno())

    def append_command(self, record: CommandRecord) -> None:
        self._write({"type": "command", **record.model_dump(mode="json")})

    def append_final(self, final: FinalState) -> None:
        self._write({"type": "final", **final.model_dump(mode="json")})

    def close(self) -> None:
        with self._lock:
            if not self._fh.closed:
                self._fh.close()

    def __enter__(self) -> AutosaveLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_autosave(path: StrPath) -> SessionFile:
    """Reads an autosave log back into a session (an incomplete last line, from a crash, is dropped)."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines(keepends=True)
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(f"cannot read autosave log: {exc}", p) from exc
    records: list[dict[str, Any]] = []
    for n, line in enumerate(lines):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as exc:
            if n == len(lines) - 1 and not line.endswith("\n"):
                log.warning("%s: dropped an incomplete last line (interrupted write)", p)
                break
            raise FormatError(f"line {n + 1} is not valid JSON: {exc}", p) from exc
    if not records or records[0].get("type") != "header":
        raise FormatError("autosave log does not start with a header line", p)
    doc = {k: v for k, v in records[0].items() if k != "type"}
    doc["commands"] = []
    for r in records[1:]:
        kind = r.pop("type", None)
        if kind == "command":
            doc["commands"].append(r)
        elif kind == "final":
            doc["final"] = r
        else:
            raise FormatError(f"unknown autosave record type {kind!r}", p)
    return validate_session(doc, str(p))
