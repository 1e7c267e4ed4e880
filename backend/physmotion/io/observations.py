"""Reading a detections file (`physmotion.detections/1`) into arrays, with the bad-input rules.

(detections.py writes the file and holds the detector's helpers; this module reads it for fitting.)

What is rejected (a `SchemaError` naming the frame and field, and saying what to do):
schema violations, an unknown layout, a frame whose keypoint count does not match the layout,
NaN or infinite numbers, scores below 0 or above 1, fewer than 2 frames, no person in any frame
(or in no two consecutive frames), and a trim range outside the video, empty, or without the
person in it.

Gaps (runs of frames with no person: every score 0) never refuse a video. A gap of at most
`max_gap_s` seconds (default 1 s; `max_gap_frames` = round(max_gap_s x fps)) is bridged: it stays
inside the piece around it, the reconstruction runs through it with no image weight. A longer gap
cuts the video into pieces (`Detections.pieces`, first and last frame of each, inclusive), which
are reconstructed separately; the gap's frames belong to no piece. A gap at the start or the end of
the video is bridged the same way when it is short (the nearest frame with a person is held) and
left out when it is long. A stretch between long gaps with the person in a single frame is no
motion and is left out too. `trim` = (first, last) restricts the pieces to those frames.

Every frame with no person is filled in, so that the arrays stay usable: interior gaps by linear
interpolation of every keypoint (and 3d landmark) between the frames on either side, gaps at the
start or end by holding the nearest frame with a person. Filled frames keep score 0 (they pull
nothing, in the kinematic fit or in the physics' 2d term) and are flagged in
`Detections.interpolated` (and `frame_valid` False); `Detections.gaps` lists every gap with whether
it is bridged.

Camera: when the file carries no intrinsics, `estimate_camera` estimates the focal length from the
person's keypoints (kinematic/focal.py: the vertical vanishing point of the upright body and the
horizon of a walk), falling back to the field-of-view prior (focal length = image diagonal in pixels,
a 53 degree diagonal field of view; keypoints.camera_prior) when the evidence is weak; the principal
point is the image centre and `camera.focal` records the method, uncertainty and reason. `fx`
overrides the focal length.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..body.skeleton import load_skeleton
from ..kinematic.focal import estimated_camera
from .keypoints import camera_prior
from .schema import SchemaError, check_finite, validate

MAX_GAP_S = 1.0
MIN_PIECE_FRAMES = 2


def max_gap_frames(max_gap_s: float, fps: float) -> int:
    """The longest gap, in frames, that is bridged at this frame rate."""
    return int(round(max(0.0, float(max_gap_s)) * float(fps) + 1e-9))


@dataclass
class Detections:
    """One person's detections as arrays. T frames, K keypoints of `layout`.

    keypoints (T, K, 2) pixels; scores (T, K) in [0, 1], 0 = missing; world (T, K, 3) metres,
    hip-centred, camera axes, or None when the file has no 3d landmarks (frames without them have
    world_valid False and zeros); kp_idx (M,) keypoint indices that map onto skeleton points
    pt_idx (M,); frame_valid (T,) a person was detected (False only in filled gaps);
    interpolated (T,) the frame was filled in by the gap treatment (score 0 throughout).
    pieces [(first, last)] the frames reconstructed, in pieces cut by long gaps (inclusive);
    gaps [(first, last, bridged)] every run of frames with no person; trim (first, last) or None.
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
    max_gap_frames: int = 0
    pieces: list = field(default_factory=list)
    gaps: list = field(default_factory=list)
    trim: tuple | None = None

    def __post_init__(self):
        if not self.pieces and not self.gaps:  # built directly (tests, subsets): the gap rules of its own flags
            self.gaps, self.pieces = find_pieces(self.frame_valid, self.max_gap_frames)

    @property
    def n_frames(self) -> int:
        return int(self.keypoints.shape[0])

    @property
    def in_piece(self) -> np.ndarray:
        """(T,) bool: the frame belongs to a piece (is reconstructed)."""
        m = np.zeros(self.n_frames, dtype=bool)
        for a, b in self.pieces:
            m[a : b + 1] = True
        return m

    def subset(self, frames) -> "Detections":
        """The same detections restricted to `frames` (indices or a slice); its gaps and pieces are
        found again from its own frames with the same rule (no trim)."""
        idx = np.arange(self.n_frames)[frames]
        w = None if self.world is None else self.world[idx]
        wv = None if self.world_valid is None else self.world_valid[idx]
        return Detections(
            self.fps,
            self.image_size,
            self.layout,
            self.camera,
            self.keypoints[idx],
            self.scores[idx],
            w,
            self.kp_idx,
            self.pt_idx,
            self.frame_valid[idx],
            self.interpolated[idx],
            wv,
            dict(self.source),
            self.max_gap_frames,
        )


def estimate_camera(
    image_size, fx: float | None = None, keypoints=None, layout: str | None = None, fps: float = 30.0
) -> dict:
    """Intrinsics for a video whose camera is unknown, cx = W/2, cy = H/2, "estimated": True: with
    `keypoints` ((T, K, 3) x, y, score of `layout`) the focal length estimated from them
    (kinematic.focal.estimated_camera; "focal" says how), else the prior fx = fy = sqrt(W^2 + H^2)
    pixels (diagonal field of view 2 atan(0.5) = 53.1 degrees).

    `fx` (pixels) overrides the focal length ("estimated" then False), e.g. from a lens's 35 mm
    equivalent focal length f: fx = f / 36 * W for a landscape video.
    """
    W, H = float(image_size[0]), float(image_size[1])
    if fx is not None and not (isinstance(fx, (int, float)) and math.isfinite(fx) and fx > 0):
        raise SchemaError(
            f"camera.fx: focal length {fx!r} is not a positive number of pixels; pass e.g. "
            f"{math.hypot(W, H):.0f} (the default prior) or leave it out",
            field="camera.fx",
        )
    if fx is None and keypoints is not None and layout is not None:
        return estimated_camera(keypoints, layout, (W, H), fps)
    if fx is None:
        return camera_prior(W, H)  # the detector's prior: one definition (keypoints.py)
    return {"fx": float(fx), "fy": float(fx), "cx": W / 2.0, "cy": H / 2.0, "estimated": False}


def load_detections(doc_or_path, max_gap_s: float = MAX_GAP_S, trim=None) -> Detections:
    """A detections dict or file path -> `Detections`, checked, gaps filled, pieces found.

    max_gap_s: the longest gap (seconds with no person) that is bridged; longer ones cut pieces.
    trim: (first, last) frame, inclusive: reconstruct only these frames.
    Raises SchemaError (with `.field`) for every problem listed in the module docstring.
    """
    doc, where = _read(doc_or_path)
    if not (isinstance(max_gap_s, (int, float)) and math.isfinite(max_gap_s) and max_gap_s >= 0):
        raise SchemaError(
            f"max_gap_s: {max_gap_s!r} is not a duration in seconds; give e.g. 1.0 (0: every gap cuts)",
            field="max_gap_s",
        )
    try:
        _check_layout(doc)
        check_finite(doc)
        validate("detections", doc)
        det = _to_arrays(doc, max_gap_s)
        _fill_gaps(det)
        if not det.pieces:
            runs = [f"{a}" if a == b else f"{a}..{b}" for a, b in _runs_inclusive(det.frame_valid)]
            raise SchemaError(
                f"frames: the person is found only in single frames ({', '.join(runs[:10])}) between long gaps; "
                "at least 2 frames in a row are needed to reconstruct motion. Check the video, or detect again",
                field="frames",
            )
        if trim is not None:
            det.pieces = trim_pieces(det.pieces, det.frame_valid, trim)
            det.trim = (int(trim[0]), int(trim[1]))
    except SchemaError as e:
        raise SchemaError(f"{where}{e}", field=e.field) from None
    return det


def find_pieces(valid: np.ndarray, max_gap: int) -> tuple[list, list]:
    """(gaps [(first, last, bridged)], pieces [(first, last)]) of a (T,) bool "a person is in the frame":
    gaps of at most `max_gap` frames are bridged, longer ones cut, and a stretch between cuts with the
    person in only one frame is no piece (it joins the gap). All ranges are inclusive."""
    valid = np.asarray(valid, dtype=bool)
    T = len(valid)
    cut = np.zeros(T, dtype=bool)  # frames outside every piece
    for a, b in _runs(~valid):
        cut[a:b] = b - a > max_gap
    for a, b in _runs(~cut):  # too few frames with the person to be a piece: part of the gap
        if valid[a:b].sum() < MIN_PIECE_FRAMES:
            cut[a:b] = True
    pieces = [(a, b - 1) for a, b in _runs(~cut)]
    gaps = []
    for a, b in _runs(~valid):
        gaps.append((a, b - 1, not cut[a:b].any()))
    for a, b in _runs(cut):  # a lone frame swallowed by a cut: one gap from its neighbours' gaps
        if valid[a:b].any():
            gaps = [g for g in gaps if g[1] < a or g[0] >= b] + [(a, b - 1, False)]
    return sorted(gaps), pieces


def observed_frames(doc: dict) -> np.ndarray:
    """(T,) bool of a detections document (already checked): a keypoint of the frame has a score."""
    return np.array([any(kp[2] > 0 for kp in fr["keypoints"]) for fr in doc["frames"]], dtype=bool)


def doc_pieces(doc: dict, max_gap_s: float = MAX_GAP_S, trim=None, observed: np.ndarray | None = None) -> list:
    """The pieces [(first, last)] `load_detections` finds in a checked detections document, without
    reading it into arrays (observed: `observed_frames(doc)` when the caller has it)."""
    valid = observed_frames(doc) if observed is None else observed
    pieces = find_pieces(valid, max_gap_frames(max_gap_s, float(doc["fps"])))[1]
    return pieces if trim is None else trim_pieces(pieces, valid, trim)


def _runs_inclusive(mask: np.ndarray) -> list[tuple[int, int]]:
    return [(a, b - 1) for a, b in _runs(mask)]


def trim_pieces(pieces: list, valid: np.ndarray, trim) -> list:
    """The pieces restricted to the trim range (first, last) (SchemaError on `trim` for a bad range)."""
    T = len(valid)
    ok = (
        isinstance(trim, (list, tuple))
        and len(trim) == 2
        and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in trim)
    )
    if not ok or not 0 <= trim[0] <= trim[1] < T:
        raise SchemaError(
            f"trim: {list(trim) if isinstance(trim, (list, tuple)) else trim!r} must be [first, last] frames "
            f"with 0 <= first <= last <= {T - 1} (the video has {T} frames)",
            field="trim",
        )
    a, b = int(trim[0]), int(trim[1])
    pieces = [(max(p, a), min(q, b)) for p, q in pieces if q >= a and p <= b]
    pieces = [(p, q) for p, q in pieces if valid[p : q + 1].sum() >= MIN_PIECE_FRAMES]
    if not pieces:
        raise SchemaError(
            f"trim: no person in frames {a}..{b} to reconstruct (at least {MIN_PIECE_FRAMES} frames with the "
            "person are needed); widen the range",
            field="trim",
        )
    return pieces


def _read(doc_or_path) -> tuple[dict, str]:
    """(document, prefix naming the file for error messages)."""
    if isinstance(doc_or_path, dict):
        return doc_or_path, ""
    p = Path(os.fspath(doc_or_path))
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise SchemaError(
            f"{p}: no such file; expected a detections JSON file (make one with `physmotion detect VIDEO`)"
        ) from None
    except (UnicodeDecodeError, IsADirectoryError):
        raise SchemaError(f"{p}: not a text file; expected a detections JSON file") from None
    try:
        return json.loads(text), f"{p}: "
    except json.JSONDecodeError as e:
        raise SchemaError(
            f"{p}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno}); expected a detections file"
        ) from None


def _check_layout(doc) -> None:
    """Unknown layouts get their own message (the schema's enum error does not say what to do)."""
    if not isinstance(doc, dict) or "layout" not in doc:
        return
    known = sorted(load_skeleton().layouts)
    if doc["layout"] not in known:
        raise SchemaError(
            f"layout: unknown layout {doc['layout']!r}; expected one of {known}. Convert keypoints from "
            "other detectors with `physmotion import`",
            field="layout",
        )


def _to_arrays(doc: dict, max_gap_s: float) -> Detections:
    skel = load_skeleton()
    layout = doc["layout"]
    K = len(skel.layouts[layout])
    frames = doc["frames"]
    T = len(frames)
    if T < 2:
        raise SchemaError(
            f"frames: {T} frame; at least 2 frames are needed to reconstruct motion. Detect on a longer video",
            field="frames",
        )
    kps = np.zeros((T, K, 3))
    has_world = any(f.get("world_landmarks") is not None for f in frames)
    world = np.zeros((T, K, 3)) if has_world else None
    world_valid = np.zeros(T, dtype=bool) if has_world else None
    for t, fr in enumerate(frames):
        kps[t] = _frame_keypoints(fr["keypoints"], t, K, layout)
        wl = fr.get("world_landmarks")
        if wl is not None:
            if len(wl) != K:
                raise SchemaError(
                    f"frames[{t}].world_landmarks: {len(wl)} landmarks, but layout {layout!r} has {K}; "
                    "give one [x, y, z] per keypoint, or null",
                    field=f"frames[{t}].world_landmarks",
                )
            world[t] = np.asarray(wl, dtype=float)
            world_valid[t] = True
    scores = kps[..., 2]
    _check_scores(scores)
    valid = scores.max(axis=1) > 0
    if not valid.any():
        raise SchemaError(
            f"frames: no person in any of the {T} frames (every score is 0); check that the video shows a person, "
            "or detect again",
            field="frames",
        )
    kp_idx, pt_idx = skel.layout_map(layout)
    camera = dict(doc["camera"]) if doc.get("camera") else None
    if camera is not None:
        camera.setdefault("estimated", False)
    fps = float(doc["fps"])
    return Detections(
        fps,
        (int(doc["image_size"][0]), int(doc["image_size"][1])),
        layout,
        camera,
        kps[..., :2].copy(),
        scores.copy(),
        world,
        kp_idx,
        pt_idx,
        valid,
        np.zeros(T, dtype=bool),
        world_valid,
        dict(doc.get("source") or {}),
        max_gap_frames(max_gap_s, fps),
    )


def _frame_keypoints(kp: list, t: int, K: int, layout: str) -> np.ndarray:
    """(K, 3) array of one frame's [x, y, score], or SchemaError naming the frame."""
    if len(kp) != K:
        raise SchemaError(
            f"frames[{t}].keypoints: {len(kp)} keypoints, but layout {layout!r} has {K}; write one "
            f"[x, y, score] per keypoint in layout order (score 0 for a missing one), or fix `layout`",
            field=f"frames[{t}].keypoints",
        )
    return np.asarray(kp, dtype=float)


def _check_scores(scores: np.ndarray) -> None:
    bad = (scores < 0) | (scores > 1)
    if bad.any():
        t, k = np.argwhere(bad)[0]
        n = int(bad.sum())
        raise SchemaError(
            f"frames[{t}].keypoints[{k}]: score {scores[t, k]:g} is outside [0, 1] ({n} such scores in the file); "
            "scores must be probabilities: rescale them to [0, 1], with 0 for a missing keypoint",
            field=f"frames[{t}].keypoints[{k}]",
        )


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(start, end_exclusive)] of the runs of True in a (T,) bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _fill_gaps(det: Detections) -> None:
    """Fill every run of frames with no person in place, scores left at 0 (see the module docstring)."""
    T = det.n_frames
    for a, b in _runs(~det.frame_valid):
        n = b - a
        lo = a - 1 if a > 0 else b  # neighbours with a person; at an end, the one that exists
        hi = b if b < T else lo
        w = ((np.arange(a, b) - lo) / float(hi - lo) if hi != lo else np.zeros(n))[:, None, None]
        det.keypoints[a:b] = (1 - w) * det.keypoints[lo] + w * det.keypoints[hi]
        det.scores[a:b] = 0.0
        if det.world is not None and det.world_valid[lo] and det.world_valid[hi]:
            det.world[a:b] = (1 - w) * det.world[lo] + w * det.world[hi]
        det.interpolated[a:b] = True
