"""The person a detect job follows: POST .../jobs {"kind": "detect", "subject": {frame, x, y}} is
checked (a frame of the video, a pixel of its image; a 422 naming the field otherwise), handed to
the detector, and the detections document records the choice (source.subject)."""

from __future__ import annotations

import numpy as np
import pytest
from server_fixtures import clip, module_app, wait_job

app, client = module_app("subject")  # DETECT_MAX_FRAMES 4


@pytest.fixture(scope="module")
def sample(client) -> str:
    """A project of the built-in sample video (1080x1920, 100 frames; the server reads 4)."""
    r = client.post("/api/projects", json={"sample": "pose2sim"})
    assert r.status_code == 201, r.json
    return r.json["id"]


@pytest.mark.parametrize(
    "subject, field, words",
    [
        (
            {"frame": 4, "x": 500, "y": 700},
            "subject.frame",
            "0..3 (the video has 100 frames, detection reads the first 4)",
        ),
        ({"frame": -1, "x": 500, "y": 700}, "subject.frame", "must be a frame 0..3"),
        ({"frame": 1.5, "x": 500, "y": 700}, "subject.frame", "must be a frame"),
        ({"frame": 0, "x": 1080, "y": 700}, "subject.x", "0 <= x < 1080 of the 1080x1920 video"),
        ({"frame": 0, "x": -3, "y": 700}, "subject.x", "0 <= x < 1080"),
        ({"frame": 0, "x": 500, "y": 5000}, "subject.y", "0 <= y < 1920"),
        ({"frame": 0, "x": "500", "y": 700}, "subject.x", "must be a pixel"),
        ({"frame": 0, "x": 500}, "subject", "must be an object {frame, x, y}"),
        ([0, 500, 700], "subject", "must be an object {frame, x, y}"),
    ],
)
def test_a_subject_outside_the_video_is_refused_naming_the_field(client, sample, subject, field, words):
    r = client.post(f"/api/projects/{sample}/jobs", json={"kind": "detect", "subject": subject})
    assert r.status_code == 422, r.json
    err = r.json["error"]
    assert err["field"] == field and words in err["message"], err
    assert client.get(f"/api/projects/{sample}/jobs").json["jobs"] == []  # nothing was started


def test_subject_is_for_detect_jobs_only(client):
    pid = client.post("/api/projects", json={"detections": clip(6)}).json["id"]
    r = client.post(f"/api/projects/{pid}/jobs", json={"kind": "kinematic", "subject": {"frame": 0, "x": 1, "y": 1}})
    assert r.status_code == 422 and r.json["error"]["field"] == "subject", r.json


@pytest.mark.slow
def test_the_picked_subject_is_followed_and_recorded(client, sample):
    """On the sample a woman stands at the left behind the man; picking her on frame 2 makes the
    detector follow her on the frames before and after, and the document says so."""
    r = client.post(f"/api/projects/{sample}/jobs", json={"kind": "detect", "subject": {"frame": 2, "x": 70, "y": 450}})
    assert r.status_code == 202, r.json
    assert r.json["subject"] == {"frame": 2, "x": 70.0, "y": 450.0}
    job = wait_job(client, sample, r.json["id"], timeout=180)
    assert job["state"] == "done", job
    det = client.get(f"/api/projects/{sample}/detections").json
    assert det["source"]["subject"] == {
        "mode": "point",
        "point": [70.0, 450.0],
        "box": None,
        "frame": 2,
        "locked": True,
    }
    kp = np.array([f["keypoints"] for f in det["frames"]])
    assert len(kp) == 4 and (kp[:, [23, 24], 2] > 0).all()
    assert (kp[:, [23, 24], 0].mean(axis=1) < 200).all(), kp[:, [23, 24], 0]  # her, not the man at x ~ 430

    r = client.post(f"/api/projects/{sample}/jobs", json={"kind": "detect"})  # no subject: the first person found
    assert r.json["subject"] is None
    assert wait_job(client, sample, r.json["id"], timeout=180)["state"] == "done"
    assert client.get(f"/api/projects/{sample}/detections").json["source"]["subject"]["mode"] == "first person"


def test_a_point_on_nobody_fails_the_job_with_the_detectors_words(client, sample):
    r = client.post(
        f"/api/projects/{sample}/jobs", json={"kind": "detect", "subject": {"frame": 0, "x": 1070, "y": 10}}
    )
    job = wait_job(client, sample, r.json["id"], timeout=180)
    assert job["state"] == "failed" and "no person at the subject point" in job["error"], job
