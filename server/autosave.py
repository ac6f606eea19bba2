"""The autosave log of a browser session, in the JSON-lines layout of :mod:`workbench.sessions.autosave`.

Line 1 is the header (``{"type": "header", ...}``: the session document without ``commands`` and
``final``), every further line one command (``{"type": "command", "seq": n, "name": ..., "args": {...},
"iteration": i, ...}``) or the final state (``{"type": "final", ...}``). Each line is written, flushed
and fsynced before the request is answered, so a crash loses at most the command in flight; a torn last
line is dropped on reading (and cut before the next append). ``workbench.sessions.replay`` reads these
files directly.
"""

from __future__ import annotations

import json
import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from workbench.errors import FormatError, InputError
from workbench.outputs import write_atomic


class SeqConflict(InputError):
    """A command's sequence number does not follow the log (answered 409)."""


@dataclass
class LogContents:
    header: dict[str, Any] | None  #: the session document's header fields
    commands: list[dict[str, Any]]  #: the recorded commands, in order
    final: dict[str, Any] | None  #: the final record, if the session was closed
    truncated_tail: bool  #: True if an incomplete last line was left out

    def document(self) -> dict[str, Any]:
        """The session document the log amounts to (header + commands + final)."""
        doc = dict(self.header or {})
        doc["commands"] = list(self.commands)
        if self.final is not None:
            doc["final"] = self.final
        return doc


def _line(obj: dict[str, Any]) -> bytes:
    return (json.dumps(obj, allow_nan=False, separators=(",", ":")) + "\n").encode("utf-8")


class AutosaveLogs:
    """Append-only session logs, one file per session; thread-safe."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._locks: dict[str, threading.Lock] = {}
        self._state: dict[str, tuple[int, int]] = {}  # session -> (n commands, last iteration)
        self._guard = threading.Lock()

    def path(self, session_id: str) -> Path:
        return self.folder / f"{session_id}.autosave.jsonl"

    def _lock(self, session_id: str) -> threading.Lock:
        with self._guard:
            return self._locks.setdefault(session_id, threading.Lock())

    def start(self, session_id: str, document: dict[str, Any]) -> None:
        """(Re)starts the log of a session from its document: header line plus its commands."""
        header = {k: v for k, v in document.items() if k not in ("commands", "final")}
        commands = list(document.get("commands", []))
        data = _line({"type": "header", **header})
        for i, c in enumerate(commands):
            data += _line({"type": "command", **{"seq": i, **c}})
        if document.get("final") is not None:
            data += _line({"type": "final", **document["final"]})
        with self._lock(session_id):
            write_atomic(self.path(session_id), data)
            last_it = max([int(c.get("iteration") or 0) for c in commands], default=0)
            self._state[session_id] = (len(commands), last_it)

    def append(self, session_id: str, command: dict[str, Any]) -> tuple[int, bool]:
        """Appends one command; returns (its seq, whether it was new).

        ``command["seq"]``, when given, must be the next number (0-based); resending the last recorded
        command with the same content is acknowledged without writing it twice (a client retry).
        """
        with self._lock(session_id):
            path = self.path(session_id)
            if not path.exists():
                raise InputError("the session has no autosave log; create the session first", "session")
            if session_id not in self._state:
                got = self.read(session_id)
                its = [int(c.get("iteration") or 0) for c in got.commands]
                self._state[session_id] = (len(got.commands), max(its, default=0))
            n, last_it = self._state[session_id]
            seq = command.get("seq", n)
            if not isinstance(seq, int) or isinstance(seq, bool):
                raise InputError("seq must be an integer", "command.seq")
            if seq < n:
                recorded = self.read(session_id).commands[seq]
                if recorded == {"seq": seq, **command}:
                    return seq, False
                raise SeqConflict(f"command {seq} is already recorded with different content", "command.seq")
            if seq > n:
                raise SeqConflict(f"expected command number {n}, got {seq} (a command is missing)", "command.seq")
            it = command.get("iteration") or 0
            if int(it) < last_it:
                raise InputError(f"iteration {it} precedes the last recorded iteration {last_it}", "command.iteration")
            self._repair_tail(path)
            with open(path, "ab") as fh:
                fh.write(_line({"type": "command", **{"seq": seq, **command}}))
                fh.flush()
                os.fsync(fh.fileno())
            self._state[session_id] = (n + 1, int(it))
            return seq, True

    def append_final(self, session_id: str, final: dict[str, Any]) -> None:
        with self._lock(session_id):
            path = self.path(session_id)
            if not path.exists():
                raise InputError("the session has no autosave log; create the session first", "session")
            self._repair_tail(path)
            with open(path, "ab") as fh:
                fh.write(_line({"type": "final", **final}))
                fh.flush()
                os.fsync(fh.fileno())

    @staticmethod
    def _repair_tail(path: Path) -> None:
        """Cuts a torn last line (no trailing newline) so the next append starts on a fresh line."""
        size = path.stat().st_size
        if size == 0:
            return
        with open(path, "rb+") as fh:
            fh.seek(-1, os.SEEK_END)
            if fh.read(1) == b"\n":
                return
            fh.seek(0)
            content = fh.read()
            fh.truncate(content.rfind(b"\n") + 1)

    def read(self, session_id: str) -> LogContents:
        path = self.path(session_id)
        if not path.exists():
            return LogContents(None, [], None, False)
        raw = path.read_bytes()
        lines = raw.split(b"\n")
        truncated = bool(lines[-1])  # bytes after the last newline = a torn write
        header: dict[str, Any] | None = None
        final: dict[str, Any] | None = None
        commands: list[dict[str, Any]] = []
        for n, line in enumerate(lines[:-1], start=1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                raise FormatError(f"line {n} of the autosave log is corrupt", path.name) from None
            kind = entry.pop("type", None)
            if kind == "header" and n == 1:
                header = entry
            elif kind == "command":
                if entry.get("seq") != len(commands):
                    raise FormatError(f"line {n}: command number {entry.get('seq')}, expected {len(commands)}", path.name)
                commands.append(entry)
            elif kind == "final":
                final = entry
            else:
                raise FormatError(f"line {n}: unexpected record type {kind!r}", path.name)
        return LogContents(header, commands, final, truncated)

    def delete(self, session_id: str) -> None:
        with self._lock(session_id):
            self.path(session_id).unlink(missing_ok=True)
            self._state.pop(session_id, None)
