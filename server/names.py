"""Safe names for things stored in the data folder, and path resolution that cannot escape it."""

from __future__ import annotations

import re
import uuid
from pathlib import Path

from workbench.errors import InputError

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
_ID = re.compile(r"^[0-9a-f]{32}$")


def check_name(name: str, what: str = "name") -> str:
    """``name`` if it is a safe file name: 1-128 characters of letters, digits, ``.``, ``_``, ``-``,
    starting with a letter or digit, without ``..``. Otherwise :class:`InputError`."""
    if not isinstance(name, str) or not _NAME.match(name) or ".." in name:
        raise InputError(
            f"{name!r} is not a safe name (1-128 letters, digits, '.', '_' or '-', starting with a letter "
            "or digit, no '..')",
            what,
        )
    return name


def new_id() -> str:
    """A fresh 32-hex-digit identifier."""
    return uuid.uuid4().hex


def check_id(value: str, what: str = "id") -> str:
    """``value`` if it looks like an identifier made by :func:`new_id`, else :class:`InputError`."""
    if not isinstance(value, str) or not _ID.match(value):
        raise InputError(f"{value!r} is not a valid identifier (32 lowercase hex digits)", what)
    return value


def inside(root: Path, *parts: str) -> Path:
    """``root / parts`` resolved, guaranteed to lie inside ``root``; :class:`InputError` otherwise."""
    root = root.resolve()
    path = root.joinpath(*parts).resolve()
    if path != root and root not in path.parents:
        raise InputError("path escapes the data folder", "/".join(parts))
    return path
