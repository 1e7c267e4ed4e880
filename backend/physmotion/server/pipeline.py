"""The bridge between the service and the engine: settings -> OptimizeConfig, one cached
`Reconstruction` per project (the kinematic stage runs once), finished windows to and from files.

A window file holds everything `Reconstruction.result` needs to rebuild the WindowResult exactly
(JSON floats round-trip exactly), plus the handover the next window starts from, so a job that was
killed resumes from its last file as if it had never stopped.
"""

from __future__ import annotations

import copy
import hashlib
import inspect
import json
import math
import pickle
import threading
from pathlib import Path

import numpy as np

from ..io.schema import SchemaError, load_shared, to_plain
from ..kinematic.fit import KinematicConfig
from ..kinematic.focal import focal_of_fov, fov_deg
from ..physics.optimize import (
    FPS_RANGE,
    Handover,
    OptimizeConfig,
    WindowResult,
    check_windows,
    config_for_budget,
    optimize_windows,
)
from ..physics.rollout import WindowRecord
from ..physics.sim import SimState
from ..reconstruct import Reconstruction, make_executor
from . import storage

# The settings document's fields are the properties of shared/schemas/settings.schema.json, routed so:
# `budget` picks the preset (config_for_budget), `weights` are LossWeights fields over the default weights,
# FRAME_KEYS choose the frames to reconstruct (Reconstruction's trim, KinematicConfig.max_gap_s), CAMERA_KEYS
# the camera (focal_px: Reconstruction's fx; null or absent: estimated), and every other property is the
# OptimizeConfig field of its name (SETTINGS_KEYS; a test keeps them in step). Frame and camera keys decide
# the kinematic stage: changing one re-runs it (and the physics after it), not the detection.
SETTINGS_PROPERTIES = load_shared("schemas/settings.schema.json")["properties"]
DEFAULT_BUDGET = SETTINGS_PROPERTIES["budget"]["default"]
FRAME_KEYS = ("trim", "max_gap_s")
CAMERA_KEYS = ("focal_px",)
SETTINGS_KEYS = tuple(k for k in SETTINGS_PROPERTIES if k not in ("budget", "weights", *FRAME_KEYS, *CAMERA_KEYS))
# a given focal length must mean a diagonal field of view in this range (fov = 2 atan(diagonal / 2 / f));
# the schema says it once, for the studio's check too
FOV_RANGE_DEG = tuple(float(v) for v in SETTINGS_PROPERTIES["focal_px"]["x-diagonal-fov-deg"])
REFERENCE_FPS = 30.0  # the rate the windows are checked at while a project has no detections yet
SAVED_ARRAYS = ("base_pos", "base_quat", "joint_quat", "joints_world")


def optimize_config(settings: dict) -> OptimizeConfig:
    """Settings document (shared/schemas/settings.schema.json) -> OptimizeConfig."""
    overrides = {k: settings[k] for k in SETTINGS_KEYS if k in settings}
    if "weights" in settings:
        overrides["weights"] = settings["weights"]  # a dict of LossWeights fields (config_for_budget)
    return config_for_budget(settings.get("budget", DEFAULT_BUDGET), **overrides)


def focal_range(image_size) -> tuple[float, float]:
    """(shortest, longest) focal length in pixels a W x H video may be given: a diagonal field of view of
    FOV_RANGE_DEG[1] down to FOV_RANGE_DEG[0] degrees."""
    w, h = float(image_size[0]), float(image_size[1])
    return focal_of_fov(FOV_RANGE_DEG[1], w, h), focal_of_fov(FOV_RANGE_DEG[0], w, h)


def check_focal(value, image_size=None) -> None:
    """settings.focal_px: null (estimate it) or a positive, finite number of pixels whose diagonal field of
    view on this W x H video (`image_size`, when known) is within FOV_RANGE_DEG. Raises SchemaError naming
    focal_px, with the field of view the value implies and the valid range in pixels."""
    if value is None:
        return
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not number or not math.isfinite(value) or value <= 0:
        shown = json.dumps(value)[:60] if not isinstance(value, float) or math.isfinite(value) else str(value)
        raise SchemaError(
            f"focal_px {shown} is not a focal length: give a positive number of pixels "
            "(e.g. the image diagonal for a 53° diagonal field of view), or null to estimate it",
            field="focal_px",
        )
    if image_size is None:
        return
    w, h = int(image_size[0]), int(image_size[1])
    lo, hi = focal_range((w, h))
    if not lo <= value <= hi:
        fov = fov_deg(float(value), w, h)
        for digits in (1, 2, 3, 4):  # 4.9998, not 5.0: a refused value never reads as a bound
            shown = f"{fov:.{digits}f}"
            if float(shown) not in FOV_RANGE_DEG:
                break
        raise SchemaError(
            f"focal_px {value:g} px gives a {shown}° diagonal field of view on this {w}x{h} video, outside "
            f"{FOV_RANGE_DEG[0]:g}°-{FOV_RANGE_DEG[1]:g}°; give {math.ceil(lo)} to {math.floor(hi)} px, "
            "or null to estimate it",
            field="focal_px",
        )


def check_settings(settings: dict, fps: float | None = None, image_size=None) -> None:
    """Relations the schema cannot say, by the engine's own rules: OptimizeConfig's checks (config_for_budget)
    and the window rule (at_fps, check_windows) at `fps`, the project's frame rate (REFERENCE_FPS while it is
    unknown or outside the engine's range; a physics job plans at its own); focal_px against the video's
    `image_size` [W, H] when known (check_focal). Raises SchemaError naming the field."""
    check_focal(settings.get("focal_px"), image_size)
    trim = settings.get("trim")
    if trim is not None and trim[0] > trim[1]:
        raise SchemaError(f"trim {trim}: the first frame comes after the last; give [first, last]", field="trim")
    if fps is None or not FPS_RANGE[0] <= fps <= FPS_RANGE[1]:
        fps = REFERENCE_FPS
    try:
        check_windows(optimize_config(settings).at_fps(fps))
    except ValueError as e:  # the engine's messages start with the field's name
        name = str(e).split(" ", 1)[0].rstrip(":")
        raise SchemaError(str(e), field=name if name in SETTINGS_PROPERTIES else None) from None


def frame_settings(settings: dict | None) -> dict:
    """The settings that decide which frames are reconstructed."""
    settings = settings or {}
    return {k: settings[k] for k in FRAME_KEYS if settings.get(k) is not None}


def kinematic_settings(settings: dict | None) -> dict:
    """The settings the kinematic stage depends on: the frames (frame_settings) and the camera (focal_px)."""
    settings = settings or {}
    return frame_settings(settings) | {k: settings[k] for k in CAMERA_KEYS if settings.get(k) is not None}


class ReconstructionCache:
    """One kinematic reconstruction per project, rebuilt when its detections file changes. Kept in
    memory and in `reconstruction.pickle` beside the detections (written by this server only), so
    a restarted server does not redo the kinematic stage; a pickle that does not load (another
    version of the engine) or belongs to other detections is rebuilt."""

    FILE = "reconstruction.pickle"

    def __init__(self):
        self._lock = threading.Lock()
        self._locks: dict[str, threading.Lock] = {}
        self._items: dict[str, tuple[str, Reconstruction]] = {}

    def get(
        self, pid: str, detections_path: Path, ground: dict | None = None, settings: dict | None = None
    ) -> Reconstruction:
        """The project's reconstruction of these detections (and this known ground, if any; the frames
        the settings' trim and max_gap_s choose, and their focal_px when given)."""
        with self._lock:
            lock = self._locks.setdefault(pid, threading.Lock())
        frames = kinematic_settings(settings)
        with lock:
            key = cache_key(detections_path, ground) + (f"|{json.dumps(frames, sort_keys=True)}" if frames else "")
            hit = self._items.get(pid)
            if hit is None or hit[0] != key:
                hit = (key, self._load(detections_path, key) or self._build(detections_path, key, ground, frames))
                self._items[pid] = hit
            return hit[1]

    def _load(self, detections_path: Path, key: str) -> Reconstruction | None:
        path = detections_path.with_name(self.FILE)
        try:
            with open(path, "rb") as f:
                stored_key, rec = pickle.load(f)
        except Exception:  # missing, truncated or from another engine version: rebuild
            return None
        return rec if stored_key == key and isinstance(rec, Reconstruction) else None

    def _build(
        self, detections_path: Path, key: str, ground: dict | None, frames: dict | None = None
    ) -> Reconstruction:
        frames = frames or {}
        kcfg = KinematicConfig(max_gap_s=frames["max_gap_s"]) if "max_gap_s" in frames else None
        rec = Reconstruction(
            storage.read_json(detections_path),
            ground=ground or None,
            kinematic=kcfg,
            trim=frames.get("trim"),
            fx=frames.get("focal_px"),
        )
        blob = pickle.dumps((key, rec), protocol=pickle.HIGHEST_PROTOCOL)
        storage.write_bytes_atomic(detections_path.with_name(self.FILE), [blob])
        return rec

    def drop(self, pid: str) -> None:
        with self._lock:
            self._items.pop(pid, None)


PICKLE_FORMAT = (
    2  # bumped when a Reconstruction's attributes change (2: detections with pieces): older pickles are rebuilt
)


def cache_key(detections_path: Path, ground: dict | None) -> str:
    """Identity of a reconstruction's inputs: the detections file's size and hash, and the ground (and
    the layout of the pickled object)."""
    data = detections_path.read_bytes()
    return (
        f"{len(data)}:{hashlib.sha256(data).hexdigest()}|{json.dumps(ground or None, sort_keys=True)}"
        f"|format {PICKLE_FORMAT}"
    )


def prepared(rec: Reconstruction, scene: dict | None, body: dict | None) -> Reconstruction:
    """A copy of the cached reconstruction with this scene and body (the cache stays untouched:
    set_body and set_scene replace attributes, they do not mutate shared arrays)."""
    r = copy.copy(rec)
    r.timing = dict(rec.timing)
    body = body or {}
    if body.get("height_m") is not None or body.get("mass_kg") is not None:
        r.set_body(body.get("height_m"), body.get("mass_kg"))
    else:
        r.set_body(None, None)
    r.set_scene(scene or None)
    return r


def optimize(
    rec: Reconstruction,
    cfg: OptimizeConfig,
    *,
    executor: str,
    workers,
    on_progress,
    on_window,
    cancel,
    frames=None,
    warm=None,
    after: Handover | None = None,
) -> list[WindowResult]:
    """Reconstruction.optimize, resumed after `after` when given."""
    if "after" in inspect.signature(rec.optimize).parameters:
        return rec.optimize(
            cfg,
            executor=executor,
            workers=workers,
            on_progress=on_progress,
            on_window=on_window,
            cancel=cancel,
            frames=frames,
            warm=warm,
            after=after,
        )
    if after is None:
        return rec.optimize(
            cfg,
            executor=executor,
            workers=workers,
            on_progress=on_progress,
            on_window=on_window,
            cancel=cancel,
            frames=frames,
            warm=warm,
        )
    ex = make_executor(executor, rec.body, rec.scene, rec.dt_s(cfg), workers, cfg.solver_iterations)
    rec.n_workers = ex.n_workers
    try:
        return optimize_windows(
            rec.prob,
            ex,
            cfg,
            on_progress=on_progress,
            on_window=on_window,
            cancel=cancel,
            frames=frames,
            warm=warm,
            after=after,
        )
    finally:
        ex.close()


def record_joints(rec: Reconstruction, record: WindowRecord) -> np.ndarray:
    """(F, R, 3) world positions of the result joints of a window's recorded frames."""
    body = rec.body
    sk = body.skeleton
    R, p = body.fk_quat(record.base_pos, record.base_quat, record.joint_quat)
    return sk.points(body.shape, R, p)[:, sk.result_idx]


def window_doc(rec: Reconstruction, w: WindowResult) -> dict:
    """Everything to rebuild the WindowResult, and the kept frames' arrays for the browser."""
    r = w.record
    n = w.keep_end - w.start
    return {
        "index": w.index,
        "start": w.start,
        "end": w.end,
        "keep_end": w.keep_end,
        "frames": list(range(w.start + 1, w.keep_end + 1)),
        "loss_history": [float(v) for v in w.loss_history],
        "evaluations": int(w.evaluations),
        "wall_s": float(w.wall_s),
        "x": np.asarray(w.x, dtype=float).tolist(),
        "record": {
            "base_pos": np.asarray(r.base_pos).tolist(),
            "base_quat": np.asarray(r.base_quat).tolist(),
            "joint_quat": np.asarray(r.joint_quat).tolist(),
            "states": [s.to_dict() for s in r.states],
            "contacts": _plain(r.contacts),
            "terms": {k: float(v) for k, v in r.terms.items()},
            "loss": float(r.loss),
            "assist_bw": None if r.assist_bw is None else np.asarray(r.assist_bw, dtype=float).tolist(),
        },
        "joints_world": record_joints(rec, r)[:n].tolist(),
        "handover": w.handover.to_dict() if w.handover is not None else None,
        "start_velocity": None
        if w.start_velocity is None
        else [np.asarray(v, dtype=float).tolist() for v in w.start_velocity],
    }


def window_result(doc: dict) -> WindowResult:
    """The WindowResult a window file was written from (exact: JSON floats round-trip)."""
    r = doc["record"]
    record = WindowRecord(
        np.asarray(r["base_pos"], dtype=float),
        np.asarray(r["base_quat"], dtype=float),
        np.asarray(r["joint_quat"], dtype=float),
        [SimState.from_dict(s) for s in r["states"]],
        r["contacts"],
        dict(r["terms"]),
        float(r["loss"]),
        None if r.get("assist_bw") is None else np.asarray(r["assist_bw"], dtype=float),
    )
    return WindowResult(
        doc["index"],
        doc["start"],
        doc["end"],
        doc["keep_end"],
        record,
        list(doc["loss_history"]),
        doc["evaluations"],
        doc["wall_s"],
        np.asarray(doc["x"], dtype=float),
        Handover.from_dict(doc["handover"]) if doc.get("handover") else None,
        None if doc.get("start_velocity") is None else tuple(np.asarray(v, dtype=float) for v in doc["start_velocity"]),
    )


def _plain(x):
    return to_plain(x)
