"""The OpenAPI 3.1 description of the API, served at /api/openapi.json (a test checks it against
the app's routes, both ways)."""

from __future__ import annotations

import re

from flask import Blueprint, jsonify

from .. import __version__

bp = Blueprint("openapi", __name__)

P = "/api/projects/{pid}"
J = P + "/jobs/{jid}"
JSON, BIN, SSE = "application/json", "application/octet-stream", "text/event-stream"
# (method, path, summary, request media type or None, success status, response media type)
OPERATIONS = [
    ("get", "/api/openapi.json", "This document", None, "200", JSON),
    ("get", "/api/health", "Liveness and versions", None, "200", JSON),
    (
        "post",
        "/api/projects",
        "Create a project from a video (multipart field `video`, type checked by content, size limited: 413) "
        "or from detections (multipart field `detections`, or JSON {name, detections}), or from a built-in sample "
        "(JSON {sample: pose2sim, name?})",
        "multipart/form-data",
        "201",
        JSON,
    ),
    ("get", "/api/projects", "List projects", None, "200", JSON),
    ("get", P, "Get a project", None, "200", JSON),
    ("patch", P, "Rename a project: {name}", JSON, "200", JSON),
    ("delete", P, "Delete a project and its files (409 while a job is queued or running)", None, "204", None),
    ("post", P + "/jobs", "Start a job: {kind: detect|kinematic|physics, frames?: [first, last]}", JSON, "202", JSON),
    ("get", P + "/jobs", "List the project's jobs", None, "200", JSON),
    ("get", J, "Get a job (state, progress, error; physics: the window plan)", None, "200", JSON),
    ("post", J + "/cancel", "Cancel a queued or running job", None, "202", JSON),
    (
        "post",
        J + "/resume",
        "Resume an interrupted, failed or cancelled job after its last finished window",
        None,
        "202",
        JSON,
    ),
    ("get", J + "/windows", "Finished windows of a physics job, with array hrefs", None, "200", JSON),
    ("get", J + "/windows/{start}", "One finished window: loss history, terms, contacts", None, "200", JSON),
    (
        "get",
        J + "/windows/{start}/{name}.bin",
        "One window array (joints_world, base_pos, base_quat, joint_quat), "
        "little-endian float32, shape in X-Array-Shape",
        None,
        "200",
        BIN,
    ),
    (
        "get",
        P + "/events",
        "Server-Sent Events (ids increase; resume with Last-Event-ID or ?after=; ?job= ends with that job)",
        None,
        "200",
        SSE,
    ),
    ("get", P + "/scene", "The scene (ETag: its version)", None, "200", JSON),
    (
        "put",
        P + "/scene",
        "Store a new scene version (shared/schemas/scene.schema.json; If-Match: version, else 428; stale: 409)",
        JSON,
        "200",
        JSON,
    ),
    ("get", P + "/body", "The body size (height_m, mass_kg)", None, "200", JSON),
    ("put", P + "/body", "Store a new body version (shared/schemas/body.schema.json; If-Match)", JSON, "200", JSON),
    ("get", P + "/settings", "The optimization settings", None, "200", JSON),
    ("put", P + "/settings", "Store new settings (shared/schemas/settings.schema.json; If-Match)", JSON, "200", JSON),
    ("get", P + "/ground", "The known ground plane ({} when estimated)", None, "200", JSON),
    (
        "put",
        P + "/ground",
        "Store a known ground plane (physmotion.ground/1 in camera coordinates, or {} to estimate; If-Match)",
        JSON,
        "200",
        JSON,
    ),
    (
        "post",
        P + "/replay",
        "Simulate the stored controls under the current scene and body (no optimization)",
        None,
        "200",
        JSON,
    ),
    ("get", P + "/video", "The uploaded video (supports Range requests)", None, "200", "video/mp4"),
    ("get", P + "/detections", "The detections (physmotion.detections/1)", None, "200", JSON),
    (
        "get",
        P + "/result",
        "The result (physmotion.result/1); ?source=physics|kinematic; ?summary=1 without the tracks' "
        "per-frame arrays (frames and contacts kept)",
        None,
        "200",
        JSON,
    ),
    ("get", P + "/metrics", "The result's metrics", None, "200", JSON),
    ("get", P + "/body_description", "The simulated body of the result (links, capsules, masses)", None, "200", JSON),
    ("get", P + "/tracks", "The available tracks (kinematic, physics, replay) with array hrefs", None, "200", JSON),
    ("get", P + "/tracks/{name}/{array_name}.bin", "One track array, little-endian float32", None, "200", BIN),
    (
        "get",
        P + "/frames/{i}",
        "One frame: detected and reprojected landmarks, joints, COM, contacts and forces",
        None,
        "200",
        JSON,
    ),
    ("get", P + "/frames/{i}/image.png", "One video frame as PNG (?max_side=, default 1280)", None, "200", "image/png"),
    ("get", P + "/export", "Export the motion: ?format=bvh|glb|csv|json&track=physics|kinematic", None, "200", BIN),
]
ERROR = {
    "type": "object",
    "required": ["error"],
    "properties": {
        "error": {
            "type": "object",
            "required": ["code", "message"],
            "properties": {
                "code": {"type": "string"},
                "message": {"type": "string"},
                "field": {"type": ["string", "null"]},
            },
        }
    },
}


SECURITY = {
    "bearer": {"type": "http", "scheme": "bearer", "description": "PHYSMOTION_TOKEN, or the one the server printed"},
    "studioCookie": {
        "type": "apiKey",
        "in": "cookie",
        "name": "physmotion_token",
        "description": "set by opening the printed link (/?token=...)",
    },
}


def _params(path: str) -> list[dict]:
    out: list[dict] = []
    for name in re.findall(r"{(\w+)}", path):
        typ = {"type": "integer"} if name in ("start", "i") else {"type": "string"}
        if name in ("pid", "jid"):
            typ = {"type": "string", "pattern": "^[0-9a-f]{32}$"}
        out.append({"name": name, "in": "path", "required": True, "schema": typ})
    return out


def document() -> dict:
    paths: dict = {}
    for method, path, summary, req, status, media in OPERATIONS:
        op: dict = {
            "summary": summary,
            "parameters": _params(path),
            "responses": {
                status: {"description": "success"} | ({"content": {media: {}}} if media else {}),
                "4XX": {
                    "description": "the request is wrong: the message says how",
                    "content": {JSON: {"schema": {"$ref": "#/components/schemas/Error"}}},
                },
            },
        }
        if method == "put":
            op["parameters"].append(
                {"name": "If-Match", "in": "header", "required": True, "schema": {"type": "string"}}
            )
        if path.endswith("/events"):
            op["parameters"].append(
                {"name": "Last-Event-ID", "in": "header", "required": False, "schema": {"type": "string"}}
            )
        if req:
            op["requestBody"] = {"required": True, "content": {req: {}}}
        if path == "/api/health":
            op["security"] = [{}]  # liveness needs no token
        paths.setdefault(path, {})[method] = op
    return {
        "openapi": "3.1.0",
        "info": {
            "title": "physmotion",
            "version": "1",
            "description": "Physically plausible 3d motion from monocular video: projects, jobs, "
            "streamed results, scene editing, replay, export.",
        },
        "paths": paths,
        "components": {"schemas": {"Error": ERROR}, "securitySchemes": SECURITY},
        # the token: required off loopback, optional on it (server/guard.py, docs/user/service.md "Access")
        "security": [{"bearer": []}, {"studioCookie": []}, {}],
    }


@bp.get("/api/openapi.json")
def openapi():
    return jsonify(document())


@bp.get("/api/health")
def health():
    from . import db

    return jsonify({"status": "ok", "version": __version__, "schema_version": db.SCHEMA_VERSION, "api": "1"})
