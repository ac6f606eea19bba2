"""Headless replay of a session file or autosave log: rebuild the model from its inputs, re-apply every
command at the iteration where it took effect, and check the final state bit for bit.

Session kinds map to builder functions ``build(session, base_dir, inputs) -> model``, looked up lazily by
dotted path so that areas register without import cycles.
"""

from __future__ import annotations

import importlib
import logging
from pathlib import Path
from typing import Any

from workbench.errors import CommandError, FormatError
from workbench.sessions.format import SessionFile, load_session
from workbench.types import StrPath

log = logging.getLogger(__name__)

#: session kind -> "module:function" building the model before any command
KINDS: dict[str, str] = {
    "segmentation": "workbench.segmentation.session_kind:build_model",
}


def register_kind(kind: str, target: str) -> None:
    KINDS[kind] = target


class ReplayMismatch(FormatError):
    """The replayed state differs from the one recorded in the session."""


def build_model(session: SessionFile, base_dir: Path, inputs: dict[str, Any] | None = None,
                source: str = "session") -> Any:
    target = KINDS.get(session.kind)
    if target is None:
        raise FormatError(f"unknown session kind {session.kind!r}; known: {', '.join(sorted(KINDS))}", source)
    mod, _, fn = target.partition(":")
    return getattr(importlib.import_module(mod), fn)(session, base_dir, inputs or {}, source)


def replay_session(session: SessionFile, base_dir: StrPath = ".", inputs: dict[str, Any] | None = None,
                   verify: bool = True, source: str = "session") -> Any:
    """Replays an already loaded session; see :func:`replay`."""
    model = build_model(session, Path(base_dir), inputs, source)
    for rec in session.commands:
        try:
            model.advance_to(rec.iteration)
            result = model.apply(rec.name, **rec.args)
        except CommandError as exc:
            raise FormatError(f"command {rec.seq} ({rec.name}) failed on replay: {exc}", source) from exc
        if verify and rec.result is not None and result != rec.result:
            raise ReplayMismatch(
                f"command {rec.seq} ({rec.name}) returned {result!r}, the session recorded {rec.result!r}", source
            )
    if session.final is not None:
        model.advance_to(session.final.iteration)
        if verify:
            got = model.state_sha256()
            if got != session.final.state_sha256:
                raise ReplayMismatch(
                    f"replayed state at iteration {session.final.iteration} differs from the recorded one "
                    f"(sha256 {got[:12]}... vs {session.final.state_sha256[:12]}...)", source,
                )
    return model


def replay(path: StrPath, inputs: dict[str, Any] | None = None, verify: bool = True) -> Any:
    """Rebuilds the model of the session at ``path`` (JSON or ``.jsonl`` autosave) and replays it.

    inputs: role -> object overriding an input (e.g. an in-memory Volume); checksums are still verified.
    verify: check command results and the final state checksum (:class:`ReplayMismatch` if different).
    Nothing is returned half-applied: any failure raises before the model is handed back.
    """
    p = Path(path)
    session = load_session(p)
    return replay_session(session, p.parent, inputs, verify, str(p))
