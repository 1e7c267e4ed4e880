"""Server-Sent Events of a project: every event has a monotonically increasing id (the row id of
the event log), so a client that reconnects with `Last-Event-ID` (or ?after=ID) gets exactly what
it missed. Types: queued, started, progress, window, done, failed, cancelled, interrupted.
With ?job=ID the stream ends after that job's final event; otherwise after STREAM_MAX_S.

The view checks the request (project, job, event id, the client's share of open streams) and then
either streams from this request's thread (a plain WSGI server, the test client) or, under the
evented server (physmotion.server.asgi), hands a `StreamSpec` to the event loop, where an idle
stream holds no thread. Both read the event log through `poll`.
"""

from __future__ import annotations

import json
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

from flask import Blueprint, Response, current_app, request

from . import db, storage
from .errors import APIError
from .jobs import TERMINAL
from .projects import get_project

bp = Blueprint("stream", __name__, url_prefix="/api/projects/<pid>")
MAX_EVENT_ID = 2**63 - 1  # SQLite's largest integer: event ids never pass it
HEADERS = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
RETRY = "retry: 2000\n\n"
KEEPALIVE = ": keepalive\n\n"
EVENTED = "physmotion.evented"  # environ key: the evented server takes the stream over
SPEC = "physmotion.stream"  # environ key where the view leaves the StreamSpec for it


class StreamSlots:
    """Open streams per client (remote address) and in all: past a limit a new stream is refused
    (429 for the client's, 503 for the server's), so that no client can hold them all."""

    def __init__(self, per_client: int, total: int):
        self.per_client, self.total = per_client, total
        self.lock = threading.Lock()
        self.open: Counter[str] = Counter()

    def acquire(self, client: str):
        """A release function, or APIError when this client or the server has no stream left."""
        with self.lock:
            if self.open[client] >= self.per_client:
                raise APIError(
                    429,
                    "too_many_streams",
                    f"this client ({client}) has {self.open[client]} event streams "
                    f"open, the most STREAM_MAX_PER_CLIENT allows; close the streams it no longer reads (one "
                    "per open project is enough) or raise STREAM_MAX_PER_CLIENT",
                )
            if sum(self.open.values()) >= self.total:
                raise APIError(
                    503,
                    "too_many_streams",
                    f"the server has {self.total} event streams open, the most "
                    "STREAM_MAX_OPEN allows; try again in a minute",
                )
            self.open[client] += 1
        done: list[bool] = []

        def release() -> None:
            with self.lock:
                if not done:
                    done.append(True)
                    self.open[client] -= 1
                    if self.open[client] <= 0:
                        del self.open[client]

        return release

    def count(self, client: str | None = None) -> int:
        with self.lock:
            return self.open[client] if client is not None else sum(self.open.values())


@dataclass
class StreamSpec:
    """What one stream reads: a project's events after `last` (only job `jid`'s when given)."""

    pid: str
    jid: str | None
    last: int
    keepalive_s: float
    max_s: float
    db_path: str
    release: Callable[[], None] = field(repr=False, default=lambda: None)


def slots() -> StreamSlots:
    cfg = current_app.config
    return current_app.extensions.setdefault(
        "physmotion.streams", StreamSlots(int(cfg["STREAM_MAX_PER_CLIENT"]), int(cfg["STREAM_MAX_OPEN"]))
    )


def _last_id() -> int:
    raw = request.headers.get("Last-Event-ID") or request.args.get("after") or "0"
    try:
        v = int(raw[:40])
    except ValueError:
        v = None
    if v is None or len(raw) > 40 or not 0 <= v <= MAX_EVENT_ID:
        raise APIError(
            400,
            "bad_event_id",
            f"Last-Event-ID {raw[:40]!r} is not an event id (a whole number from 0 to "
            f"{MAX_EVENT_ID}); send the id of the last event received, or none to start from the beginning",
            "Last-Event-ID",
        )
    return v


def format_event(row) -> str:
    data = json.loads(row["data"]) | {"job_id": row["job_id"]}
    return f"id: {row['id']}\nevent: {row['type']}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"


def poll(conn, spec: StreamSpec, cursor: int) -> tuple[list[str], int, bool]:
    """(formatted events after `cursor`, the new cursor, whether the stream is finished: its job has
    ended and its final event is in the list). The final event is logged before the job's state
    changes, so one more read after seeing the state catches it."""
    job = " AND job_id=?" if spec.jid else ""
    args = (spec.pid, cursor, spec.jid) if spec.jid else (spec.pid, cursor)
    rows = conn.execute(f"SELECT * FROM events WHERE project_id=? AND id>?{job} ORDER BY id LIMIT 500", args).fetchall()
    if rows or not (spec.jid and _job_finished(conn, spec.jid)):
        return [format_event(r) for r in rows], (rows[-1]["id"] if rows else cursor), False
    rows = conn.execute("SELECT * FROM events WHERE project_id=? AND id>? AND job_id=? ORDER BY id", args).fetchall()
    return [format_event(r) for r in rows], (rows[-1]["id"] if rows else cursor), True


def _job_finished(conn, jid: str) -> bool:
    row = conn.execute("SELECT state FROM jobs WHERE id=?", (jid,)).fetchone()
    return row is None or row["state"] in TERMINAL


@bp.get("/events")
def events(pid: str):
    spec = _open(pid)
    if request.environ.get(EVENTED):
        request.environ[SPEC] = spec  # the event loop streams it (and releases the slot)
        return Response(b"", mimetype="text/event-stream", headers=HEADERS)
    resp = Response(
        _threaded(spec, current_app.extensions["physmotion.jobs"].events), mimetype="text/event-stream", headers=HEADERS
    )
    resp.call_on_close(spec.release)
    return resp


def _open(pid: str) -> StreamSpec:
    """The checked request as a StreamSpec holding one of the client's stream slots."""
    get_project(pid)
    jid = request.args.get("job")
    if jid is not None:
        storage.check_id(jid, "job")
        if db.get_db().execute("SELECT 1 FROM jobs WHERE id=? AND project_id=?", (jid, pid)).fetchone() is None:
            raise APIError(
                404, "not_found", f"no job {jid!r} in this project; list them with GET /api/projects/{pid}/jobs"
            )
    last, cfg = _last_id(), current_app.config
    release = slots().acquire(request.remote_addr or "unknown")
    return StreamSpec(
        pid, jid, last, float(cfg["STREAM_KEEPALIVE_S"]), float(cfg["STREAM_MAX_S"]), cfg["DATABASE"], release
    )


def _threaded(spec: StreamSpec, wakeup: threading.Condition):
    """The stream as a generator for a thread-per-request server: waits on the runner's condition."""
    conn = db.connect(spec.db_path)
    try:
        yield RETRY
        cursor, t_end, t_quiet = spec.last, time.time() + spec.max_s, time.time()
        while time.time() < t_end:
            chunks, cursor, finished = poll(conn, spec, cursor)
            yield from chunks
            if finished:
                return
            if chunks:
                t_quiet = time.time()
                continue
            if time.time() - t_quiet > spec.keepalive_s:
                t_quiet = time.time()
                yield KEEPALIVE
            with wakeup:
                wakeup.wait(0.5)
    finally:
        conn.close()
        spec.release()
