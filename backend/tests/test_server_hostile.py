"""Bad input, as a hostile but fair client sends it: every case answers a 4xx JSON error
{"error": {"code", "message", "field"}} that says what is wrong, never a 500, tells no server
path, and writes nothing. Also: bodies read with limits, detections checked by the engine's own
rules at upload, sane ground planes, error messages that name routes that exist, the studio route
that tells nothing about files outside it, and the start-up sweep of what a killed upload left."""

from __future__ import annotations

import copy
import io
import json
import re
import time
from pathlib import Path

import pytest
from server_fixtures import clip, make_app

ROOT = Path(__file__).resolve().parents[2]
DEEP = 20_000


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
    return client.post("/api/projects", json={"name": "walk", "detections": detections}).json["id"]


def refused(r, status: int | tuple, app=None, code: str | None = None, field: str | None = None) -> dict:
    """A JSON error with this status that tells no server path."""
    statuses = status if isinstance(status, tuple) else (status,)
    assert r.status_code in statuses, (r.status_code, r.get_data(as_text=True)[:300])
    err = r.json["error"]
    assert set(err) == {"code", "message", "field"} and err["message"], err
    if code:
        assert err["code"] == code, err
    if field:
        assert err["field"] == field, err
    if app is not None:
        assert app.config["DATA_DIR"] not in err["message"] and str(ROOT) not in err["message"], err
    return err


def state(client, app) -> tuple:
    """What a refused request must not change: the projects, their document versions and jobs, the files."""
    projects = client.get("/api/projects").json["projects"]
    jobs = [len(client.get(f"/api/projects/{p['id']}/jobs").json["jobs"]) for p in projects]
    files = sorted(
        str(p.relative_to(app.config["DATA_DIR"])) for p in (Path(app.config["DATA_DIR"]) / "projects").rglob("*")
    )
    return [(p["id"], p["name"], p["versions"]) for p in projects], jobs, files


def nested(depth: int) -> str:
    return '{"name": ' + "[" * depth + "1" + "]" * depth + "}"


# --- nesting, types, sizes ---------------------------------------------------------------------------
def json_routes(pid: str) -> list[tuple[str, str, dict]]:
    """(method, path, headers) of every route that takes a JSON body."""
    m = {"If-Match": '"0"'}
    return [
        ("post", "/api/projects", {}),
        ("patch", f"/api/projects/{pid}", {}),
        ("post", f"/api/projects/{pid}/jobs", {}),
        ("put", f"/api/projects/{pid}/scene", m),
        ("put", f"/api/projects/{pid}/body", m),
        ("put", f"/api/projects/{pid}/settings", {"If-Match": '"1"'}),
        ("put", f"/api/projects/{pid}/ground", m),
    ]


@pytest.mark.parametrize("depth", [40, 979, 980, DEEP])
def test_deeply_nested_json_is_a_400_on_every_json_route(client, app, pid, depth):
    before = state(client, app)
    for method, path, headers in json_routes(pid):
        r = getattr(client, method)(path, data=nested(depth), content_type="application/json", headers=headers)
        err = refused(r, 400, app, "too_deep")
        assert "32 deep" in err["message"], err
    assert state(client, app) == before


def test_deeply_nested_detections_file_is_a_400(client, app):
    data = {"detections": (io.BytesIO(("[" * DEEP + "]" * DEEP).encode()), "deep.json")}
    refused(client.post("/api/projects", data=data, content_type="multipart/form-data"), 400, app, "too_deep")
    assert client.get("/api/projects").json["projects"] == []


WRONG = [[], [1, 2], {}, {"a": 1}, 1, -1, 1.5, True, None, "", "x" * 10_000, "\ud800"]


@pytest.mark.parametrize("field", ["sample", "name", "detections"])
def test_wrong_types_when_creating_a_project(client, app, field):
    for value in WRONG:
        body = {field: value} if field != "name" else {"sample": "pose2sim", "name": value}
        r = client.post("/api/projects", json=body)
        if field == "name" and value is None:
            assert r.status_code == 201  # no name: the sample's own
            client.delete(f"/api/projects/{r.json['id']}")
            continue
        refused(r, 422, app, "invalid", field)
    assert client.get("/api/projects").json["projects"] == []


def send(client, method: str, path: str, body: dict):
    """A JSON request; a PUT carries the document's current version in If-Match."""
    headers = {"If-Match": f'"{client.get(path).json["version"]}"'} if method == "put" else {}
    return getattr(client, method)(path, json=body, headers=headers)


def test_wrong_types_everywhere_else_are_4xx_and_write_nothing(client, app, pid):
    cases = [
        ("patch", "", "name"),
        ("post", "/jobs", "kind"),
        ("post", "/jobs", "frames"),
        ("put", "/scene", "ground"),
        ("put", "/scene", "obstacles"),
        ("put", "/body", "height_m"),
        ("put", "/settings", "popsize"),
        ("put", "/settings", "weights"),
        ("put", "/ground", "normal"),
        ("put", "/ground", "point"),
    ]
    for method, route, field in cases:
        for value in WRONG:
            body = {"kind": "physics", "frames": value} if field == "frames" else {field: value}
            before = state(client, app)
            r = send(client, method, f"/api/projects/{pid}{route}", body)
            assert r.status_code < 500, (method, route, body, r.get_data(as_text=True)[:300])
            if r.status_code >= 400:
                refused(r, r.status_code, app)
                assert state(client, app) == before, (method, route, body)


@pytest.mark.parametrize("raw", [str(2**64), str(2**63), "9" * 5000, "-1", "1e3", "0x10", "12a", " "])
def test_a_last_event_id_that_is_no_event_id_is_a_400_before_the_stream_starts(client, app, pid, raw):
    err = refused(client.get(f"/api/projects/{pid}/events", headers={"Last-Event-ID": raw}), 400, app, "bad_event_id")
    assert "Last-Event-ID" in err["message"]
    refused(client.get(f"/api/projects/{pid}/events?after={raw}"), 400, app, "bad_event_id")


def test_the_largest_event_id_is_accepted(client, pid):
    r = client.get(f"/api/projects/{pid}/events?after={2**63 - 1}", buffered=False)
    assert r.status_code == 200 and r.mimetype == "text/event-stream"
    r.close()


class CountingStream(io.RawIOBase):
    """A request body of `size` bytes ("[[[..."), made as it is read; counts how much the server read."""

    def __init__(self, size: int):
        self.size, self.pos, self.read_bytes = size, 0, 0

    def readable(self):
        return True

    def seekable(self):
        return True  # the test client measures the length by seeking to the end

    def seek(self, pos, whence=0):
        self.pos = self.size if whence == 2 else pos
        return self.pos

    def tell(self):
        return self.pos

    def readinto(self, b):
        n = min(len(b), self.size - self.pos)
        b[:n] = b"[" * n
        self.pos += n
        self.read_bytes += n
        return n


@pytest.mark.parametrize("path,limit_key", [("/api/projects", "DETECTIONS_MAX_BYTES"), ("/scene", "JSON_MAX_BYTES")])
def test_a_json_body_over_the_limit_is_a_413_and_is_not_read(client, app, pid, path, limit_key):
    path = path if path.startswith("/api") else f"/api/projects/{pid}{path}"
    method = client.post if path == "/api/projects" else client.put
    body = CountingStream(500 * 2**20)
    r = method(
        path, input_stream=body, content_length=body.size, content_type="application/json", headers={"If-Match": '"0"'}
    )
    err = refused(r, 413, app, "payload_too_large")
    assert f"{app.config[limit_key] / 2**20:g} MiB" in err["message"]
    assert body.read_bytes == 0


def test_a_body_without_length_is_read_only_to_the_limit(tmp_path):
    app = make_app(tmp_path, START_JOBS=False, JSON_MAX_BYTES=1000)
    client = app.test_client()
    pid = client.post("/api/projects", json={"sample": "pose2sim"}).json["id"]
    body = CountingStream(10_000_000)
    from werkzeug.test import EnvironBuilder

    env = EnvironBuilder(
        path=f"/api/projects/{pid}",
        method="PATCH",
        input_stream=body,
        content_type="application/json",
        headers={"X-Requested-With": "physmotion"},
    ).get_environ()
    env.pop("CONTENT_LENGTH", None)
    env["wsgi.input_terminated"] = True  # a chunked body, as an ASGI or HTTP/1.1 server hands it on
    r = client.open(env)
    refused(r, 413, app, "payload_too_large")
    assert body.read_bytes <= 1001 + 65536
    app.extensions["physmotion.jobs"].stop()


def test_a_chunked_body_is_a_411_that_asks_for_a_length(client, app, pid):
    r = client.patch(
        f"/api/projects/{pid}",
        data=b'{"name": "x"}',
        content_type="application/json",
        headers={"Transfer-Encoding": "chunked"},
        environ_overrides={"CONTENT_LENGTH": ""},
    )
    err = refused(r, 411, app, "length_required")
    assert "Content-Length" in err["message"]
    assert client.get(f"/api/projects/{pid}").json["name"] == "walk"


# --- detections at upload: the engine's own checks ---------------------------------------------------
def bad_detections(detections: dict, how: str) -> dict:
    d = copy.deepcopy(detections)
    f0 = d["frames"][0]
    if how == "negative score":
        f0["keypoints"][3][2] = -0.5
    elif how == "score above 1":
        f0["keypoints"][3][2] = 7
    elif how == "layout mismatch":
        d["layout"] = "coco17"  # the keypoints are halpe26's 26
    elif how == "missing keypoint":
        f0["keypoints"] = f0["keypoints"][:-1]
    elif how == "world landmarks of another layout":
        f0["world_landmarks"] = [[0, 0, 0]] * 5
    elif how == "no person":
        for f in d["frames"]:
            f["keypoints"] = [[0, 0, 0]] * len(f["keypoints"])
    elif how == "long gap":
        for f in d["frames"][2:13]:
            f["keypoints"] = [[0, 0, 0]] * len(f["keypoints"])
    elif how == "one frame":
        d["frames"] = d["frames"][:1]
    return d


@pytest.mark.parametrize(
    "how,field",
    [
        ("negative score", "frames[0].keypoints[3]"),
        ("score above 1", "frames[0].keypoints[3]"),
        ("layout mismatch", "frames[0].keypoints"),
        ("missing keypoint", "frames[0].keypoints"),
        ("world landmarks of another layout", "frames[0].world_landmarks"),
        ("no person", "frames"),
        ("one frame", "frames"),
    ],
)
def test_detections_the_engine_would_refuse_are_refused_at_upload(client, app, detections, how, field):
    doc = bad_detections(detections, how)
    err = refused(client.post("/api/projects", json={"detections": doc}), 422, app, "invalid")
    if field:
        assert err["field"] == field, err
    files = {"detections": (io.BytesIO(json.dumps(doc).encode()), "bad.json")}
    refused(client.post("/api/projects", data=files, content_type="multipart/form-data"), 422, app, "invalid")
    assert client.get("/api/projects").json["projects"] == []


def test_a_long_gap_with_no_person_is_accepted_at_upload(client, detections):
    """Gaps never refuse a video: a long one cuts it into pieces when it is reconstructed."""
    r = client.post("/api/projects", json={"detections": bad_detections(detections, "long gap")})
    assert r.status_code == 201, r.get_data(as_text=True)[:300]


@pytest.mark.slow
def test_a_frame_of_750000_keypoints_is_refused_at_once(client, app, detections):
    doc = copy.deepcopy(detections)
    doc["frames"][5]["keypoints"] = [[1.0, 2.0, 0.5]] * 750_000
    t0 = time.perf_counter()
    err = refused(client.post("/api/projects", json={"detections": doc}), 422, app, "invalid", "frames[5].keypoints")
    assert time.perf_counter() - t0 < 15 and "750000 entries" in err["message"] and "26" in err["message"]


def test_too_many_frames_and_too_large_a_file(tmp_path, detections):
    app = make_app(tmp_path, START_JOBS=False, DETECTIONS_MAX_FRAMES=10, DETECTIONS_MAX_BYTES=100_000)
    client = app.test_client()
    err = refused(client.post("/api/projects", json={"detections": detections}), 422, app, "invalid", "frames")
    assert "more than 10" in err["message"]
    big = {"detections": (io.BytesIO(b" " * 200_000 + json.dumps(detections).encode()), "big.json")}
    refused(client.post("/api/projects", data=big, content_type="multipart/form-data"), 413, app, "payload_too_large")
    assert client.get("/api/projects").json["projects"] == []
    app.extensions["physmotion.jobs"].stop()


# --- videos, grounds, messages -------------------------------------------------------------------------
def test_an_undecodable_video_is_a_415_without_paths_or_decoder_text(client, app):
    data = {"video": (io.BytesIO(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 40), "/home/me/clip.mp4")}
    err = refused(client.post("/api/projects", data=data, content_type="multipart/form-data"), 415, app, "not_a_video")
    msg = err["message"]
    assert "'clip.mp4'" in msg and "/home/me" not in msg and "/" not in msg.replace("(for example", "")
    assert not re.search(r"errno|invalid data|moov|\[|av\.|\.tmp", msg, re.I), msg
    assert client.get("/api/projects").json["projects"] == []
    assert not list((Path(app.config["DATA_DIR"]) / "projects").glob("*"))


@pytest.mark.parametrize(
    "ground,field",
    [
        ({"normal": [1e300, 1e300, 1e300], "point": [0, 1.5, 4]}, "ground.normal"),
        ({"normal": [1e7, 0, 0], "point": [0, 1.5, 4]}, "ground.normal"),
        ({"normal": [0, -1, 0], "point": [0, 1e300, 0]}, "ground.point"),
        ({"normal": [0, -1, 0], "point": [0, 5000, 0]}, "ground.point"),
        ({"normal": [1e-300, 0, 0], "point": [0, 1.5, 4]}, "ground.normal"),
    ],
)
def test_a_ground_plane_must_be_finite_and_sane(client, app, pid, ground, field):
    r = client.put(f"/api/projects/{pid}/ground", json=ground, headers={"If-Match": '"0"'})
    refused(r, 422, app, "invalid", field)
    assert client.get(f"/api/projects/{pid}/ground").json["version"] == 0


ROUTE_IN_MESSAGE = re.compile(r"\b(GET|POST|PUT|PATCH|DELETE) (/api/(?:\{[^}]*\}|[^\s\"'`),;{])+)")


def test_every_route_an_error_message_names_exists(app):
    """Each 'METHOD /api/...' in the server's messages is a route of the app with that method."""
    adapter = app.url_map.bind("localhost")
    found = 0
    for path in (ROOT / "backend" / "physmotion" / "server").glob("*.py"):
        for method, route in ROUTE_IN_MESSAGE.findall(path.read_text()):
            url = re.sub(r"\{[^}]*\}", "0" * 32, route).rstrip(".")
            adapter.match(url.split("?")[0], method=method)  # raises NotFound / MethodNotAllowed
            found += 1
    assert found >= 3


def test_busy_delete_and_interrupted_jobs_point_to_their_routes(client, app, pid):
    jid = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json["id"]
    err = refused(client.delete(f"/api/projects/{pid}"), 409, app, "busy")
    assert f"POST /api/projects/{pid}/jobs/{jid}/cancel" in err["message"]
    r = client.post(f"/api/projects/{pid}/jobs/{jid}/cancel")
    assert r.status_code == 202


# --- the studio route ---------------------------------------------------------------------------------
def test_the_studio_route_answers_the_same_for_any_path_outside_its_files(tmp_path):
    studio = tmp_path / "dist"
    studio.mkdir()
    (studio / "index.html").write_text("<!doctype html><title>studio</title>")
    app = make_app(tmp_path / "data", START_JOBS=False, STUDIO_DIR=str(studio))
    c = app.test_client()
    index = c.get("/").data
    for path in [
        "/..%2f..%2f..%2fetc%2fpasswd",
        "/..%2f..%2f..%2fetc%2fno-such-file",
        "/%2e%2e/%2e%2e/etc/hostname",
        "/../../../../etc/passwd",
        "/no/such/page",
        "/..%2fdata%2fphysmotion.sqlite3",
    ]:
        r = c.get(path)
        assert (r.status_code, r.data) == (200, index), path
    app.extensions["physmotion.jobs"].stop()


# --- start-up sweep --------------------------------------------------------------------------------------
def test_start_up_removes_what_a_killed_upload_left(tmp_path, detections):
    app = make_app(tmp_path, START_JOBS=False)
    pid = app.test_client().post("/api/projects", json={"detections": detections}).json["id"]
    app.extensions["physmotion.jobs"].stop()
    projects = tmp_path / "projects"
    orphan = projects / ("ab" * 16)
    orphan.mkdir()
    (orphan / ".video.mp4.x1y2z3.tmp").write_bytes(b"\0" * 1000)  # a kill -9 during the upload's copy
    stale = projects / pid / "jobs" / ("cd" * 16) / "windows" / ".w00000.json.q9.tmp"
    stale.parent.mkdir(parents=True)
    stale.write_text("{")
    (projects / "README").write_text("not ours")  # not an id: left alone
    app = make_app(tmp_path, START_JOBS=False)
    assert not orphan.exists() and not stale.exists() and (projects / "README").exists()
    assert (projects / pid / "detections.json").exists()
    assert [p["id"] for p in app.test_client().get("/api/projects").json["projects"]] == [pid]
    app.extensions["physmotion.jobs"].stop()
