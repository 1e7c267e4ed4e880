"""The physmotion HTTP service: projects, jobs, streamed results, scene editing, replay, export.

    create_app(test_config=None) -> Flask

Configuration is layered: DEFAULTS, then `config.py` in the instance folder (the data directory),
then `test_config`. Every service is attached by its `init_app`; nothing lives at module level.
`physmotion serve` and gunicorn (deploy/gunicorn.conf.py) run it the same way: gunicorn's asgi
worker with the app of physmotion.server.asgi (event streams on the event loop), one process that
owns the jobs (physmotion.server.serving); `serve` binds 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import os
from pathlib import Path

from flask import Flask, abort, request, send_from_directory
from werkzeug.security import safe_join

DEFAULTS = dict(
    MAX_CONTENT_LENGTH=512 * 2**20,  # bytes of one request (uploads); larger -> 413
    JSON_MAX_BYTES=2**20,  # a JSON body (documents, jobs, rename); larger -> 413 before it is read
    JSON_MAX_DEPTH=32,  # nesting of arrays/objects in a JSON body; deeper -> 400
    DETECTIONS_MAX_BYTES=64 * 2**20,  # detections sent as JSON or as a file
    DETECTIONS_MAX_FRAMES=18000,  # frames of uploaded detections (10 min at 30 fps)
    EXECUTOR="local",  # where rollouts run: local (process pool), inline, ray
    WORKERS=None,  # rollout workers (default: number of cores)
    JOB_THREADS=1,  # jobs running at once (over all projects; one per project)
    START_JOBS=True,  # start the job threads with the app
    DETECT_MAX_FRAMES=None,  # cap on frames a detect job reads (tests)
    PROGRESS_INTERVAL_S=0.25,  # at most one progress event this often (the last of a window always)
    STREAM_KEEPALIVE_S=15.0,  # SSE comment line this often while nothing happens
    STREAM_MAX_S=300.0,  # a stream ends after this long; the client reconnects with Last-Event-ID
    STREAM_MAX_PER_CLIENT=32,  # open event streams of one client address; more -> 429
    STREAM_MAX_OPEN=900,  # open event streams in all; more -> 503
    THREADS=32,  # request threads of the evented server (asgi.py; $PHYSMOTION_THREADS); streams need none
    CORS_ORIGINS=(),  # origins allowed to call the API from a browser; empty: CORS off
    TOKEN=None,  # access token (default $PHYSMOTION_TOKEN); required, and generated if missing, off loopback
    BIND=None,  # the address served, "host:port" (default $PHYSMOTION_BIND; unknown: loopback)
    ALLOWED_HOSTS=(),  # more names the Host header may carry (and $PHYSMOTION_HOSTS, comma-separated)
    STUDIO_DIR=None,  # the built studio (frontend/dist) served at /
    DEFAULT_SETTINGS={"budget": "fast"},  # optimization settings of a new project
)


def create_app(test_config: dict | None = None) -> Flask:
    test_config = dict(test_config or {})
    data_dir = Path(test_config.get("DATA_DIR") or os.environ.get("PHYSMOTION_DATA") or "physmotion-data").resolve()
    app = Flask(__name__, instance_path=str(data_dir), instance_relative_config=True, static_folder=None)
    app.config.from_mapping(DEFAULTS, DATA_DIR=str(data_dir), DATABASE=str(data_dir / "physmotion.sqlite3"))
    app.config.from_pyfile("config.py", silent=True)
    app.config.from_mapping(test_config)
    Path(app.config["DATA_DIR"]).mkdir(parents=True, exist_ok=True)
    app.json.sort_keys = False  # type: ignore[attr-defined]  # flask's DefaultJSONProvider has it

    from . import data, db, documents, errors, exports, guard, jobs, jobs_api, openapi, projects, storage, stream

    errors.init_app(app)
    guard.init_app(app)
    db.init_app(app)
    storage.sweep(app)
    jobs.init_app(app)
    for bp in (projects.bp, jobs_api.bp, documents.bp, data.bp, exports.bp, stream.bp, openapi.bp):
        app.register_blueprint(bp)
    _cors(app)
    _studio(app)
    return app


def _cors(app: Flask) -> None:
    """CORS headers only for the configured origins (off by default)."""
    allowed = set(app.config["CORS_ORIGINS"] or ())

    @app.after_request
    def add_cors(resp):
        origin = request.headers.get("Origin")
        if origin and origin in allowed:
            resp.headers["Access-Control-Allow-Origin"] = origin
            resp.headers["Access-Control-Allow-Headers"] = (
                "Authorization, Content-Type, If-Match, Last-Event-ID, X-Requested-With"
            )
            resp.headers["Access-Control-Allow-Methods"] = "GET, POST, PUT, PATCH, DELETE, OPTIONS"
            resp.headers["Access-Control-Expose-Headers"] = "ETag"
            resp.headers["Vary"] = "Origin"
        resp.headers.setdefault("X-Content-Type-Options", "nosniff")
        return resp


def _studio(app: Flask) -> None:
    """The built browser studio at / (index.html for unknown non-API paths)."""
    root = app.config["STUDIO_DIR"]
    if not root:
        default = Path(__file__).resolve().parents[3] / "frontend" / "dist"
        root = str(default) if default.is_dir() else None
    if not root:
        return

    @app.get("/")
    @app.get("/<path:path>")
    def studio(path: str = "index.html"):
        """A built file, else index.html: the same answer for every other path, inside the folder or
        not (no telling which files exist elsewhere)."""
        if path == "api" or path.startswith("api/"):
            abort(404)  # unknown API routes stay JSON 404s
        full = safe_join(root, path)
        return send_from_directory(root, path if full is not None and os.path.isfile(full) else "index.html")


# --- `physmotion serve` --------------------------------------------------------------------------
def add_args(p):
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (default 127.0.0.1: this machine only; any other "
        "needs the access token $PHYSMOTION_TOKEN, generated and printed when not set)",
    )
    p.add_argument("--port", type=int, default=8000)
    p.add_argument(
        "--data",
        default=None,
        help="data directory (projects, database; default $PHYSMOTION_DATA or ./physmotion-data)",
    )
    p.add_argument(
        "--executor", choices=["local", "inline", "ray"], default=None, help="where rollouts run (default local)"
    )
    p.add_argument("--workers", type=int, default=None, help="rollout workers (default: number of cores)")
    p.add_argument(
        "--cors", action="append", default=None, metavar="ORIGIN", help="allow this browser origin (repeatable)"
    )


def main(args) -> int:
    """`physmotion serve`: the production server (gunicorn's asgi worker, physmotion.server.serving) on
    this address."""
    cfg = {"DATA_DIR": args.data} if args.data else {}
    if args.executor:
        cfg["EXECUTOR"] = args.executor
    if args.workers is not None:
        cfg["WORKERS"] = args.workers
    if args.cors:
        cfg["CORS_ORIGINS"] = tuple(args.cors)
    host = f"[{args.host}]" if ":" in args.host else args.host
    from .serving import run

    return run(cfg, f"{host}:{args.port}")
