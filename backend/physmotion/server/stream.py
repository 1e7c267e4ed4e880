"""Server-Sent Events of a project: every event has a monotonically increasing id (the row id of
the event log), so a client that reconnects with `Last-Event-ID` (or ?after=ID) gets exactly what
it missed. Types: queued, started, progress, window, done, failed, cancelled, interrupted.
With ?job=ID the stream ends after that job's final event; otherwise after STREAM_MAX_S."""
from __future__ import annotations

import json
import time

from flask import Blueprint, Response, current_app, request

from . import db, storage
from .errors import APIError
from .jobs import TERMINAL
from .projects import get_project

bp = Blueprint("stream", __name__, url_prefix="/api/projects/<pid>")


MAX_EVENT_ID = 2**63 - 1  # SQLite's largest integer: event ids never pass it


def _last_id() -> int:
    raw = request.headers.get("Last-Event-ID") or request.args.get("after") or "0"
    try:
        v = int(raw[:40])
    except ValueError:
        v = None
    if v is None or len(raw) > 40 or not 0 <= v <= MAX_EVENT_ID:
        raise APIError(400, "bad_event_id", f"Last-Event-ID {raw[:40]!r} is not an event id (a whole number from 0 to "
                       f"{MAX_EVENT_ID}); send the id of the last event received, or none to start from the beginning",
                       "Last-Event-ID")
    return v


def format_event(row) -> str:
    data = json.loads(row["data"]) | {"job_id": row["job_id"]}
    return f"id: {row['id']}\nevent: {row['type']}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"


@bp.get("/events")
def events(pid: str):
    get_project(pid)
    jid = request.args.get("job")
    if jid is not None:
        storage.check_id(jid, "job")
        if db.get_db().execute("SELECT 1 FROM jobs WHERE id=? AND project_id=?", (jid, pid)).fetchone() is None:
            raise APIError(404, "not_found", f"no job {jid!r} in this project")
    last = _last_id()
    runner = current_app.extensions["physmotion.jobs"]
    cfg = current_app.config
    keepalive, max_s = float(cfg["STREAM_KEEPALIVE_S"]), float(cfg["STREAM_MAX_S"])
    db_path = cfg["DATABASE"]

    def generate():
        conn = db.connect(db_path)
        cursor, t_end, t_quiet = last, time.time() + max_s, time.time()
        try:
            yield "retry: 2000\n\n"
            while time.time() < t_end:
                q = "SELECT * FROM events WHERE project_id=? AND id>?" + (" AND job_id=?" if jid else "") + " ORDER BY id LIMIT 500"
                rows = conn.execute(q, (pid, cursor, jid) if jid else (pid, cursor)).fetchall()
                for row in rows:
                    cursor = row["id"]
                    yield format_event(row)
                if rows:
                    t_quiet = time.time()
                    continue
                if jid and _job_finished(conn, jid):
                    # the final event is written before the state: one more read catches it
                    for row in conn.execute("SELECT * FROM events WHERE project_id=? AND id>? AND job_id=? ORDER BY id",
                                            (pid, cursor, jid)).fetchall():
                        yield format_event(row)
                    return
                if time.time() - t_quiet > keepalive:
                    t_quiet = time.time()
                    yield ": keepalive\n\n"
                with runner.events:
                    runner.events.wait(0.5)
        finally:
            conn.close()

    headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    return Response(generate(), mimetype="text/event-stream", headers=headers)


def _job_finished(conn, jid: str) -> bool:
    row = conn.execute("SELECT state FROM jobs WHERE id=?", (jid,)).fetchone()
    return row is None or row["state"] in TERMINAL
