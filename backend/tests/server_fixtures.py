"""Helpers of the server tests: a fresh app on a temporary data directory, tiny settings, a
project made from a short synthetic clip, a real server process on a free loopback port."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from flask.testing import FlaskClient

from physmotion.bench.synth import make_clip
from physmotion.server import create_app

TINY = {"budget": "fast", "window_frames": 8, "overlap_frames": 3, "popsize": 6, "iterations": 3}
SAMPLE_VIDEO = Path(__file__).resolve().parents[1] / "data" / "samples" / "pose2sim_single_person_cam01.mp4"


def app_config(data_dir, **over) -> dict:
    return {
        "DATA_DIR": str(data_dir),
        "EXECUTOR": "inline",
        "DEFAULT_SETTINGS": dict(TINY),
        "PROGRESS_INTERVAL_S": 0.0,
        "STREAM_KEEPALIVE_S": 0.5,
        "STREAM_MAX_S": 60.0,
        "DETECT_MAX_FRAMES": 4,
        **over,
    }


class ApiClient(FlaskClient):
    """The test client as an API client sends: with the X-Requested-With header that state-changing
    requests need unless they are JSON (physmotion.server.guard)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.environ_base["HTTP_X_REQUESTED_WITH"] = "physmotion"


def make_app(data_dir, **over):
    app = create_app(app_config(data_dir, **over))
    app.test_client_class = ApiClient
    return app


def module_app(name: str, **over):
    """(app, client) module-scoped fixtures of one test module's own server under tmp/<name>, its job runner
    stopped after the module: `app, client = module_app("jobs")`."""

    @pytest.fixture(scope="module")
    def app(tmp_path_factory):
        app = make_app(tmp_path_factory.mktemp(name), **over)
        yield app
        app.extensions["physmotion.jobs"].stop()

    @pytest.fixture(scope="module")
    def client(app):
        return app.test_client()

    return app, client


def clip(max_frames: int = 14) -> dict:
    return make_clip("walk", max_frames=max_frames)[0]


def parse_sse(text: str) -> list[dict]:
    """SSE text -> [{"id", "event", "data"}] (comments and retry lines skipped)."""
    out = []
    for block in text.split("\n\n"):
        ev = {}
        for line in block.splitlines():
            if line.startswith(":") or ":" not in line:
                continue
            k, v = line.split(":", 1)
            ev[k] = v[1:] if v.startswith(" ") else v
        if "event" in ev:
            out.append({"id": int(ev["id"]), "event": ev["event"], "data": json.loads(ev["data"])})
    return out


def wait_job(client, pid: str, jid: str, timeout: float = 120.0) -> dict:
    """Poll a job until it is no longer queued or running."""
    t_end = time.time() + timeout
    while time.time() < t_end:
        job = client.get(f"/api/projects/{pid}/jobs/{jid}").json
        if job["state"] not in ("queued", "running"):
            return job
        time.sleep(0.05)
    raise TimeoutError(f"job {jid} still {job['state']} after {timeout} s")


# --- a real server process --------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_instance_config(data_dir: Path, settings: dict, **over) -> None:
    """The instance layer of the configuration: DATA_DIR/config.py."""
    data_dir.mkdir(parents=True, exist_ok=True)
    cfg = {"DEFAULT_SETTINGS": settings, "PROGRESS_INTERVAL_S": 0.0, "STREAM_KEEPALIVE_S": 0.5, **over}
    (data_dir / "config.py").write_text("".join(f"{k} = {v!r}\n" for k, v in cfg.items()))


ROOT = Path(__file__).resolve().parents[2]
GUNICORN_APP = "physmotion.server.asgi:create_asgi()"


class ServerProcess:
    """`python -m physmotion.server` (or, with gunicorn=True, gunicorn -c deploy/gunicorn.conf.py, the
    production configuration) on <host>:<free port> with its own data directory; requests go to
    127.0.0.1. `env` adds to the environment (PHYSMOTION_TOKEN, ...)."""

    def __init__(self, data_dir: Path, gunicorn: bool = False, host: str = "127.0.0.1", env: dict | None = None):
        self.data_dir = Path(data_dir)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.gunicorn, self.host, self.env = gunicorn, host, dict(env or {})
        self.proc = None

    def command(self) -> list[str]:
        if self.gunicorn:
            return [
                str(Path(sys.executable).with_name("gunicorn")),
                "-c",
                str(ROOT / "deploy" / "gunicorn.conf.py"),
                GUNICORN_APP,
            ]
        return [
            sys.executable,
            "-m",
            "physmotion.server",
            "--host",
            self.host,
            "--port",
            str(self.port),
            "--data",
            str(self.data_dir),
            "--executor",
            "inline",
        ]

    def start(self, timeout: float = 60.0) -> "ServerProcess":
        import requests

        self.log_path = self.data_dir / f"server-{self.port}.log"
        log = open(self.log_path, "ab")
        env = {
            **os.environ,
            "PYTHONUNBUFFERED": "1",
            "PHYSMOTION_DATA": str(self.data_dir),
            "PHYSMOTION_BIND": f"{self.host}:{self.port}",
            "PHYSMOTION_ACCESS_LOG": "",
            **self.env,
        }
        for k in ("PHYSMOTION_TOKEN", "PHYSMOTION_HOSTS"):
            if k not in self.env:
                env.pop(k, None)
        self.proc = subprocess.Popen(self.command(), stdout=log, stderr=log, env=env, cwd=str(ROOT))
        t_end = time.time() + timeout
        while time.time() < t_end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}; see {log.name}")
            try:
                if requests.get(self.url + "/api/health", timeout=2).ok:
                    return self
            except requests.RequestException:  # not listening yet, or the worker still booting
                time.sleep(0.1)
        self.kill9()  # never leave a server behind
        raise TimeoutError(f"server on port {self.port} did not answer in {timeout} s; see {log.name}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def kill9(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)  # as Ctrl+C: open streams are cut at once
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.kill9()


API_HEADERS = {"X-Requested-With": "physmotion-tests"}


def open_streams(
    url: str, pid: str, n: int, headers: dict | None = None, timeout: float = 10.0
) -> list[tuple[socket.socket, bytes]]:
    """n event streams of project `pid` held open and not read past their first bytes: [(socket, first bytes)]."""
    host, port = url.split("//")[1].split(":")
    extra = "".join(f"{k}: {v}\r\n" for k, v in (headers or {}).items())
    out = []
    for _ in range(n):
        s = socket.create_connection((host, int(port)), timeout=timeout)
        s.sendall(f"GET /api/projects/{pid}/events HTTP/1.1\r\nHost: {host}:{port}\r\n{extra}\r\n".encode())
        out.append(s)
    return [(s, _first_bytes(s, timeout)) for s in out]


def _first_bytes(s: socket.socket, timeout: float) -> bytes:
    """What the server sent first: the status line and headers, and the stream's retry line if any."""
    s.settimeout(timeout)
    data = b""
    try:
        while b"\r\n\r\n" not in data or (data.startswith(b"HTTP/1.1 200") and b"retry:" not in data):
            chunk = s.recv(4096)
            if not chunk:
                break
            data += chunk
    except OSError:
        pass
    return data
