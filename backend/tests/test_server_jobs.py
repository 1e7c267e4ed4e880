"""Jobs through the flask test client: kinematic and physics jobs, the event stream and its
resumption with Last-Event-ID, finished windows as binary arrays, tracks, frames, replay under an
edited scene, re-optimizing a frame range, cancel and resume, queueing, export, detection."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from server_fixtures import SAMPLE_VIDEO, clip, module_app, parse_sse, wait_job

from physmotion.server.pipeline import ReconstructionCache, cache_key

app, client = module_app("jobs")


@pytest.fixture(scope="module")
def project(client):
    """A project with a finished kinematic and physics job; (pid, physics job id, its events)."""
    pid = client.post("/api/projects", json={"name": "walk", "detections": clip(14)}).json["id"]
    kin = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json["id"]
    jid = client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics"}).json["id"]
    assert client.get(f"/api/projects/{pid}/jobs/{jid}").json["state"] in ("queued", "running")
    events = parse_sse(client.get(f"/api/projects/{pid}/events?job={jid}").get_data(as_text=True))
    assert wait_job(client, pid, kin)["state"] == "done"
    assert wait_job(client, pid, jid)["state"] == "done", client.get(f"/api/projects/{pid}/jobs/{jid}").json
    return pid, jid, events


def get_array(client, ref: dict) -> np.ndarray:
    r = client.get(ref["href"])
    assert r.status_code == 200 and r.mimetype == "application/octet-stream"
    assert r.headers["X-Array-Shape"] == ",".join(map(str, ref["shape"]))
    return np.frombuffer(r.data, dtype="<f4").reshape(ref["shape"])


def test_stream_of_a_physics_job(project):
    pid, jid, events = project
    ids = [e["id"] for e in events]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    types = [e["event"] for e in events]
    assert types[0] == "queued" and types[1] == "started" and types[-1] == "done"
    windows = [e["data"] for e in events if e["event"] == "window"]
    assert [w["window"] for w in windows] == [0, 1, 2] and windows[0]["n_windows"] == 3
    prog = [e["data"] for e in events if e["event"] == "progress"]
    assert {"window", "iteration", "best_loss", "evaluations", "eta_s"} <= set(prog[0])
    assert all(e["data"]["job_id"] == jid for e in events)


def test_stream_resumes_after_last_event_id(client, project):
    pid, jid, events = project
    k = len(events) // 2
    rest = parse_sse(
        client.get(f"/api/projects/{pid}/events?job={jid}", headers={"Last-Event-ID": str(events[k]["id"])}).get_data(
            as_text=True
        )
    )
    assert [e["id"] for e in rest] == [e["id"] for e in events[k + 1 :]]
    assert (
        parse_sse(client.get(f"/api/projects/{pid}/events?job={jid}&after={events[-1]['id']}").get_data(as_text=True))
        == []
    )
    r = client.get(f"/api/projects/{pid}/events?job={jid}", headers={"Last-Event-ID": "abc"})
    assert r.status_code == 400 and r.json["error"]["code"] == "bad_event_id"


def test_window_arrays_match_the_physics_track(client, project):
    pid, jid, events = project
    track = client.get(f"/api/projects/{pid}/result").json["tracks"]["physics"]
    joints = np.asarray(track["joints_world"])
    for ev in (e["data"] for e in events if e["event"] == "window"):
        a = get_array(client, ev["arrays"]["joints_world"])
        f0, f1 = ev["frames"]
        assert np.allclose(a, joints[f0 : f1 + 1], atol=1e-4)
        assert get_array(client, ev["arrays"]["base_quat"]).shape == (f1 - f0 + 1, 4)
    listed = client.get(f"/api/projects/{pid}/jobs/{jid}/windows").json["windows"]
    assert [w["start"] for w in listed] == [0, 5, 10]
    w = client.get(f"/api/projects/{pid}/jobs/{jid}/windows/5").json
    assert w["frames"] == list(range(6, 11)) and len(w["contacts"]) == 5 and "com" in w["terms"]
    assert client.get(f"/api/projects/{pid}/jobs/{jid}/windows/4").status_code == 404
    assert client.get(f"/api/projects/{pid}/jobs/{jid}/windows/5/states.bin").status_code == 404


def test_tracks_frames_metrics_body(client, project):
    pid, _, _ = project
    tracks = client.get(f"/api/projects/{pid}/tracks").json["tracks"]
    assert {"kinematic", "physics"} <= set(tracks)
    result = client.get(f"/api/projects/{pid}/result").json
    for name in ("kinematic", "physics"):
        a = get_array(client, tracks[name]["arrays"]["joints_cam"])
        assert np.allclose(a, result["tracks"][name]["joints_cam"], atol=1e-4)
    f = client.get(f"/api/projects/{pid}/frames/7").json
    assert f["frame"] == 7 and len(f["detections"]) == 26
    phys = f["tracks"]["physics"]
    assert len(phys["reprojected"]) == len(result["joint_names"]) and isinstance(phys["contacts"], list)
    assert np.allclose(phys["joints_world"], result["tracks"]["physics"]["joints_world"][7])
    assert "physics" in client.get(f"/api/projects/{pid}/metrics").json
    assert client.get(f"/api/projects/{pid}/body_description").json["links"][0]["name"] == "pelvis"
    kin = client.get(f"/api/projects/{pid}/result?source=kinematic").json
    assert "physics" not in kin["tracks"]
    summary = client.get(f"/api/projects/{pid}/result?summary=1").json  # what the studio reads
    assert summary["camera"] == result["camera"] and summary["windows"] == result["windows"]
    phys = summary["tracks"]["physics"]
    assert set(phys) == {"frames", "contacts", "n_frames"} and phys["n_frames"] == len(
        result["tracks"]["physics"]["joints_world"]
    )
    assert phys["contacts"] == result["tracks"]["physics"]["contacts"]


@pytest.mark.parametrize(
    "fmt,magic", [("bvh", b"HIERARCHY"), ("glb", b"glTF"), ("csv", b"frame,time_s"), ("json", b"{")]
)
def test_export_over_http(client, project, fmt, magic):
    pid, _, _ = project
    r = client.get(f"/api/projects/{pid}/export?format={fmt}")
    assert r.status_code == 200 and r.data.startswith(magic)
    assert f"motion.{fmt}" in r.headers["Content-Disposition"]
    assert client.get(f"/api/projects/{pid}/export?format={fmt}&track=kinematic").status_code == 200


def test_replay_reproduces_the_track_and_follows_scene_edits(client, project):
    pid, _, _ = project
    r = client.post(f"/api/projects/{pid}/replay")
    assert r.status_code == 200, r.json
    same = get_array(client, r.json["arrays"]["joints_world"])
    phys = np.asarray(client.get(f"/api/projects/{pid}/result").json["tracks"]["physics"]["joints_world"])
    assert np.allclose(same, phys, atol=1e-4)  # the stored controls under the same scene: the same motion
    assert r.json["simulate_s"] < 5.0
    version = client.get(f"/api/projects/{pid}/scene").json["version"]
    edit = {"ground": {"height_m": -0.1}}
    assert client.put(f"/api/projects/{pid}/scene", json=edit, headers={"If-Match": f'"{version}"'}).status_code == 200
    moved = client.post(f"/api/projects/{pid}/replay").json
    assert moved["versions"]["scene"] == version + 1
    low = get_array(client, moved["arrays"]["joints_world"])
    assert not np.allclose(low, phys, atol=1e-3)
    assert client.get(f"/api/projects/{pid}/frames/3").json["tracks"]["replay"]["joints_world"] is not None
    client.put(f"/api/projects/{pid}/scene", json={}, headers={"If-Match": f'"{version + 1}"'})


def test_reoptimizing_a_range_keeps_the_windows_outside_it(client, project):
    pid, jid, _ = project
    before = client.get(f"/api/projects/{pid}/result").json
    r = client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics", "frames": [6, 9]})
    assert r.status_code == 202 and r.json["frames"] == [6, 9]
    rid = r.json["id"]
    assert wait_job(client, pid, rid)["state"] == "done"
    assert [w["start"] for w in client.get(f"/api/projects/{pid}/jobs/{rid}/windows").json["windows"]] == [5]
    after = client.get(f"/api/projects/{pid}/result").json
    assert client.get(f"/api/projects/{pid}").json["physics_job"] == rid
    b, a = before["windows"], after["windows"]
    assert [w["start"] for w in a] == [w["start"] for w in b]
    assert a[0]["params"] == b[0]["params"] and a[2]["params"] == b[2]["params"]
    pa, pb = (
        np.asarray(after["tracks"]["physics"]["joints_world"]),
        np.asarray(before["tracks"]["physics"]["joints_world"]),
    )
    assert np.allclose(pa[:6], pb[:6], atol=1e-5)  # frames before the range: the same simulation
    # make this project's current physics job the full one again for the other tests
    from physmotion.server import db as sdb

    with client.application.app_context():
        sdb.get_db().execute("UPDATE projects SET physics_job=? WHERE id=?", (jid, pid))


@pytest.mark.slow
def test_cancel_then_resume_a_physics_job(client, app):
    pid = client.post("/api/projects", json={"detections": clip(14)}).json["id"]
    v = client.get(f"/api/projects/{pid}/settings").json["version"]
    slow = {"budget": "fast", "window_frames": 8, "overlap_frames": 3, "popsize": 6, "iterations": 12}
    client.put(f"/api/projects/{pid}/settings", json=slow, headers={"If-Match": f'"{v}"'})
    jid = client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics"}).json["id"]
    second = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json["id"]
    cancelled = False
    stream = client.get(f"/api/projects/{pid}/events?job={jid}", buffered=False)
    for chunk in stream.response:
        if b"event: window" in chunk and not cancelled:
            assert client.get(f"/api/projects/{pid}/jobs/{second}").json["state"] == "queued"  # one running per project
            assert client.post(f"/api/projects/{pid}/jobs/{jid}/cancel").status_code == 202
            cancelled = True
    stream.close()
    job = wait_job(client, pid, jid)
    assert job["state"] == "cancelled" and 1 <= job["windows_finished"] < 3
    kept = [w["start"] for w in client.get(f"/api/projects/{pid}/jobs/{jid}/windows").json["windows"]]
    assert client.post(f"/api/projects/{pid}/jobs/{jid}/cancel").status_code == 409
    assert client.post(f"/api/projects/{pid}/jobs/{jid}/resume").status_code == 202
    assert wait_job(client, pid, jid)["state"] == "done"
    assert wait_job(client, pid, second)["state"] == "done"
    starts = [w["start"] for w in client.get(f"/api/projects/{pid}/jobs/{jid}/windows").json["windows"]]
    assert starts[: len(kept)] == kept and starts == [0, 5, 10]
    assert client.post(f"/api/projects/{pid}/jobs/{jid}/resume").status_code == 409


def test_detect_job_on_an_uploaded_video(client):
    r = client.post(
        "/api/projects", data={"video": (open(SAMPLE_VIDEO, "rb"), "sample.mp4")}, content_type="multipart/form-data"
    )
    pid = r.json["id"]
    assert client.get(f"/api/projects/{pid}/frames/0").status_code == 404
    jid = client.post(f"/api/projects/{pid}/jobs", json={"kind": "detect"}).json["id"]
    job = wait_job(client, pid, jid, timeout=180)
    assert job["state"] == "done", job
    det = client.get(f"/api/projects/{pid}/detections").json
    assert det["schema"] == "physmotion.detections/1" and len(det["frames"]) == 4
    assert client.get(f"/api/projects/{pid}").json["has_detections"]


def test_controls_that_no_longer_fit_the_settings_fail_clearly(client, project):
    pid, _, _ = project
    v = client.get(f"/api/projects/{pid}/settings").json
    changed = {**v["settings"], "window_frames": 10}
    ver = v["version"]
    assert (
        client.put(f"/api/projects/{pid}/settings", json=changed, headers={"If-Match": f'"{ver}"'}).status_code == 200
    )
    r = client.post(f"/api/projects/{pid}/replay")
    assert r.status_code == 409 and "re-optimize" in r.json["error"]["message"]
    jid = client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics", "frames": [6, 9]}).json["id"]
    job = wait_job(client, pid, jid)
    assert job["state"] == "failed" and "re-optimize" in job["error"]
    events = parse_sse(client.get(f"/api/projects/{pid}/events?job={jid}").get_data(as_text=True))
    assert events[-1]["event"] == "failed" and events[-1]["data"]["error"] == job["error"]
    client.put(f"/api/projects/{pid}/settings", json=v["settings"], headers={"If-Match": f'"{ver + 1}"'})


def test_the_kinematic_reconstruction_survives_a_restart_on_disk(app, project):
    pid, _, _ = project
    det_path = Path(app.config["DATA_DIR"]) / "projects" / pid / "detections.json"
    cached = app.extensions["physmotion.jobs"].cache.get(pid, det_path)
    fresh = ReconstructionCache()  # a new server process has an empty memory cache
    rec = fresh._load(det_path, cache_key(det_path, None))
    assert rec is not None and np.array_equal(rec.prob.root_pos, cached.prob.root_pos)
    assert fresh._load(det_path, "0:other detections") is None
    pickled = det_path.with_name(ReconstructionCache.FILE)
    good = pickled.read_bytes()
    pickled.write_bytes(good[: len(good) // 2])  # truncated: rebuilt, not an error
    assert fresh._load(det_path, "any") is None
    pickled.write_bytes(good)


def test_a_known_ground_reaches_the_kinematic_stage(client):
    from physmotion.bench.synth import make_clip

    det, gt = make_clip("walk", max_frames=14)
    pid = client.post("/api/projects", json={"detections": det}).json["id"]
    ground = {"normal": [float(v) for v in gt["ground"]["normal"]], "point": [float(v) for v in gt["ground"]["point"]]}
    assert client.put(f"/api/projects/{pid}/ground", json=ground, headers={"If-Match": '"0"'}).status_code == 200
    jid = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json["id"]
    assert wait_job(client, pid, jid)["state"] == "done"
    got = client.get(f"/api/projects/{pid}/result").json["ground"]
    n = np.asarray(ground["normal"]) / np.linalg.norm(ground["normal"])
    assert np.allclose(got["normal"], n, atol=1e-4)


def test_a_window_handed_over_again_is_rewritten_and_sent_again_as_revised(client, project, monkeypatch):
    """When the engine re-optimizes a window from the kinematic state at its start (reanchor retry),
    the window before it hands over again: its file is rewritten with the new handover and its
    event sent again with revised: true (docs/user/service.md, "Restart and resume")."""
    import dataclasses
    import json

    from physmotion.server import pipeline

    pid, _, _ = project
    real, jump = pipeline.optimize, {"frame": 5, "com_m": 0.4, "root_deg": 12.0}

    def optimize(rec, cfg, *, on_window, **kw):
        seen = []

        def engine_like(w):
            if len(seen) == 1:  # the second window was retried: the first hands over the kinematic state
                seen[0].handover = dataclasses.replace(seen[0].handover, reanchored=jump)
                on_window(seen[0])
            seen.append(w)
            on_window(w)

        return real(rec, cfg, on_window=engine_like, **kw)

    monkeypatch.setattr(pipeline, "optimize", optimize)
    jid = client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics"}).json["id"]
    assert wait_job(client, pid, jid)["state"] == "done"
    events = parse_sse(client.get(f"/api/projects/{pid}/events?job={jid}").get_data(as_text=True))
    sent = [(e["data"]["window"], e["data"]["revised"]) for e in events if e["event"] == "window"]
    assert sent == [(0, False), (0, True), (1, False), (2, False)]
    stored = json.loads(
        (
            Path(client.application.config["DATA_DIR"]) / "projects" / pid / "jobs" / jid / "windows" / "w00000.json"
        ).read_text()
    )
    assert stored["handover"]["reanchored"] == jump
    assert [w["window"] for w in client.get(f"/api/projects/{pid}/jobs/{jid}/windows").json["windows"]] == [0, 1, 2]
