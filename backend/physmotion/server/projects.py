"""Projects: create from an uploaded video (type checked by content) or a detections file; list,
get, rename, delete."""
from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

from flask import Blueprint, current_app, jsonify, request

from .. import schema
from . import db, storage
from .errors import APIError, json_body, not_found

bp = Blueprint("projects", __name__, url_prefix="/api/projects")

# leading bytes -> (container, file extension)
SIGNATURES = (
    (4, b"ftyp", "mp4"),
    (0, b"\x1a\x45\xdf\xa3", "mkv"),
    (0, b"RIFF", "avi"),
)
NAME_MAX = 200
SAMPLE_DIR = Path(__file__).resolve().parents[2] / "data" / "samples"
# built-in samples a project can be made from with JSON {"sample": name} (backend/data/samples/README.md)
SAMPLES = {"pose2sim": ("pose2sim_single_person_cam01.mp4", "Pose2Sim sample (single person, camera 1)")}


def sniff_video(head: bytes) -> str | None:
    """File extension for a known video container signature, else None."""
    for offset, magic, ext in SIGNATURES:
        if head[offset:offset + len(magic)] == magic:
            if ext == "avi" and head[8:11] != b"AVI":
                continue
            return ext
    return None


def get_project(pid: str) -> dict:
    """The project row as a dict, or 404 (also for ids that are not ids)."""
    storage.check_id(pid)
    row = db.get_db().execute("SELECT * FROM projects WHERE id=?", (pid,)).fetchone()
    if row is None:
        raise not_found("project", pid)
    return dict(row)


def project_json(row: dict) -> dict:
    conn = db.get_db()
    pid = row["id"]
    d = storage.project_dir(pid)
    versions = {k: db.latest_document(conn, pid, k)[0] for k in ("scene", "body", "settings", "ground")}
    return {"id": pid, "name": row["name"], "created": row["created"], "updated": row["updated"], "source": row["source"],
            "video": json.loads(row["video_info"]) if row["video_info"] else None,
            "has_detections": (d / "detections.json").exists(), "has_kinematic": (d / "kinematic.json").exists(),
            "physics_job": row["physics_job"], "versions": versions,
            "links": {"self": f"/api/projects/{pid}", "events": f"/api/projects/{pid}/events",
                      "jobs": f"/api/projects/{pid}/jobs", "video": f"/api/projects/{pid}/video" if row["video_file"] else None}}


def _name(value, default: str) -> str:
    name = default if value is None else value
    if not isinstance(name, str) or not name.strip() or len(name) > NAME_MAX:
        raise APIError(422, "invalid", f"name {str(name)[:40]!r} must be a non-empty string of at most {NAME_MAX} characters",
                       "name")
    return name.strip()


def _save_video(pid: str, upload) -> tuple[str, dict]:
    """Store the upload under a generated name; check by content that it is a video we can decode."""
    from ..video import VideoError, probe  # optional install group `video`/`detect`
    head = upload.stream.read(16)
    ext = sniff_video(head)
    if ext is None:
        raise APIError(415, "not_a_video", f"the upload {upload.filename!r} is not a video (its first bytes "
                       f"{head[:8].hex()} match no MP4/MOV, WebM/MKV or AVI container); upload a video file")
    d = storage.project_dir(pid)
    path = d / f"video.{ext}"

    def chunks():
        yield head
        while True:
            b = upload.stream.read(1 << 20)
            if not b:
                return
            yield b

    storage.write_bytes_atomic(path, chunks())
    try:
        info = probe(path)
    except VideoError as e:
        raise APIError(415, "not_a_video", f"the upload {upload.filename!r} looks like a {ext} file but cannot be decoded "
                       f"({e}); upload a playable video") from None
    if info.frame_count < 2:
        raise APIError(422, "invalid", f"the video has {info.frame_count} frames; at least 2 are needed")
    return path.name, {"width": info.width, "height": info.height, "fps": round(info.fps, 6), "frame_count": info.frame_count,
                       "duration_s": round(info.duration_s, 4), "codec": info.codec, "container": info.container_format}


def _read_detections(upload) -> dict:
    try:
        doc = json.loads(upload.stream.read(), parse_constant=lambda c: float("nan"))
    except (ValueError, UnicodeDecodeError) as e:
        raise APIError(400, "malformed_json", f"the detections file {upload.filename!r} is not valid JSON ({e}); "
                       "upload a physmotion.detections/1 file (convert others with `physmotion import`)") from None
    return doc


def _check_detections(doc) -> dict:
    if not isinstance(doc, dict):
        raise APIError(422, "invalid", "detections must be a JSON object (physmotion.detections/1)", "detections")
    schema.check_finite(doc)
    schema.validate("detections", doc)
    if len(doc["frames"]) < 2:
        raise APIError(422, "invalid", f"the detections have {len(doc['frames'])} frames; at least 2 are needed", "frames")
    return doc


@bp.post("")
def create():
    """multipart: `video` (a video file) or `detections` (a JSON file), optional `name`;
    or JSON {"name", "detections": {...}}."""
    pid = storage.new_id()
    video_file = info = detections = upload = None
    if request.mimetype == "multipart/form-data":
        name_in = request.form.get("name")
        if "video" in request.files:
            upload = request.files["video"]
            default_name = upload.filename or "video"
        elif "detections" in request.files:
            upload = request.files["detections"]
            default_name = upload.filename or "detections"
            detections = _check_detections(_read_detections(upload))
        else:
            raise APIError(400, "missing_file", "send the file in a multipart field named `video` or `detections`", "video")
    else:
        body = json_body()
        unknown = set(body) - {"name", "detections", "sample"}
        if unknown:
            raise APIError(422, "invalid", f"unknown fields {sorted(unknown)}; expected name and detections, or sample",
                           sorted(unknown)[0])
        if "sample" in body:
            if "detections" in body:
                raise APIError(422, "invalid", "send either `sample` or `detections`, not both", "sample")
            if body["sample"] not in SAMPLES:
                raise APIError(422, "invalid", f"sample {str(body['sample'])[:40]!r} is not a built-in sample; expected one of "
                               f"{', '.join(SAMPLES)}", "sample")
            file_name, default_name = SAMPLES[body["sample"]]
            upload = SimpleNamespace(stream=open(SAMPLE_DIR / file_name, "rb"), filename=file_name)
        elif "detections" not in body:
            raise APIError(422, "invalid", "JSON body needs `detections` (physmotion.detections/1) or `sample` "
                           f"({', '.join(SAMPLES)}); upload a video as multipart field `video`", "detections")
        name_in = body.get("name")
        if "detections" in body:
            default_name = "detections"
            detections = _check_detections(body["detections"])
    name = _name(name_in, default_name.rsplit("/", 1)[-1][:NAME_MAX])
    try:
        if detections is None:
            video_file, info = _save_video(pid, upload)
        else:
            storage.write_json(storage.project_dir(pid) / "detections.json", detections)
    except BaseException:
        shutil.rmtree(storage.project_dir(pid), ignore_errors=True)
        raise
    finally:
        if isinstance(upload, SimpleNamespace):
            upload.stream.close()
    conn = db.get_db()
    t = db.now()
    conn.execute("INSERT INTO projects (id, name, created, updated, source, video_file, video_info) VALUES (?,?,?,?,?,?,?)",
                 (pid, name, t, t, "video" if video_file else "detections", video_file, json.dumps(info) if info else None))
    db.store_document(conn, pid, "settings", 0, dict(current_app.config["DEFAULT_SETTINGS"]))
    resp = jsonify(project_json(get_project(pid)))
    resp.status_code = 201
    resp.headers["Location"] = f"/api/projects/{pid}"
    return resp


@bp.get("")
def list_projects():
    rows = db.get_db().execute("SELECT * FROM projects ORDER BY created").fetchall()
    return jsonify({"projects": [project_json(dict(r)) for r in rows]})


@bp.get("/<pid>")
def get(pid: str):
    return jsonify(project_json(get_project(pid)))


@bp.patch("/<pid>")
def rename(pid: str):
    get_project(pid)
    body = json_body()
    unknown = set(body) - {"name"}
    if unknown:
        raise APIError(422, "invalid", f"unknown fields {sorted(unknown)}; only `name` can be changed", sorted(unknown)[0])
    name = _name(body.get("name"), "")
    db.get_db().execute("UPDATE projects SET name=?, updated=? WHERE id=?", (name, db.now(), pid))
    return jsonify(project_json(get_project(pid)))


@bp.delete("/<pid>")
def delete(pid: str):
    get_project(pid)
    conn = db.get_db()
    active = conn.execute("SELECT id FROM jobs WHERE project_id=? AND state IN ('queued','running')", (pid,)).fetchone()
    if active is not None:
        raise APIError(409, "busy", f"job {active['id']} of this project is queued or running; cancel it "
                       f"(POST /api/jobs/{active['id']}/cancel) and delete again")
    conn.execute("DELETE FROM events WHERE project_id=?", (pid,))
    conn.execute("DELETE FROM projects WHERE id=?", (pid,))
    current_app.extensions["physmotion.jobs"].cache.drop(pid)
    storage.remove_project(pid)
    return "", 204
