"""gunicorn settings for production: exactly one process (it owns the job runner and its threads),
gthread workers for concurrent requests and long-lived event streams.

    gunicorn -c deploy/gunicorn.conf.py "physmotion.server:create_app()"

Environment: PHYSMOTION_BIND (default 127.0.0.1:8000; 0.0.0.0:8000 inside a container),
PHYSMOTION_DATA (data directory), PHYSMOTION_THREADS (request threads, default 32).
"""
import os

bind = os.environ.get("PHYSMOTION_BIND", "127.0.0.1:8000")
worker_class = "gthread"
workers = 1  # never more: jobs run inside this one process
threads = int(os.environ.get("PHYSMOTION_THREADS", "32"))
timeout = 120  # worker heartbeat; streams are long requests but keep the worker alive
graceful_timeout = 30
keepalive = 5
preload_app = False  # the app (and its job threads) start in the worker, not in the master
accesslog = "-"
errorlog = "-"
loglevel = os.environ.get("PHYSMOTION_LOG_LEVEL", "info")
