"""The session file: a versioned JSON document (no pickle) validated against a schema.

Layout (version 2)::

    {"format": "workbench.session", "version": 2, "kind": "segmentation",
     "workbench_version": "0.1.0",
     "environment": {"python": "3.11.7", "numpy": "2.4.6", "blas": "scipy-openblas 0.3.30", ...},
     "inputs": {"target": {"sha256": "...", "path": "target.nii.gz" | null,
                           "generator": {"name": "...", "kwargs": {...}, "attribute": "image"} | null}, ...},
     "setup": {...kind-specific construction arguments...},
     "commands": [{"seq": 0, "name": "set_mode", "args": {...}, "iteration": 0, "result": null,
                   "check": {"sha256": "...", "config_sha256": "...", "probe": [12 floats]} | null}, ...],
     "final": {"iteration": 120, "state_sha256": "...", "config_sha256": "...",
               "values": {"dtype": "<f8", "shape": [n], "zlib_base64": "..."} | null} | null}

``iteration`` is the engine iteration at which the command took effect; ``check`` is the model's state
just before it. ``environment`` names the library versions that shaped the numbers
(:mod:`workbench.sessions.environment`). ``final`` lets a replay verify that it reproduced the recorded end
state: bit for bit under the same environment, within a stated tolerance under another. Version 1 files
(no environment, checks or final values) still load. :func:`session_json_schema` gives the JSON Schema.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from workbench.errors import FormatError
from workbench.outputs import write_atomic
from workbench.sessions.environment import StateArray, StateCheck
from workbench.sessions.versions import CURRENT_VERSION, FORMAT, migrate
from workbench.types import StrPath


class Generator(BaseModel):
    """An input made by a registered generator function (see :mod:`workbench.sessions.inputs`)."""

    model_config = ConfigDict(extra="forbid")
    name: str
    kwargs: dict[str, Any] = Field(default_factory=dict)
    attribute: str | None = None


class InputRecord(BaseModel):
    model_config = ConfigDict(extra="forbid")
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    path: str | None = None
    generator: Generator | None = None


class CommandRecord(BaseModel):
    model_config = ConfigDict(extra="forbid")
    seq: int = Field(ge=0)
    name: str = Field(min_length=1)
    args: dict[str, Any] = Field(default_factory=dict)
    iteration: int = Field(ge=0)
    result: Any = None
    check: StateCheck | None = None


class FinalState(BaseModel):
    model_config = ConfigDict(extra="forbid")
    iteration: int = Field(ge=0)
    state_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    config_sha256: str | None = Field(default=None, pattern=r"^[0-9a-f]{64}$")
    values: StateArray | None = None


class SessionFile(BaseModel):
    model_config = ConfigDict(extra="forbid")
    format: str = FORMAT
    version: int = CURRENT_VERSION
    kind: str = Field(min_length=1)
    workbench_version: str = ""
    environment: dict[str, str] = Field(default_factory=dict)
    inputs: dict[str, InputRecord] = Field(default_factory=dict)
    setup: dict[str, Any] = Field(default_factory=dict)
    commands: list[CommandRecord] = Field(default_factory=list)
    final: FinalState | None = None


def session_json_schema() -> dict[str, Any]:
    """The JSON Schema of the current session file version."""
    return SessionFile.model_json_schema()


def validate_session(doc: Any, source: str = "session") -> SessionFile:
    """Validates a decoded JSON document (migrating older versions) -> :class:`SessionFile`."""
    if not isinstance(doc, dict):
        raise FormatError("a session file must hold a JSON object", source)
    if doc.get("format") != FORMAT:
        raise FormatError(f"not a workbench session (format {doc.get('format')!r}, expected {FORMAT!r})", source)
    doc = migrate(doc, source)
    try:
        sess = SessionFile.model_validate(doc)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise FormatError(f"invalid session file at {where or 'top level'}: {first['msg']}", source) from exc
    seqs = [c.seq for c in sess.commands]
    if seqs != list(range(len(seqs))):
        raise FormatError("commands must be numbered 0, 1, 2, ... in order", source)
    its = [c.iteration for c in sess.commands]
    if any(b < a for a, b in zip(its, its[1:])):
        raise FormatError("command iterations must not decrease", source)
    if sess.final is not None and its and sess.final.iteration < its[-1]:
        raise FormatError("final iteration precedes the last command", source)
    return sess


def load_session(path: StrPath) -> SessionFile:
    """Reads and validates a session file (JSON) or an autosave log (JSON lines, ``.jsonl``)."""
    p = Path(path)
    if not p.is_file():
        raise FormatError("session file not found", p)
    if p.suffix == ".jsonl":
        from workbench.sessions.autosave import read_autosave

        return read_autosave(p)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"not valid JSON: {exc}", p) from exc
    return validate_session(doc, str(p))


def dump_session(session: SessionFile) -> str:
    return json.dumps(session.model_dump(mode="json"), indent=1, sort_keys=False, allow_nan=False) + "\n"


def save_session_file(session: SessionFile, path: StrPath) -> Path:
    """Writes a session atomically (temporary file in the same folder, then rename)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    text = dump_session(session)
    return write_atomic(p, text.encode("utf-8"))
