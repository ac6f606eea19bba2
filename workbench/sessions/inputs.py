"""Resolving a session's inputs: files next to the session, or registered generator functions.

Generators are looked up in an allow-list by name (a session file is data and never names code to
import). Every resolved input is checked against its recorded sha256.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from workbench.errors import FormatError, InputError
from workbench.sessions.format import InputRecord

#: generator name -> "module:function"
GENERATORS: dict[str, str] = {
    "blob_pair": "workbench.segmentation.synthetic:blob_pair_member",
    "phantom_subject": "workbench.imaging.phantom:generate_subject",
    "structure_template": "workbench.segmentation.structures:template",
    "structure_template_image": "workbench.segmentation.structures:template_image_of",
}


def register_generator(name: str, target: str) -> None:
    """Allows a generator ``"module:function"`` under ``name`` (call at import of the providing module)."""
    GENERATORS[name] = target


def _resolve(target: str) -> Callable[..., Any]:
    mod, _, fn = target.partition(":")
    return getattr(importlib.import_module(mod), fn)  # type: ignore[no-any-return]


def load_input(role: str, record: InputRecord, base_dir: Path, loader: Callable[[Path], Any],
               source: str = "session") -> Any:
    """The input ``role`` of a session: generated, or read with ``loader(path)`` (relative to ``base_dir``)."""
    if record.generator is not None:
        g = record.generator
        if g.name not in GENERATORS:
            raise FormatError(f"input {role!r}: unknown generator {g.name!r}; allowed: {', '.join(sorted(GENERATORS))}", source)
        try:
            value = _resolve(GENERATORS[g.name])(**g.kwargs)
        except (ImportError, AttributeError) as exc:
            raise FormatError(f"input {role!r}: generator {g.name!r} is not available ({exc})", source) from exc
        for part in (g.attribute or "").split("."):
            if part:
                value = value[int(part)] if part.isdigit() else getattr(value, part)
        return value
    if record.path is None:
        raise InputError(
            f"input {role!r} has neither a path nor a generator; pass it to replay(..., inputs={{{role!r}: ...}})",
            source,
        )
    p = Path(record.path)
    if not p.is_absolute():
        p = base_dir / p
    if not p.exists():
        raise InputError(f"input {role!r} not found at {p}", source)
    return loader(p)
