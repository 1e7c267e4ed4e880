"""Jobs of a project: start (detect, kinematic, physics over all frames or a range), list, get,
cancel, resume; the finished windows of a physics job (readable while later ones still run)."""

from __future__ import annotations

import json
import math

import numpy as np
from flask import Blueprint, Response, current_app, jsonify

from ..io.schema import SchemaError
from . import data, db, documents, pipeline, storage
from .errors import APIError, json_body, not_found
from .jobs import ACTIVE, KINDS, RESUMABLE, window_event
from .projects import get_project

bp = Blueprint("jobs", __name__, url_prefix="/api/projects/<pid>/jobs")
DOCUMENTS = ("scene", "body", "settings", "ground")  # snapshot into each kinematic / physics job
WINDOW_ARRAYS = ("joints_world", "base_pos", "base_quat", "joint_quat")


def runner():
    return current_app.extensions["physmotion.jobs"]


def get_job(pid: str, jid: str) -> dict:
    """The job, which must belong to project `pid` (no reaching another project's job)."""
    get_project(pid)
    listing = f"/api/projects/{pid}/jobs"
    if not storage.ID_RE.match(jid or ""):
        raise not_found("job", jid, listing)
    row = db.get_db().execute("SELECT * FROM jobs WHERE id=? AND project_id=?", (jid, pid)).fetchone()
    if row is None:
        raise not_found("job", jid, listing)
    return db.job_dict(row)


def job_json(job: dict) -> dict:
    pid, jid = job["project_id"], job["id"]
    out = {k: v for k, v in job.items() if k != "params"}
    out["frames"] = job["params"].get("frames")
    if job["kind"] == "detect":
        out["subject"] = job["params"].get("subject")
    if job["kind"] == "physics":
        out["windows_finished"] = len(storage.list_windows(pid, jid))
        out["plan"] = _plan(pid, job)
    out["links"] = {
        "self": f"/api/projects/{pid}/jobs/{jid}",
        "events": f"/api/projects/{pid}/events?job={jid}",
        "windows": f"/api/projects/{pid}/jobs/{jid}/windows",
    }
    return out


def _plan(pid: str, job: dict) -> list[dict] | None:
    """The job's windows (start, end, keep_end) as the engine plans them, for the studio's timeline
    (per piece of the video: long gaps with no person, and the trim, leave frames out)."""
    from ..io.observations import MAX_GAP_S, doc_pieces, observed_frames
    from ..reconstruct import plan_pieces

    path = storage.project_dir(pid) / "detections.json"
    if not path.exists():
        return None
    try:
        settings = job["params"].get("settings") or {}
        cfg = pipeline.optimize_config(settings)
        entry = data.cache().get(path)
        doc = entry["doc"]
        if "observed" not in entry:
            entry["observed"] = observed_frames(doc)
        frames = pipeline.frame_settings(settings)
        pieces = doc_pieces(doc, frames.get("max_gap_s", MAX_GAP_S), frames.get("trim"), entry["observed"])
        plan = plan_pieces(pieces, cfg.at_fps(float(doc["fps"])))
    except (ValueError, TypeError):
        return None
    return [{"window": k, "start": s, "end": e, "keep_end": keep} for k, (s, e, keep) in enumerate(plan)]


def n_frames(pid: str) -> int:
    path = storage.project_dir(pid) / "detections.json"
    if not path.exists():
        raise APIError(
            409,
            "no_detections",
            "the project has no detections yet; start a detect job first "
            '({"kind": "detect"}) and wait for it to finish',
        )
    return len(storage.read_json(path)["frames"])


def _frames(value, pid: str) -> list[int]:
    T = n_frames(pid)
    ok = (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    )
    if not ok or not (0 <= value[0] <= value[1] < T):
        raise APIError(
            422,
            "out_of_range",
            f"frames {json.dumps(value)} must be [first, last] with 0 <= first <= last <= {T - 1} "
            f"(the project has {T} frames)",
            "frames",
        )
    return value


def _subject(value, project: dict) -> dict:
    """A detect job's subject {"frame": i, "x": px, "y": px}: a frame of the video (within the server's
    DETECT_MAX_FRAMES) and a pixel of its upright image; a 422 naming the field otherwise."""
    if not isinstance(value, dict) or set(value) != {"frame", "x", "y"}:
        raise APIError(
            422,
            "invalid",
            f"subject {json.dumps(value)[:200]} must be an object {{frame, x, y}}: the frame index and the "
            "pixel of the upright video where the person to follow is",
            "subject",
        )
    info = json.loads(project["video_info"] or "{}")
    frames = int(info.get("frame_count") or 0)
    cap = current_app.config.get("DETECT_MAX_FRAMES")
    n = min(frames, int(cap)) if cap else frames
    frame = value["frame"]
    if not isinstance(frame, int) or isinstance(frame, bool) or not 0 <= frame < n:
        why = f"the video has {frames} frames" + (f", detection reads the first {n}" if n < frames else "")
        raise APIError(
            422,
            "out_of_range",
            f"subject.frame {json.dumps(frame)} must be a frame 0..{n - 1} ({why})",
            "subject.frame",
        )
    size = {"x": int(info.get("width") or 0), "y": int(info.get("height") or 0)}
    for axis in ("x", "y"):
        v = value[axis]
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        if not ok or not 0 <= v < size[axis]:
            raise APIError(
                422,
                "out_of_range",
                f"subject.{axis} {json.dumps(v)} must be a pixel 0 <= {axis} < {size[axis]} of the "
                f"{size['x']}x{size['y']} video",
                f"subject.{axis}",
            )
    return {"frame": frame, "x": float(value["x"]), "y": float(value["y"])}


@bp.post("")
def start(pid: str):
    """{"kind": "detect" | "kinematic" | "physics", "frames": [first, last] (physics only, optional),
    "subject": {"frame", "x", "y"} (detect only, optional: the person to follow, else the first found)}"""
    project = get_project(pid)
    body = json_body()
    unknown = set(body) - {"kind", "frames", "subject"}
    if unknown:
        raise APIError(
            422, "invalid", f"unknown fields {sorted(unknown)}; expected kind, frames and subject", sorted(unknown)[0]
        )
    kind = body.get("kind")
    if kind not in KINDS:
        raise APIError(422, "invalid", f"kind {kind!r} is not a job kind; expected one of {', '.join(KINDS)}", "kind")
    conn = db.get_db()
    params: dict = {}
    if kind == "detect" and not project["video_file"]:
        raise APIError(409, "no_video", "the project was created from detections and has no video to detect in")
    if kind in ("kinematic", "physics"):
        T = n_frames(pid)
        for k in DOCUMENTS:
            params[k] = db.latest_document(conn, pid, k)[1]
        params["versions"] = {k: db.latest_document(conn, pid, k)[0] for k in DOCUMENTS}
        trim = (params["settings"] or {}).get("trim")
        if trim is not None and not 0 <= trim[0] <= trim[1] < T:
            raise APIError(
                422,
                "out_of_range",
                f"settings.trim {json.dumps(trim)} must be [first, last] with 0 <= first <= "
                f"last <= {T - 1} (the project has {T} frames); change it with PUT .../settings",
                "trim",
            )
        try:  # saved before the video's size was known, perhaps: checked against the detections' images
            pipeline.check_focal((params["settings"] or {}).get("focal_px"), documents.project_image_size(project))
        except SchemaError as e:
            raise APIError(422, "out_of_range", f"settings.{e}; change it with PUT .../settings", e.field) from None
    if "subject" in body:
        if kind != "detect":
            raise APIError(422, "invalid", "subject applies to detect jobs only", "subject")
        params["subject"] = _subject(body["subject"], project)
    if "frames" in body:
        if kind != "physics":
            raise APIError(422, "invalid", "frames applies to physics jobs only", "frames")
        params["frames"] = _frames(body["frames"], pid)
        if not project["physics_job"]:
            raise APIError(
                409,
                "no_physics",
                "re-optimizing a frame range needs a finished physics job over all frames; "
                "start one without frames first",
            )
        params["base_job"] = project["physics_job"]
    jid = runner().submit(conn, pid, kind, params)
    resp = jsonify(job_json(get_job(pid, jid)))
    resp.status_code = 202
    resp.headers["Location"] = f"/api/projects/{pid}/jobs/{jid}"
    return resp


@bp.get("")
def list_jobs(pid: str):
    get_project(pid)
    rows = db.get_db().execute("SELECT * FROM jobs WHERE project_id=? ORDER BY created", (pid,)).fetchall()
    return jsonify({"jobs": [job_json(db.job_dict(r)) for r in rows]})


@bp.get("/<jid>")
def get(pid: str, jid: str):
    return jsonify(job_json(get_job(pid, jid)))


@bp.post("/<jid>/cancel")
def cancel(pid: str, jid: str):
    job = get_job(pid, jid)
    if job["state"] not in ACTIVE or not runner().cancel(db.get_db(), job):
        state = get_job(pid, jid)["state"]
        raise APIError(409, "not_active", f"job {jid} is {state}; only queued or running jobs can be cancelled")
    resp = jsonify(job_json(get_job(pid, jid)))
    resp.status_code = 202
    return resp


@bp.post("/<jid>/resume")
def resume(pid: str, jid: str):
    """Queue a stopped job again. The state change is one conditional UPDATE: of concurrent
    resumes exactly one is accepted, the others get 409."""
    job = get_job(pid, jid)
    active = (
        db.get_db()
        .execute("SELECT id FROM jobs WHERE project_id=? AND state IN ('queued','running')", (pid,))
        .fetchone()
    )
    if job["state"] not in RESUMABLE or not runner().resume(db.get_db(), job):
        state = get_job(pid, jid)["state"]
        raise APIError(
            409, "not_resumable", f"job {jid} is {state}; only interrupted, failed or cancelled jobs can be resumed"
        )
    resp = jsonify(job_json(get_job(pid, jid)) | {"queued_behind": active["id"] if active else None})
    resp.status_code = 202
    return resp


@bp.get("/<jid>/windows")
def windows(pid: str, jid: str):
    job = get_job(pid, jid)
    docs = [storage.read_json(p) for p in storage.list_windows(pid, jid)]
    n = (job["progress"] or {}).get("n_windows")
    return jsonify({"windows": [window_event(pid, jid, d, n) for d in docs]})


def _window_doc(pid: str, jid: str, start: int) -> dict:
    get_job(pid, jid)
    path = storage.window_path(pid, jid, start)
    if not path.exists():
        raise APIError(
            404,
            "not_found",
            f"window starting at frame {start} of job {jid} has not finished (or does not "
            "exist); list the finished ones at .../windows",
        )
    return storage.read_json(path)


@bp.get("/<jid>/windows/<int:start>")
def window(pid: str, jid: str, start: int):
    doc = _window_doc(pid, jid, start)
    return jsonify(
        {k: doc[k] for k in ("index", "start", "end", "keep_end", "frames", "loss_history", "evaluations", "wall_s")}
        | {
            "loss": doc["record"]["loss"],
            "terms": doc["record"]["terms"],
            "contacts": doc["record"]["contacts"][: len(doc["frames"])],
        }
    )


@bp.get("/<jid>/windows/<int:start>/<name>.bin")
def window_array(pid: str, jid: str, start: int, name: str):
    if name not in WINDOW_ARRAYS:
        raise APIError(404, "not_found", f"no window array {name!r}; expected one of {', '.join(WINDOW_ARRAYS)}")
    doc = _window_doc(pid, jid, start)
    n = len(doc["frames"])
    arr = doc["joints_world"] if name == "joints_world" else doc["record"][name][:n]
    shape = np.asarray(arr).shape
    return Response(
        storage.array_bytes(arr),
        mimetype="application/octet-stream",
        headers={"X-Array-Dtype": "float32", "X-Array-Shape": ",".join(map(str, shape))},
    )
