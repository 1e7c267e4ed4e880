"""Scene, body and optimization settings of a project (GET / PUT, each PUT a new version; the
version check answers 409 when another client stored one in between) and replay: the stored
controls simulated under the current scene and body, no optimization."""

from __future__ import annotations

import dataclasses
import json
import time

import jsonschema
import numpy as np
from flask import Blueprint, current_app, jsonify, request

from ..io import schema
from ..physics.losses import LossWeights
from . import data, db, pipeline, storage
from .errors import APIError, json_body
from .jobs import replay_track
from .projects import get_project

bp = Blueprint("documents", __name__, url_prefix="/api/projects/<pid>")
KINDS = ("scene", "body", "settings", "ground")
DEFAULTS = {"scene": {}, "body": {"height_m": None, "mass_kg": None}, "ground": {}}
REPLAY_ARRAYS = ("joints_world", "joints_cam", "root_pos_world", "root_quat_world", "com_world")


def validate(kind: str, doc: dict, fps: float | None = None, image_size=None) -> None:
    """Against shared/schemas/<kind>.schema.json, plus what a schema cannot say (settings: at the project's
    frame rate `fps` and for its video's `image_size` [W, H], when known)."""
    if kind == "settings" and "focal_px" in doc:  # first: its own message says the field of view and the range
        try:
            pipeline.check_focal(doc["focal_px"], image_size)
        except schema.SchemaError as bad:
            raise APIError(422, "invalid", f"settings: {bad}", bad.field) from None
    if kind == "scene":
        schema.validate("scene", doc)
        return
    if kind == "ground":
        validate_ground(doc)
        return
    sch = schema.load_shared(f"schemas/{kind}.schema.json")
    errors = sorted(jsonschema.Draft202012Validator(sch).iter_errors(doc), key=lambda e: list(e.absolute_path))
    if errors:
        e = errors[0]
        field = ".".join(str(p) for p in e.absolute_path) or "(top level)"
        raise APIError(422, "invalid", f"{kind}: {field}: {e.message}", field)
    if kind == "settings":
        names = {f.name for f in dataclasses.fields(LossWeights)}
        for k in doc.get("weights", {}):
            if k not in names:
                raise APIError(
                    422,
                    "invalid",
                    f"settings: weights.{k}: unknown loss term; expected one of {', '.join(sorted(names))}",
                    f"weights.{k}",
                )
        try:
            pipeline.check_settings(doc, fps, image_size)
        except schema.SchemaError as e:
            raise APIError(422, "invalid", f"settings: {e}", e.field) from None


GROUND_MAX_M = 1000.0  # a known plane's point this far from the camera at most


def validate_ground(doc: dict) -> None:
    """A known ground plane (physmotion.ground/1, camera coordinates), or {} for estimated: a normal of
    sane, non-zero length (the engine normalizes it) and a point within GROUND_MAX_M of the camera."""
    if not doc:
        return
    schema.validate("ground", doc)
    n, q = np.asarray(doc["normal"], dtype=float), np.asarray(doc["point"], dtype=float)
    with np.errstate(over="ignore"):
        length, dist = float(np.linalg.norm(n)), float(np.linalg.norm(q))
    if not length > 1e-9:
        raise APIError(
            422,
            "invalid",
            f"ground.normal {n.tolist()} has zero length; give the floor's up direction in "
            "camera coordinates, e.g. [0, -1, 0] for a level camera, or {} to estimate the ground",
            "ground.normal",
        )
    if not length <= 1e6:
        raise APIError(
            422,
            "invalid",
            f"ground.normal has length {length:g}; give a direction of length about 1, "
            "e.g. [0, -1, 0] for a level camera",
            "ground.normal",
        )
    if not dist <= GROUND_MAX_M:
        raise APIError(
            422,
            "invalid",
            f"ground.point is {dist:g} m from the camera; give a point on the floor in metres, "
            f"within {GROUND_MAX_M:g} m (e.g. [0, 1.5, 4])",
            "ground.point",
        )


def current(pid: str, kind: str) -> tuple[int, dict]:
    version, doc = db.latest_document(db.get_db(), pid, kind)
    if doc is None:
        doc = current_app.config["DEFAULT_SETTINGS"] if kind == "settings" else DEFAULTS[kind]
    return version, doc


def _answer(kind: str, version: int, doc: dict):
    resp = jsonify({"version": version, kind: doc})
    resp.headers["ETag"] = f'"{version}"'
    return resp


def _expected_version() -> int:
    raw = request.headers.get("If-Match")
    if raw is None:
        raise APIError(
            428,
            "version_required",
            "send the version you edited in an If-Match header (the ETag of the GET, "
            'e.g. If-Match: "3") so that concurrent edits are not lost',
        )
    try:
        return int(raw.strip().strip('"').removeprefix("W/").strip('"'))
    except ValueError:
        raise APIError(
            400, "bad_version", f"If-Match {raw!r} is not a version number; send the ETag of the GET"
        ) from None


def _project_fps(pid: str) -> float | None:
    path = storage.project_dir(pid) / "detections.json"
    return float(data.cache().get(path)["doc"]["fps"]) if path.exists() else None


def project_image_size(project: dict) -> list[int] | None:
    """[W, H] of the project's images: its detections' image_size, else its video's upright size; None while
    neither is known."""
    path = storage.project_dir(project["id"]) / "detections.json"
    if path.exists():
        return [int(v) for v in data.cache().get(path)["doc"]["image_size"]]
    info = json.loads(project["video_info"] or "{}")
    w, h = int(info.get("width") or 0), int(info.get("height") or 0)
    return [w, h] if w > 0 and h > 0 else None


def _get(pid: str, kind: str):
    get_project(pid)
    return _answer(kind, *current(pid, kind))


def _put(pid: str, kind: str):
    project = get_project(pid)
    expect = _expected_version()
    doc = json_body()
    if kind == "settings":
        validate(kind, doc, _project_fps(pid), project_image_size(project))
    else:
        validate(kind, doc)
    version = db.store_document(db.get_db(), pid, kind, expect, doc)
    if version is None:
        have = current(pid, kind)[0]
        raise APIError(
            409,
            "version_conflict",
            f"the {kind} is at version {have}, not {expect}: another client changed it; "
            f'GET it again, re-apply your edit and PUT with If-Match: "{have}"',
        )
    return _answer(kind, version, doc)


for _kind in KINDS:
    bp.add_url_rule(f"/{_kind}", f"get_{_kind}", lambda pid, k=_kind: _get(pid, k), methods=["GET"])
    bp.add_url_rule(f"/{_kind}", f"put_{_kind}", lambda pid, k=_kind: _put(pid, k), methods=["PUT"])


@bp.post("/replay")
def replay(pid: str):
    """Simulate the current physics job's controls under the current scene, body and ground."""
    project = get_project(pid)
    if not project["physics_job"]:
        raise APIError(409, "no_physics", "nothing to replay: the project has no finished physics job; start one first")
    controls_path = storage.job_dir(pid, project["physics_job"]) / "controls.json"
    det_path = storage.project_dir(pid) / "detections.json"
    t0 = time.time()
    runner = current_app.extensions["physmotion.jobs"]
    rec = runner.cache.get(pid, det_path, current(pid, "ground")[1] or None, current(pid, "settings")[1])
    t1 = time.time()
    versions = {k: current(pid, k)[0] for k in KINDS}
    rec = pipeline.prepared(rec, current(pid, "scene")[1], current(pid, "body")[1])
    cfg = pipeline.optimize_config(current(pid, "settings")[1])
    controls = {int(k): np.asarray(v, dtype=float) for k, v in storage.read_json(controls_path).items()}
    try:
        track, windows = replay_track(rec, cfg, controls)
    except ValueError as e:
        raise APIError(409, "controls_mismatch", str(e)) from None
    t2 = time.time()
    doc = {
        "versions": versions,
        "physics_job": project["physics_job"],
        "track": track,
        "simulate_s": round(t2 - t1, 4),
        "prepare_s": round(t1 - t0, 4),
        "loss": {str(w.start): float(w.record.loss) for w in windows},
    }
    storage.write_json(storage.project_dir(pid) / "replay.json", doc)
    base = f"/api/projects/{pid}/tracks/replay"
    n = len(track["joints_world"])
    return jsonify(
        {
            "simulate_s": doc["simulate_s"],
            "prepare_s": doc["prepare_s"],
            "wall_s": round(time.time() - t0, 4),
            "frames": [track["frames"][0], track["frames"][-1]],
            "n_frames": n,
            "versions": versions,
            "loss": doc["loss"],
            "arrays": {k: storage.array_ref(track[k], f"{base}/{k}.bin") for k in REPLAY_ARRAYS},
            "track": f"{base}",
        }
    )
