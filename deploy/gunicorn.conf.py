"""gunicorn settings for production, the same as `physmotion serve` uses (physmotion/server/serving.py):
the asgi worker (event streams on its event loop, so hundreds of idle streams hold no thread; other
requests in the app's pool of PHYSMOTION_THREADS threads), exactly one process (it owns the job
runner and its threads).

    gunicorn -c deploy/gunicorn.conf.py "physmotion.server.asgi:create_asgi()"

Environment: PHYSMOTION_BIND (default 127.0.0.1:8000; 0.0.0.0:8000 inside a container),
PHYSMOTION_TOKEN (the access token; required off loopback: generated and printed when missing),
PHYSMOTION_HOSTS (more names the Host header may carry), PHYSMOTION_DATA (data directory),
PHYSMOTION_THREADS (request threads, default 32), PHYSMOTION_LOG_LEVEL, PHYSMOTION_ACCESS_LOG.
"""
import os

from physmotion.server.serving import settings

_s = settings(os.environ.get("PHYSMOTION_BIND", "127.0.0.1:8000"))
bind = _s["bind"]
worker_class = _s["worker_class"]
workers = _s["workers"]  # never more: jobs run inside this one process
worker_connections = _s["worker_connections"]
timeout = _s["timeout"]
graceful_timeout = _s["graceful_timeout"]
keepalive = _s["keepalive"]
preload_app = _s["preload_app"]  # the app (and its job threads) start in the worker, not in the master
accesslog = _s["accesslog"]
errorlog = _s["errorlog"]
loglevel = _s["loglevel"]
control_socket_disable = _s["control_socket_disable"]
on_starting = _s["on_starting"]  # the token of a non-loopback bind, made once in the master; the address
post_fork = _s["post_fork"]  # the worker dies with the master
