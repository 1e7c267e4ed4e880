"""HTTP API without running jobs: projects, uploads, documents and their versions, bad input,
path traversal, cross-project access, CORS, the OpenAPI document against the routes."""

from __future__ import annotations

import io
import json
import re
import struct

import pytest
from server_fixtures import SAMPLE_VIDEO, clip, make_app

BAD_IDS = ["..", "..%2F..%2Fetc", "%2e%2e", "0" * 31, "g" * 32, "ABCDEF" + "0" * 26, "1;DROP TABLE projects"]


@pytest.fixture(scope="module")
def detections():
    return clip(14)


@pytest.fixture()
def app(tmp_path):
    app = make_app(tmp_path, START_JOBS=False)
    yield app
    app.extensions["physmotion.jobs"].stop()


@pytest.fixture()
def client(app):
    return app.test_client()


@pytest.fixture()
def pid(client, detections):
    r = client.post("/api/projects", json={"name": "walk", "detections": detections})
    assert r.status_code == 201, r.json
    return r.json["id"]


def assert_error(r, status: int, code: str | None = None, field: str | None = None):
    assert r.status_code == status, (r.status_code, r.get_data(as_text=True)[:300])
    err = r.json["error"]
    assert set(err) == {"code", "message", "field"} and err["message"]
    if code:
        assert err["code"] == code, err
    if field:
        assert err["field"] == field, err
    return err


# --- projects --------------------------------------------------------------------------------------
def test_project_lifecycle(client, pid, app):
    assert [p["id"] for p in client.get("/api/projects").json["projects"]] == [pid]
    p = client.get(f"/api/projects/{pid}").json
    assert p["name"] == "walk" and p["source"] == "detections" and p["has_detections"] and p["video"] is None
    assert client.patch(f"/api/projects/{pid}", json={"name": "renamed"}).json["name"] == "renamed"
    assert client.get(f"/api/projects/{pid}/detections").json["schema"] == "physmotion.detections/1"
    assert client.delete(f"/api/projects/{pid}").status_code == 204
    assert_error(client.get(f"/api/projects/{pid}"), 404, "not_found")
    assert not list(
        (app.config["DATA_DIR"] and __import__("pathlib").Path(app.config["DATA_DIR"]) / "projects").glob("*")
    )


def test_create_from_uploaded_detections_file(client, detections):
    data = {"detections": (io.BytesIO(json.dumps(detections).encode()), "walk.json"), "name": "upload"}
    r = client.post("/api/projects", data=data, content_type="multipart/form-data")
    assert r.status_code == 201 and r.json["name"] == "upload" and r.json["has_detections"]


def test_create_from_video_and_range_requests(client):
    data = {"video": (open(SAMPLE_VIDEO, "rb"), "../../evil name.mp4")}
    r = client.post("/api/projects", data=data, content_type="multipart/form-data")
    assert r.status_code == 201, r.json
    p = r.json
    assert p["source"] == "video" and p["video"]["frame_count"] > 10 and p["video"]["width"] > 0
    stored = list((__import__("pathlib").Path(client.application.config["DATA_DIR"]) / "projects" / p["id"]).iterdir())
    assert [f.name for f in stored] == ["video.mp4"]  # generated name, nothing from the upload's name
    size = SAMPLE_VIDEO.stat().st_size
    full = client.get(f"/api/projects/{p['id']}/video")
    assert full.status_code == 200 and len(full.data) == size and full.headers["Accept-Ranges"] == "bytes"
    part = client.get(f"/api/projects/{p['id']}/video", headers={"Range": "bytes=100-199"})
    assert part.status_code == 206 and part.data == SAMPLE_VIDEO.read_bytes()[100:200]
    assert part.headers["Content-Range"] == f"bytes 100-199/{size}"
    img = client.get(f"/api/projects/{p['id']}/frames/3/image.png?max_side=320")
    assert img.status_code == 200 and img.data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", img.data[16:24])
    assert max(w, h) == 320 and abs(w / h - p["video"]["width"] / p["video"]["height"]) < 0.02
    n = p["video"]["frame_count"]
    assert_error(client.get(f"/api/projects/{p['id']}/frames/{n}/image.png"), 404, "out_of_range")
    assert_error(client.get(f"/api/projects/{p['id']}/frames/0/image.png?max_side=big"), 400, "invalid", "max_side")


@pytest.mark.parametrize(
    "content,name",
    [
        (b"hello, this is text" * 10, "clip.mp4"),
        (b"\x00\x00\x00\x18ftypmp42garbage" * 4, "x.mp4"),
        (b"\x89PNG\r\n\x1a\n" + b"\0" * 64, "video.webm"),
    ],
)
def test_a_file_that_is_not_a_video_is_refused_and_nothing_is_stored(client, content, name):
    r = client.post("/api/projects", data={"video": (io.BytesIO(content), name)}, content_type="multipart/form-data")
    assert_error(r, 415, "not_a_video")
    assert client.get("/api/projects").json["projects"] == []
    assert not list((__import__("pathlib").Path(client.application.config["DATA_DIR"]) / "projects").glob("*"))


def test_oversized_upload_is_413(tmp_path):
    app = make_app(tmp_path, START_JOBS=False, MAX_CONTENT_LENGTH=1000)
    r = app.test_client().post(
        "/api/projects", data={"video": (io.BytesIO(b"\0" * 5000), "big.mp4")}, content_type="multipart/form-data"
    )
    err = assert_error(r, 413, "payload_too_large")
    assert "1000 bytes" in err["message"]
    app.extensions["physmotion.jobs"].stop()


def test_bad_create_requests(client, detections):
    assert_error(client.post("/api/projects", data="{nope", content_type="application/json"), 400, "malformed_json")
    assert_error(client.post("/api/projects", data="[1]", content_type="application/json"), 400, "malformed_json")
    assert_error(
        client.post("/api/projects", data=json.dumps({"detections": detections}), content_type="text/plain"), 415
    )
    assert_error(
        client.post("/api/projects", json={"detections": detections, "colour": "red"}), 422, "invalid", "colour"
    )
    assert_error(client.post("/api/projects", json={"name": "x"}), 422, "invalid", "detections")
    bad = {**detections, "fps": -3}
    assert_error(client.post("/api/projects", json={"detections": bad}), 422, "invalid", "fps")
    nan = json.dumps({"detections": detections}).replace('"fps": 30.0', '"fps": NaN', 1)
    assert_error(client.post("/api/projects", data=nan, content_type="application/json"), 400, "malformed_json")
    assert_error(client.post("/api/projects", json={"detections": detections, "name": ""}), 422, "invalid", "name")
    assert_error(client.post("/api/projects", data={}, content_type="multipart/form-data"), 400, "missing_file")
    assert client.get("/api/projects").json["projects"] == []


@pytest.mark.parametrize("bad", BAD_IDS)
def test_malformed_ids_and_traversal_are_404(client, pid, bad):
    for path in (
        f"/api/projects/{bad}",
        f"/api/projects/{bad}/scene",
        f"/api/projects/{bad}/video",
        f"/api/projects/{pid}/jobs/{bad}",
        f"/api/projects/{pid}/jobs/{bad}/windows/0/base_pos.bin",
        f"/api/projects/{pid}/tracks/{bad}/joints_world.bin",
        f"/api/projects/{pid}/events?job={bad}",
    ):
        r = client.get(path)
        assert r.status_code == 404, (path, r.status_code)
        assert "error" in r.json and client.application.config["DATA_DIR"] not in r.json["error"]["message"]


def test_one_projects_job_is_not_reachable_through_another(client, pid, detections):
    other = client.post("/api/projects", json={"detections": detections}).json["id"]
    jid = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json["id"]
    assert client.get(f"/api/projects/{pid}/jobs/{jid}").status_code == 200
    for path in (
        f"/api/projects/{other}/jobs/{jid}",
        f"/api/projects/{other}/jobs/{jid}/windows",
        f"/api/projects/{other}/events?job={jid}",
    ):
        assert_error(client.get(path), 404)
    assert_error(client.post(f"/api/projects/{other}/jobs/{jid}/cancel"), 404)


def test_delete_refuses_while_a_job_is_queued(client, pid):
    jid = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json["id"]
    assert_error(client.delete(f"/api/projects/{pid}"), 409, "busy")
    assert client.post(f"/api/projects/{pid}/jobs/{jid}/cancel").json["state"] == "cancelled"
    assert client.delete(f"/api/projects/{pid}").status_code == 204


def test_bad_job_requests(client, pid):
    assert_error(client.post(f"/api/projects/{pid}/jobs", json={"kind": "dance"}), 422, "invalid", "kind")
    assert_error(client.post(f"/api/projects/{pid}/jobs", json={"kind": "detect"}), 409, "no_video")
    assert_error(
        client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics", "frames": [2, 99]}), 422, "out_of_range"
    )
    assert_error(
        client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics", "frames": [3, 1]}), 422, "out_of_range"
    )
    assert_error(
        client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics", "frames": [0, 5]}), 409, "no_physics"
    )
    assert_error(
        client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics", "turbo": 1}), 422, "invalid", "turbo"
    )
    assert client.get(f"/api/projects/{pid}/jobs").json["jobs"] == []


def test_frames_out_of_range_and_missing_results(client, pid):
    assert_error(client.get(f"/api/projects/{pid}/frames/14"), 404, "out_of_range")
    assert_error(client.get(f"/api/projects/{pid}/frames/-1"), 404, "out_of_range")
    assert client.get(f"/api/projects/{pid}/frames/13").json["tracks"] == {}
    assert_error(client.get(f"/api/projects/{pid}/result"), 404, "no_result")
    assert_error(client.get(f"/api/projects/{pid}/export?format=bvh"), 404, "no_result")
    assert_error(client.get(f"/api/projects/{pid}/export?format=fbx"), 400, "invalid", "format")
    assert_error(client.post(f"/api/projects/{pid}/replay"), 409, "no_physics")
    assert client.get(f"/api/projects/{pid}/tracks").json == {"tracks": {}}


# --- scene, body, settings ---------------------------------------------------------------------------
def put(client, pid, kind, doc, version):
    headers = {} if version is None else {"If-Match": f'"{version}"'}
    return client.put(f"/api/projects/{pid}/{kind}", json=doc, headers=headers)


def test_scene_versions_and_conflicts(client, pid):
    r = client.get(f"/api/projects/{pid}/scene")
    assert r.json == {"version": 0, "scene": {}} and r.headers["ETag"] == '"0"'
    scene = {
        "ground": {"height_m": 0.05, "lateral_friction": 0.5, "contact_stiffness": 3e4, "contact_damping": 300},
        "obstacles": [{"type": "box", "center_m": [1, 0.2, 0], "half_extents_m": [0.3, 0.2, 0.3]}],
    }
    r = put(client, pid, "scene", scene, 0)
    assert r.status_code == 200 and r.json["version"] == 1 and r.headers["ETag"] == '"1"'
    err = assert_error(put(client, pid, "scene", {"ground": {"height_m": 0.1}}, 0), 409, "version_conflict")
    assert 'If-Match: "1"' in err["message"]
    assert_error(put(client, pid, "scene", {}, None), 428, "version_required")
    assert client.get(f"/api/projects/{pid}/scene").json == {"version": 1, "scene": scene}
    assert client.get(f"/api/projects/{pid}").json["versions"]["scene"] == 1


@pytest.mark.parametrize(
    "scene,field",
    [
        ({"ground": {"lateral_friction": -0.1}}, "ground.lateral_friction"),
        ({"ground": {"restitution": 2}}, "ground.restitution"),
        ({"ground": {"tilt_deg": [0, 90]}}, "ground.tilt_deg[1]"),
        ({"ground": {"contact_stiffness": 0}}, "ground.contact_stiffness"),
        ({"ground": {"bounciness": 1}}, "ground"),
        (
            {"obstacles": [{"type": "box", "center_m": [0, 0, 0], "half_extents_m": [0, 1, 1]}]},
            "obstacles[0].half_extents_m[0]",
        ),
        ({"obstacles": [{"type": "sphere", "center_m": [0, 0, 0], "half_extents_m": [1, 1, 1]}]}, "obstacles[0].type"),
        ({"gravity_mps2": -9.8}, "gravity_mps2"),
    ],
)
def test_physically_impossible_scenes_are_422_and_store_nothing(client, pid, scene, field):
    err = assert_error(put(client, pid, "scene", scene, 0), 422, "invalid")
    assert err["field"] == field and field.split(".")[0].split("[")[0] in err["message"]
    assert client.get(f"/api/projects/{pid}/scene").json["version"] == 0


def test_nan_in_a_document_is_refused(client, pid):
    r = client.put(
        f"/api/projects/{pid}/scene",
        data='{"ground": {"height_m": NaN}}',
        content_type="application/json",
        headers={"If-Match": '"0"'},
    )
    assert_error(r, 400, "malformed_json")


def test_known_ground(client, pid):
    assert client.get(f"/api/projects/{pid}/ground").json == {"version": 0, "ground": {}}
    err = assert_error(
        put(client, pid, "ground", {"normal": [0, 0, 0], "point": [0, 1.5, 4]}, 0), 422, "invalid", "ground.normal"
    )
    assert "zero length" in err["message"]
    assert_error(put(client, pid, "ground", {"normal": [0, -1], "point": [0, 1.5, 4]}, 0), 422, "invalid")
    assert_error(put(client, pid, "ground", {"normal": [0, -1, 0]}, 0), 422, "invalid")
    assert client.get(f"/api/projects/{pid}/ground").json["version"] == 0
    ground = {"normal": [0, -0.98, -0.2], "point": [0, 1.5, 4]}
    assert put(client, pid, "ground", ground, 0).json == {"version": 1, "ground": ground}
    assert put(client, pid, "ground", {}, 1).json["version"] == 2  # back to estimated


def test_body_and_settings(client, pid):
    assert client.get(f"/api/projects/{pid}/body").json == {"version": 0, "body": {"height_m": None, "mass_kg": None}}
    assert put(client, pid, "body", {"height_m": 1.8, "mass_kg": 80}, 0).json["version"] == 1
    assert_error(put(client, pid, "body", {"height_m": 0.1}, 1), 422, "invalid", "height_m")
    assert_error(put(client, pid, "body", {"weight": 80}, 1), 422, "invalid")
    s = client.get(f"/api/projects/{pid}/settings").json
    assert s["version"] == 1 and s["settings"]["window_frames"] == 8
    new = {"budget": "default", "window_frames": 12, "overlap_frames": 4, "weights": {"com": 20, "tv": 0}}
    assert put(client, pid, "settings", new, 1).json["version"] == 2
    assert_error(put(client, pid, "settings", {"weights": {"happiness": 1}}, 2), 422, "invalid", "weights.happiness")
    assert_error(put(client, pid, "settings", {"window_frames": 8, "overlap_frames": 7}, 2), 422, "invalid")
    assert_error(put(client, pid, "settings", {"budget": "infinite"}, 2), 422, "invalid", "budget")
    assert_error(put(client, pid, "settings", {"popsize": 1.5}, 2), 422, "invalid", "popsize")
    assert client.get(f"/api/projects/{pid}/settings").json["settings"] == new


# --- cross-cutting -------------------------------------------------------------------------------------
def test_cors_is_off_unless_configured(client, pid, tmp_path):
    r = client.get("/api/projects", headers={"Origin": "http://evil.example"})
    assert "Access-Control-Allow-Origin" not in r.headers
    app = make_app(tmp_path / "cors", START_JOBS=False, CORS_ORIGINS=("http://localhost:5173",))
    c = app.test_client()
    assert (
        c.get("/api/projects", headers={"Origin": "http://localhost:5173"}).headers["Access-Control-Allow-Origin"]
        == "http://localhost:5173"
    )
    assert (
        "Access-Control-Allow-Origin" not in c.get("/api/projects", headers={"Origin": "http://evil.example"}).headers
    )
    app.extensions["physmotion.jobs"].stop()


def test_unknown_route_and_method_are_json(client, pid):
    assert_error(client.get("/api/nothing"), 404, "not_found")
    assert_error(client.put("/api/projects"), 405, "method_not_allowed")


def test_openapi_document_matches_the_routes(app, client):
    doc = client.get("/api/openapi.json").json
    assert doc["openapi"].startswith("3.")
    documented = {(m.upper(), p) for p, ops in doc["paths"].items() for m in ops}
    routed = set()
    for rule in app.url_map.iter_rules():
        if not rule.rule.startswith("/api/"):
            continue
        path = re.sub(r"<(?:[^:>]+:)?([^>]+)>", r"{\1}", rule.rule)
        routed |= {(m, path) for m in rule.methods - {"HEAD", "OPTIONS"}}
    assert documented == routed, {"undocumented": routed - documented, "not routed": documented - routed}
    for p, ops in doc["paths"].items():
        names = set(re.findall(r"{(\w+)}", p))
        for op in ops.values():
            assert names == {q["name"] for q in op["parameters"] if q["in"] == "path"}
            assert any(s.startswith("2") for s in op["responses"])


def test_health(client):
    import physmotion

    body = client.get("/api/health").json
    assert body["status"] == "ok" and body["version"] == physmotion.__version__


def test_serve_binds_loopback_by_default():
    from physmotion.cli import build_parser

    args = build_parser("serve").parse_args(["serve"])
    assert args.host == "127.0.0.1" and args.port == 8000


def test_the_built_studio_is_served(tmp_path):
    studio = tmp_path / "dist"
    (studio / "assets").mkdir(parents=True)
    (studio / "index.html").write_text("<!doctype html><title>studio</title>")
    (studio / "assets" / "app.js").write_text("console.log(1)")
    (tmp_path / "secret.txt").write_text("do not serve")
    app = make_app(tmp_path / "data", START_JOBS=False, STUDIO_DIR=str(studio))
    c = app.test_client()
    assert b"studio" in c.get("/").data
    assert c.get("/assets/app.js").data == b"console.log(1)"
    assert b"studio" in c.get("/project/abc").data  # client-side routes get the app
    assert b"do not serve" not in c.get("/../secret.txt").data
    assert b"do not serve" not in c.get("/%2e%2e/secret.txt").data
    assert_error(c.get("/api/nothing"), 404, "not_found")
    app.extensions["physmotion.jobs"].stop()


# --- what the studio needs --------------------------------------------------------------------------
def test_create_from_the_built_in_sample(client):
    r = client.post("/api/projects", json={"sample": "pose2sim"})
    assert r.status_code == 201, r.json
    p = r.json
    assert p["source"] == "video" and p["video"]["frame_count"] > 10 and p["name"].startswith("Pose2Sim")
    assert client.get(f"/api/projects/{p['id']}/video").data == SAMPLE_VIDEO.read_bytes()
    assert client.post("/api/projects", json={"sample": "pose2sim", "name": "mine"}).json["name"] == "mine"
    assert_error(client.post("/api/projects", json={"sample": "../etc/passwd"}), 422, "invalid", "sample")
    assert_error(client.post("/api/projects", json={"sample": "pose2sim", "detections": {}}), 422, "invalid", "sample")
    assert len(client.get("/api/projects").json["projects"]) == 2


def test_physics_job_lists_its_window_plan_and_result_summary_leaves_out_arrays(client, pid):
    from server_fixtures import TINY

    from physmotion.physics.optimize import plan_windows
    from physmotion.server import pipeline

    r = client.post(f"/api/projects/{pid}/jobs", json={"kind": "physics"})
    assert r.status_code == 202, r.json
    plan = r.json["plan"]
    expected = plan_windows(14, pipeline.optimize_config(TINY))
    assert [(w["start"], w["end"], w["keep_end"]) for w in plan] == expected
    assert [w["window"] for w in plan] == list(range(len(expected)))
    assert "plan" not in client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json
