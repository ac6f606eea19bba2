"""The SQLite index of the data folder: runs, their events, sessions and volumes.

One connection guarded by a lock (WAL journal), shared by request handlers and the job runner's
monitor thread. Rows are returned as plain dicts with JSON columns decoded.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY, kind TEXT NOT NULL, params TEXT NOT NULL, batch INTEGER NOT NULL DEFAULT 0,
    state TEXT NOT NULL, progress REAL NOT NULL DEFAULT 0, message TEXT NOT NULL DEFAULT '',
    error TEXT, result TEXT, created REAL NOT NULL, started REAL, finished REAL, worker_pid INTEGER
);
CREATE INDEX IF NOT EXISTS runs_state ON runs(state);
CREATE TABLE IF NOT EXISTS events (
    run_id TEXT NOT NULL, seq INTEGER NOT NULL, time REAL NOT NULL, type TEXT NOT NULL, data TEXT NOT NULL,
    PRIMARY KEY (run_id, seq)
);
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY, name TEXT NOT NULL, format TEXT NOT NULL, version INTEGER NOT NULL,
    n_commands INTEGER NOT NULL, size INTEGER NOT NULL, created REAL NOT NULL, updated REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS volumes (
    id TEXT PRIMARY KEY, name TEXT NOT NULL, file TEXT NOT NULL, format TEXT NOT NULL, shape TEXT NOT NULL,
    spacing TEXT NOT NULL, dtype TEXT NOT NULL, size INTEGER NOT NULL, sha256 TEXT NOT NULL, created REAL NOT NULL
);
"""

#: States a run can be in; the last four are final.
RUN_STATES = ("queued", "running", "succeeded", "failed", "cancelled", "interrupted")
FINAL_STATES = frozenset({"succeeded", "failed", "cancelled", "interrupted"})

_JSON_COLUMNS = {"params", "result", "shape", "spacing", "data"}


class Store:
    """Thread-safe access to ``index.sqlite`` in the data folder."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.RLock()
        self._db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None, timeout=30)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)
        self._db.execute(
            "INSERT OR IGNORE INTO meta(key, value) VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),)
        )

    def close(self) -> None:
        with self._lock:
            self._db.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    @staticmethod
    def _row(row: sqlite3.Row | None) -> dict[str, Any] | None:
        if row is None:
            return None
        out = dict(row)
        for key in _JSON_COLUMNS & out.keys():
            if out[key] is not None:
                out[key] = json.loads(out[key])
        return out

    def _query(self, sql: str, args: tuple = ()) -> list[dict[str, Any]]:
        with self._lock:
            rows = self._db.execute(sql, args).fetchall()
        return [self._row(r) for r in rows]  # type: ignore[misc]

    # --- runs -----------------------------------------------------------------------------------------
    def add_run(self, run_id: str, kind: str, params: dict[str, Any], batch: bool) -> None:
        with self._tx() as db:
            db.execute(
                "INSERT INTO runs(id, kind, params, batch, state, created) VALUES (?, ?, ?, ?, 'queued', ?)",
                (run_id, kind, json.dumps(params), int(batch), time.time()),
            )
            self._add_event(db, run_id, "state", {"state": "queued"})

    def get_run(self, run_id: str) -> dict[str, Any] | None:
        rows = self._query("SELECT * FROM runs WHERE id = ?", (run_id,))
        return rows[0] if rows else None

    def list_runs(self, limit: int = 100, offset: int = 0, state: str | None = None) -> list[dict[str, Any]]:
        if state is None:
            return self._query("SELECT * FROM runs ORDER BY created DESC LIMIT ? OFFSET ?", (limit, offset))
        return self._query(
            "SELECT * FROM runs WHERE state = ? ORDER BY created DESC LIMIT ? OFFSET ?", (state, limit, offset)
        )

    def set_running(self, run_id: str, pid: int | None) -> bool:
        """Marks a queued run as running; False if it is no longer queued (cancelled meanwhile)."""
        with self._tx() as db:
            cur = db.execute(
                "UPDATE runs SET state='running', started=?, worker_pid=? WHERE id=? AND state='queued'",
                (time.time(), pid, run_id),
            )
            if cur.rowcount:
                self._add_event(db, run_id, "state", {"state": "running"})
            return bool(cur.rowcount)

    def set_progress(self, run_id: str, fraction: float, message: str) -> None:
        with self._tx() as db:
            cur = db.execute(
                "UPDATE runs SET progress=?, message=? WHERE id=? AND state='running'",
                (fraction, message, run_id),
            )
            if cur.rowcount:
                self._add_event(db, run_id, "progress", {"progress": fraction, "message": message})

    def finish_run(
        self, run_id: str, state: str, *, result: Any = None, error: str | None = None, message: str = ""
    ) -> bool:
        """Moves a run to a final state (once: a run already final is left as it is)."""
        assert state in FINAL_STATES
        with self._tx() as db:
            cur = db.execute(
                "UPDATE runs SET state=?, result=?, error=?, message=?, finished=?, "
                "progress=CASE WHEN ?='succeeded' THEN 1.0 ELSE progress END "
                "WHERE id=? AND state IN ('queued', 'running')",
                (state, None if result is None else json.dumps(result), error, message, time.time(), state, run_id),
            )
            if cur.rowcount:
                data: dict[str, Any] = {"state": state}
                if error:
                    data["error"] = error
                self._add_event(db, run_id, "state", data)
            return bool(cur.rowcount)

    def mark_interrupted(self) -> list[str]:
        """Marks every queued or running run as interrupted (called at start-up); returns their ids."""
        with self._tx() as db:
            ids = [r[0] for r in db.execute("SELECT id FROM runs WHERE state IN ('queued', 'running')")]
            now = time.time()
            for run_id in ids:
                db.execute(
                    "UPDATE runs SET state='interrupted', finished=?, "
                    "error='the server stopped while the run was queued or running' WHERE id=?",
                    (now, run_id),
                )
                self._add_event(db, run_id, "state", {"state": "interrupted"})
        return ids

    def delete_run(self, run_id: str) -> None:
        with self._tx() as db:
            db.execute("DELETE FROM runs WHERE id=?", (run_id,))
            db.execute("DELETE FROM events WHERE run_id=?", (run_id,))

    # --- events ---------------------------------------------------------------------------------------
    @staticmethod
    def _add_event(db: sqlite3.Connection, run_id: str, type_: str, data: dict[str, Any]) -> None:
        seq = db.execute("SELECT COALESCE(MAX(seq), 0) + 1 FROM events WHERE run_id=?", (run_id,)).fetchone()[0]
        db.execute(
            "INSERT INTO events(run_id, seq, time, type, data) VALUES (?, ?, ?, ?, ?)",
            (run_id, seq, time.time(), type_, json.dumps(data)),
        )

    def events(self, run_id: str, after: int = 0, limit: int = 1000) -> list[dict[str, Any]]:
        return self._query(
            "SELECT seq, time, type, data FROM events WHERE run_id=? AND seq>? ORDER BY seq LIMIT ?",
            (run_id, after, limit),
        )

    # --- sessions -------------------------------------------------------------------------------------
    def put_session(self, sid: str, name: str, fmt: str, version: int, n_commands: int, size: int) -> None:
        now = time.time()
        with self._tx() as db:
            db.execute(
                "INSERT INTO sessions(id, name, format, version, n_commands, size, created, updated) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT(id) DO UPDATE SET name=excluded.name, "
                "format=excluded.format, version=excluded.version, n_commands=excluded.n_commands, "
                "size=excluded.size, updated=excluded.updated",
                (sid, name, fmt, version, n_commands, size, now, now),
            )

    def touch_session(self, sid: str, n_commands_delta: int = 0) -> None:
        with self._tx() as db:
            db.execute(
                "UPDATE sessions SET updated=?, n_commands=n_commands+? WHERE id=?", (time.time(), n_commands_delta, sid)
            )

    def get_session(self, sid: str) -> dict[str, Any] | None:
        rows = self._query("SELECT * FROM sessions WHERE id=?", (sid,))
        return rows[0] if rows else None

    def list_sessions(self, limit: int = 100, offset: int = 0) -> list[dict[str, Any]]:
        return self._query("SELECT * FROM sessions ORDER BY created DESC LIMIT ? OFFSET ?", (limit, offset))

    def delete_session(self, sid: str) -> bool:
        with self._tx() as db:
            return bool(db.execute("DELETE FROM sessions WHERE id=?", (sid,)).rowcount)

    # --- volumes --------------------------------------------------------------------------------------
    def add_volume(self, row: dict[str, Any]) -> None:
        cols = ("id", "name", "file", "format", "shape", "spacing", "dtype", "size", "sha256")
        vals = [json.dumps(row[c]) if c in _JSON_COLUMNS else row[c] for c in cols]
        with self._tx() as db:
            db.execute(
                f"INSERT INTO volumes({', '.join(cols)}, created) VALUES ({', '.join('?' * len(cols))}, ?)",
                (*vals, time.time()),
            )

    def get_volume(self, vid: str) -> dict[str, Any] | None:
        rows = self._query("SELECT * FROM volumes WHERE id=?", (vid,))
        return rows[0] if rows else None

    def list_volumes(self, limit: int = 100, offset: int = 0) -> list[dict[str, Any]]:
        return self._query("SELECT * FROM volumes ORDER BY created DESC LIMIT ? OFFSET ?", (limit, offset))

    def delete_volume(self, vid: str) -> bool:
        with self._tx() as db:
            return bool(db.execute("DELETE FROM volumes WHERE id=?", (vid,)).rowcount)
