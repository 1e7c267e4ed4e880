"""SQLite state of the service (stdlib sqlite3, WAL): projects, versioned documents (scene, body,
settings), jobs and the event log the streams replay. Large arrays live in files beside it.

The schema is versioned with `PRAGMA user_version`; MIGRATIONS[i] takes version i to i + 1 and
runs once, in order, when the app starts.
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

from flask import Flask, current_app, g

MIGRATIONS = [
    # 0 -> 1
    """
    CREATE TABLE projects (
        id TEXT PRIMARY KEY, name TEXT NOT NULL, created REAL NOT NULL, updated REAL NOT NULL,
        source TEXT NOT NULL, video_file TEXT, video_info TEXT, physics_job TEXT
    );
    CREATE TABLE documents (
        project_id TEXT NOT NULL REFERENCES projects(id) ON DELETE CASCADE,
        kind TEXT NOT NULL, version INTEGER NOT NULL, body TEXT NOT NULL, created REAL NOT NULL,
        PRIMARY KEY (project_id, kind, version)
    );
    CREATE TABLE jobs (
        id TEXT PRIMARY KEY, project_id TEXT NOT NULL REFERENCES projects(id) ON DELETE CASCADE,
        kind TEXT NOT NULL, state TEXT NOT NULL, params TEXT NOT NULL, progress TEXT,
        error TEXT, created REAL NOT NULL, started REAL, finished REAL
    );
    CREATE INDEX jobs_project ON jobs(project_id, created);
    CREATE TABLE events (
        id INTEGER PRIMARY KEY AUTOINCREMENT, project_id TEXT NOT NULL, job_id TEXT,
        type TEXT NOT NULL, data TEXT NOT NULL, created REAL NOT NULL
    );
    CREATE INDEX events_project ON events(project_id, id);
    """,
]
SCHEMA_VERSION = len(MIGRATIONS)


def connect(path: str | Path) -> sqlite3.Connection:
    """A connection with WAL, foreign keys and a busy timeout; rows as sqlite3.Row."""
    conn = sqlite3.connect(str(path), timeout=10.0, isolation_level=None, check_same_thread=False)
    conn.row_factory = sqlite3.Row
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")
    conn.execute("PRAGMA foreign_keys=ON")
    conn.execute("PRAGMA busy_timeout=10000")
    return conn


def migrate(conn: sqlite3.Connection) -> int:
    """Bring the database to SCHEMA_VERSION; returns the version it had before."""
    before = conn.execute("PRAGMA user_version").fetchone()[0]
    if before > SCHEMA_VERSION:
        raise RuntimeError(
            f"database schema version {before} is newer than this server's {SCHEMA_VERSION}; "
            "upgrade physmotion or point --data at another directory"
        )
    for v in range(before, SCHEMA_VERSION):
        conn.executescript("BEGIN;" + MIGRATIONS[v] + f"; PRAGMA user_version={v + 1}; COMMIT;")
    return before


def get_db() -> sqlite3.Connection:
    """The request's connection (opened on first use, closed at teardown)."""
    if "db" not in g:
        g.db = connect(current_app.config["DATABASE"])
    return g.db


def close_db(_exc=None) -> None:
    db = g.pop("db", None)
    if db is not None:
        db.close()


def init_app(app: Flask) -> None:
    Path(app.config["DATABASE"]).parent.mkdir(parents=True, exist_ok=True)
    conn = connect(app.config["DATABASE"])
    try:
        migrate(conn)
    finally:
        conn.close()
    app.teardown_appcontext(close_db)


# --- queries shared by the blueprints and the job runner ------------------------------------------
def now() -> float:
    return time.time()


def latest_document(conn: sqlite3.Connection, project_id: str, kind: str) -> tuple[int, dict | None]:
    """(version, document) of the newest stored version; (0, None) when none was stored."""
    row = conn.execute(
        "SELECT version, body FROM documents WHERE project_id=? AND kind=? ORDER BY version DESC LIMIT 1",
        (project_id, kind),
    ).fetchone()
    return (0, None) if row is None else (row["version"], json.loads(row["body"]))


def store_document(conn: sqlite3.Connection, project_id: str, kind: str, expect_version: int, doc: dict) -> int | None:
    """Store `doc` as version expect_version + 1 if the newest is still expect_version (else None)."""
    try:
        conn.execute("BEGIN IMMEDIATE")
        cur, _ = latest_document(conn, project_id, kind)
        if cur != expect_version:
            conn.execute("ROLLBACK")
            return None
        conn.execute(
            "INSERT INTO documents (project_id, kind, version, body, created) VALUES (?,?,?,?,?)",
            (project_id, kind, cur + 1, json.dumps(doc), now()),
        )
        conn.execute("UPDATE projects SET updated=? WHERE id=?", (now(), project_id))
        conn.execute("COMMIT")
        return cur + 1
    except BaseException:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise


def add_event(conn: sqlite3.Connection, project_id: str, job_id: str | None, type_: str, data: dict) -> int:
    cur = conn.execute(
        "INSERT INTO events (project_id, job_id, type, data, created) VALUES (?,?,?,?,?)",
        (project_id, job_id, type_, json.dumps(data), now()),
    )
    return int(cur.lastrowid)  # type: ignore[arg-type]  # set after an INSERT


def transition(
    conn: sqlite3.Connection,
    job_id: str,
    from_states: tuple[str, ...],
    sets: dict,
    event: tuple[str, str, str, dict] | None = None,
) -> bool:
    """Move a job out of one of `from_states` in one UPDATE ... WHERE state IN (...): True when this call
    made the change (rows affected 1), False when the job was no longer in those states (another
    request or thread won). `event` = (project, job, type, data) is logged in the same transaction,
    before the state in id order, so a stream that sees the new state has seen the event."""
    cols = ", ".join(f"{k}=?" for k in sets)
    marks = ",".join("?" * len(from_states))
    try:
        conn.execute("BEGIN IMMEDIATE")
        if event is not None:
            add_event(conn, *event)
        cur = conn.execute(
            f"UPDATE jobs SET {cols} WHERE id=? AND state IN ({marks})", (*sets.values(), job_id, *from_states)
        )
        conn.execute("COMMIT" if cur.rowcount == 1 else "ROLLBACK")
        return cur.rowcount == 1
    except BaseException:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise


def job_dict(row: sqlite3.Row) -> dict:
    return {
        "id": row["id"],
        "project_id": row["project_id"],
        "kind": row["kind"],
        "state": row["state"],
        "params": json.loads(row["params"]),
        "progress": json.loads(row["progress"]) if row["progress"] else None,
        "error": row["error"],
        "created": row["created"],
        "started": row["started"],
        "finished": row["finished"],
    }
