"""Job state changes under concurrency: each is one conditional UPDATE whose rows-affected count
decides, so of ten concurrent resumes (or cancels) of one job exactly one is accepted and the job
runs once."""

from __future__ import annotations

import threading

import pytest
from server_fixtures import clip, make_app, wait_job


@pytest.fixture()
def app(tmp_path):
    app = make_app(tmp_path, START_JOBS=False)
    yield app
    app.extensions["physmotion.jobs"].stop()


def _cancelled_job(client) -> tuple[str, str]:
    pid = client.post("/api/projects", json={"detections": clip(14)}).json["id"]
    jid = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json["id"]
    assert client.post(f"/api/projects/{pid}/jobs/{jid}/cancel").status_code == 202
    return pid, jid


def _at_once(app, n: int, method: str, url: str) -> list[int]:
    """n threads send the same request at the same moment; their status codes."""
    barrier, codes = threading.Barrier(n), []

    def one():
        client = app.test_client()
        barrier.wait()
        codes.append(getattr(client, method)(url).status_code)

    threads = [threading.Thread(target=one) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    return sorted(codes)


def _events(app, jid: str) -> list[dict]:
    """The job's events as logged (read from the database: a stream of a queued job would wait)."""
    import json

    from physmotion.server import db

    conn = db.connect(app.config["DATABASE"])
    try:
        rows = conn.execute("SELECT type, data FROM events WHERE job_id=? ORDER BY id", (jid,)).fetchall()
    finally:
        conn.close()
    return [{"event": r["type"], "data": json.loads(r["data"])} for r in rows]


def test_ten_concurrent_resumes_queue_the_job_once_and_it_runs_once(app):
    client = app.test_client()
    pid, jid = _cancelled_job(client)
    assert _at_once(app, 10, "post", f"/api/projects/{pid}/jobs/{jid}/resume") == [202] + [409] * 9
    queued = [e for e in _events(app, jid) if e["event"] == "queued" and e["data"].get("resumed")]
    assert len(queued) == 1
    app.extensions["physmotion.jobs"].start()
    assert wait_job(client, pid, jid)["state"] == "done"
    types = [e["event"] for e in _events(app, jid)]
    assert types.count("started") == 1 and types.count("done") == 1


def test_concurrent_cancels_of_a_queued_job_log_one_cancelled_event(app):
    client = app.test_client()
    pid = client.post("/api/projects", json={"detections": clip(14)}).json["id"]
    jid = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json["id"]
    assert _at_once(app, 10, "post", f"/api/projects/{pid}/jobs/{jid}/cancel") == [202] + [409] * 9
    assert [e["event"] for e in _events(app, jid)] == ["queued", "cancelled"]


def test_a_job_cancelled_after_it_was_read_from_the_queue_does_not_start(app):
    """The runner takes a job with UPDATE ... WHERE state='queued': a cancel in between wins."""
    from physmotion.server import db

    client = app.test_client()
    pid, jid = _cancelled_job(client)
    conn = db.connect(app.config["DATABASE"])
    try:
        assert not db.transition(conn, jid, ("queued",), {"state": "running"})
        assert conn.execute("SELECT state FROM jobs WHERE id=?", (jid,)).fetchone()["state"] == "cancelled"
    finally:
        conn.close()
