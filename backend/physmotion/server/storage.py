"""Files of a project under the data directory. Names are generated here (32 hex digit ids, fixed
file names), never taken from a request, and every id is checked before it becomes a path.

    DATA_DIR/projects/<project id>/
        video.<ext>            the upload (extension from its content)
        detections.json        physmotion.detections/1
        kinematic.json         physmotion.result/1 without the physics track
        jobs/<job id>/windows/w<start>.json   one finished physics window (atomic; rewritten only when the
                                              engine re-optimizes the window after it, see docs/user/service.md)
        jobs/<job id>/result.json             the physics job's result
        replay.json            the last replay
"""

from __future__ import annotations

import json
import os
import re
import shutil
import uuid
from pathlib import Path

import numpy as np
from flask import current_app

from ..io.schema import write_atomic, write_json_atomic
from .errors import APIError, not_found

ID_RE = re.compile(r"^[0-9a-f]{32}$")


def new_id() -> str:
    return uuid.uuid4().hex


def check_id(value: str, what: str = "project") -> str:
    """`value` if it is a well-formed id, else 404 (no path is ever built from anything else)."""
    if not ID_RE.match(value or ""):
        raise not_found(what, value)
    return value


def data_dir() -> Path:
    return Path(current_app.config["DATA_DIR"])


def project_dir(pid: str, root: Path | None = None) -> Path:
    return (root or data_dir()) / "projects" / check_id(pid)


def job_dir(pid: str, jid: str, root: Path | None = None) -> Path:
    return project_dir(pid, root) / "jobs" / check_id(jid, "job")


def windows_dir(pid: str, jid: str, root: Path | None = None) -> Path:
    return job_dir(pid, jid, root) / "windows"


def window_path(pid: str, jid: str, start: int, root: Path | None = None) -> Path:
    return windows_dir(pid, jid, root) / f"w{int(start):05d}.json"


def list_windows(pid: str, jid: str, root: Path | None = None) -> list[Path]:
    d = windows_dir(pid, jid, root)
    return sorted(d.glob("w[0-9][0-9][0-9][0-9][0-9].json")) if d.is_dir() else []


def read_json(path: Path) -> dict:
    with open(path) as f:
        return json.load(f)


def write_json(path: Path, doc: dict) -> None:
    """Atomic (temporary file + rename) and durable (fsync) JSON write."""
    write_json_atomic(path, doc)
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_bytes_atomic(path: Path, data_iter) -> int:
    """Stream chunks into a temporary file beside `path`, then rename; returns the size."""
    return write_atomic(path, data_iter)


def sweep(app) -> list[str]:
    """At start, what a killed process left: project folders that have no project row (an upload
    killed before its row was written) and temporary files of atomic writes that never finished
    (".<name>.<random>.tmp"). One server per data directory, so nothing of them is in use."""
    from . import db

    root = Path(app.config["DATA_DIR"]) / "projects"
    if not root.is_dir():
        return []
    conn = db.connect(app.config["DATABASE"])
    try:
        known = {r["id"] for r in conn.execute("SELECT id FROM projects").fetchall()}
    finally:
        conn.close()
    removed = []
    for d in root.iterdir():
        if d.is_dir() and ID_RE.match(d.name) and d.name not in known:
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d.name)
        elif d.is_dir():
            removed += [str(t.relative_to(root)) for t in _stale_temporaries(d)]
    if removed:
        app.logger.info("removed what an interrupted run left in %s: %s", root, ", ".join(removed[:20]))
    return removed


def _stale_temporaries(d: Path) -> list[Path]:
    out = []
    for t in d.rglob(".*.tmp"):
        if t.is_file():
            t.unlink(missing_ok=True)
            out.append(t)
    return out


def remove_project(pid: str) -> None:
    shutil.rmtree(project_dir(pid), ignore_errors=True)


# --- arrays for the browser: {dtype, shape, href} + little-endian bytes ------------------------------
ARRAY_DTYPE = "<f4"


def array_ref(arr, href: str) -> dict:
    a = np.asarray(arr)
    return {"dtype": "float32", "shape": list(a.shape), "href": href}


def array_bytes(arr) -> bytes:
    return np.ascontiguousarray(np.asarray(arr, dtype=float), dtype=ARRAY_DTYPE).tobytes()


def bad_request(code: str, message: str, field: str | None = None) -> APIError:
    return APIError(400, code, message, field)
