"""Projects: create from an uploaded video (type checked by content) or a detections file; list,
get, rename, delete."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path
from types import SimpleNamespace

from flask import Blueprint, current_app, jsonify, request

from ..body.skeleton import load_skeleton
from ..io import schema
from ..io.observations import load_detections
from . import db, storage
from .errors import APIError, json_body, mib, not_found, parse_json, too_large

bp = Blueprint("projects", __name__, url_prefix="/api/projects")
log = logging.getLogger("physmotion.server.projects")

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
        if head[offset : offset + len(magic)] == magic:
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
    return {
        "id": pid,
        "name": row["name"],
        "created": row["created"],
        "updated": row["updated"],
        "source": row["source"],
        "video": json.loads(row["video_info"]) if row["video_info"] else None,
        "has_detections": (d / "detections.json").exists(),
        "has_kinematic": (d / "kinematic.json").exists(),
        "physics_job": row["physics_job"],
        "versions": versions,
        "links": {
            "self": f"/api/projects/{pid}",
            "events": f"/api/projects/{pid}/events",
            "jobs": f"/api/projects/{pid}/jobs",
            "video": f"/api/projects/{pid}/video" if row["video_file"] else None,
        },
    }


def _name(value, default: str) -> str:
    name = default if value is None else value
    if not isinstance(name, str) or not name.strip() or len(name) > NAME_MAX or not _utf8(name):
        raise APIError(
            422,
            "invalid",
            f"name {str(name)[:40]!r} must be a non-empty string of at most {NAME_MAX} characters",
            "name",
        )
    return name.strip()


def _utf8(s: str) -> bool:
    """False for strings JSON can carry but UTF-8 cannot (lone surrogates such as \\ud800)."""
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _save_video(pid: str, upload) -> tuple[str, dict]:
    """Store the upload under a generated name; check by content that it is a video we can decode."""
    from ..video.decode import VideoError, probe  # optional install group `video`/`detect`

    head = upload.stream.read(16)
    ext = sniff_video(head)
    shown = _shown_name(upload.filename)
    if ext is None:
        raise APIError(
            415,
            "not_a_video",
            f"the upload {shown} is not a video (its first bytes "
            f"{head[:8].hex()} match no MP4/MOV, WebM/MKV or AVI container); upload a video file",
        )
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
        log.info("upload %s of project %s does not decode: %s", shown, pid, e)  # the decoder's words stay in the log
        raise APIError(
            415,
            "not_a_video",
            f"the upload {shown} starts like a {ext.upper()} file but cannot be decoded; "
            "upload a playable video (for example H.264 in MP4)",
        ) from None
    if info.frame_count < 2:
        raise APIError(422, "invalid", f"the video has {info.frame_count} frames; at least 2 are needed")
    return path.name, {
        "width": info.width,
        "height": info.height,
        "fps": round(info.fps, 6),
        "frame_count": info.frame_count,
        "duration_s": round(info.duration_s, 4),
        "codec": info.codec,
        "container": info.container_format,
    }


def _shown_name(filename: str | None) -> str:
    """The upload's file name as a message may show it: its last part, at most 60 characters."""
    name = (filename or "").replace("\\", "/").rsplit("/", 1)[-1][:60]
    return repr(name) if name else "(unnamed)"


def _detections_hint() -> str:
    cfg = current_app.config
    return (
        f"detections may hold at most {cfg['DETECTIONS_MAX_FRAMES']} frames in {mib(cfg['DETECTIONS_MAX_BYTES'])}; "
        "split a longer clip, or upload the video itself"
    )


def _read_detections(upload) -> dict:
    limit = int(current_app.config["DETECTIONS_MAX_BYTES"])
    data = upload.stream.read(limit + 1)
    if len(data) > limit:
        raise too_large(f"the detections file {_shown_name(upload.filename)}", None, limit, _detections_hint())
    return parse_json(data, f"the detections file {_shown_name(upload.filename)}")


def _check_detections(doc) -> dict:
    """The engine's own checks (physmotion.io.observations: schema, layout, keypoint counts, scores in
    [0, 1], a person in some frame, gaps), after cheap size checks so that a huge frame costs nothing."""
    if not isinstance(doc, dict):
        raise APIError(422, "invalid", "detections must be a JSON object (physmotion.detections/1)", "detections")
    _check_detection_sizes(doc)
    try:
        load_detections(doc)
    except schema.SchemaError as e:
        top = e.field in (None, "", "(top level)")
        raise APIError(422, "invalid", str(e), "detections" if top else e.field) from None
    return doc


def _check_detection_sizes(doc: dict) -> None:
    frames, layout = doc.get("frames"), doc.get("layout")
    if not isinstance(frames, list):
        return  # the schema says what is wrong
    cap = int(current_app.config["DETECTIONS_MAX_FRAMES"])
    if len(frames) > cap:
        raise APIError(
            422, "invalid", f"detections: frames: {len(frames)} frames, more than {cap}; {_detections_hint()}", "frames"
        )
    k = len(load_skeleton().layouts[layout]) if isinstance(layout, str) and layout in load_skeleton().layouts else None
    for t, fr in enumerate(frames):
        if k is None or not isinstance(fr, dict):
            return
        for key in ("keypoints", "world_landmarks"):
            v = fr.get(key)
            if isinstance(v, list) and len(v) != k:
                raise APIError(
                    422,
                    "invalid",
                    f"detections: frames[{t}].{key}: {len(v)} entries, but layout {layout!r} has "
                    f"{k}; write one per keypoint in layout order (score 0 for a missing one)",
                    f"frames[{t}].{key}",
                )


@bp.post("")
def create():
    """multipart: `video` (a video file) or `detections` (a JSON file), optional `name`;
    or JSON {"name", "detections": {...}} or {"sample", "name"}."""
    src = _multipart_source() if request.mimetype == "multipart/form-data" else _json_source()
    name = _name(src.name, src.default_name.rsplit("/", 1)[-1][:NAME_MAX])
    pid = storage.new_id()
    video_file = info = None
    try:
        if src.detections is not None:
            storage.write_json(storage.project_dir(pid) / "detections.json", src.detections)
        elif src.sample is not None:
            with open(SAMPLE_DIR / src.sample, "rb") as f:
                video_file, info = _save_video(pid, SimpleNamespace(stream=f, filename=src.sample))
        else:
            video_file, info = _save_video(pid, src.upload)
    except BaseException:
        shutil.rmtree(storage.project_dir(pid), ignore_errors=True)
        raise
    _insert(pid, name, video_file, info)
    resp = jsonify(project_json(get_project(pid)))
    resp.status_code = 201
    resp.headers["Location"] = f"/api/projects/{pid}"
    return resp


def _source(name, default_name: str, upload=None, sample: str | None = None, detections: dict | None = None):
    return SimpleNamespace(name=name, default_name=default_name, upload=upload, sample=sample, detections=detections)


def _multipart_source():
    name = request.form.get("name")
    if "video" in request.files:
        upload = request.files["video"]
        return _source(name, upload.filename or "video", upload=upload)
    if "detections" in request.files:
        upload = request.files["detections"]
        return _source(name, upload.filename or "detections", detections=_check_detections(_read_detections(upload)))
    raise APIError(400, "missing_file", "send the file in a multipart field named `video` or `detections`", "video")


def _json_source():
    body = json_body(limit=current_app.config["DETECTIONS_MAX_BYTES"], hint=_detections_hint())
    unknown = set(body) - {"name", "detections", "sample"}
    if unknown:
        raise APIError(
            422,
            "invalid",
            f"unknown fields {sorted(unknown)}; expected name and detections, or sample",
            sorted(unknown)[0],
        )
    if "sample" in body:
        if "detections" in body:
            raise APIError(422, "invalid", "send either `sample` or `detections`, not both", "sample")
        if not isinstance(body["sample"], str) or body["sample"] not in SAMPLES:
            raise APIError(
                422,
                "invalid",
                f"sample {str(body['sample'])[:40]!r} is not a built-in sample; expected one of {', '.join(SAMPLES)}",
                "sample",
            )
        file_name, default_name = SAMPLES[body["sample"]]
        return _source(body.get("name"), default_name, sample=file_name)
    if "detections" not in body:
        raise APIError(
            422,
            "invalid",
            "JSON body needs `detections` (physmotion.detections/1) or `sample` "
            f"({', '.join(SAMPLES)}); upload a video as multipart field `video`",
            "detections",
        )
    return _source(body.get("name"), "detections", detections=_check_detections(body["detections"]))


def _insert(pid: str, name: str, video_file: str | None, info: dict | None) -> None:
    """The project's row and its first settings in one transaction (a kill between them leaves neither)."""
    conn, t = db.get_db(), db.now()
    conn.execute("BEGIN IMMEDIATE")
    try:
        conn.execute(
            "INSERT INTO projects (id, name, created, updated, source, video_file, video_info) VALUES (?,?,?,?,?,?,?)",
            (pid, name, t, t, "video" if video_file else "detections", video_file, json.dumps(info) if info else None),
        )
        conn.execute(
            "INSERT INTO documents (project_id, kind, version, body, created) VALUES (?,?,?,?,?)",
            (pid, "settings", 1, json.dumps(dict(current_app.config["DEFAULT_SETTINGS"])), t),
        )
        conn.execute("COMMIT")
    except BaseException:
        conn.execute("ROLLBACK")
        raise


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
        raise APIError(
            422, "invalid", f"unknown fields {sorted(unknown)}; only `name` can be changed", sorted(unknown)[0]
        )
    name = _name(body.get("name"), "")
    db.get_db().execute("UPDATE projects SET name=?, updated=? WHERE id=?", (name, db.now(), pid))
    return jsonify(project_json(get_project(pid)))


@bp.delete("/<pid>")
def delete(pid: str):
    get_project(pid)
    conn = db.get_db()
    active = conn.execute("SELECT id FROM jobs WHERE project_id=? AND state IN ('queued','running')", (pid,)).fetchone()
    if active is not None:
        raise APIError(
            409,
            "busy",
            f"job {active['id']} of this project is queued or running; cancel it "
            f"(POST /api/projects/{pid}/jobs/{active['id']}/cancel) and delete again",
        )
    conn.execute("DELETE FROM events WHERE project_id=?", (pid,))
    conn.execute("DELETE FROM projects WHERE id=?", (pid,))
    current_app.extensions["physmotion.jobs"].cache.drop(pid)
    storage.remove_project(pid)
    return "", 204
