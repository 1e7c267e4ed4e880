"""Gaps, pieces and the trim through the service: a project whose detections lose the person for a
long stretch is reconstructed in pieces (the window plan, the windows, the tracks' runs, frames in
the gap, replay), a trim range in the settings restricts the kinematic and physics jobs, bad trims
are refused naming the field."""

from __future__ import annotations

import numpy as np
import pytest
from server_fixtures import TINY, clip, module_app, wait_job

GAP = range(14, 24)


app, client = module_app("gaps")


def _put_settings(client, pid, doc):
    v = client.get(f"/api/projects/{pid}/settings").json["version"]
    return client.put(f"/api/projects/{pid}/settings", json=doc, headers={"If-Match": f'"{v}"'})


@pytest.fixture(scope="module")
def pieces(client):
    """A 38-frame walk with no person in frames 14-23 and max_gap_s 0.2 s: two pieces, reconstructed."""
    doc = clip(38)
    for t in GAP:
        for kp in doc["frames"][t]["keypoints"]:
            kp[2] = 0.0
    pid = client.post("/api/projects", json={"name": "gap", "detections": doc}).json["id"]
    assert _put_settings(client, pid, {**TINY, "max_gap_s": 0.2}).status_code == 200
    kin = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json["id"]
    jid = client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics"}).json["id"]
    assert wait_job(client, pid, kin)["state"] == "done"
    job = wait_job(client, pid, jid, timeout=300)
    assert job["state"] == "done", job
    return pid, jid


def test_a_project_in_pieces(client, pieces):
    pid, jid = pieces
    job = client.get(f"/api/projects/{pid}/jobs/{jid}").json
    plan = [(w["start"], w["end"]) for w in job["plan"]]
    assert plan == [(0, 8), (5, 13), (10, 14), (24, 32), (29, 37), (34, 38)]
    windows = client.get(f"/api/projects/{pid}/jobs/{jid}/windows").json["windows"]
    assert [(w["start"], w["end"]) for w in windows] == plan and [w["window"] for w in windows] == list(range(6))
    result = client.get(f"/api/projects/{pid}/result").json
    assert result["coverage"]["pieces"] == [{"first": 0, "last": 13}, {"first": 24, "last": 37}]
    tracks = client.get(f"/api/projects/{pid}/tracks").json["tracks"]
    for name in ("kinematic", "physics"):
        assert tracks[name]["runs"] == [[0, 13], [24, 37]] and tracks[name]["n_frames"] == 28
    f = client.get(f"/api/projects/{pid}/frames/30").json
    k = result["tracks"]["physics"]["frames"].index(30)
    assert np.allclose(f["tracks"]["physics"]["joints_world"], result["tracks"]["physics"]["joints_world"][k])
    assert client.get(f"/api/projects/{pid}/frames/18").json["tracks"] == {}  # in the gap: no track there
    r = client.post(f"/api/projects/{pid}/replay")
    assert r.status_code == 200, r.json
    assert client.get(f"/api/projects/{pid}/tracks").json["tracks"]["replay"]["runs"] == [[0, 13], [24, 37]]
    assert client.get(f"/api/projects/{pid}/export?format=glb").status_code == 200


def test_trim_in_the_settings(client):
    pid = client.post("/api/projects", json={"name": "trim", "detections": clip(14)}).json["id"]
    r = _put_settings(client, pid, {**TINY, "trim": [9, 3]})
    assert r.status_code == 422 and r.json["error"]["field"] == "trim"
    r = _put_settings(client, pid, {**TINY, "trim": [2, 30]})
    assert r.status_code == 200  # the settings do not know the frame count; the job start does
    r = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"})
    assert r.status_code == 422 and r.json["error"]["field"] == "trim" and "13" in r.json["error"]["message"]
    assert _put_settings(client, pid, {**TINY, "trim": [2, 11]}).status_code == 200
    jid = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json["id"]
    assert wait_job(client, pid, jid)["state"] == "done"
    res = client.get(f"/api/projects/{pid}/result").json
    assert res["coverage"]["trim"] == [2, 11] and res["tracks"]["kinematic"]["frames"] == list(range(2, 12))
    phys = client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics"}).json
    assert phys["plan"][0]["start"] == 2 and phys["plan"][-1]["end"] == 12
    assert wait_job(client, pid, phys["id"])["state"] == "done"
    assert client.get(f"/api/projects/{pid}/result").json["tracks"]["physics"]["frames"] == list(range(2, 12))
