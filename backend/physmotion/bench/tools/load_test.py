"""Load test of the service: CLIENTS concurrent clients read event streams, frames and track
arrays while a physics job runs, beside IDLE open event streams that nobody reads; bounded in
time; prints p50/p95/max latency per kind (and of GET /api/health, sampled four times a second)
and the error count (exit status 1 when there were errors).

    .venv/bin/python -m physmotion.bench.tools.load_test [--clients 20] [--idle-streams 200] [--seconds 20]
                                          [--url http://127.0.0.1:8000 [--token T]] [--gunicorn]

Without --url it starts its own server (python -m physmotion.server, or with --gunicorn gunicorn
-c deploy/gunicorn.conf.py: the same server, the production way; local executor) on a free
loopback port with a temporary data directory, and stops it afterwards.
"""

from __future__ import annotations

import argparse
import os
import random
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import requests

from physmotion.bench.synth import make_clip


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(data_dir: Path, workers: int, gunicorn: bool, streams: int) -> tuple[subprocess.Popen, str]:
    """`python -m physmotion.server`, or gunicorn with deploy/gunicorn.conf.py (the same settings)."""
    port = free_port()
    log = open(data_dir / "server.log", "ab")
    (data_dir / "config.py").write_text(f"EXECUTOR = 'local'\nWORKERS = {workers}\nSTREAM_MAX_PER_CLIENT = {streams}\n")
    env = {
        **os.environ,
        "PHYSMOTION_DATA": str(data_dir),
        "PHYSMOTION_BIND": f"127.0.0.1:{port}",
        "PHYSMOTION_ACCESS_LOG": "",
    }
    env.pop("PHYSMOTION_TOKEN", None)
    if gunicorn:
        conf = Path(__file__).resolve().parents[4] / "deploy" / "gunicorn.conf.py"
        cmd = [str(Path(sys.executable).with_name("gunicorn")), "-c", str(conf), "physmotion.server.asgi:create_asgi()"]
    else:
        cmd = [sys.executable, "-m", "physmotion.server", "--port", str(port), "--data", str(data_dir)]
    proc = subprocess.Popen(cmd, stdout=log, stderr=log, env=env)
    url = f"http://127.0.0.1:{port}"
    for _ in range(300):
        try:
            if requests.get(url + "/api/health", timeout=5).ok:
                return proc, url
        except requests.RequestException:
            time.sleep(0.1)
    proc.kill()
    raise SystemExit(f"the server did not start; see {log.name}")


def session(token: str | None) -> requests.Session:
    s = requests.Session()
    s.headers["X-Requested-With"] = "physmotion-load-test"
    if token:
        s.headers["Authorization"] = f"Bearer {token}"
    return s


def idle_streams(url: str, pid: str, n: int, token: str | None) -> list[socket.socket]:
    """n event streams of a project without jobs, opened and never read: what open studio tabs cost."""
    host, port = url.split("//")[1].split(":")
    auth = f"Authorization: Bearer {token}\r\n" if token else ""
    socks, ok = [], 0
    for _ in range(n):
        s = socket.create_connection((host, int(port)), timeout=30)
        s.sendall(f"GET /api/projects/{pid}/events HTTP/1.1\r\nHost: {host}:{port}\r\n{auth}\r\n".encode())
        socks.append(s)
    for s in socks:
        ok += s.recv(4096).startswith(b"HTTP/1.1 200")
    print(f"{n} idle event streams open ({ok} answered 200)", flush=True)
    if ok < n:
        raise SystemExit(f"only {ok} of {n} idle streams were accepted (STREAM_MAX_PER_CLIENT of the server?)")
    return socks


def health_sampler(url: str, t_end: float, out: list, errors: list) -> None:
    while time.time() < t_end:
        t0 = time.time()
        try:
            requests.get(f"{url}/api/health", timeout=30).raise_for_status()
            out.append(("health", time.time() - t0))
        except Exception as e:  # counted, reported
            errors.append(f"health: {type(e).__name__}: {e}")
        time.sleep(0.25)


def wait(http, url: str, pid: str, jid: str, states=("done", "failed", "cancelled"), timeout=600.0) -> dict:
    t_end = time.time() + timeout
    while time.time() < t_end:
        job = http.get(f"{url}/api/projects/{pid}/jobs/{jid}", timeout=30).json()
        if job["state"] in states:
            return job
        time.sleep(0.2)
    raise SystemExit(f"job {jid} did not finish in {timeout} s")


def prepare(http, url: str, frames: int, settings: dict) -> tuple[str, str, int]:
    """A project with a kinematic track, and a physics job started on it: (project, job, frames)."""
    det, _ = make_clip("walk", max_frames=frames)
    pid = http.post(f"{url}/api/projects", json={"name": "load", "detections": det}, timeout=60).json()["id"]
    v = http.get(f"{url}/api/projects/{pid}/settings", timeout=10).json()["version"]
    http.put(
        f"{url}/api/projects/{pid}/settings", json=settings, headers={"If-Match": f'"{v}"'}, timeout=10
    ).raise_for_status()
    kin = http.post(f"{url}/api/projects/{pid}/jobs", json={"kind": "kinematic"}, timeout=10).json()["id"]
    wait(http, url, pid, kin)
    jid = http.post(f"{url}/api/projects/{pid}/jobs", json={"kind": "physics"}, timeout=10).json()["id"]
    wait(http, url, pid, jid, states=("running",))
    return pid, jid, len(det["frames"])


def client(
    url: str, token, pid: str, jid: str, n_frames: int, t_end: float, seed: int, out: list, errors: list
) -> None:
    """One client: a random mix of stream reads, frames, track arrays and job polls until t_end."""
    rng = random.Random(seed)
    s = session(token)
    last_id = 0
    while time.time() < t_end:
        kind = rng.choice(["stream", "frame", "frame", "track", "track", "tracks", "job"])
        t0 = time.time()
        try:
            if kind == "stream":
                headers = {"Last-Event-ID": str(last_id)} if last_id and rng.random() < 0.5 else {}
                with s.get(f"{url}/api/projects/{pid}/events?job={jid}", stream=True, timeout=30, headers=headers) as r:
                    r.raise_for_status()
                    for line in r.iter_lines(decode_unicode=True):
                        if line.startswith("id:"):
                            last_id = int(line[3:])
                            break
                    if line is None or not line.startswith("id:"):
                        pass  # the job ended before any new event: the stream closed
            elif kind == "frame":
                s.get(f"{url}/api/projects/{pid}/frames/{rng.randrange(n_frames)}", timeout=30).raise_for_status()
            elif kind == "track":
                r = s.get(f"{url}/api/projects/{pid}/tracks/kinematic/joints_world.bin", timeout=30)
                r.raise_for_status()
                assert len(r.content) == n_frames * 20 * 3 * 4, len(r.content)
            elif kind == "tracks":
                s.get(f"{url}/api/projects/{pid}/tracks", timeout=30).raise_for_status()
            else:
                s.get(f"{url}/api/projects/{pid}/jobs/{jid}", timeout=30).raise_for_status()
            out.append((kind, time.time() - t0))
        except Exception as e:  # counted, reported
            errors.append(f"{kind}: {type(e).__name__}: {e}")


def report(lat: list, errors: list, seconds: float, job: dict) -> None:
    print(
        f"{len(lat)} requests in {seconds:.0f} s ({len(lat) / seconds:.0f}/s), {len(errors)} errors; "
        f"the physics job was {job['state']} at the end, progress {job.get('progress')}"
    )
    kinds = sorted({k for k, _ in lat})
    for k in kinds + ["all"]:
        v = np.array([t for kk, t in lat if kk == k or (k == "all" and kk != "health")]) * 1000
        print(
            f"  {k:7s} n={len(v):5d}  p50 {np.percentile(v, 50):7.1f} ms  p95 {np.percentile(v, 95):7.1f} ms  "
            f"max {v.max():7.1f} ms"
        )
    for e in errors[:10]:
        print("  error:", e)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default=None, help="a running server (default: start one)")
    ap.add_argument(
        "--token", default=os.environ.get("PHYSMOTION_TOKEN"), help="its access token (default $PHYSMOTION_TOKEN)"
    )
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--idle-streams", type=int, default=0, help="event streams held open and never read meanwhile")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--frames", type=int, default=60, help="frames of the synthetic clip")
    ap.add_argument("--workers", type=int, default=1, help="rollout workers of the server this script starts")
    ap.add_argument("--gunicorn", action="store_true", help="start the server under gunicorn (deploy/gunicorn.conf.py)")
    args = ap.parse_args()
    settings = {"budget": "fast", "window_frames": 8, "overlap_frames": 3, "popsize": 8, "iterations": 200}
    proc, socks = None, []
    with tempfile.TemporaryDirectory() as tmp:
        url, token = args.url, args.token
        if url is None:
            proc, url = start_server(Path(tmp), args.workers, args.gunicorn, args.idle_streams + args.clients + 10)
            token = None
        api = session(token)
        try:
            pid, jid, n = prepare(api, url, args.frames, settings)
            idle_pid = api.post(
                f"{url}/api/projects",
                json={"name": "idle", "detections": make_clip("walk", max_frames=8)[0]},
                timeout=60,
            ).json()["id"]
            socks = idle_streams(url, idle_pid, args.idle_streams, token)
            lat, errors = [], []
            t_end = time.time() + args.seconds
            threads = [
                threading.Thread(target=client, args=(url, token, pid, jid, n, t_end, i, lat, errors))
                for i in range(args.clients)
            ]
            threads.append(threading.Thread(target=health_sampler, args=(url, t_end, lat, errors)))
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            job = api.get(f"{url}/api/projects/{pid}/jobs/{jid}", timeout=30).json()
            report(lat, errors, args.seconds, job)
            api.post(f"{url}/api/projects/{pid}/jobs/{jid}/cancel", timeout=30)
        finally:
            for sk in socks:
                sk.close()
            if proc is not None:
                proc.terminate()
                proc.wait(30)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
