"""The camera's focal length through the service: settings.focal_px (null or absent: estimated) reaches the
kinematic stage as fx and is recorded in the result's camera as given; changing it re-runs the kinematic stage
and the physics (not the detection), the earlier result standing until the new one replaces it; zero,
negative, non-finite and absurd values (a diagonal field of view outside 5-170 degrees) are refused naming
the field."""

from __future__ import annotations

import math

import pytest
from server_fixtures import TINY, clip, module_app, wait_job

import physmotion.reconstruct as reconstruct

SIZE = (1280, 720)  # the synthetic clip's images


app, client = module_app("focal")


@pytest.fixture(scope="module")
def project(client):
    """A project from a 14-frame walk whose detections carry no camera: the kinematic stage estimates it."""
    doc = clip(14)
    doc.pop("camera")
    return client.post("/api/projects", json={"name": "focal", "detections": doc}).json["id"]


def _put_settings(client, pid, doc, raw: str | None = None):
    v = client.get(f"/api/projects/{pid}/settings").json["version"]
    headers = {"If-Match": f'"{v}"'}
    if raw is not None:
        return client.put(
            f"/api/projects/{pid}/settings", data=raw, headers=headers | {"Content-Type": "application/json"}
        )
    return client.put(f"/api/projects/{pid}/settings", json=doc, headers=headers)


def _run(client, pid, kind: str) -> dict:
    job = client.post(f"/api/projects/{pid}/jobs", json={"kind": kind})
    assert job.status_code == 202, job.json
    done = wait_job(client, pid, job.json["id"], timeout=300)
    assert done["state"] == "done", done
    return done


def test_a_given_focal_length_reaches_the_kinematic_stage_and_the_result(client, project, monkeypatch):
    pid = project
    calls = []
    fit = reconstruct.fit_kinematic

    def spy(*args, **kwargs):
        calls.append(kwargs.get("fx"))
        return fit(*args, **kwargs)

    monkeypatch.setattr(reconstruct, "fit_kinematic", spy)
    _run(client, pid, "kinematic")
    cam = client.get(f"/api/projects/{pid}/result?summary=1").json["camera"]
    assert calls == [None] and cam["estimated"] is True and cam["focal"]["method"]
    estimated_fx = cam["fx"]

    r = _put_settings(client, pid, {**TINY, "focal_px": 1500})
    assert r.status_code == 200, r.json
    assert r.json["settings"]["focal_px"] == 1500
    # what was computed stays until a new result replaces it
    assert client.get(f"/api/projects/{pid}/result?summary=1").json["camera"]["fx"] == estimated_fx

    _run(client, pid, "kinematic")
    assert calls == [None, 1500]
    cam = client.get(f"/api/projects/{pid}/result?summary=1").json["camera"]
    assert cam["estimated"] is False and cam["fx"] == cam["fy"] == 1500 and "focal" not in cam
    assert (cam["cx"], cam["cy"]) == (SIZE[0] / 2, SIZE[1] / 2)

    _run(client, pid, "physics")  # the physics job uses the same kinematic stage (no third fit)
    assert calls == [None, 1500]
    res = client.get(f"/api/projects/{pid}/result?summary=1").json
    assert res["tracks"]["physics"] and res["camera"]["fx"] == 1500 and res["camera"]["estimated"] is False
    kinds = [j["kind"] for j in client.get(f"/api/projects/{pid}/jobs").json["jobs"]]
    assert "detect" not in kinds  # no detection re-run

    # null (or absent) estimates again
    assert _put_settings(client, pid, {**TINY, "focal_px": None}).status_code == 200
    _run(client, pid, "kinematic")
    assert calls == [None, 1500, None]
    cam = client.get(f"/api/projects/{pid}/result?summary=1&source=kinematic").json["camera"]
    assert cam["estimated"] is True and cam["fx"] == pytest.approx(estimated_fx)
    # the physics result made with the given focal length stands until a physics job replaces it
    assert client.get(f"/api/projects/{pid}/result?summary=1").json["camera"]["fx"] == 1500


LO, HI = 65, 16818  # whole pixels inside a 170 and a 5 degree diagonal field of view on 1280 x 720


@pytest.mark.parametrize(
    "value, says",
    [
        (0, "positive"),
        (-1200, "positive"),
        ("1500", "positive"),
        (True, "positive"),
        (10, "178.4° diagonal field of view"),
        (LO - 1, "170.04° diagonal field of view"),
        (HI + 1, "4.9998° diagonal field of view"),
        (1e5, "0.8° diagonal field of view"),
        (1e9, "1e+09"),
    ],
)
def test_bad_focal_lengths_are_refused_naming_the_field(client, project, value, says):
    before = client.get(f"/api/projects/{project}/settings").json
    r = _put_settings(client, project, {**TINY, "focal_px": value})
    assert r.status_code == 422, r.json
    err = r.json["error"]
    assert err["field"] == "focal_px" and "focal_px" in err["message"] and says in err["message"], err
    if not isinstance(value, (str, bool)) and value > 0:
        assert f"give {LO} to {HI} px" in err["message"] and "1280x720" in err["message"], err
    assert client.get(f"/api/projects/{project}/settings").json == before  # nothing stored


@pytest.mark.parametrize("raw", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_focal_lengths_are_refused(client, project, raw):
    """JSON has no such numbers: the body is refused as it is read, saying which constant."""
    r = _put_settings(client, project, None, raw='{"budget": "fast", "focal_px": %s}' % raw)
    assert r.status_code == 400 and raw in r.json["error"]["message"], r.json


def test_the_range_is_the_videos(client, project):
    """Within the range for this video, both ends are accepted."""
    for f in (LO, HI, round(math.hypot(*SIZE))):
        assert _put_settings(client, project, {**TINY, "focal_px": f}).status_code == 200
    assert _put_settings(client, project, {**TINY}).status_code == 200
