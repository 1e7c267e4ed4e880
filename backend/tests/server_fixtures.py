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

from flask.testing import FlaskClient

from physmotion.server import create_app
from physmotion.synth import make_clip

TINY = {"budget": "fast", "window_frames": 8, "overlap_frames": 3, "popsize": 6, "iterations": 3}
SAMPLE_VIDEO = Path(__file__).resolve().parents[1] / "data" / "samples" / "pose2sim_single_person_cam01.mp4"


def app_config(data_dir, **over) -> dict:
    return {"DATA_DIR": str(data_dir), "EXECUTOR": "inline", "DEFAULT_SETTINGS": dict(TINY), "PROGRESS_INTERVAL_S": 0.0,
            "STREAM_KEEPALIVE_S": 0.5, "STREAM_MAX_S": 60.0, "DETECT_MAX_FRAMES": 4, **over}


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


class ServerProcess:
    """`python -m physmotion.server` on 127.0.0.1:<free port> with its own data directory."""

    def __init__(self, data_dir: Path):
        self.data_dir = Path(data_dir)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc = None

    def start(self, timeout: float = 30.0) -> "ServerProcess":
        import requests
        log = open(self.data_dir / f"server-{self.port}.log", "ab")
        self.proc = subprocess.Popen([sys.executable, "-m", "physmotion.server", "--port", str(self.port), "--data",
                                      str(self.data_dir), "--executor", "inline"], stdout=log, stderr=log,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        t_end = time.time() + timeout
        while time.time() < t_end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}; see {log.name}")
            try:
                if requests.get(self.url + "/api/health", timeout=1).ok:
                    return self
            except requests.ConnectionError:
                time.sleep(0.1)
        raise TimeoutError(f"server on port {self.port} did not answer in {timeout} s")

    def kill9(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.kill9()
