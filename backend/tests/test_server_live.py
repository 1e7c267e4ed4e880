"""A real server process on loopback: the event stream over HTTP, resumed with Last-Event-ID
after a disconnect, and restart safety: kill -9 during a physics job, restart, resume; the
finished windows are byte-identical and the result equals an uninterrupted run's."""

from __future__ import annotations

import hashlib
import json
import time

import numpy as np
import pytest
import requests  # noqa: E402  (test extra; a missing install must fail, not skip)
from server_fixtures import API_HEADERS, ServerProcess, clip, parse_sse, write_instance_config  # noqa: E402

pytestmark = pytest.mark.slow  # each test runs (and kills) a server process and physics jobs

SETTINGS = {"budget": "fast", "window_frames": 8, "overlap_frames": 3, "popsize": 6, "iterations": 8, "seed": 3}


@pytest.fixture()
def server(tmp_path):
    write_instance_config(tmp_path, SETTINGS)
    srv = ServerProcess(tmp_path).start()
    yield srv
    srv.stop()


def start_physics(url: str, detections: dict) -> tuple[str, str]:
    pid = requests.post(f"{url}/api/projects", json={"name": "walk", "detections": detections}, timeout=30).json()["id"]
    r = requests.post(f"{url}/api/projects/{pid}/jobs", json={"kind": "physics"}, timeout=30)
    assert r.status_code == 202, r.text
    return pid, r.json()["id"]


def wait_state(
    url: str, pid: str, jid: str, states=("done", "failed", "cancelled", "interrupted"), timeout=180.0
) -> dict:
    t_end = time.time() + timeout
    while time.time() < t_end:
        job = requests.get(f"{url}/api/projects/{pid}/jobs/{jid}", timeout=10).json()
        if job["state"] in states:
            return job
        time.sleep(0.1)
    raise TimeoutError(f"job {jid} still {job['state']}")


def read_events(resp, limit: int | None = None) -> list[dict]:
    """Events from a streaming SSE response, stopping after `limit` events."""
    buf, out = "", []
    for chunk in resp.iter_content(chunk_size=None, decode_unicode=True):
        buf += chunk
        while "\n\n" in buf:
            block, buf = buf.split("\n\n", 1)
            out += parse_sse(block + "\n\n")
            if limit is not None and len(out) >= limit:
                resp.close()
                return out
    return out


def test_stream_over_http_resumes_with_last_event_id(server):
    url = server.url
    pid, jid = start_physics(url, clip(14))
    stream = f"{url}/api/projects/{pid}/events?job={jid}"
    first = read_events(requests.get(stream, stream=True, timeout=120), limit=4)
    assert [e["event"] for e in first[:2]] == ["queued", "started"]
    rest = read_events(requests.get(stream, stream=True, timeout=120, headers={"Last-Event-ID": str(first[-1]["id"])}))
    whole = read_events(requests.get(stream, stream=True, timeout=120))
    assert [e["id"] for e in first + rest] == [e["id"] for e in whole]
    assert whole[-1]["event"] == "done" and sum(e["event"] == "window" for e in whole) == 3
    ids = [e["id"] for e in whole]
    assert ids == sorted(set(ids))
    ev = next(e for e in whole if e["event"] == "window")
    ref = ev["data"]["arrays"]["joints_world"]
    raw = requests.get(url + ref["href"], timeout=10).content
    assert len(raw) == 4 * int(np.prod(ref["shape"]))


def _window_files(data_dir, pid, jid) -> dict:
    d = data_dir / "projects" / pid / "jobs" / jid / "windows"
    return {p.name: p.read_bytes() for p in sorted(d.glob("w*.json"))} if d.is_dir() else {}


def _without_timing(doc: bytes) -> dict:
    d = json.loads(doc)
    d.pop("wall_s")
    return d


def test_kill_9_during_a_physics_job_then_resume(tmp_path):
    write_instance_config(tmp_path, SETTINGS)
    det = clip(20)
    srv = ServerProcess(tmp_path).start()
    try:
        pid, jid = start_physics(srv.url, det)
        t_end = time.time() + 180
        while not _window_files(tmp_path, pid, jid) and time.time() < t_end:
            time.sleep(0.02)
        srv.kill9()
    finally:
        srv.stop()
    before = _window_files(tmp_path, pid, jid)
    assert 1 <= len(before) < 4, f"{len(before)} windows finished before the kill; expected some but not all"
    digests = {k: hashlib.sha256(v).hexdigest() for k, v in before.items()}

    srv = ServerProcess(tmp_path).start()
    try:
        url = srv.url
        job = requests.get(f"{url}/api/projects/{pid}/jobs/{jid}", timeout=10).json()
        assert job["state"] == "interrupted" and job["windows_finished"] == len(before)
        events = parse_sse(requests.get(f"{url}/api/projects/{pid}/events?job={jid}", timeout=30).text)
        assert events[-1]["event"] == "interrupted" and events[-1]["data"]["windows_finished"] == len(before)
        assert (
            requests.post(f"{url}/api/projects/{pid}/jobs/{jid}/resume", headers=API_HEADERS, timeout=10).status_code
            == 202
        )
        assert wait_state(url, pid, jid)["state"] == "done"
        after = _window_files(tmp_path, pid, jid)
        assert {k: hashlib.sha256(after[k]).hexdigest() for k in before} == digests  # not rewritten
        resumed = requests.get(f"{url}/api/projects/{pid}/result", timeout=30).json()

        pid2, jid2 = start_physics(url, det)  # the same input and seed, never interrupted
        assert wait_state(url, pid2, jid2)["state"] == "done"
        straight = requests.get(f"{url}/api/projects/{pid2}/result", timeout=30).json()
        clean = _window_files(tmp_path, pid2, jid2)
    finally:
        srv.stop()
    assert sorted(after) == sorted(clean)
    for name in before:  # the windows finished before the kill are the uninterrupted run's
        assert _without_timing(after[name]) == _without_timing(clean[name]), (
            f"window {name} differs from the uninterrupted run"
        )
    later = [n for n in after if n not in before]
    first_later = [
        json.loads(after[n])["loss_history"][0] == json.loads(clean[n])["loss_history"][0] for n in later[:1]
    ]
    assert all(first_later)  # resumed from exactly the uninterrupted state
    for n in later:  # CMA-ES is seeded by the window's index in the whole plan: resume is exact
        assert _without_timing(after[n]) == _without_timing(clean[n]), f"resumed window {n} differs"
    assert resumed["tracks"]["physics"] == straight["tracks"]["physics"]
    strip = lambda ws: [{k: v for k, v in w.items() if k != "wall_s"} for w in ws]  # noqa: E731
    assert strip(resumed["windows"]) == strip(straight["windows"])


def _upload_raw(url: str, video: bytes) -> None:
    """A multipart video upload written straight to a socket (the answer is not waited for)."""
    import socket

    host, port = url.split("//")[1].split(":")
    boundary = "physmotionkillloop"
    body = (
        (
            f'--{boundary}\r\nContent-Disposition: form-data; name="video"; filename="clip.mp4"\r\n'
            f"Content-Type: video/mp4\r\n\r\n"
        ).encode()
        + video
        + f"\r\n--{boundary}--\r\n".encode()
    )
    s = socket.create_connection((host, int(port)), timeout=10)
    s.sendall(
        f"POST /api/projects HTTP/1.1\r\nHost: {host}:{port}\r\nX-Requested-With: kill-loop\r\n"
        f"Content-Type: multipart/form-data; boundary={boundary}\r\nContent-Length: {len(body)}\r\n\r\n".encode()
        + body
    )
    return s


def _put_burst(url: str, pid: str, acked: list, stop) -> None:
    """PUT settings again and again, each on the version the last answer gave; acked: (version, document)."""
    version = requests.get(f"{url}/api/projects/{pid}/settings", timeout=10).json()["version"]
    while not stop.is_set():
        doc = {**SETTINGS, "seed": version + 1}
        try:
            r = requests.put(
                f"{url}/api/projects/{pid}/settings", json=doc, headers={"If-Match": f'"{version}"'}, timeout=10
            )
        except requests.RequestException:
            return  # killed
        if r.status_code != 200:
            return
        version = r.json()["version"]
        acked.append((version, doc))


def test_kill_9_loop_loses_nothing_acknowledged_and_leaves_no_orphans(tmp_path):
    """kill -9 at several moments during an upload and a burst of PUTs: after each restart every
    acknowledged PUT is there, no project folder exists without its project, no temporary file is left."""
    import threading

    from server_fixtures import SAMPLE_VIDEO

    write_instance_config(tmp_path, SETTINGS)
    video = SAMPLE_VIDEO.read_bytes()
    srv = ServerProcess(tmp_path).start()
    pid = requests.post(f"{srv.url}/api/projects", json={"detections": clip(14)}, timeout=30).json()["id"]
    for delay in (0.02, 0.06, 0.12, 0.25):
        acked, stop = [], threading.Event()
        burst = threading.Thread(target=_put_burst, args=(srv.url, pid, acked, stop))
        burst.start()
        sock = _upload_raw(srv.url, video)
        time.sleep(delay)
        srv.kill9()
        stop.set()
        burst.join(30)
        sock.close()
        srv = ServerProcess(tmp_path).start()
        got = requests.get(f"{srv.url}/api/projects/{pid}/settings", timeout=10).json()
        if acked:
            last_version, last_doc = acked[-1]
            assert got["version"] in (last_version, last_version + 1), (got["version"], last_version)
            if got["version"] == last_version:
                assert got["settings"] == last_doc
        known = {p["id"] for p in requests.get(f"{srv.url}/api/projects", timeout=10).json()["projects"]}
        folders = {d.name for d in (tmp_path / "projects").iterdir() if d.is_dir()}
        assert folders == known, f"after a kill {delay} s into an upload: folders {folders - known} have no project"
        assert not list((tmp_path / "projects").rglob(".*.tmp"))
    srv.stop()
