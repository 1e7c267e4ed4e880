"""Landmark detection: MediaPipe Pose (BlazePose GHUM full) over every frame, one subject followed.

`detect_video(path, ...)` -> a `physmotion.detections/1` dict; `physmotion detect VIDEO -o FILE`
writes it atomically. Nothing is downloaded: mediapipe==0.10.21 ships the model files.

Keypoints: the 33 BlazePose landmarks (layout mediapipe33) in pixels of the upright video, score
= the landmark's visibility. World landmarks: BlazePose's metric 3d landmarks, whose axes are
already the camera's (x right, y down, z away from the camera; checked on the squats sample:
correlation with the image axes 0.99 / 1.00 / 0.99, the nose 0.18 m nearer than the hips of a
person facing the camera), re-centred on the hip midpoint.

One subject among several people (`SubjectTracker`): after the subject is found (the first
person detected, or the one under `subject` / inside `subject_box` on `subject_frame`), the
detector sees only a crop around the subject's last box, as large as their hips may have moved
since they were last seen. A detection that moved or changed size more than
`keypoints.IdentityRule` allows, or whose torso has other colours than the subject's
(`torso_colours`), is someone else: it is dropped (score 0), its box is greyed out for a second
and the detector restarts. The colours matter when people cross: on the multi-person sample
(cam01) the woman in front is 1.9 torso lengths from the man passing behind her, which the
position rule, whose allowance grows with the time since the man was last seen, accepts after
three frames; her torso's colour distance to his is 0.83-0.97, his own from frame to frame at
most 0.02. A torso seen edge-on has no colours to compare (`torso_colours`); after someone
else's colours such a detection is refused too, until the subject's colours are seen again.
While the subject is hidden the frames have no person (the engine bridges short gaps), rather
than whoever is visible. `lock=False` runs the plain detector on the whole frame and only
reports identity switches.
Frames without a person get keypoints with score 0 and world_landmarks null.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

os.environ.setdefault("GLOG_minloglevel", "2")  # mediapipe's C++ logging: warnings and errors only
import mediapipe as mp  # noqa: E402  (optional install group `detect`)

from ..io.keypoints import (  # noqa: E402
    IdentityRule,
    TrackReference,
    anchor,
    camera_given,
    identity_switches,
    keypoints_list,
    new_document,
    write_detections,
)
from ..kinematic.focal import estimated_camera  # noqa: E402
from .decode import Video, VideoError, scaled_size  # noqa: E402

LAYOUT = "mediapipe33"
N_LANDMARKS = 33
GREY = 127
DETECTOR = {"name": "mediapipe-pose", "version": mp.__version__, "model": "BlazePose GHUM full (model_complexity=1)"}


class DetectError(ValueError):
    """Detection cannot produce a usable file (no person, subject not found)."""


@dataclass
class PoseOut:
    """One detection in detection-image pixels: kp (33, 3) [x, y, visibility], world (33, 3) metres, mask (h, w) or
    None."""

    kp: np.ndarray
    world: np.ndarray
    mask: np.ndarray | None = None


def _new_pose(static: bool, segmentation: bool):
    return mp.solutions.pose.Pose(
        static_image_mode=static,
        model_complexity=1,
        smooth_landmarks=True,
        enable_segmentation=segmentation,
        smooth_segmentation=segmentation,
        min_detection_confidence=0.5,
        min_tracking_confidence=0.5,
    )


def _run_pose(pose, img: np.ndarray) -> PoseOut | None:
    """img (h, w, 3) uint8 RGB -> PoseOut in its pixels, or None when no person is found."""
    r = pose.process(img)
    if r.pose_landmarks is None:
        return None
    h, w = img.shape[:2]
    kp = np.array([[l.x * w, l.y * h, l.visibility] for l in r.pose_landmarks.landmark])
    world = np.array([[l.x, l.y, l.z] for l in r.pose_world_landmarks.landmark])
    world -= world[[23, 24]].mean(axis=0)
    mask = r.segmentation_mask if getattr(r, "segmentation_mask", None) is not None else None
    return PoseOut(kp=kp, world=world, mask=None if mask is None else np.array(mask))


def bbox(kp: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(4,) [x0, y0, x1, y1] around the landmarks of (K, 3) kp, clipped to the image size (W, H)."""
    x0, y0 = kp[:, :2].min(axis=0)
    x1, y1 = kp[:, :2].max(axis=0)
    return np.clip([x0, y0, x1, y1], 0, [size[0], size[1], size[0], size[1]])


def grow(box: np.ndarray, margin_px: float, size: tuple[int, int]) -> np.ndarray:
    b = np.asarray(box, dtype=float) + np.array([-margin_px, -margin_px, margin_px, margin_px])
    return np.clip(b, 0, [size[0], size[1], size[0], size[1]])


def _int_box(b) -> tuple[int, int, int, int]:
    return int(np.floor(b[0])), int(np.floor(b[1])), int(np.ceil(b[2])), int(np.ceil(b[3]))


def grey_out(img: np.ndarray, hide: list[np.ndarray], restore: np.ndarray | None = None) -> np.ndarray:
    """img (h, w, 3), or a copy grey inside the boxes `hide` (but not inside the box `restore`)."""
    if not hide:
        return img
    out = img.copy()
    for b in hide:
        x0, y0, x1, y1 = _int_box(b)
        out[y0:y1, x0:x1] = GREY
    if restore is not None:
        x0, y0, x1, y1 = _int_box(restore)
        out[y0:y1, x0:x1] = img[y0:y1, x0:x1]
    return out


def run_on_crop(pose, img: np.ndarray, box) -> PoseOut | None:
    """The detector on img[box] (x0, y0, x1, y1) at the crop's resolution; results in img pixels."""
    h, w = img.shape[:2]
    x0, y0, x1, y1 = _int_box(np.clip(np.asarray(box, dtype=float), 0, [w, h, w, h]))
    if x1 - x0 < 16 or y1 - y0 < 16:
        return None
    out = _run_pose(pose, np.ascontiguousarray(img[y0:y1, x0:x1]))
    if out is not None:
        out.kp[:, :2] += [x0, y0]
        if out.mask is not None:
            full = np.zeros((h, w), np.float32)
            full[y0:y1, x0:x1] = out.mask
            out.mask = full
    return out


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def torso_colours(img: np.ndarray, kp: np.ndarray, n: int = 16, min_area: float = 0.12) -> np.ndarray | None:
    """(64,) colour histogram (4x4x4 RGB bins, sums to 1) of the torso of (K, 3) kp on img (h, w, 3):
    n x n points spread over the inner 70 % of the quadrilateral between the shoulders and hips
    (bilinear, so a twisted quadrilateral still gives points). None when the quadrilateral's area
    is under min_area torso lengths squared (a torso seen from the front or back is 0.3-0.55; seen
    side-on or folded in a flip, under 0.12, the points fall on the background as often as not)."""
    ls, rs, lh, rh = (kp[i, :2] for i in (11, 12, 23, 24))
    a = anchor(kp, LAYOUT)
    quad = np.array([ls, rs, rh, lh])
    area = 0.5 * abs(float(np.dot(quad[:, 0], np.roll(quad[:, 1], 1)) - np.dot(quad[:, 1], np.roll(quad[:, 0], 1))))
    if a is None or area < min_area * a.torso_px**2:
        return None
    u = np.linspace(0.15, 0.85, n)[:, None, None]
    v = np.linspace(0.15, 0.85, n)[None, :, None]
    top, bottom = ls + u * (rs - ls), lh + u * (rh - lh)
    pts = (top + v * (bottom - top)).reshape(-1, 2)
    h, w = img.shape[:2]
    xs = np.clip(pts[:, 0].astype(int), 0, w - 1)
    ys = np.clip(pts[:, 1].astype(int), 0, h - 1)
    q = img[ys, xs].astype(np.int64) // 64
    counts = np.bincount(q[:, 0] * 16 + q[:, 1] * 4 + q[:, 2], minlength=64).astype(float)
    return counts / counts.sum()


def colour_distance(a: np.ndarray, b: np.ndarray) -> float:
    """1 - Bhattacharyya coefficient of two histograms: 0 the same colours, 1 none in common."""
    return float(1.0 - np.sum(np.sqrt(a * b)))


@dataclass
class FrameResult:
    """What the tracker makes of one frame, detection-image pixels; kp None: no subject."""

    kp: np.ndarray | None = None
    world: np.ndarray | None = None
    mask: np.ndarray | dict | None = None  # (h, w) in [0, 1] from the tracker, then its `_rle` encoding
    rejected: bool = False  # the detector offered someone else here


def _inside(inner: np.ndarray, outer: np.ndarray) -> bool:
    return bool(inner[0] >= outer[0] and inner[1] >= outer[1] and inner[2] <= outer[2] and inner[3] <= outer[3])


@dataclass
class SubjectTracker:
    """Follows one person through frames fed in time order (forward or backward).

    size: detection image (W, H). Locked (the default), the detector sees only a crop around the
    subject: where their hips may have gone since they were last seen (`IdentityRule`), with
    headroom so that the crop, and with it mediapipe's own tracking, stays put for a while; the
    crop moves (and the detector restarts) when the subject nears its edge. Until the subject is
    known (`start_from`, or the first person found), the whole frame. lock=False: the plain
    whole-frame detector, no crop, no rejection.
    """

    size: tuple[int, int]
    lock: bool = True
    segmentation: bool = False
    rule: IdentityRule = field(default_factory=IdentityRule)
    headroom_s: float = 0.15  # the crop allows this much motion beyond the current need
    distractor_s: float = 1.0  # how long a rejected person's box stays greyed out
    max_colour_distance: float = 0.45  # a torso farther than this from the subject's colours is someone else
    colour_tau_s: float = 2.0  # the subject's colours follow accepted detections with this time constant (light,
    # turning round), slowly enough that a detection sliding over to someone in front does not take them along
    colours: np.ndarray | None = None  # the subject's torso colours (`torso_colours`), from the first accepted frame
    colours_t_s: float = 0.0  # when they were last updated
    doubt: bool = False  # the last detection had someone else's colours: one whose colours cannot be seen is refused
    box: np.ndarray | None = None  # the subject's last landmark box
    crop: np.ndarray | None = None  # the detector's current window (x0, y0, x1, y1), integers
    distractors: list = field(default_factory=list)  # [(box, time_s)]
    rejected_count: int = 0
    restarts: int = 0

    def __post_init__(self):
        self.pose = _new_pose(static=False, segmentation=self.segmentation)
        self.still = None  # a single-image detector for re-finding a lost subject, made when first needed
        self.track = TrackReference(rule=self.rule)

    def start_from(self, out: PoseOut, t_s: float, colours: np.ndarray | None = None) -> None:
        """The subject is `out` at time t_s (detection-image pixels); colours: their `torso_colours`."""
        self.track.update(anchor(out.kp, LAYOUT), t_s)
        self.box = bbox(out.kp, self.size)
        self.colours, self.colours_t_s = colours, t_s

    def close(self) -> None:
        self.pose.close()
        if self.still is not None:
            self.still.close()

    def _refind(self, img: np.ndarray, t_s: float) -> PoseOut | None:
        """The subject missed by the tracking detector: look again, single-image mode, on a tight
        crop around where they were (small or partly hidden people are found this way)."""
        if not self.lock or self.box is None or abs(t_s - self.track.t_s) > self.rule.max_gap_s:
            return None
        if self.still is None:
            self.still = _new_pose(static=True, segmentation=self.segmentation)
        view = grey_out(img, self._hidden(t_s), restore=self.box)
        return run_on_crop(self.still, view, self.search_region(t_s))

    def _restart(self) -> None:
        self.pose.close()
        self.pose = _new_pose(static=False, segmentation=self.segmentation)
        self.restarts += 1

    def search_region(self, t_s: float, extra_s: float = 0.0) -> np.ndarray | None:
        """(4,) box the subject's landmarks may be in at time t_s (+ extra_s): the last landmark box
        grown by half a torso plus the distance the hips may have moved; None: the whole frame."""
        if not self.lock or self.box is None:
            return None
        torso, gap = self.track.ref.torso_px, abs(t_s - self.track.t_s)
        reach = self.rule.speed_torso_per_s * min(gap + extra_s, self.rule.max_gap_s + extra_s)
        return grow(self.box, (0.5 + reach) * torso, self.size)

    def _update_crop(self, t_s: float) -> None:
        need = self.search_region(t_s)
        if need is None:
            self.crop = None
            return
        roomy = self.search_region(t_s, self.headroom_s)
        area = lambda b: (b[2] - b[0]) * (b[3] - b[1])
        if self.crop is None or not _inside(need, self.crop) or area(self.crop) > 4.0 * area(roomy):
            self.crop = np.array(_int_box(roomy), dtype=float)
            self._restart()

    def _hidden(self, t_s: float) -> list[np.ndarray]:
        self.distractors = [(b, t) for b, t in self.distractors if abs(t_s - t) < self.distractor_s]
        return [b for b, _ in self.distractors]

    def _detect(self, img: np.ndarray, t_s: float) -> PoseOut | None:
        """Run the detector on the crop (distractors greyed out); results in img pixels."""
        if not self.lock:
            return _run_pose(self.pose, img)
        self._update_crop(t_s)
        recent = self.box if (self.box is not None and abs(t_s - self.track.t_s) < 0.2) else None
        view = grey_out(img, self._hidden(t_s), restore=recent)
        return _run_pose(self.pose, view) if self.crop is None else run_on_crop(self.pose, view, self.crop)

    def step(self, img: np.ndarray, t_s: float) -> FrameResult:
        """img (h, w, 3) the detection image at time t_s -> the subject on it (or nothing)."""
        out = self._detect(img, t_s)
        if out is None:
            out = self._refind(img, t_s)
        cur = None if out is None else anchor(out.kp, LAYOUT)
        if cur is None:
            return FrameResult()
        colours = torso_colours(img, out.kp) if self.lock else None
        other = colours is not None and self.colours is not None
        other = other and colour_distance(colours, self.colours) > self.max_colour_distance
        unsure = self.doubt and colours is None  # after someone else's colours, only the subject's colours clear it
        if self.lock and (other or unsure or self.track.is_switch(cur, t_s)):
            self.doubt = self.doubt or other
            self._reject(out, t_s, certain=other)
            return FrameResult(rejected=True)
        self.doubt = False
        self.track.update(cur, t_s)
        self.box = bbox(out.kp, self.size)
        if colours is not None:
            if self.colours is None:
                self.colours, self.colours_t_s = colours, t_s
            else:
                rate = 1.0 - np.exp(-max(abs(t_s - self.colours_t_s), 1e-3) / self.colour_tau_s)
                self.colours, self.colours_t_s = self.colours + rate * (colours - self.colours), t_s
        return FrameResult(kp=out.kp, world=out.world, mask=out.mask)

    def _reject(self, out: PoseOut, t_s: float, certain: bool = False) -> None:
        """Someone else: grey their box out for a while and restart the detector (it tracks them).
        Not greyed out when the box covers the subject's last one (IoU 0.1; 0.5 when `certain`, the
        torso's colours say so): then it may be the subject in an odd pose, or badly lit."""
        b = bbox(out.kp, self.size)
        if self.box is None or _iou(b, self.box) < (0.5 if certain else 0.1):
            self.distractors.append((grow(b, 0.15 * max(b[2] - b[0], b[3] - b[1]), self.size), t_s))
        self.rejected_count += 1
        self._restart()


# --- choosing the subject ---------------------------------------------------------------------


def detect_in_crop(img: np.ndarray, box) -> PoseOut | None:
    """The person in img[box] (x0, y0, x1, y1), single-image mode, at the crop's resolution; img pixels."""
    pose = _new_pose(static=True, segmentation=False)
    try:
        return run_on_crop(pose, img, box)
    finally:
        pose.close()


def choose_subject(img: np.ndarray, *, point=None, box=None) -> PoseOut:
    """The person under `point` (x, y) or inside `box` (x0, y0, x1, y1) of img (h, w, 3), img pixels.

    Box: the detector runs on the box (grown by 15 %). Point: on square crops around the point
    of 35 %, 60 % and 100 % of the image height, then on the whole image; the first person whose
    landmark box (grown by 10 %) holds the point is the subject.
    """
    h, w = img.shape[:2]
    size = (w, h)
    if box is not None:
        b = np.asarray(box, dtype=float)
        if not (b[2] > b[0] and b[3] > b[1]):
            raise DetectError(f"subject box {b.tolist()}: expected x0,y0,x1,y1 with x1 > x0 and y1 > y0 (pixels)")
        out = detect_in_crop(img, grow(b, 0.15 * max(b[2] - b[0], b[3] - b[1]), size))
        if out is None:
            raise DetectError(
                f"no person found inside the subject box {np.round(b).tolist()}; "
                "draw the box around the whole person on a frame where they are visible"
            )
        return out
    p = np.asarray(point, dtype=float)
    if not (0 <= p[0] < w and 0 <= p[1] < h):
        raise DetectError(f"subject point {p.tolist()} is outside the {w}x{h} image; expected pixels of the video")
    seen = []
    for frac in (0.35, 0.6, 1.0, None):
        crop = (
            [0, 0, w, h]
            if frac is None
            else [p[0] - frac * h / 2, p[1] - frac * h / 2, p[0] + frac * h / 2, p[1] + frac * h / 2]
        )
        out = detect_in_crop(img, crop)
        if out is None:
            continue
        b = bbox(out.kp, size)
        g = grow(b, 0.1 * max(b[2] - b[0], b[3] - b[1]), size)
        if g[0] <= p[0] <= g[2] and g[1] <= p[1] <= g[3]:
            return out
        seen.append(np.round(b).tolist())
    raise DetectError(
        f"no person at the subject point {p.round().tolist()}; people found at boxes {seen or 'none'}; "
        "click on the person, on a frame where their whole body is visible"
    )


# --- the whole video --------------------------------------------------------------------------


def _rle(mask: np.ndarray, max_side: int = 128) -> dict:
    """Person mask (h, w) in [0, 1] -> {"size": [h', w'], "counts": [...]}: the mask shrunk to at most
    max_side pixels a side, thresholded at 0.5, row-major run lengths alternating off/on, off first."""
    h, w = mask.shape
    s = min(1.0, max_side / max(h, w))
    hh, ww = max(1, int(round(h * s))), max(1, int(round(w * s)))
    ys = ((np.arange(hh) + 0.5) * h / hh).astype(int)
    xs = ((np.arange(ww) + 0.5) * w / ww).astype(int)
    on = (mask[np.ix_(ys, xs)] > 0.5).ravel()
    change = np.flatnonzero(np.diff(on.astype(np.int8))) + 1
    edges = np.concatenate([[0], change, [on.size]])
    counts = np.diff(edges).tolist()
    if on[0]:
        counts = [0] + counts
    return {"size": [hh, ww], "counts": [int(c) for c in counts]}


def rle_decode(rle: dict) -> np.ndarray:
    """Inverse of the mask encoding: (h', w') bool."""
    hh, ww = rle["size"]
    vals = np.zeros(len(rle["counts"]), dtype=bool)
    vals[1::2] = True
    return np.repeat(vals, rle["counts"]).reshape(hh, ww)


def _frame_record(res: FrameResult, scale: np.ndarray, with_mask: bool) -> dict:
    if res.kp is None:
        rec = {"keypoints": [[0.0, 0.0, 0.0]] * N_LANDMARKS, "world_landmarks": None}
        if with_mask:
            rec["mask"] = None
        return rec
    kp = res.kp.copy()
    kp[:, :2] *= scale
    rec = {"keypoints": keypoints_list(kp), "world_landmarks": np.round(res.world, 4).tolist()}
    if with_mask:
        rec["mask"] = res.mask  # already run-length encoded
    return rec


def _backward_frames(video: Video, stop: int, size, chunk: int = 24):
    """Frames stop-1 down to 0, decoded chunk by chunk (at most `chunk` images held)."""
    end = stop
    while end > 0:
        begin = max(0, end - chunk)
        yield from reversed(list(video.frames(begin, end, size=size)))
        end = begin


def detect_video(
    path,
    *,
    subject=None,
    subject_box=None,
    subject_frame: int = 0,
    fx: float | None = None,
    progress=None,
    max_frames: int | None = None,
    mask: bool = False,
    lock: bool = True,
    max_side: int | None = 1280,
) -> dict:
    """Detect the subject's landmarks on every frame of a video -> detections dict (validated).

    subject: (x, y) pixel of the upright video on frame `subject_frame`; subject_box: (x0, y0, x1, y1).
    Without either, the first person found is followed. fx: focal length in pixels (else estimated
    from the person, kinematic/focal.py, or the field-of-view prior; marked estimated).
    progress: callable(frames_done, frames_total).
    max_side: frames are shrunk so their longer side is at most this before detection (None: as is).
    Raises VideoError for unusable video, DetectError when no person is found at all.
    """
    t0 = time.perf_counter()
    video = Video(path)
    info = video.info
    n = info.frame_count if max_frames is None else min(info.frame_count, int(max_frames))
    if not 0 <= subject_frame < n:
        raise DetectError(f"subject frame {subject_frame} is outside the frames 0..{n - 1}; pick a frame of the video")
    size = scaled_size(info, max_side)
    scale = np.array([info.width / size[0], info.height / size[1]])
    results: list[FrameResult | None] = [None] * n
    times = np.array(info.timestamps_s[:n], dtype=float)
    chosen = subject is not None or subject_box is not None
    start_out = start_colours = None
    if chosen:  # found on the full-resolution frame, then scaled to the detection size
        image = video.frame(subject_frame)
        start_out = choose_subject(image, point=subject, box=subject_box)
        start_colours = torso_colours(image, start_out.kp)
        start_out.kp[:, :2] /= scale
    done = 0
    rejected = []

    def run(frames, tracker):
        nonlocal done
        try:
            for f in frames:
                if f.index >= n:
                    break
                res = tracker.step(f.image, f.time_s)
                if res.mask is not None:  # encoded at once: a float mask per frame would not stay in memory
                    res.mask = _rle(res.mask)
                results[f.index] = res
                times[f.index] = f.time_s
                if results[f.index].rejected:
                    rejected.append(f.index)
                done += 1
                if progress:
                    progress(done, n)
        finally:
            tracker.close()

    first = subject_frame if chosen else 0
    fwd = SubjectTracker(size, lock=lock, segmentation=mask)
    if start_out is not None:
        fwd.start_from(start_out, float(info.timestamps_s[first]), start_colours)
    run(video.frames(first, n, size=size), fwd)
    if first > 0:
        back = SubjectTracker(size, lock=lock, segmentation=mask)
        back.start_from(start_out, float(info.timestamps_s[first]), start_colours)
        run(_backward_frames(video, first, size), back)
    if start_out is not None and results[first].kp is None:  # the tracker missed the frame the subject was chosen on
        results[first] = FrameResult(kp=start_out.kp, world=start_out.world)
    frames = [_frame_record(r, scale, mask) for r in results]
    if not any(r.kp is not None for r in results):
        raise DetectError(
            f"{path}: no person detected in any of the {n} frames; "
            "expected a video with a person whose whole body is mostly in view"
        )
    kp = np.array([f["keypoints"] for f in frames], dtype=float)
    switches = identity_switches(kp, times, LAYOUT)
    for i in switches:
        frames[i]["identity_switch"] = True
    size_px = (info.width, info.height)
    camera = camera_given(*size_px, fx) if fx is not None else estimated_camera(kp, LAYOUT, size_px, info.fps)
    source = {
        "detector": DETECTOR,
        "video": os.path.basename(info.path),
        "frames_in_video": info.frame_count,
        "rotation_deg": info.rotation_deg,
        "detection_size": list(size),
        "variable_frame_rate": info.variable_frame_rate,
        "subject": {
            "mode": "point" if subject is not None else "box" if subject_box is not None else "first person",
            "point": list(map(float, subject)) if subject is not None else None,
            "box": list(map(float, subject_box)) if subject_box is not None else None,
            "frame": int(subject_frame),
            "locked": bool(lock),
        },
        "identity_switches": switches,
        "rejected_frames": sorted(rejected),
        "frames_without_person": [i for i, r in enumerate(results) if r.kp is None],
        "seconds": round(time.perf_counter() - t0, 3),
    }
    if mask:
        source["mask_encoding"] = (
            "rle: the person mask shrunk to at most 128 px a side, row-major run lengths, off first"
        )
    doc = new_document(
        fps=info.fps,
        image_size=(info.width, info.height),
        layout=LAYOUT,
        frames=frames,
        camera=camera,
        timestamps_s=times,
        source=source,
    )
    return doc


# --- command line -----------------------------------------------------------------------------


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != n:
        raise argparse.ArgumentTypeError(f"{what} {text!r}: expected {n} comma-separated numbers in pixels")
    return vals


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("video", help="video file (mp4, mov, webm, mkv)")
    p.add_argument("-o", "--output", required=True, help="detections file to write (physmotion.detections/1 JSON)")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--subject",
        type=lambda s: _floats(s, 2, "--subject"),
        metavar="X,Y",
        help="follow the person at this pixel of --subject-frame",
    )
    g.add_argument(
        "--subject-box",
        type=lambda s: _floats(s, 4, "--subject-box"),
        metavar="X0,Y0,X1,Y1",
        help="follow the person inside this box of --subject-frame",
    )
    p.add_argument(
        "--subject-frame", type=int, default=0, help="frame index where --subject/--subject-box is given (default 0)"
    )
    p.add_argument(
        "--fx",
        type=float,
        help="focal length in pixels (default: estimated from the person's vertical lines and horizon, "
        "else a 53 degree diagonal field of view)",
    )
    p.add_argument("--mask", action="store_true", help="also store a compact person mask per frame")
    p.add_argument(
        "--no-lock", action="store_true", help="plain detector on the whole frame: identity switches are only reported"
    )
    p.add_argument(
        "--max-side",
        type=int,
        default=1280,
        help="shrink frames to this longer side before detection (0: full size; the detector sees a crop around the "
        "subject, so this barely changes its speed)",
    )
    p.add_argument("--max-frames", type=int, help="only the first N frames")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def main(args) -> int:
    live = sys.stderr.isatty()  # rewrite one line on a terminal; plain lines into a log

    def progress(done, total):
        if not args.quiet and (done % 25 == 0 or done == total):
            end = "" if live and done < total else "\n"
            print(f"{chr(13) if live else ''}detect: {done}/{total} frames", end=end, file=sys.stderr, flush=True)

    try:
        doc = detect_video(
            args.video,
            subject=args.subject,
            subject_box=args.subject_box,
            subject_frame=args.subject_frame,
            fx=args.fx,
            progress=progress,
            max_frames=args.max_frames,
            mask=args.mask,
            lock=not args.no_lock,
            max_side=args.max_side or None,
        )
        write_detections(args.output, doc)
    except (VideoError, DetectError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    src = doc["source"]
    n = len(doc["frames"])
    print(
        f"{args.output}: {n} frames, {n - len(src['frames_without_person'])} with the subject; "
        f"identity switches at {src['identity_switches'] or 'none'}; rejected detections of others at "
        f"{src['rejected_frames'] or 'none'}; {n / max(src['seconds'], 1e-9):.1f} frames/s"
    )
    return 0
