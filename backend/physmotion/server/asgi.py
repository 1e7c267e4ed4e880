"""The service as an ASGI application, the way `physmotion serve` and gunicorn's asgi worker run
it (physmotion.server.serving): event streams live on the event loop, where an idle one costs a
task and a socket but no thread; every other request runs in the flask app on a pool of THREADS
threads (a2wsgi). So hundreds of open streams leave the API answering.

A stream request is checked by the flask view too (access, project, job, event id, the client's
share of streams): run in the pool with the `physmotion.evented` flag, the view leaves a
`StreamSpec` in the environ instead of a body, and the loop streams it, woken by the job runner
on every new event of that project (and at least every keepalive interval).

    create_asgi(test_config=None) -> Service
"""

from __future__ import annotations

import asyncio
import contextvars
import functools
import os
import re
import threading
from concurrent.futures import ThreadPoolExecutor

from a2wsgi import WSGIMiddleware
from a2wsgi.wsgi import Body, build_environ

from . import create_app, db
from .stream import EVENTED, KEEPALIVE, RETRY, SPEC, StreamSpec, poll

EVENTS_PATH = re.compile(r"^/api/projects/[^/]+/events$")


def create_asgi(test_config: dict | None = None) -> "Service":
    return Service(create_app(test_config))


class Service:
    """ASGI callable: /api/projects/<pid>/events on the loop, everything else through a2wsgi."""

    def __init__(self, app, threads: int | None = None):
        self.flask = app
        threads = threads or int(os.environ.get("PHYSMOTION_THREADS") or app.config["THREADS"])
        self.wsgi = WSGIMiddleware(app, workers=threads)
        self.hub = Hub(app, self.wsgi.executor)

    async def __call__(self, scope, receive, send):
        if scope["type"] == "lifespan":
            await self._lifespan(receive, send)
        elif scope["type"] == "http" and scope["method"] == "GET" and EVENTS_PATH.match(scope["path"]):
            await self.hub.serve(scope, receive, send)
        else:
            await self.wsgi(scope, receive, send)

    async def _lifespan(self, receive, send):
        while True:
            message = await receive()
            if message["type"] == "lifespan.startup":
                await send({"type": "lifespan.startup.complete"})
            elif message["type"] == "lifespan.shutdown":
                self.hub.closing = True
                self.hub.wake_all()
                await send({"type": "lifespan.shutdown.complete"})
                return


class Hub:
    """The open streams of one process: which project each waits on, and the wake-ups."""

    def __init__(self, app, executor: ThreadPoolExecutor):
        self.app, self.executor = app, executor
        self.reader = ThreadPoolExecutor(max_workers=4, thread_name_prefix="physmotion-sse")
        self.local = threading.local()  # one sqlite connection per reader thread
        self.waiting: dict[str, set[asyncio.Event]] = {}
        self.loop: asyncio.AbstractEventLoop | None = None
        self.closing = False
        app.extensions["physmotion.jobs"].listeners.append(self._on_event)

    # --- wake-ups (called from job threads) ----------------------------------------------------------
    def _on_event(self, pid: str) -> None:
        loop = self.loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._wake, pid)

    def _wake(self, pid: str) -> None:
        for ev in self.waiting.get(pid, ()):
            ev.set()

    def wake_all(self) -> None:
        for evs in self.waiting.values():
            for ev in evs:
                ev.set()

    # --- one stream ------------------------------------------------------------------------------------
    async def serve(self, scope, receive, send) -> None:
        self.loop = asyncio.get_running_loop()
        status, headers, body, spec = await self._check(scope, receive)
        if spec is None:  # refused (or anything else the view answered): send it as it is
            await send({"type": "http.response.start", "status": status, "headers": headers})
            await send({"type": "http.response.body", "body": body})
            return
        headers = [(k, v) for k, v in headers if k != b"content-length"]  # the view's empty body is not the stream's
        try:
            await send({"type": "http.response.start", "status": status, "headers": headers})
            await self._stream(spec, receive, send)
        finally:
            spec.release()

    async def _check(self, scope, receive) -> tuple[int, list, bytes, StreamSpec | None]:
        """Run the flask view in the pool: (status, headers, body, the spec when it accepted)."""
        environ = build_environ(scope, Body(self.loop, receive))
        environ[EVENTED] = True
        started: dict = {}

        def start_response(status, headers, exc_info=None):
            started["status"], started["headers"] = int(status.split(" ", 1)[0]), headers

        def call():
            it = self.app(environ, start_response)
            try:
                return b"".join(it)
            finally:
                getattr(it, "close", lambda: None)()

        ctx = contextvars.copy_context()
        body = await self.loop.run_in_executor(self.executor, functools.partial(ctx.run, call))
        headers = [(k.lower().encode("latin1"), v.encode("latin1")) for k, v in started["headers"]]
        return started["status"], headers, body, environ.get(SPEC)

    async def _stream(self, spec: StreamSpec, receive, send) -> None:
        wake = asyncio.Event()
        self.waiting.setdefault(spec.pid, set()).add(wake)
        gone = asyncio.ensure_future(_disconnected(receive))
        try:
            await _send(send, RETRY)
            await self._pump(spec, wake, gone, send)
        except Exception:  # noqa: BLE001  (the client went away while we wrote: nothing to answer)
            self.app.logger.debug("event stream of project %s ended by a write error", spec.pid, exc_info=True)
        finally:
            left = gone.done() and not gone.cancelled()
            gone.cancel()
            self.waiting[spec.pid].discard(wake)
            if not self.waiting[spec.pid]:
                del self.waiting[spec.pid]
        if not left:
            try:
                await send({"type": "http.response.body", "body": b""})
            except Exception:  # noqa: BLE001  (a closed connection: nothing to end)
                pass

    async def _pump(self, spec: StreamSpec, wake: asyncio.Event, gone: asyncio.Future, send) -> None:
        loop = self.loop
        cursor, t_end, t_quiet = spec.last, loop.time() + spec.max_s, loop.time()
        while loop.time() < t_end and not gone.done() and not self.closing:
            wake.clear()
            chunks, cursor, finished = await loop.run_in_executor(self.reader, self._poll, spec, cursor)
            if chunks:
                await _send(send, "".join(chunks))
                t_quiet = loop.time()
            if finished:
                return
            if chunks:
                continue
            timeout = max(0.0, min(spec.keepalive_s - (loop.time() - t_quiet), t_end - loop.time()))
            if not await _woken(wake, gone, timeout) and not gone.done() and loop.time() - t_quiet >= spec.keepalive_s:
                await _send(send, KEEPALIVE)
                t_quiet = loop.time()

    def _poll(self, spec: StreamSpec, cursor: int):
        conn = getattr(self.local, "conn", None)
        if conn is None:
            conn = self.local.conn = db.connect(spec.db_path)
        return poll(conn, spec, cursor)


async def _send(send, text: str) -> None:
    await send({"type": "http.response.body", "body": text.encode(), "more_body": True})


async def _woken(wake: asyncio.Event, gone: asyncio.Future, timeout: float) -> bool:
    """Wait for a wake-up, the client leaving, or the timeout; True when woken."""
    waiter = asyncio.ensure_future(wake.wait())
    done, _ = await asyncio.wait({waiter, gone}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
    waiter.cancel()
    return waiter in done


async def _disconnected(receive) -> None:
    """Returns when the client has closed the connection."""
    while (await receive())["type"] != "http.disconnect":
        pass
