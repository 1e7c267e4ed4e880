"""Access control (physmotion.server.guard): the Host header against the server's names (DNS
rebinding), Origin when present, state-changing requests only as JSON or with a custom header (no
cross-site form or text/plain posts), and the token: optional on loopback, required (generated
when missing) on any other bind, as a Bearer header or the cookie the printed link sets."""

from __future__ import annotations

import io
import json

import pytest
from flask.testing import FlaskClient
from server_fixtures import SAMPLE_VIDEO, clip, make_app

TOKEN = "s3cret-token-for-tests"


@pytest.fixture(autouse=True)
def no_env(monkeypatch):
    for k in ("PHYSMOTION_TOKEN", "PHYSMOTION_BIND", "PHYSMOTION_HOSTS"):
        monkeypatch.delenv(k, raising=False)


def make(tmp_path, **over):
    app = make_app(tmp_path, START_JOBS=False, **over)
    app.test_client_class = FlaskClient  # a plain client: no X-Requested-With unless a test sends it
    return app


@pytest.fixture()
def app(tmp_path):
    app = make(tmp_path)
    yield app
    app.extensions["physmotion.jobs"].stop()


def n_projects(app) -> int:
    from physmotion.server import db

    conn = db.connect(app.config["DATABASE"])
    try:
        return conn.execute("SELECT count(*) FROM projects").fetchone()[0]
    finally:
        conn.close()


def error(r, status: int, code: str) -> dict:
    assert r.status_code == status, (r.status_code, r.get_data(as_text=True)[:300])
    assert r.json["error"]["code"] == code and r.json["error"]["message"]
    return r.json["error"]


# --- Host: DNS rebinding ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "host",
    [
        "attacker.example",
        "attacker.example:8000",
        "127.0.0.1.attacker.example",
        "localhost.attacker.example",
        "10.0.0.7:8000",
        "",
    ],
)
def test_a_host_that_is_not_ours_is_refused_on_a_loopback_bind(app, host):
    c = app.test_client()
    error(c.get("/api/projects", headers={"Host": host}), 400, "bad_host")
    error(c.post("/api/projects", json={"sample": "pose2sim"}, headers={"Host": host}), 400, "bad_host")
    assert n_projects(app) == 0


@pytest.mark.parametrize(
    "host", ["localhost", "localhost:8000", "127.0.0.1:8000", "[::1]:8000", "studio.localhost:5173"]
)
def test_loopback_names_are_ours(app, host):
    assert app.test_client().get("/api/projects", headers={"Host": host}).status_code == 200


def test_the_machines_own_name_is_ours(app):
    import socket

    assert app.test_client().get("/api/projects", headers={"Host": f"{socket.gethostname()}:8000"}).status_code == 200


@pytest.mark.parametrize(
    "bind,host,ok",
    [
        ("10.0.0.5:8000", "10.0.0.5:8000", True),
        ("10.0.0.5:8000", "10.0.0.6:8000", False),
        ("0.0.0.0:8000", "192.168.1.20:8000", True),
        ("0.0.0.0:8000", "[fd00::1]:8000", True),
        ("0.0.0.0:8000", "attacker.example", False),
        ("[::]:8000", "lab.example", False),
    ],
)
def test_hosts_of_a_network_bind(tmp_path, bind, host, ok):
    app = make(tmp_path, BIND=bind, TOKEN=TOKEN)
    r = app.test_client().get("/api/projects", headers={"Host": host, "Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == (200 if ok else 400), r.json
    app.extensions["physmotion.jobs"].stop()


def test_configured_names_are_ours(tmp_path, monkeypatch):
    monkeypatch.setenv("PHYSMOTION_HOSTS", "studio.lab.example, .cluster.example")
    app = make(tmp_path, ALLOWED_HOSTS=("other.example",))
    c = app.test_client()
    for host in ("studio.lab.example:8000", "node3.cluster.example", "other.example"):
        assert c.get("/api/projects", headers={"Host": host}).status_code == 200, host
    error(c.get("/api/projects", headers={"Host": "lab.example"}), 400, "bad_host")
    app.extensions["physmotion.jobs"].stop()


# --- cross-site requests -----------------------------------------------------------------------------
def _cancelled_job(app) -> tuple[str, str]:
    c = app.test_client()
    pid = c.post("/api/projects", json={"detections": clip(14)}).json["id"]
    jid = c.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic"}).json["id"]
    assert c.post(f"/api/projects/{pid}/jobs/{jid}/cancel", headers={"X-Requested-With": "x"}).status_code == 202
    return pid, jid


def test_a_text_plain_post_is_refused_and_changes_nothing(app):
    c = app.test_client()
    pid, jid = _cancelled_job(app)
    r = c.post(f"/api/projects/{pid}/jobs/{jid}/resume", data="{}", content_type="text/plain")
    err = error(r, 403, "header_required")
    assert "X-Requested-With" in err["message"] and err["field"] == "X-Requested-With"
    error(c.post(f"/api/projects/{pid}/jobs/{jid}/resume"), 403, "header_required")  # no body at all
    error(
        c.post(f"/api/projects/{pid}/jobs", data=json.dumps({"kind": "kinematic"}), content_type="text/plain"),
        403,
        "header_required",
    )
    error(c.delete(f"/api/projects/{pid}"), 403, "header_required")
    assert c.get(f"/api/projects/{pid}/jobs/{jid}").json["state"] == "cancelled"
    assert len(c.get(f"/api/projects/{pid}/jobs").json["jobs"]) == 1 and n_projects(app) == 1
    assert c.post(f"/api/projects/{pid}/jobs/{jid}/resume", headers={"X-Requested-With": "x"}).status_code == 202


def test_a_multipart_upload_needs_the_header(app):
    c = app.test_client()
    form = lambda: {"video": (open(SAMPLE_VIDEO, "rb"), "clip.mp4")}  # noqa: E731
    error(c.post("/api/projects", data=form(), content_type="multipart/form-data"), 403, "header_required")
    form_urlencoded = c.post("/api/projects", data={"sample": "pose2sim"})
    error(form_urlencoded, 403, "header_required")
    assert n_projects(app) == 0
    r = c.post(
        "/api/projects", data=form(), content_type="multipart/form-data", headers={"X-Requested-With": "XMLHttpRequest"}
    )
    assert r.status_code == 201 and n_projects(app) == 1


@pytest.mark.parametrize(
    "origin", ["http://attacker.example", "null", "http://localhost:9999", "http://localhost.attacker.example"]
)
def test_a_foreign_origin_creates_nothing(app, origin):
    c = app.test_client()
    r = c.post("/api/projects", json={"sample": "pose2sim"}, headers={"Origin": origin, "Host": "localhost"})
    error(r, 403, "forbidden_origin")
    error(c.get("/api/projects", headers={"Origin": origin, "Host": "localhost"}), 403, "forbidden_origin")
    assert n_projects(app) == 0


def test_the_servers_own_origin_and_configured_ones_are_accepted(tmp_path):
    app = make(tmp_path, CORS_ORIGINS=("http://localhost:5173",))
    c = app.test_client()
    same = c.post(
        "/api/projects",
        json={"sample": "pose2sim"},
        headers={"Origin": "http://127.0.0.1:8000", "Host": "127.0.0.1:8000"},
    )
    assert same.status_code == 201
    dev = c.post("/api/projects", json={"sample": "pose2sim"}, headers={"Origin": "http://localhost:5173"})
    assert dev.status_code == 201 and dev.headers["Access-Control-Allow-Origin"] == "http://localhost:5173"
    pre = c.options(
        "/api/projects", headers={"Origin": "http://localhost:5173", "Access-Control-Request-Method": "POST"}
    )
    assert pre.status_code == 200 and "X-Requested-With" in pre.headers["Access-Control-Allow-Headers"]
    app.extensions["physmotion.jobs"].stop()


# --- the token -----------------------------------------------------------------------------------------
def test_a_network_bind_with_a_token_answers_401_without_it_and_200_with_it(tmp_path, monkeypatch):
    monkeypatch.setenv("PHYSMOTION_BIND", "0.0.0.0:8123")
    monkeypatch.setenv("PHYSMOTION_TOKEN", TOKEN)
    app = make(tmp_path)
    c = app.test_client()
    for headers in (
        {},
        {"Authorization": "Bearer wrong"},
        {"Authorization": f"Basic {TOKEN}"},
        {"Authorization": "Bearer "},
    ):
        r = c.get("/api/projects", headers=headers)
        err = error(r, 401, "unauthorized")
        assert "Authorization: Bearer" in err["message"] and r.headers["WWW-Authenticate"].startswith("Bearer")
        error(c.post("/api/projects", json={"sample": "pose2sim"}, headers=headers), 401, "unauthorized")
    assert n_projects(app) == 0
    ok = {"Authorization": f"Bearer {TOKEN}"}
    assert c.get("/api/projects", headers=ok).status_code == 200
    assert c.post("/api/projects", json={"sample": "pose2sim"}, headers=ok).status_code == 201
    assert c.get("/api/health").status_code == 200  # liveness needs no token
    app.extensions["physmotion.jobs"].stop()


def test_the_printed_link_sets_the_studios_cookie(tmp_path):
    studio = tmp_path / "dist"
    studio.mkdir()
    (studio / "index.html").write_text("<!doctype html><title>studio</title>")
    app = make(tmp_path / "data", BIND="0.0.0.0:8000", TOKEN=TOKEN, STUDIO_DIR=str(studio))
    c = app.test_client()
    page = c.get("/")
    assert page.status_code == 401 and page.mimetype == "text/html" and b"token" in page.data
    assert c.get("/?token=wrong").status_code == 401
    r = c.get(f"/?token={TOKEN}&x=1")
    assert r.status_code == 303 and r.headers["Location"] == "/?x=1"
    cookie = r.headers["Set-Cookie"]
    assert "physmotion_token=" in cookie and "HttpOnly" in cookie and "SameSite=Lax" in cookie
    assert b"studio" in c.get("/").data  # the cookie now stands for the token
    assert c.get("/api/projects").status_code == 200
    fresh = app.test_client()
    assert fresh.get("/api/projects").status_code == 401
    app.extensions["physmotion.jobs"].stop()


def test_a_network_bind_without_a_token_gets_one_generated_and_printed(tmp_path, capsys):
    app = make(tmp_path, BIND="0.0.0.0:8124")
    token = app.config["TOKEN"]
    assert token and len(token) >= 24
    out = capsys.readouterr().out
    assert token in out and "http://127.0.0.1:8124/?token=" in out
    c = app.test_client()
    assert c.get("/api/projects").status_code == 401
    assert c.get("/api/projects", headers={"Authorization": f"Bearer {token}"}).status_code == 200
    app.extensions["physmotion.jobs"].stop()


def test_on_loopback_the_token_is_optional_and_binding_when_given(tmp_path):
    app = make(tmp_path / "a", BIND="127.0.0.1:8000")
    assert app.config["TOKEN"] is None and app.test_client().get("/api/projects").status_code == 200
    app.extensions["physmotion.jobs"].stop()
    app = make(tmp_path / "b", BIND="127.0.0.1:8000", TOKEN=TOKEN)
    c = app.test_client()
    assert c.get("/api/projects").status_code == 401
    assert c.get("/api/projects", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    app.extensions["physmotion.jobs"].stop()


def test_a_bearer_token_also_stands_for_the_custom_header(tmp_path):
    """A request with Authorization cannot come cross-site without a preflight, so it may post a form."""
    app = make(tmp_path, BIND="0.0.0.0:8000", TOKEN=TOKEN)
    data = {"detections": (io.BytesIO(json.dumps(clip(14)).encode()), "walk.json")}
    r = app.test_client().post(
        "/api/projects", data=data, content_type="multipart/form-data", headers={"Authorization": f"Bearer {TOKEN}"}
    )
    assert r.status_code == 201, r.json
    app.extensions["physmotion.jobs"].stop()
