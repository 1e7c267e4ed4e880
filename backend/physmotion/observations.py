"""Reading a detections file (`physmotion.detections/1`) into arrays, with the bad-input rules.

(detections.py writes the file and holds the detector's helpers; this module reads it for fitting.)

What is rejected (a `SchemaError` naming the frame and field, and saying what to do):
schema violations, an unknown layout, a frame whose keypoint count does not match the layout,
NaN or infinite numbers, scores below 0 or above 1, fewer than 2 frames, no person in any frame,
and gaps with no person longer than `max_gap` frames.

What is repaired (documented treatment): frames with no person (every score 0) in a run of at most
`max_gap` frames (default 8, about 0.27 s at 30 fps) are filled in: interior gaps by linear
interpolation of every keypoint (and 3d landmark) between the frames on either side, gaps at the
start or end by holding the nearest frame with a person. Filled frames get the lower of their two
neighbours' scores times `gap_weight` (default 0.1), so that they only guide the fit, and are
flagged in `Detections.interpolated`.

Camera: when the file carries no intrinsics, `estimate_camera` supplies the field-of-view prior
(focal length = image diagonal in pixels, i.e. a 53 degree diagonal field of view, principal point
at the image centre; see detections.camera_prior); `fx` overrides the focal length.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .schema import SchemaError, check_finite, validate
from .keypoints import camera_prior
from .skeleton import load_skeleton

MAX_GAP_FRAMES = 8
GAP_WEIGHT = 0.1


@dataclass
class Detections:
    """One person's detections as arrays. T frames, K keypoints of `layout`.

    keypoints (T, K, 2) pixels; scores (T, K) in [0, 1], 0 = missing; world (T, K, 3) metres,
    hip-centred, camera axes, or None when the file has no 3d landmarks (frames without them have
    world_valid False and zeros); kp_idx (M,) keypoint indices that map onto skeleton points
    pt_idx (M,); frame_valid (T,) a person was detected (False only in filled gaps);
    interpolated (T,) the frame was filled in by the gap treatment.
    """
    fps: float
    image_size: tuple[int, int]
    layout: str
    camera: dict | None
    keypoints: np.ndarray
    scores: np.ndarray
    world: np.ndarray | None
    kp_idx: np.ndarray
    pt_idx: np.ndarray
    frame_valid: np.ndarray
    interpolated: np.ndarray
    world_valid: np.ndarray | None = None
    source: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.keypoints.shape[0])

    def subset(self, frames) -> "Detections":
        """The same detections restricted to `frames` (indices or a slice)."""
        idx = np.arange(self.n_frames)[frames]
        w = None if self.world is None else self.world[idx]
        wv = None if self.world_valid is None else self.world_valid[idx]
        return Detections(self.fps, self.image_size, self.layout, self.camera, self.keypoints[idx], self.scores[idx], w,
                          self.kp_idx, self.pt_idx, self.frame_valid[idx], self.interpolated[idx], wv, dict(self.source))


def estimate_camera(image_size, fx: float | None = None) -> dict:
    """Intrinsics for a video whose camera is unknown: fx = fy = sqrt(W^2 + H^2) pixels (diagonal
    field of view 2 atan(0.5) = 53.1 degrees), cx = W/2, cy = H/2, "estimated": True.

    `fx` (pixels) overrides the focal length ("estimated" then False), e.g. from a lens's 35 mm
    equivalent focal length f: fx = f / 36 * W for a landscape video.
    """
    W, H = float(image_size[0]), float(image_size[1])
    if fx is not None and not (isinstance(fx, (int, float)) and math.isfinite(fx) and fx > 0):
        raise SchemaError(f"camera.fx: focal length {fx!r} is not a positive number of pixels; pass e.g. "
                          f"{math.hypot(W, H):.0f} (the default prior) or leave it out", field="camera.fx")
    if fx is None:
        return camera_prior(W, H)  # the detector's prior: one definition (keypoints.py)
    return {"fx": float(fx), "fy": float(fx), "cx": W / 2.0, "cy": H / 2.0, "estimated": False}


def load_detections(doc_or_path, max_gap: int = MAX_GAP_FRAMES, gap_weight: float = GAP_WEIGHT) -> Detections:
    """A detections dict or file path -> `Detections`, checked, with short gaps filled.

    Raises SchemaError (with `.field`) for every problem listed in the module docstring.
    """
    doc, where = _read(doc_or_path)
    try:
        _check_layout(doc)
        check_finite(doc)
        validate("detections", doc)
        det = _to_arrays(doc)
        _fill_gaps(det, max_gap, gap_weight)
    except SchemaError as e:
        raise SchemaError(f"{where}{e}", field=e.field) from None
    return det


def _read(doc_or_path) -> tuple[dict, str]:
    """(document, prefix naming the file for error messages)."""
    if isinstance(doc_or_path, dict):
        return doc_or_path, ""
    p = Path(os.fspath(doc_or_path))
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise SchemaError(f"{p}: no such file; expected a detections JSON file (make one with `physmotion detect VIDEO`)") from None
    except (UnicodeDecodeError, IsADirectoryError):
        raise SchemaError(f"{p}: not a text file; expected a detections JSON file") from None
    try:
        return json.loads(text), f"{p}: "
    except json.JSONDecodeError as e:
        raise SchemaError(f"{p}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno}); expected a detections file") from None


def _check_layout(doc) -> None:
    """Unknown layouts get their own message (the schema's enum error does not say what to do)."""
    if not isinstance(doc, dict) or "layout" not in doc:
        return
    known = sorted(load_skeleton().layouts)
    if doc["layout"] not in known:
        raise SchemaError(f"layout: unknown layout {doc['layout']!r}; expected one of {known}. Convert keypoints from "
                          "other detectors with `physmotion import`", field="layout")


def _to_arrays(doc: dict) -> Detections:
    skel = load_skeleton()
    layout = doc["layout"]
    K = len(skel.layouts[layout])
    frames = doc["frames"]
    T = len(frames)
    if T < 2:
        raise SchemaError(f"frames: {T} frame; at least 2 frames are needed to reconstruct motion. Detect on a longer video",
                          field="frames")
    kps = np.zeros((T, K, 3))
    has_world = any(f.get("world_landmarks") is not None for f in frames)
    world = np.zeros((T, K, 3)) if has_world else None
    world_valid = np.zeros(T, dtype=bool) if has_world else None
    for t, fr in enumerate(frames):
        kps[t] = _frame_keypoints(fr["keypoints"], t, K, layout)
        wl = fr.get("world_landmarks")
        if wl is not None:
            if len(wl) != K:
                raise SchemaError(f"frames[{t}].world_landmarks: {len(wl)} landmarks, but layout {layout!r} has {K}; "
                                  "give one [x, y, z] per keypoint, or null", field=f"frames[{t}].world_landmarks")
            world[t] = np.asarray(wl, dtype=float)
            world_valid[t] = True
    scores = kps[..., 2]
    _check_scores(scores)
    valid = scores.max(axis=1) > 0
    if not valid.any():
        raise SchemaError(f"frames: no person in any of the {T} frames (every score is 0); check that the video shows a person, "
                          "or detect again", field="frames")
    kp_idx, pt_idx = skel.layout_map(layout)
    camera = dict(doc["camera"]) if doc.get("camera") else None
    if camera is not None:
        camera.setdefault("estimated", False)
    return Detections(float(doc["fps"]), (int(doc["image_size"][0]), int(doc["image_size"][1])), layout, camera,
                      kps[..., :2].copy(), scores.copy(), world, kp_idx, pt_idx, valid, np.zeros(T, dtype=bool),
                      world_valid, dict(doc.get("source") or {}))


def _frame_keypoints(kp: list, t: int, K: int, layout: str) -> np.ndarray:
    """(K, 3) array of one frame's [x, y, score], or SchemaError naming the frame."""
    if len(kp) != K:
        raise SchemaError(f"frames[{t}].keypoints: {len(kp)} keypoints, but layout {layout!r} has {K}; write one "
                          f"[x, y, score] per keypoint in layout order (score 0 for a missing one), or fix `layout`",
                          field=f"frames[{t}].keypoints")
    return np.asarray(kp, dtype=float)


def _check_scores(scores: np.ndarray) -> None:
    bad = (scores < 0) | (scores > 1)
    if bad.any():
        t, k = np.argwhere(bad)[0]
        n = int(bad.sum())
        raise SchemaError(f"frames[{t}].keypoints[{k}]: score {scores[t, k]:g} is outside [0, 1] ({n} such scores in the file); "
                          "scores must be probabilities: rescale them to [0, 1], with 0 for a missing keypoint",
                          field=f"frames[{t}].keypoints[{k}]")


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(start, end_exclusive)] of the runs of True in a (T,) bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _fill_gaps(det: Detections, max_gap: int, gap_weight: float) -> None:
    """Fill runs of frames with no person in place (see the module docstring)."""
    T = det.n_frames
    for a, b in _runs(~det.frame_valid):
        n = b - a
        if n > max_gap:
            raise SchemaError(f"frames[{a}]..frames[{b - 1}]: no person in {n} consecutive frames ({n / det.fps:.2f} s, "
                              f"every score 0); at most {max_gap} missing frames in a row can be bridged. Cut the video to "
                              "leave this part out, or detect again", field=f"frames[{a}]")
        lo = a - 1 if a > 0 else b  # neighbours with a person; at an end, the one that exists
        hi = b if b < T else lo
        w = ((np.arange(a, b) - lo) / float(hi - lo) if hi != lo else np.zeros(n))[:, None, None]
        det.keypoints[a:b] = (1 - w) * det.keypoints[lo] + w * det.keypoints[hi]
        det.scores[a:b] = gap_weight * np.minimum(det.scores[lo], det.scores[hi])
        if det.world is not None and det.world_valid[lo] and det.world_valid[hi]:
            det.world[a:b] = (1 - w) * det.world[lo] + w * det.world[hi]
            det.world_valid[a:b] = True
        det.interpolated[a:b] = True
