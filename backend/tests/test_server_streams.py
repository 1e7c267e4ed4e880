"""Event streams under the production configuration (gunicorn -c deploy/gunicorn.conf.py, the asgi
worker): hundreds of idle streams hold no request thread, so GET /api/health still answers at once
and a job's events still reach a stream; a client past its share of streams gets a clear 429; a
network bind with PHYSMOTION_TOKEN answers 401 without the token and 200 with it."""

from __future__ import annotations

import time

import pytest
import requests
from server_fixtures import API_HEADERS, ServerProcess, clip, open_streams, write_instance_config

pytestmark = pytest.mark.slow  # each test starts a gunicorn server process

SETTINGS = {"budget": "fast", "window_frames": 8, "overlap_frames": 3, "popsize": 6, "iterations": 3}


@pytest.fixture()
def gunicorn(tmp_path):
    write_instance_config(tmp_path, SETTINGS, STREAM_MAX_PER_CLIENT=250, EXECUTOR="inline")
    srv = ServerProcess(tmp_path, gunicorn=True).start()
    yield srv
    srv.stop()


def health_latencies(url: str, n: int = 10) -> list[float]:
    out = []
    for _ in range(n):
        t = time.perf_counter()
        assert requests.get(f"{url}/api/health", timeout=10).json()["status"] == "ok"
        out.append(time.perf_counter() - t)
    return out


def new_project(url: str, headers: dict | None = None) -> str:
    r = requests.post(f"{url}/api/projects", json={"detections": clip(14)}, headers=headers or {}, timeout=60)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_200_idle_streams_leave_the_api_answering_and_events_flowing(gunicorn):
    url = gunicorn.url
    pid = new_project(url)
    streams = open_streams(url, pid, 200)
    try:
        assert all(first.startswith(b"HTTP/1.1 200") and b"retry: 2000" in first for _, first in streams)
        lat = health_latencies(url)
        print(
            f"/api/health with 200 idle streams open: max {max(lat) * 1000:.1f} ms, "
            f"median {sorted(lat)[5] * 1000:.1f} ms"
        )
        assert max(lat) < 2.0
        assert requests.get(f"{url}/api/projects/{pid}", timeout=10).status_code == 200
        jid = requests.post(f"{url}/api/projects/{pid}/jobs", json={"kind": "kinematic"}, timeout=10).json()["id"]
        sock = streams[0][0]
        sock.settimeout(60)
        got = b""
        while b"event: queued" not in got or jid.encode() not in got:
            got += sock.recv(65536)  # an idle stream of that project is woken by the new job's events
    finally:
        for s, _ in streams:
            s.close()


def test_a_client_past_its_share_of_streams_gets_a_429_and_gets_slots_back_when_it_closes(tmp_path):
    write_instance_config(tmp_path, SETTINGS, STREAM_MAX_PER_CLIENT=48)
    srv = ServerProcess(tmp_path, gunicorn=True).start()
    try:
        pid = new_project(srv.url)
        streams = open_streams(srv.url, pid, 50)
        ok = [s for s, first in streams if first.startswith(b"HTTP/1.1 200")]
        refused = [first for _, first in streams if first.startswith(b"HTTP/1.1 429")]
        assert len(ok) == 48 and len(refused) == 2
        assert max(health_latencies(srv.url)) < 2.0  # 48 idle streams: what stopped the thread-per-stream server
        r = requests.get(f"{srv.url}/api/projects/{pid}/events", timeout=10)
        assert r.status_code == 429 and r.json()["error"]["code"] == "too_many_streams"
        assert "STREAM_MAX_PER_CLIENT" in r.json()["error"]["message"]
        for s, _ in streams:
            s.close()
        deadline = time.time() + 10
        while time.time() < deadline:  # closed streams give their slots back
            again = open_streams(srv.url, pid, 1)
            again[0][0].close()
            if again[0][1].startswith(b"HTTP/1.1 200"):
                break
            time.sleep(0.2)
        else:
            pytest.fail("the slots of closed streams were not given back")
    finally:
        srv.stop()


def test_a_network_bind_with_a_token_answers_401_without_it_and_200_with_it(tmp_path):
    write_instance_config(tmp_path, SETTINGS)
    token = "t0ken-of-this-test"
    srv = ServerProcess(tmp_path, gunicorn=True, host="0.0.0.0", env={"PHYSMOTION_TOKEN": token}).start()
    try:
        url = srv.url  # requests go to 127.0.0.1 only
        assert requests.get(f"{url}/api/projects", timeout=10).status_code == 401
        assert (
            requests.get(f"{url}/api/projects", headers={"Authorization": "Bearer wrong"}, timeout=10).status_code
            == 401
        )
        ok = {"Authorization": f"Bearer {token}"}
        assert requests.get(f"{url}/api/projects", headers=ok, timeout=10).status_code == 200
        pid = new_project(url, ok)
        assert requests.get(f"{url}/api/projects/{pid}/events?after=0", timeout=5, stream=True).status_code == 401
        r = requests.get(f"{url}/api/projects", headers={**ok, "Host": "attacker.example"}, timeout=10)
        assert r.status_code == 400 and r.json()["error"]["code"] == "bad_host"
        with requests.get(f"{url}/api/projects/{pid}/events", headers=ok, timeout=10, stream=True) as s:
            assert s.status_code == 200 and s.headers["Content-Type"].startswith("text/event-stream")
        cancel = requests.post(f"{url}/api/projects/{pid}/jobs/{'0' * 32}/cancel", headers=ok, timeout=10)
        assert cancel.status_code == 404  # a Bearer header stands for X-Requested-With
    finally:
        srv.stop()


def test_a_network_bind_without_a_token_generates_one_and_prints_the_link(tmp_path):
    write_instance_config(tmp_path, SETTINGS)
    srv = ServerProcess(tmp_path, gunicorn=True, host="0.0.0.0").start()
    try:
        log = srv.log()
        assert "this run's access token is" in log
        token = log.split("this run's access token is ", 1)[1].split()[0]
        assert f"http://127.0.0.1:{srv.port}/?token={token}" in log
        assert requests.get(f"{srv.url}/api/projects", timeout=10).status_code == 401
        assert requests.get(f"{srv.url}/api/projects", headers={"Authorization": f"Bearer {token}"}, timeout=10).ok
        link = requests.get(f"{srv.url}/?token={token}", timeout=10, allow_redirects=False)
        assert link.status_code == 303 and "physmotion_token" in link.headers["Set-Cookie"]
    finally:
        srv.stop()


def test_physmotion_serve_runs_the_same_server(tmp_path):
    """`python -m physmotion.server` is gunicorn's asgi worker too: idle streams cost no thread."""
    write_instance_config(tmp_path, SETTINGS, STREAM_MAX_PER_CLIENT=100)
    srv = ServerProcess(tmp_path).start()
    try:
        pid = new_project(srv.url, API_HEADERS)
        streams = open_streams(srv.url, pid, 64)
        assert all(first.startswith(b"HTTP/1.1 200") for _, first in streams)
        assert max(health_latencies(srv.url)) < 2.0
        for s, _ in streams:
            s.close()
        assert "Using worker: asgi" in srv.log()
    finally:
        srv.stop()
