"""Keypoint tracks and the detections file they go into: camera prior, identity checks, safe writing.

Shared by the detector (detect.py) and the importers; needs neither mediapipe nor PyAV.
Keypoints are (K, 3) arrays [x_px, y_px, score] in a layout's order; score 0 means missing.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..body.skeleton import load_skeleton
from .schema import check_finite, validate, write_json_atomic

SCHEMA = "physmotion.detections/1"

# Horizontal-and-vertical focal length prior: f = sqrt(W^2 + H^2) pixels, i.e. a diagonal field of
# view of 2*atan(0.5) = 53.1 degrees (about a 43 mm lens on 35 mm film). This is the prior of
# CLIFF (Li et al., ECCV 2022) for images of unknown intrinsics; phone main cameras are wider
# (about 75-80 degrees diagonal, f ~ 0.6 * diagonal), zoomed and sports footage narrower.
DIAGONAL_FOV_PRIOR_DEG = 2.0 * math.degrees(math.atan(0.5))


def camera_prior(width: float, height: float) -> dict:
    """Intrinsics from the field-of-view prior, principal point at the image centre; estimated."""
    f = float(math.hypot(width, height))
    return {"fx": f, "fy": f, "cx": width / 2.0, "cy": height / 2.0, "estimated": True}


def camera_given(
    width: int, height: int, fx: float, fy: float | None = None, cx: float | None = None, cy: float | None = None
) -> dict:
    """Intrinsics from a user-given focal length (pixels); fy defaults to fx, the centre to the image centre."""
    if not (fx and fx > 0 and math.isfinite(fx)):
        raise ValueError(f"focal length fx = {fx!r} px is not a positive number; expected e.g. --fx 1400 (pixels)")
    return {
        "fx": float(fx),
        "fy": float(fy or fx),
        "cx": float(width / 2.0 if cx is None else cx),
        "cy": float(height / 2.0 if cy is None else cy),
        "estimated": False,
    }


# --- identity checks ------------------------------------------------------------------------


def _idx(layout: str, names: list[str]) -> list[int]:
    kp_names = [n for n, _ in load_skeleton().layouts[layout]]
    return [kp_names.index(n) for n in names]


TORSO = {  # (l_shoulder, r_shoulder, l_hip, r_hip) keypoint names per layout
    "mediapipe33": ["left_shoulder", "right_shoulder", "left_hip", "right_hip"],
    "coco17": ["l_shoulder", "r_shoulder", "l_hip", "r_hip"],
    "halpe26": ["l_shoulder", "r_shoulder", "l_hip", "r_hip"],
    "body25": ["LShoulder", "RShoulder", "LHip", "RHip"],
}


@dataclass(frozen=True)
class Anchor:
    """Where a person is in one frame: hip centre (2,) pixels and torso length in pixels."""

    hip: np.ndarray
    torso_px: float


def anchor(keypoints: np.ndarray, layout: str) -> Anchor | None:
    """Hip centre and torso length (shoulder centre to hip centre) from (K, 3) keypoints; None if unseen."""
    ls, rs, lh, rh = (keypoints[i] for i in _idx(layout, TORSO[layout]))
    if min(ls[2], rs[2], lh[2], rh[2]) <= 0:
        return None
    hip = (lh[:2] + rh[:2]) / 2.0
    shoulder = (ls[:2] + rs[:2]) / 2.0
    torso = float(np.linalg.norm(shoulder - hip))
    # A torso seen end-on is short; the shoulder and hip widths keep the scale sensible.
    width = 0.5 * float(np.linalg.norm(ls[:2] - rs[:2]) + np.linalg.norm(lh[:2] - rh[:2]))
    return Anchor(hip=hip, torso_px=max(torso, 0.8 * width, 1.0))


@dataclass(frozen=True)
class IdentityRule:
    """When a detection is not the person of the frames before it.

    The hip centre may move at most `jump_torso` torso lengths plus `speed_torso_per_s` times the
    time since the person was last seen (a torso is about 0.5 m, so 10/s is about 5 m/s); the
    torso length may change by more than the factor `scale_ratio` only with a hip jump of less than
    half that (a crouch, a flip or a turn changes the torso's image length, not its place).
    Tuned on sports2d_demo.mp4: the detector's own frame-to-frame hip jumps stay below 1 torso
    length during a back flip off a wall, the jumps to another person are 5 and 8.6.
    """

    jump_torso: float = 1.5
    speed_torso_per_s: float = 10.0
    scale_ratio: float = 1.6
    max_gap_s: float = 0.5
    """After this long unseen, the person is looked for only as far as they could go in this time
    (someone reappearing farther away is taken for someone else)."""

    def allowed_jump(self, gap_s: float) -> float:
        return self.jump_torso + self.speed_torso_per_s * min(max(gap_s, 0.0), self.max_gap_s)

    def is_switch(self, prev: Anchor, cur: Anchor, gap_s: float) -> bool:
        jump = float(np.linalg.norm(cur.hip - prev.hip)) / prev.torso_px
        ratio = max(cur.torso_px / prev.torso_px, prev.torso_px / cur.torso_px)
        grow = self.scale_ratio ** (1.0 + min(gap_s, self.max_gap_s))  # more time, more room for a change of distance
        allowed = self.allowed_jump(gap_s)
        return jump > allowed or (ratio > grow and jump > 0.5 * allowed)


@dataclass
class TrackReference:
    """The person a track follows: the last hip centre and the median torso of the last
    `history` frames seen (one odd pose, e.g. a crouch or a flip, does not change the scale)."""

    rule: IdentityRule = IdentityRule()
    history: int = 15
    ref: Anchor | None = None
    t_s: float = 0.0
    torsos: tuple = ()

    def is_switch(self, cur: Anchor, t_s: float) -> bool:
        return self.ref is not None and self.rule.is_switch(self.ref, cur, abs(t_s - self.t_s))

    def update(self, cur: Anchor, t_s: float) -> None:
        self.torsos = (self.torsos + (cur.torso_px,))[-self.history :]
        self.ref = Anchor(hip=cur.hip, torso_px=float(np.median(self.torsos)))
        self.t_s = t_s


def identity_switches(
    keypoints: np.ndarray, times_s: np.ndarray, layout: str, rule: IdentityRule = IdentityRule()
) -> list[int]:
    """Frames where the track jumps to someone else.

    keypoints (T, K, 3), times_s (T,). A frame is flagged when its person moved or changed size
    more than `rule` allows since the last frame the person was seen (`TrackReference`); the
    flagged frame then becomes the new reference (so a switch back is flagged too).
    """
    flagged = []
    track = TrackReference(rule=rule)
    for t in range(len(keypoints)):
        cur = anchor(keypoints[t], layout)
        if cur is None:
            continue
        if track.is_switch(cur, float(times_s[t])):
            flagged.append(t)
            track = TrackReference(rule=rule)  # a new person: forget the old one's scale
        track.update(cur, float(times_s[t]))
    return flagged


# --- the file -------------------------------------------------------------------------------


def new_document(
    *,
    fps: float,
    image_size: tuple[int, int],
    layout: str,
    frames: list[dict],
    camera: dict | None = None,
    timestamps_s=None,
    source: dict | None = None,
) -> dict:
    """A detections document (not yet validated); frames are dicts with at least 'keypoints'."""
    doc = {
        "schema": SCHEMA,
        "fps": float(fps),
        "image_size": [int(image_size[0]), int(image_size[1])],
        "layout": layout,
    }
    if camera is not None:
        doc["camera"] = camera
    if timestamps_s is not None:
        doc["timestamps_s"] = [round(float(t), 6) for t in timestamps_s]
    if source is not None:
        doc["source"] = source
    doc["frames"] = frames
    return doc


def keypoints_list(kp: np.ndarray, decimals: int = 2) -> list[list[float]]:
    """(K, 3) array -> JSON lists with rounded pixels and scores; NaN becomes a missing point."""
    kp = np.array(kp, dtype=np.float64)
    bad = ~np.isfinite(kp).all(axis=1)
    kp[bad] = 0.0
    out = np.round(kp[:, :2], decimals)
    sc = np.round(np.clip(kp[:, 2], 0.0, 1.0), 4)
    return [[float(a), float(b), float(s)] for (a, b), s in zip(out, sc)]


def write_detections(path: str | os.PathLike, doc: dict) -> Path:
    """Validate, then write atomically (temp file in the same folder + rename): all or nothing."""
    check_finite(doc)
    validate("detections", doc)
    path = Path(path)
    write_json_atomic(path, doc)
    return path
