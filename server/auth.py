"""Bearer-token authentication.

The token is created on the first start of a data folder (32 random bytes, URL-safe base64), written to
``<data_dir>/token`` with permissions 0600 and never logged. Every route, including the OpenAPI
document, requires ``Authorization: Bearer <token>``.
"""

from __future__ import annotations

import hmac
import os
import secrets
import stat
from pathlib import Path

from workbench.errors import InputError

TOKEN_FILE = "token"


def load_or_create_token(data_dir: Path) -> tuple[str, bool]:
    """The token of ``data_dir`` and whether it was created just now.

    The file is created atomically with mode 0600 (``O_EXCL``, so two starting servers agree on one
    token); a token file readable by group or others has its permissions tightened.
    """
    data_dir.mkdir(parents=True, exist_ok=True)
    path = data_dir / TOKEN_FILE
    token = secrets.token_urlsafe(32)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        mode = stat.S_IMODE(path.stat().st_mode)
        if mode & 0o077:
            os.chmod(path, 0o600)
        existing = path.read_text(encoding="ascii").strip()
        if len(existing) < 16:
            raise InputError("token file is empty or too short; delete it to create a new one", path) from None
        return existing, False
    with os.fdopen(fd, "w", encoding="ascii") as fh:
        fh.write(token + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    return token, True


def token_matches(header_value: str | None, token: str) -> bool:
    """True if an ``Authorization`` header carries ``Bearer <token>`` (constant-time comparison)."""
    if not header_value:
        return False
    scheme, _, value = header_value.partition(" ")
    if scheme.lower() != "bearer":
        return False
    return hmac.compare_digest(value.strip().encode(), token.encode())
