"""Data for the studio: the video (HTTP range requests), detections, the result, each track's
arrays as {dtype, shape, href} + little-endian float32 bytes, per-frame data (landmarks detected
and reprojected, contacts and forces), metrics and the body."""

from __future__ import annotations

import bisect
import struct
import threading
import zlib
from collections import OrderedDict
from pathlib import Path

import numpy as np
from flask import Blueprint, Response, current_app, jsonify, request, send_file

from ..physics.losses import project
from . import storage
from .errors import APIError
from .projects import get_project

bp = Blueprint("data", __name__, url_prefix="/api/projects/<pid>")
TRACKS = ("kinematic", "physics", "replay")
TRACK_ARRAYS = (
    "joints_world",
    "joints_cam",
    "root_pos_world",
    "root_quat_world",
    "joint_rotvecs",
    "com_world",
    "lowest_height_world",
)
VIDEO_TYPES = {"mp4": "video/mp4", "mkv": "video/x-matroska", "avi": "video/x-msvideo"}


class FileCache:
    """Parsed JSON files by (path, mtime), the few most recent; arrays converted once."""

    def __init__(self, size: int = 8):
        self.size, self.lock = size, threading.Lock()
        self.items: OrderedDict = OrderedDict()

    def get(self, path: Path) -> dict:
        key = (str(path), path.stat().st_mtime_ns)
        with self.lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
        entry = {"doc": storage.read_json(path), "arrays": {}}
        with self.lock:
            self.items[key] = entry
            while len(self.items) > self.size:
                self.items.popitem(last=False)
        return entry


def cache() -> FileCache:
    return current_app.extensions.setdefault("physmotion.files", FileCache())


def result_path(project: dict, source: str | None = None) -> Path | None:
    """The physics job's result, else the kinematic one (or the one asked for)."""
    d = storage.project_dir(project["id"])
    phys = storage.job_dir(project["id"], project["physics_job"]) / "result.json" if project["physics_job"] else None
    if source in (None, "physics") and phys is not None and phys.exists():
        return phys
    if source in (None, "kinematic") and (d / "kinematic.json").exists():
        return d / "kinematic.json"
    return None


def load_result(pid: str, source: str | None = None) -> dict:
    if source not in (None, "physics", "kinematic"):
        raise APIError(400, "invalid", f"source {source!r}: expected physics or kinematic", "source")
    path = result_path(get_project(pid), source)
    if path is None:
        raise APIError(404, "no_result", "the project has no result yet; run a kinematic or physics job first")
    return cache().get(path)


def track_entry(pid: str, name: str) -> tuple[dict, dict]:
    """(entry, track dict) of a track: kinematic / physics from the result, replay from the last replay."""
    if name not in TRACKS:
        raise APIError(404, "not_found", f"no track {name!r}; expected one of {', '.join(TRACKS)}")
    if name == "replay":
        get_project(pid)
        path = storage.project_dir(pid) / "replay.json"
        if not path.exists():
            raise APIError(404, "no_result", f"no replay yet; POST /api/projects/{pid}/replay first")
        entry = cache().get(path)
        return entry, entry["doc"]["track"]
    entry = load_result(pid, "physics" if name == "physics" else None)
    tracks = entry["doc"]["tracks"]
    if name not in tracks:
        raise APIError(404, "no_result", f"the project has no {name} track yet; run a {name} job first")
    return entry, tracks[name]


def array(entry: dict, track_name: str, track: dict, name: str) -> np.ndarray:
    key = (track_name, name)
    if key not in entry["arrays"]:
        entry["arrays"][key] = np.asarray(track[name], dtype="<f4")
    return entry["arrays"][key]


def track_frames(track: dict) -> list[int]:
    return track.get("frames") or list(range(len(track["joints_world"])))


def frame_runs(frames: list[int]) -> list[list[int]]:
    """[[first, last], ...] runs of consecutive frames (a track of a video in pieces has several)."""
    runs: list[list[int]] = []
    for f in frames:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    return runs


@bp.get("/video")
def video(pid: str):
    project = get_project(pid)
    if not project["video_file"]:
        raise APIError(404, "no_video", "the project was created from detections and has no video")
    path = storage.project_dir(pid) / project["video_file"]
    ext = path.suffix.lstrip(".")
    return send_file(
        path,
        mimetype=VIDEO_TYPES.get(ext, "application/octet-stream"),
        conditional=True,
        download_name=f"video.{ext}",
        max_age=0,
    )


def png_bytes(img: np.ndarray) -> bytes:
    """(H, W, 3) uint8 RGB -> PNG (zlib level 1: fast)."""
    h, w, _ = img.shape
    raw = b"".join(b"\0" + img[y].tobytes() for y in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(raw, 1))
        + chunk(b"IEND", b"")
    )


@bp.get("/frames/<int(signed=True):i>/image.png")
def frame_image(pid: str, i: int):
    """One video frame as PNG, the longer side at most ?max_side= pixels (default 1280)."""
    from ..video.decode import Video, VideoError, scaled_size

    project = get_project(pid)
    if not project["video_file"]:
        raise APIError(404, "no_video", "the project was created from detections and has no video")
    try:
        max_side = int(request.args.get("max_side", 1280))
    except ValueError:
        raise APIError(
            400, "invalid", f"max_side {request.args.get('max_side')!r} is not an integer", "max_side"
        ) from None
    if not 16 <= max_side <= 4096:
        raise APIError(400, "invalid", f"max_side {max_side} must be between 16 and 4096 pixels", "max_side")
    with Video(storage.project_dir(pid) / project["video_file"]) as v:
        n = v.info.frame_count
        if not 0 <= i < n:
            raise APIError(
                404, "out_of_range", f"frame {i} is out of range; the video has frames 0 to {n - 1}", "frame"
            )
        try:
            img = v.frame(i, size=scaled_size(v.info, max_side))
        except VideoError as e:
            current_app.logger.info("frame %d of project %s does not decode: %s", i, pid, e)
            raise APIError(
                422,
                "undecodable",
                f"frame {i} of the video cannot be decoded; the studio plays the video "
                "itself (GET .../video), or upload the video again re-encoded (for example H.264 in MP4)",
            ) from None
    return Response(png_bytes(img), mimetype="image/png", headers={"Cache-Control": "max-age=3600"})


@bp.get("/detections")
def detections(pid: str):
    get_project(pid)
    path = storage.project_dir(pid) / "detections.json"
    if not path.exists():
        raise APIError(404, "no_detections", "the project has no detections yet; run a detect job first")
    return jsonify(cache().get(path)["doc"])


@bp.get("/result")
def result(pid: str):
    """The result; ?summary=1 leaves out the per-frame arrays of the tracks (fetch them as .bin
    from P/tracks) but keeps each track's frames and contacts."""
    doc = load_result(pid, request.args.get("source"))["doc"]
    if request.args.get("summary") in ("1", "true"):
        doc = {
            **doc,
            "tracks": {
                name: {k: v for k, v in t.items() if k in ("frames", "contacts")} | {"n_frames": len(t["joints_world"])}
                for name, t in doc["tracks"].items()
            },
        }
    return jsonify(doc)


@bp.get("/metrics")
def metrics(pid: str):
    return jsonify(load_result(pid)["doc"].get("metrics", {}))


@bp.get("/body_description")
def body_description(pid: str):
    return jsonify(load_result(pid)["doc"]["body"])


def available_tracks(pid: str):
    """(name, entry, track, frames) of each track the project has now; missing ones are skipped."""
    for name in TRACKS:
        try:
            entry, track = track_entry(pid, name)
        except APIError:
            continue
        yield name, entry, track, track_frames(track)


@bp.get("/tracks")
def tracks(pid: str):
    """Each available track: its frames and where to fetch its arrays."""
    out = {}
    for name, _entry, track, frames in available_tracks(pid):
        base = f"/api/projects/{pid}/tracks/{name}"
        out[name] = {
            "frames": [frames[0], frames[-1]],
            "n_frames": len(frames),
            "runs": frame_runs(frames),
            "arrays": {
                k: {"dtype": "float32", "shape": list(np.shape(track[k])), "href": f"{base}/{k}.bin"}
                for k in TRACK_ARRAYS
                if k in track
            },
        }
    return jsonify({"tracks": out})


@bp.get("/tracks/<name>/<array_name>.bin")
def track_array(pid: str, name: str, array_name: str):
    entry, track = track_entry(pid, name)
    if array_name not in TRACK_ARRAYS or array_name not in track:
        raise APIError(
            404, "not_found", f"track {name} has no array {array_name!r}; expected one of {', '.join(TRACK_ARRAYS)}"
        )
    a = array(entry, name, track, array_name)
    return Response(
        a.tobytes(),
        mimetype="application/octet-stream",
        headers={"X-Array-Dtype": "float32", "X-Array-Shape": ",".join(map(str, a.shape))},
    )


def _project_2d(p_cam: np.ndarray, camera: dict) -> list:
    return np.round(project(p_cam, np.eye(4), camera), 3).tolist()


@bp.get("/frames/<int(signed=True):i>")
def frame(pid: str, i: int):
    """One frame: detected landmarks, and per track joints (world, camera), reprojected landmarks
    (pixels), centre of mass and (physics) contacts with normal forces."""
    get_project(pid)
    det_path = storage.project_dir(pid) / "detections.json"
    if not det_path.exists():
        raise APIError(404, "no_detections", "the project has no detections yet; run a detect job first")
    det = cache().get(det_path)["doc"]
    T = len(det["frames"])
    if not 0 <= i < T:
        raise APIError(404, "out_of_range", f"frame {i} is out of range; the project has frames 0 to {T - 1}", "frame")
    out = {
        "frame": i,
        "n_frames": T,
        "time_s": round(i / det["fps"], 6),
        "detections": det["frames"][i]["keypoints"],
        "layout": det["layout"],
        "tracks": {},
    }
    for name, entry, track, frames in available_tracks(pid):
        k = bisect.bisect_left(frames, i)  # the row of frame i (a track in pieces skips frames)
        if k >= len(frames) or frames[k] != i:
            continue
        camera = entry["doc"].get("camera") if name != "replay" else load_result(pid)["doc"].get("camera")
        cam = array(entry, name, track, "joints_cam")[k].astype(float)
        t = {
            "joints_world": track["joints_world"][k],
            "joints_cam": track["joints_cam"][k],
            "com_world": track["com_world"][k] if "com_world" in track else None,
            "reprojected": _project_2d(cam, camera) if camera else None,
        }
        if "contacts" in track:
            t["contacts"] = track["contacts"][k]
        out["tracks"][name] = t
    return jsonify(out)
