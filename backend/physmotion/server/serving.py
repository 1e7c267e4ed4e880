"""How the service runs: gunicorn with its asgi worker, exactly one worker process (it owns the job
runner), the app from physmotion.server.asgi. `physmotion serve` runs it with these settings, and
deploy/gunicorn.conf.py gives gunicorn the same ones, so development and production serve alike.

Hooks: `on_starting` (in gunicorn's master, before the worker starts) makes the access token of a
non-loopback bind when none is given, so that a restarted worker keeps it, and prints the
studio's address with it; `post_fork` makes the worker die with the master (a `kill -9` of the
server leaves no worker behind that goes on writing).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

from . import guard


def settings(bind: str) -> dict:
    """gunicorn settings (names as in a gunicorn config file)."""
    return {
        "bind": bind,
        "worker_class": "asgi",  # streams on the event loop; other requests in the app's thread pool
        "workers": 1,  # never more: jobs run inside this one process
        "worker_connections": 1000,  # open connections, streams included (STREAM_MAX_OPEN stays below)
        "timeout": 120,  # worker heartbeat
        "graceful_timeout": 10,  # open streams are cut after this on shutdown; clients reconnect
        # longer than clients keep idle connections (and than any pause of the loop), so the server never closes
        # one a request is already on
        "keepalive": 65,
        "preload_app": False,  # the app (and its job threads) start in the worker, not in the master
        "accesslog": os.environ.get("PHYSMOTION_ACCESS_LOG", "-") or None,  # empty: no access log
        "errorlog": "-",
        "control_socket_disable": True,  # one fixed path per user would be shared by every server on the machine
        "loglevel": os.environ.get("PHYSMOTION_LOG_LEVEL", "info"),
        "on_starting": on_starting,
        "post_fork": post_fork,
    }


def on_starting(server) -> None:
    """In the master: the token a non-loopback bind needs (kept in the environment the worker
    inherits), and the address to open."""
    bind = ",".join(str(b) for b in server.cfg.bind)
    os.environ["PHYSMOTION_BIND"] = bind
    token, generated = guard.resolve_token(bind, os.environ.get("PHYSMOTION_TOKEN"))
    if token:
        os.environ["PHYSMOTION_TOKEN"] = token
    data = os.environ.get("PHYSMOTION_DATA") or "physmotion-data"
    print(f"physmotion serving on {bind} (data {os.path.abspath(data)})", flush=True)
    if generated:
        print(f"  no PHYSMOTION_TOKEN was given for this bind; this run's access token is {token}", flush=True)
    for link in guard.studio_links(bind, token):
        print(f"  open {link}", flush=True)


def post_fork(server, worker) -> None:
    """The worker gets SIGKILL when the master dies (Linux; elsewhere a no-op)."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except OSError:
            pass


def run(app_config: dict, bind: str) -> int:
    """`physmotion serve`: gunicorn in this process (the master) with one worker."""
    from gunicorn.app.base import BaseApplication

    from .asgi import create_asgi

    if app_config.get("DATA_DIR"):
        os.environ["PHYSMOTION_DATA"] = str(app_config["DATA_DIR"])

    class Serve(BaseApplication):
        def load_config(self):
            for k, v in settings(bind).items():
                self.cfg.set(k, v)

        def load(self):
            return create_asgi(app_config)

    Serve().run()
    return 0
