"""`physmotion bench --suite real`: the real-video benchmark on the Pose2Sim footage (four calibrated views).

Footage (backend/data/samples/pose2sim_multiperson/, BSD-3-Clause): four synchronised views
cam01-cam04 (1088x1920, 60 fps, 100 frames) of two people, a man balancing on the force-plate
walkway and a woman walking past, with the lab's Qualisys calibration (triangulate.read_qualisys).

Protocol, for each held-out camera and each person (a *case*, named "cam01:man"; up to 8):

1. Detections: the project's detector (physmotion.video.detect, MediaPipe Pose 0.10.21) on every view,
   one locked subject per person and view (`SUBJECTS`: a pixel on the person in frame 0). They
   are cached as physmotion.detections/1 files in the sample's detections/ folder, so the bench
   and its tests do not need mediapipe; `--redetect` makes them again.
2. Calibration: each camera's rotation is refined against the others (triangulate.refine_rotations)
   on the landmarks that all four views see well, of both people, over all frames. This is a
   calibration step (12 numbers fitted to some 2300 points): it uses the held-out view too, as a
   lab calibrates all its cameras, but never to make a case's ground truth.
3. Pseudo ground truth from the three other views, frame by frame: view-frames whose detection
   is also the other person's are set aside (shared_detections: a subject lock that went over to
   the other person), and so are views whose torso the others place elsewhere
   (triangulate.stranger_views); per-view left/right swaps are undone (triangulate.fix_swaps);
   each point is triangulated with outlier-view rejection (triangulate.triangulate_robust: mean
   reprojection error at most 15 px); spikes are dropped (Hampel filter over 11 frames,
   triangulate.reject_spikes), left/right mirrors of the whole picture undone by the motion
   (triangulate.fix_mirrors), limb points whose bone is 30 % off its median length dropped
   (drop_implausible); gaps of up to 10 frames are filled and a light low-pass applied (zero-phase
   4th-order Butterworth at 6 Hz, as the footage's Config.toml does; triangulate.fill_and_smooth).
4. Identity check: the detector can lose its subject to the other person where they cross in
   an image. The case keeps the longest run of frames where the held-out view's torso keypoints
   are the person's (within half a torso of the pseudo ground truth's projection; frames
   without a detection do not break the run but are not kept at its ends). Only identity is
   checked: within the run, whatever the detector gives, good or bad, is the input.
5. Reconstruction from the held-out view's detections alone, with the calibrated intrinsics in
   the detections' `camera` field, through the same reconstruct() call as the synthetic bench
   (bench._with_settings: budget, seed, workers, `--optimize` overrides). The ground is estimated
   as a user's would be; `--known-ground` gives it the calibrated floor instead.
6. Scoring of both tracks against the pseudo ground truth in the held-out camera's coordinates
   with metrics.score_track (MPJPE-G, MPJPE, MPJPE-PA, 2d px, velocity, foot skate, float,
   penetration, jitter), on the frames where every scored joint was triangulated.

Scored joints (result joint name <- triangulated MediaPipe landmarks), 12: pelvis <- mid-hip;
l/r_hip, l/r_knee, l/r_ankle, l/r_shoulder, l/r_elbow <- the landmark of the same name; head <-
mid-ears (the body model's head point is 1.6 cm in front of its mid-ears). Not scored: the wrists
(a frame counts only when the truth has every scored joint, and the three-view truth lacks a
wrist hidden behind the body in two views in up to 40 % of the frames), neck (no landmark;
mid-shoulder is 5 cm below the model's neck), spine, chest, head_top, and the toes (MediaPipe's
foot index is the toe tip, the result's toe is the toe joint).
Feet for skate: the truth's heel <- MediaPipe heel, its toe <- MediaPipe foot index; its lowest
point is its lowest foot landmark. Heights are above the surface the person stands on: the
calibration's floor (z = 0), checked against each person's feet triangulated from all four views
(floor_check). The woman's standing feet are within 1 cm of it; the man's are about 5 cm above it, on
the force-plate walkway, whose top is then his ground (for the truth's heights and --known-ground).

The pseudo ground truth's own quality is reported beside the scores: reprojection error per view
(the three views used, and the held-out view, whose error includes its detector's), the spread
of bone lengths over frames (std / mean), how often a view was rejected as an outlier, and how
far apart two of a person's four truths are (each pair shares two of its three views: a scale
for how much of a score is the truth's own error, `agreement`).
"""

from __future__ import annotations

import json
import math
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..body.skeleton import load_skeleton
from . import suite as bench
from .metrics import METRIC_KEYS, score_track
from .triangulate import (
    CalibrationError,
    Camera,
    fill_and_smooth,
    fix_mirrors,
    fix_swaps,
    read_qualisys,
    refine_rotations,
    reject_spikes,
    stranger_views,
    swap_pairs,
    triangulate_robust,
)

SAMPLE_DIR = Path(__file__).resolve().parents[2] / "data" / "samples" / "pose2sim_multiperson"
CALIBRATION = "Calib.qca.txt"
VIEWS = ("cam01", "cam02", "cam03", "cam04")
PERSONS = ("man", "woman")
SUBJECTS = {  # a pixel on each person in frame 0 of each view: the detector's subject point
    "man": {"cam01": (420, 680), "cam02": (580, 720), "cam03": (640, 880), "cam04": (380, 920)},
    "woman": {"cam01": (760, 1200), "cam02": (180, 1080), "cam03": (260, 760), "cam04": (780, 680)},
}
LAYOUT = "mediapipe33"

SCORED_JOINTS = {
    "pelvis": ("l_hip", "r_hip"),
    **{
        n: (n,)
        for n in (
            "l_hip",
            "r_hip",
            "l_knee",
            "r_knee",
            "l_ankle",
            "r_ankle",
            "l_shoulder",
            "r_shoulder",
            "l_elbow",
            "r_elbow",
        )
    },
    "head": ("l_ear", "r_ear"),
}
"""result joint name -> the landmarks (body point names) whose mean it is compared with"""
FEET = {"l_heel": "l_heel", "l_toe": "l_big_toe", "r_heel": "r_heel", "r_toe": "r_big_toe"}
"""the truth's foot points (metrics' names) -> landmarks"""
LANDMARKS = (
    "l_shoulder",
    "r_shoulder",
    "l_elbow",
    "r_elbow",
    "l_wrist",
    "r_wrist",
    "l_hip",
    "r_hip",
    "l_knee",
    "r_knee",
    "l_ankle",
    "r_ankle",
    "l_heel",
    "r_heel",
    "l_big_toe",
    "r_big_toe",
    "l_ear",
    "r_ear",
)
"""the landmarks triangulated (all the scored joints and feet need)"""
BONES = (
    ("l_shoulder", "l_elbow"),
    ("r_shoulder", "r_elbow"),
    ("l_elbow", "l_wrist"),
    ("r_elbow", "r_wrist"),
    ("l_hip", "l_knee"),
    ("r_hip", "r_knee"),
    ("l_knee", "l_ankle"),
    ("r_knee", "r_ankle"),
    ("l_shoulder", "r_shoulder"),
    ("l_hip", "r_hip"),
    ("l_heel", "l_big_toe"),
    ("r_heel", "r_big_toe"),
)
TORSO = ("l_shoulder", "r_shoulder", "l_hip", "r_hip")
LIMB_CHAINS = (
    ("l_shoulder", "l_elbow"),
    ("l_elbow", "l_wrist"),
    ("r_shoulder", "r_elbow"),
    ("r_elbow", "r_wrist"),
    ("l_hip", "l_knee"),
    ("l_knee", "l_ankle"),
    ("r_hip", "r_knee"),
    ("r_knee", "r_ankle"),
)
"""limb bones from the body outwards: (inner, outer) landmarks"""

MIN_SCORE = 0.3
"""detections below this score are not triangulated"""
MAX_ERR_PX = 15.0
"""a view further than this from the others' triangulation is an outlier for that point (Pose2Sim's 15 px)"""
SMOOTH_HZ = 6.0
"""cut-off of the pseudo ground truth's low-pass (the footage's own Config.toml filters at 6 Hz)"""
SAME_PERSON_TORSO = 0.25
"""two people's detections in a view whose torso centres are this close (in torso lengths) are one person"""
STILL_M_S = 0.3
"""a foot landmark slower than this is taken as standing (floor check)"""
FLOOR_TOLERANCE_CM = 3.0
"""feet this close to the calibrated floor stand on it"""
BONE_TOLERANCE = 0.3
"""a limb bone more than this fraction longer or shorter than its median drops its outer point"""
IDENTITY_TORSO = 0.5
"""the held-out detection is the person while its torso is within this many torso lengths of the truth's"""
Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""calibration world (z up) -> the metrics' world (y up): (x, y, z) -> (x, z, -y)"""


class RealBenchError(ValueError):
    """The real suite cannot run: a view, a detections file or the calibration is missing or wrong."""


# --- detections ------------------------------------------------------------------------------


def detections_path(sample_dir: Path, view: str, person: str) -> Path:
    return Path(sample_dir) / "detections" / f"{view}_{person}.detections.json"


def redetect(sample_dir: Path = SAMPLE_DIR, views=VIEWS, persons=PERSONS, on_log=None) -> list[Path]:
    """Run the detector on every view for every person (subject `SUBJECTS`) and write the cache."""
    from ..io.keypoints import write_detections
    from ..video.detect import detect_video  # optional install group `detect`

    out = []
    for person in persons:
        for view in views:
            video = Path(sample_dir) / f"{view}.mp4"
            if not video.is_file():
                raise RealBenchError(
                    f"{video}: no such video; the real suite needs the four views {', '.join(VIEWS)}.mp4 "
                    f"in {sample_dir}"
                )
            doc = detect_video(str(video), subject=SUBJECTS[person][view], subject_frame=0)
            out.append(write_detections(detections_path(sample_dir, view, person), doc))
            if on_log:
                src = doc["source"]
                on_log(
                    f"[real] detected {person} in {view}: "
                    f"frames without them {src['frames_without_person'] or 'none'}, "
                    f"rejected detections of others at {src['rejected_frames'] or 'none'} -> {out[-1]}"
                )
    return out


def load_cached(sample_dir: Path, person: str, views=VIEWS) -> dict:
    """{view: detections dict} of one person from the cache; RealBenchError naming a missing file and the fix."""
    from ..io.schema import SchemaError, read_json

    docs = {}
    for view in views:
        path = detections_path(sample_dir, view, person)
        if not path.is_file():
            raise RealBenchError(
                f"{path}: no such file; the cached detections of the {person} in {view} are missing. "
                "Make them with `physmotion bench --suite real --redetect` (needs the detect install group)"
            )
        try:
            docs[view] = read_json(path, "detections")
        except SchemaError as e:
            raise RealBenchError(f"{e}; make the file again with `physmotion bench --suite real --redetect`") from None
        if docs[view]["layout"] != LAYOUT:
            raise RealBenchError(
                f"{path}: layout {docs[view]['layout']!r}; the real suite triangulates {LAYOUT} landmarks"
            )
    fps = {round(d["fps"], 3) for d in docs.values()}
    counts = {len(d["frames"]) for d in docs.values()}
    if len(fps) > 1 or len(counts) > 1:
        raise RealBenchError(
            f"the {person}'s detections differ in frame rate {sorted(fps)} or frame count {sorted(counts)} "
            "between views; the views are synchronised, so make them again with --redetect"
        )
    return docs


def landmark_arrays(doc: dict, names=LANDMARKS) -> tuple[np.ndarray, np.ndarray]:
    """A mediapipe33 detections dict -> uv (T, K, 2) pixels and score (T, K) of the landmarks `names`."""
    layout = [pt for _, pt in load_skeleton().layouts[LAYOUT]]
    idx = [layout.index(n) for n in names]
    kp = np.array([f["keypoints"] for f in doc["frames"]], float)[:, idx]
    return kp[..., :2], kp[..., 2]


# --- cameras ----------------------------------------------------------------------------------


def load_cameras(sample_dir: Path, views=VIEWS, docs: dict | None = None) -> dict[str, Camera]:
    """The calibration's cameras of `views`; checks that each view is there and that its image size
    is the detections' (RealBenchError otherwise)."""
    path = Path(sample_dir) / CALIBRATION
    try:
        cams = read_qualisys(path)
    except CalibrationError as e:
        raise RealBenchError(str(e)) from None
    missing = [v for v in views if v not in cams]
    if missing:
        raise RealBenchError(
            f"{path}: no camera {', '.join(missing)} (it has {', '.join(cams)}); expected the Qualisys "
            f"calibration of the views {', '.join(views)} (Pose2Sim's Demo_MultiPerson/calibration)"
        )
    for v, doc in (docs or {}).items():
        if tuple(doc["image_size"]) != cams[v].size:
            raise RealBenchError(
                f"{path}: camera {v} is calibrated for {cams[v].size[0]}x{cams[v].size[1]} pixels, its "
                f"detections are {doc['image_size'][0]}x{doc['image_size'][1]}; "
                "is this the calibration of this footage?"
            )
    return {v: cams[v] for v in views}


def shared_detections(people: dict[str, dict], views: list) -> dict[str, np.ndarray]:
    """{person: (T, V) bool}: frames where a view's detection of the person is also its detection of
    someone else (torso centres within SAME_PERSON_TORSO torso lengths): the view's subject lock has
    gone over to the other person there, and the view says nothing about either."""
    idx = [LANDMARKS.index(n) for n in TORSO]
    centres, sizes = {}, {}
    for person, docs in people.items():
        uv, sc = _stack(docs, views)
        t = uv[:, :, idx]
        centres[person] = t.mean(2)
        sizes[person] = np.linalg.norm(t[:, :, :2].mean(2) - t[:, :, 2:].mean(2), axis=-1)
    out = {p: np.zeros(centres[p].shape[:2], bool) for p in people}
    names = list(people)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            d = np.linalg.norm(centres[a] - centres[b], axis=-1)
            same = d < SAME_PERSON_TORSO * np.minimum(sizes[a], sizes[b])
            out[a] |= same
            out[b] |= same
    return out


def refine_cameras(cams: dict[str, Camera], people: dict[str, dict]) -> tuple[dict[str, Camera], dict]:
    """Each camera's rotation refined against the others on the people's landmarks that all views
    see and agree on (after left/right repair and a loose, 40 px, outlier test). people: {person:
    {view: detections}}. Returns the refined cameras and the refinement report."""
    views = list(cams)
    order = [cams[v] for v in views]
    shared = shared_detections(people, views)
    uv_all, sc_all = [], []
    for person, docs in people.items():
        uv, sc = _whose(order, *_stack(docs, views), shared[person])
        uv, sc, _ = fix_swaps(order, uv, sc, _pairs())
        flat_uv, flat_sc = _flat(uv), _flat(sc)
        tri = triangulate_robust(order, flat_uv, flat_sc, MIN_SCORE, max_err_px=40.0)
        keep = tri.used.all(-1)
        uv_all.append(flat_uv[keep])
        sc_all.append(flat_sc[keep])
    refined, report = refine_rotations(order, np.concatenate(uv_all), np.concatenate(sc_all))
    return dict(zip(views, refined)), report


def _stack(docs: dict, views: list) -> tuple[np.ndarray, np.ndarray]:
    """{view: detections} -> uv (T, V, K, 2), score (T, V, K) in the order of `views`."""
    arrs = [landmark_arrays(docs[v]) for v in views]
    return np.stack([a[0] for a in arrs], 1), np.stack([a[1] for a in arrs], 1)


def _flat(a: np.ndarray) -> np.ndarray:
    """(T, V, K, ...) -> (T * K, V, ...): one row per point."""
    a = np.moveaxis(a, 2, 1)
    return a.reshape((-1,) + a.shape[2:])


def _pairs(names=LANDMARKS) -> list[tuple[int, int]]:
    return [(i, names.index("r_" + n[2:])) for i, n in enumerate(names) if n.startswith("l_")]


# --- pseudo ground truth ----------------------------------------------------------------------


@dataclass
class PseudoGT:
    """One person triangulated from some views. X (T, K, 3) world metres, smoothed (NaN: not
    triangulated); used / rejected (T, K, V) views each point used / rejected as an outlier;
    swapped (T, V, P) left/right pairs repaired; uv / score (T, V, K, 2) / (T, V, K) after repair;
    strangers (T, V) views whose detection was someone else; spikes (T, K) points dropped as spikes."""

    views: list
    X: np.ndarray
    used: np.ndarray
    rejected: np.ndarray
    swapped: np.ndarray
    uv: np.ndarray
    score: np.ndarray
    strangers: np.ndarray
    spikes: np.ndarray


def _whose(order: list[Camera], uv: np.ndarray, sc: np.ndarray, shared: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """uv (T, V, K, 2), sc (T, V, K) with the scores of view-frames that are not the person set to 0:
    shared (T, V) detections, and views the others disagree with (triangulate.stranger_views)."""
    sc = np.where(shared[..., None], 0.0, sc)
    strangers = stranger_views(order, uv, sc, [LANDMARKS.index(n) for n in TORSO], MIN_SCORE)
    return uv, np.where(strangers[..., None], 0.0, sc)


def pseudo_ground_truth(
    cams: dict[str, Camera], docs: dict, views: list, fps: float, shared: np.ndarray | None = None
) -> PseudoGT:
    """The person of `docs` ({view: detections}) triangulated from `views` (protocol step 3).
    shared (T, V): view-frames whose detection is also another person's (shared_detections), not used."""
    order = [cams[v] for v in views]
    pairs = _pairs()
    uv, raw = _stack(docs, views)
    uv, sc = _whose(order, uv, raw, np.zeros(raw.shape[:2], bool) if shared is None else shared)
    strangers = (sc == 0).all(-1) & (raw > 0).any(-1)
    uv, sc, swapped = fix_swaps(order, uv, sc, pairs)
    T, V, K = sc.shape
    tri = triangulate_robust(order, _flat(uv), _flat(sc), MIN_SCORE, MAX_ERR_PX)
    X, spikes = reject_spikes(tri.X.reshape(T, K, 3))
    X, mirrored = fix_mirrors(X, pairs)
    X, bad_bone = drop_implausible(X)
    spikes |= bad_bone
    flip = np.broadcast_to(mirrored[:, None], swapped.shape)
    uv, sc = swap_pairs(uv, sc, [a for a, _ in pairs], [b for _, b in pairs], flip)
    used, rejected = tri.used.reshape(T, K, V), tri.rejected.reshape(T, K, V)
    for p, (a, b) in enumerate(pairs):  # the views' flags follow their points
        m = mirrored[:, p]
        for arr in (used, rejected):
            arr[m, a], arr[m, b] = arr[m, b].copy(), arr[m, a].copy()
    X, late = drop_implausible(fill_and_smooth(X, fps, SMOOTH_HZ))  # the gaps filled keep to the bones too
    spikes |= late
    used &= ~spikes[..., None]
    return PseudoGT(
        views=list(views),
        X=X,
        used=used,
        rejected=rejected,
        swapped=swapped ^ flip,
        uv=uv,
        score=sc,
        strangers=strangers,
        spikes=spikes,
    )


def drop_implausible(X: np.ndarray, tol: float = BONE_TOLERANCE) -> tuple[np.ndarray, np.ndarray]:
    """X (T, K, 3) -> (X, dropped (T, K)): where a limb bone (LIMB_CHAINS: upper arm, forearm, thigh,
    shin) is more than tol longer or shorter than its median over the frames, its outer point (the
    elbow, wrist, knee or ankle) is dropped (NaN): the views agreed on a wrong place there. All bones
    are measured before any point is dropped."""
    dropped = np.zeros(X.shape[:2], bool)
    for inner, outer in LIMB_CHAINS:
        a, b = LANDMARKS.index(inner), LANDMARKS.index(outer)
        length = np.linalg.norm(X[:, a] - X[:, b], axis=-1)
        with np.errstate(invalid="ignore"):
            dropped[:, b] |= np.abs(length / np.nanmedian(length) - 1.0) > tol
    X = X.copy()
    X[dropped] = np.nan
    return X, dropped


def scored_joints(X: np.ndarray, names=LANDMARKS) -> np.ndarray:
    """(T, K, 3) landmarks -> (T, J, 3) the joints of SCORED_JOINTS, in its order."""
    return np.stack([np.mean([X[:, names.index(n)] for n in src], axis=0) for src in SCORED_JOINTS.values()], 1)


def truth_for_camera(X: np.ndarray, cam: Camera, floor_z_m: float = 0.0) -> dict:
    """Pseudo ground truth (T, K, 3) world landmarks of a case's frames -> the `gt` of
    metrics.score_track in `cam`'s coordinates: joint_names, joints_cam / joints_world (T, J, 3), feet
    {name: (T, 3) world}, lowest_point_world (T, 3) and ground (physmotion.ground/1 in camera
    coordinates). Its world is the calibration's turned y up, with heights above the surface the
    person stands on, z = floor_z_m (floor_check)."""
    to_world = lambda P: (P - [0.0, 0.0, floor_z_m]) @ Y_UP.T
    J = scored_joints(X)
    feet_w = {name: to_world(X[:, LANDMARKS.index(lm)]) for name, lm in FEET.items()}
    stacked = np.stack(list(feet_w.values()), 1)  # (T, 4, 3)
    low_i = np.argmin(np.where(np.isfinite(stacked[..., 1]), stacked[..., 1], np.inf), axis=1)
    low = stacked[np.arange(len(X)), low_i]
    low[~np.isfinite(stacked[..., 1]).any(1)] = np.nan
    ground = cam.ground()
    ground["point"] = cam.to_camera(np.array([0.0, 0.0, floor_z_m])).tolist()
    return {
        "joint_names": list(SCORED_JOINTS),
        "joints_cam": cam.to_camera(J),
        "joints_world": to_world(J),
        "feet": feet_w,
        "lowest_point_world": low,
        "ground": ground,
    }


def floor_check(X: np.ndarray, fps: float) -> dict:
    """Where the person stands, from the triangulated feet X (T, K, 3): the height above the
    calibrated floor (z = 0) of the lowest foot landmark in the frames where it is still (slower
    than STILL_M_S), median, cm. Further than FLOOR_TOLERANCE_CM from the floor, the person stands on
    something else (the force-plate walkway is a few centimetres higher than the floor around it)
    and that height is their ground; otherwise the calibrated floor is."""
    F = [LANDMARKS.index(n) for n in FEET.values()]
    Z = X[:, F, 2]
    finite = np.isfinite(Z).any(1)
    i = np.argmin(np.where(np.isfinite(Z), Z, np.inf), 1)
    low = np.where(finite, Z[np.arange(len(X)), i], np.nan)
    P = X[:, F]
    speed = np.full(len(X), np.nan)
    speed[1:] = np.linalg.norm(P[1:] - P[:-1], axis=-1)[np.arange(len(X) - 1), i[1:]] * fps
    still = speed < STILL_M_S
    h_cm = float(100 * np.nanmedian(low[still])) if still.any() else float("nan")
    raised = math.isfinite(h_cm) and abs(h_cm) > FLOOR_TOLERANCE_CM
    return {
        "lowest_foot_still_cm": h_cm,
        "still_frames": int(still.sum()),
        "ground_z_cm": h_cm if raised else 0.0,
        "on": "raised surface" if raised else "calibrated floor",
    }


def identity_run(gt: PseudoGT, cam: Camera, uv: np.ndarray, score: np.ndarray) -> tuple[int, int]:
    """(start, end) frames, end exclusive: the longest run where the held-out view's detections, uv
    (T, K, 2) and score (T, K), are the person (protocol step 4)."""
    idx = [LANDMARKS.index(n) for n in TORSO]
    proj = cam.project(gt.X[:, idx])  # (T, 4, 2)
    torso = np.linalg.norm(proj[:, :2].mean(1) - proj[:, 2:].mean(1), axis=-1)
    seen = (score[:, idx] >= MIN_SCORE) & np.isfinite(proj).all(-1)
    with np.errstate(all="ignore"):  # centres of the torso points seen: the same whatever the left/right labels
        c_det = np.nansum(np.where(seen[..., None], uv[:, idx], 0.0), 1) / seen.sum(1)[:, None]
        c_gt = np.nansum(np.where(seen[..., None], proj, 0.0), 1) / seen.sum(1)[:, None]
        far = np.linalg.norm(c_det - c_gt, axis=-1) > IDENTITY_TORSO * torso
    missing = ~seen.any(1) | ~np.isfinite(torso)
    ok = ~far | missing
    best = (0, 0)
    for s, e in _runs(ok):
        while s < e and missing[s]:
            s += 1
        while e > s and missing[e - 1]:
            e -= 1
        if e - s > best[1] - best[0]:
            best = (int(s), int(e))
    return best


def _runs(mask):
    m = np.concatenate([[False], np.asarray(mask, bool), [False]]).astype(np.int8)
    d = np.flatnonzero(np.diff(m))
    return list(zip(d[::2], d[1::2]))


def quality(
    gt: PseudoGT,
    cams: dict[str, Camera],
    held_out: str,
    held_uv: np.ndarray,
    held_score: np.ndarray,
    frames: np.ndarray,
) -> dict:
    """The pseudo ground truth's own quality over `frames`: reprojection error (median and 90th
    percentile, px) in each used view (the points it was used for) and in the held-out view (every
    landmark it detected), bone-length spread (std / mean per bone, %), the percentages of points
    with an outlier view rejected, of repaired left/right pairs and of points not triangulated, and
    of points dropped as spikes or for a bone's length."""
    X = gt.X[frames]
    reproj = {}
    for v, name in enumerate(gt.views):
        err = np.linalg.norm(cams[name].project(X) - gt.uv[frames, v], axis=-1)  # (T', K)
        reproj[name] = _pct(err[gt.used[frames, :, v]])
    err = np.linalg.norm(cams[held_out].project(X) - held_uv[frames], axis=-1)
    reproj[held_out] = _pct(err[(held_score[frames] >= MIN_SCORE) & np.isfinite(err)])
    seen3 = (gt.score[frames] >= MIN_SCORE).sum(1) >= 3  # (T', K)
    lengths = {
        f"{a}-{b}": np.linalg.norm(X[:, LANDMARKS.index(a)] - X[:, LANDMARKS.index(b)], axis=-1) for a, b in BONES
    }
    spread = {k: float(100 * np.nanstd(v) / np.nanmean(v)) for k, v in lengths.items()}
    return {
        "reprojection_px": reproj,
        "held_out": held_out,
        "bone_spread_pct": spread,
        "bone_spread_mean_pct": float(np.mean(list(spread.values()))),
        "outlier_view_pct": float(100 * gt.rejected[frames].any(-1)[seen3].mean()) if seen3.any() else float("nan"),
        "swapped_pct": float(100 * gt.swapped[frames].mean()),
        "limb_spread_mean_pct": float(np.mean([spread[f"{a}-{b}"] for a, b in LIMB_CHAINS])),
        "missing_pct": float(100 * np.isnan(X[..., 0]).mean()),
        "dropped_pct": float(100 * gt.spikes[frames].mean()),
        "stranger_view_frames": {v: int(n) for v, n in zip(gt.views, gt.strangers[frames].sum(0))},
    }


def _pct(err: np.ndarray) -> dict:
    """{"median", "p90", "n"} of pixel errors."""
    err = err[np.isfinite(err)]
    if not len(err):
        return {"median": float("nan"), "p90": float("nan"), "n": 0}
    return {"median": float(np.median(err)), "p90": float(np.percentile(err, 90)), "n": int(len(err))}


# --- cases -----------------------------------------------------------------------------------


@dataclass
class Footage:
    """Everything the cases share: refined cameras, each person's detections per view, their shared
    view-frames (shared_detections), the frame rate, the refinement report and where each person
    stands (floor_check on all four views: like the rotations, a property of the scene) and how
    well their three-view truths agree (agreement)."""

    sample_dir: Path
    cams: dict
    people: dict
    shared: dict
    fps: float
    refinement: dict
    floors: dict
    agreement: dict


def load_footage(sample_dir: str | Path = SAMPLE_DIR) -> Footage:
    """The cached detections and the calibration, with each camera's rotation refined and each
    person's standing surface found (protocol 1-2 and the floor check)."""
    sample_dir = Path(sample_dir)
    if not sample_dir.is_dir():
        raise RealBenchError(
            f"{sample_dir}: no such folder; expected the Pose2Sim footage (backend/data/samples/pose2sim_multiperson)"
        )
    people = {
        p: load_cached(sample_dir, p) for p in PERSONS
    }  # both, whatever is benched: each tells where the other is
    cams = load_cameras(sample_dir, VIEWS, next(iter(people.values())))
    refined, report = refine_cameras(cams, people)
    fps = float(next(iter(people[PERSONS[0]].values()))["fps"])
    shared = shared_detections(people, list(VIEWS))
    floors = {
        p: floor_check(pseudo_ground_truth(refined, people[p], list(VIEWS), fps, shared[p]).X, fps) for p in PERSONS
    }
    footage = Footage(
        sample_dir=sample_dir,
        cams=refined,
        people=people,
        shared=shared,
        fps=fps,
        refinement=report,
        floors=floors,
        agreement={},
    )
    footage.agreement = {p: agreement(footage, p) for p in PERSONS}
    return footage


def held_out_truth(footage: Footage, view: str, person: str) -> PseudoGT:
    """The person triangulated from every view but `view` (protocol step 3)."""
    others = [v for v in VIEWS if v != view]
    cols = [VIEWS.index(v) for v in others]
    return pseudo_ground_truth(
        footage.cams, footage.people[person], others, footage.fps, footage.shared[person][:, cols]
    )


def agreement(footage: Footage, person: str) -> dict:
    """How far apart the person's four three-view truths are, over the six pairs (each shares two
    views) and the frames both have every scored joint: {"mpjpe_mm", "vel_m_s"} means over the pairs."""
    from .metrics import mpjpe, velocity_error

    J = {v: scored_joints(held_out_truth(footage, v, person).X) for v in VIEWS}
    mm, vel = [], []
    for i, a in enumerate(VIEWS):
        for b in VIEWS[i + 1 :]:
            fr = np.flatnonzero(np.isfinite(J[a]).all((1, 2)) & np.isfinite(J[b]).all((1, 2)))
            if len(fr) > 1:
                mm.append(1000 * mpjpe(J[a][fr], J[b][fr]))
                vel.append(velocity_error(J[a][fr], J[b][fr], footage.fps, fr))
    return {
        "mpjpe_mm": float(np.mean(mm)) if mm else float("nan"),
        "vel_m_s": float(np.nanmean(vel)) if vel else float("nan"),
    }


def parse_cases(spec: str | None) -> list[tuple[str, str]]:
    """ "cam01:man,cam03" -> [(view, person)]: a name is a view:person case, a view (both people) or
    a person (every view); empty or "all": all eight. ValueError naming what is unknown."""
    if not spec or spec == "all":
        return [(v, p) for p in PERSONS for v in VIEWS]
    out = []
    for tok in (t.strip() for t in spec.split(",") if t.strip()):
        view, _, person = tok.partition(":")
        if not person and view in PERSONS:
            view, person = "", view
        views = [view] if view else list(VIEWS)
        persons = [person] if person else list(PERSONS)
        bad = [v for v in views if v not in VIEWS] + [p for p in persons if p not in PERSONS]
        if bad:
            raise ValueError(
                f"case {tok!r}: unknown {', '.join(bad)}; expected view:person with views "
                f"{', '.join(VIEWS)} and people {', '.join(PERSONS)} (e.g. cam01:man), a view, or a person"
            )
        out += [(v, p) for p in persons for v in views if (v, p) not in out]
    return out


@dataclass
class CaseData:
    """One case ready to run: the held-out view's detections of the clip (calibrated intrinsics in
    `camera`), the truth to score against (truth_for_camera), and how good that truth is."""

    name: str
    view: str
    person: str
    frames: tuple
    detections: dict
    truth: dict
    scored: np.ndarray
    quality: dict
    floor: dict


def prepare_case(footage: Footage, view: str, person: str, max_frames: int | None = None) -> CaseData:
    """Pseudo ground truth from the other views and the identity run (protocol 3-4)."""
    gt = held_out_truth(footage, view, person)
    doc = footage.people[person][view]
    uv, sc = landmark_arrays(doc)
    start, end = identity_run(gt, footage.cams[view], uv, sc)
    if max_frames:
        end = min(end, start + int(max_frames))
    if end - start < 2:
        raise RealBenchError(
            f"{view}:{person}: the held-out view's detections are the {person} in fewer than two "
            "frames in a row; nothing to reconstruct"
        )
    frames = np.arange(start, end)
    floor = footage.floors[person]
    truth = truth_for_camera(gt.X[frames], footage.cams[view], floor["ground_z_cm"] / 100)
    scored = np.isfinite(truth["joints_cam"]).all((1, 2)) & np.isfinite(truth["lowest_point_world"]).all(1)
    return CaseData(
        name=f"{view}:{person}",
        view=view,
        person=person,
        frames=(int(start), int(end)),
        detections=clip_detections(doc, footage.cams[view], start, end),
        truth=truth,
        scored=scored,
        quality=quality(gt, footage.cams, view, uv, sc, frames),
        floor=floor,
    )


def clip_detections(doc: dict, cam: Camera, start: int, end: int) -> dict:
    """The held-out view's detections of frames start..end-1 with the calibrated intrinsics as `camera`."""
    out = {k: v for k, v in doc.items() if k not in ("frames", "timestamps_s", "camera")}
    out["camera"] = cam.intrinsics()
    out["frames"] = doc["frames"][start:end]
    if doc.get("timestamps_s"):
        t = doc["timestamps_s"][start:end]
        out["timestamps_s"] = [round(x - t[0], 6) for x in t]
    out["source"] = {
        **(doc.get("source") or {}),
        "clip_frames": [int(start), int(end)],
        "camera": f"calibrated ({CALIBRATION}, {cam.name}); lens distortion not removed (at most 0.2 px here)",
    }
    return out


def score_case(case: CaseData, result: dict) -> dict:
    """{track: metrics} of the result's tracks against the case's truth, on its scored frames."""
    out = {}
    camera = result.get("camera") or case.detections["camera"]
    fps = float(result.get("fps") or case.detections["fps"])
    for name in bench.TRACKS:
        track = (result.get("tracks") or {}).get(name)
        if track is None:
            continue
        frames = (
            np.arange(len(track["joints_cam"])) if track.get("frames") is None else np.asarray(track["frames"], int)
        )
        keep = case.scored[frames]
        sub = {"frames": frames[keep]}
        for key in ("joints_cam", "joints_world", "lowest_point_world", "lowest_height_world"):
            if track.get(key) is not None:
                sub[key] = np.asarray(track[key], float)[keep]
        out[name] = score_track(sub, case.truth, camera, fps, result["joint_names"])
    return out


def run_case(
    footage: Footage,
    view: str,
    person: str,
    budget: str = "fast",
    workers: int | None = None,
    seed: int = 0,
    known_ground: bool = False,
    max_frames: int | None = None,
    reconstruct=None,
    save_dir=None,
) -> dict:
    """One case end to end (protocol 3-6); a record like bench.run_clip's, plus "case" (view, person,
    frames), "truth_quality" and "floor". Exceptions become "error"."""
    rec = {"clip": f"{view}:{person}", "error": None, "tracks": {}}
    t0 = time.perf_counter()
    try:
        case = prepare_case(footage, view, person, max_frames)
        T = case.frames[1] - case.frames[0]
        rec.update(
            frames=T,
            video_s=T / footage.fps,
            truth_quality=case.quality,
            floor=case.floor,
            case={"view": view, "person": person, "frames": list(case.frames), "scored_frames": int(case.scored.sum())},
        )
        fn = reconstruct or bench._default_reconstruct()
        t1 = time.perf_counter()
        result = fn(
            case.detections,
            budget=budget,
            workers=workers,
            ground=case.truth["ground"] if known_ground else None,
            seed=seed,
        )
        rec["wall_s"] = time.perf_counter() - t1
        if save_dir is not None:
            stem = case.name.replace(":", "_")
            bench._write_json(Path(save_dir) / f"{stem}.detections.json", case.detections)
            bench._write_json(Path(save_dir) / f"{stem}.result.json", result)
        rec["tracks"] = score_case(case, result)
        bench.record_run(rec, result)
    except Exception as e:  # one failing case must not stop the benchmark
        bench.record_error(rec, e, t0)
    bench.add_rates(rec)
    return rec


# --- the suite -------------------------------------------------------------------------------


def run_real(
    cases,
    budget: str = "fast",
    out_dir: str | Path = "bench-out",
    workers: int | None = None,
    seed: int = 0,
    seeds: int = 1,
    known_ground: bool = False,
    max_frames: int | None = None,
    optimize: dict | None = None,
    independent_windows: bool = False,
    reconstruct=None,
    save_results: bool = False,
    sample_dir: str | Path = SAMPLE_DIR,
    footage: Footage | None = None,
    on_log=None,
) -> dict:
    """Every case [(view, person)] in turn (for each of `seeds` seeds); writes out_dir/bench.json and
    bench.md after each; returns the report. reconstruct, optimize and independent_windows as in
    bench.run_bench; footage: load_footage(sample_dir) already made."""
    if budget not in bench.BUDGETS:
        raise ValueError(f"unknown budget {budget!r}; expected one of {bench.BUDGETS}")
    overrides = dict(optimize or {})
    bench.check_overrides(overrides, budget)
    if independent_windows:
        overrides["independent_windows"] = True
    if overrides:
        reconstruct = bench._with_settings(reconstruct or bench._default_reconstruct(), overrides)
    footage = footage or load_footage(sample_dir)
    report = {
        "schema": "physmotion.bench/1",
        "suite": "real",
        "config": {
            "suite": "real",
            "cases": [f"{v}:{p}" for v, p in cases],
            "budget": budget,
            "workers": workers,
            "seed": seed,
            "seeds": seeds,
            "known_ground": known_ground,
            "max_frames": max_frames,
            "windows": "independent" if independent_windows else "chained",
            "optimize": dict(optimize or {}),
            "footage": _shown(footage.sample_dir),
            "machine": bench_machine(),
            "version": __version__,
        },
        "calibration": footage.refinement,
        "truth_agreement": footage.agreement,
        "standing_on": footage.floors,
        "clips": [],
    }
    for s in range(seed, seed + seeds):
        for view, person in cases:
            tag = f"{view}:{person}" + (f" seed {s}" if seeds > 1 else "")
            if on_log:
                on_log(f"[real] {tag}: reconstructing ({budget})")
            save = (Path(out_dir) / f"seed{s}" if seeds > 1 else out_dir) if save_results else None
            rec = run_case(footage, view, person, budget, workers, s, known_ground, max_frames, reconstruct, save)
            rec["seed"] = s
            report["clips"].append(rec)
            if on_log:
                on_log(
                    f"[real] {tag}: " + (f"FAILED {rec['error']}" if rec["error"] else f"done in {rec['wall_s']:.1f} s")
                )
            write_report(report, out_dir)
    return write_report(report, out_dir)


def _shown(path: Path) -> str:
    """A path as the report records it: relative to the repository when inside it."""
    repo = SAMPLE_DIR.parents[3]
    try:
        return str(Path(path).resolve().relative_to(repo))
    except ValueError:
        return str(path)


def bench_machine() -> str:
    return f"{platform.machine()}, {bench._cores()} cores, Python {platform.python_version()}"


def summarize(clips: list[dict], budget: str) -> dict:
    """bench.summarize (means, ratios, speed, targets, per-seed means) plus the spread over cases:
    {track: {metric: standard deviation of the cases' values}}."""
    out = bench.summarize(clips, budget)
    ok = [c for c in clips if c.get("error") is None]
    by_case = [bench._track_means(recs) for recs in bench.per_clip(ok).values()]
    out["spread"] = {t: {k: _std([m[t][k] for m in by_case]) for k in METRIC_KEYS} for t in bench.TRACKS}
    return out


def _std(vals) -> float:
    v = [x for x in vals if x is not None and math.isfinite(x)]
    return float(np.std(v)) if len(v) > 1 else float("nan")


def write_report(report: dict, out_dir: str | Path) -> dict:
    report["summary"] = summarize(report["clips"], report["config"]["budget"])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(bench._finite(report), indent=1))
    (out / "bench.md").write_text(render_markdown(report))
    return report


# --- the report ------------------------------------------------------------------------------


def _f(v, k=None) -> str:
    return bench._fmt(v, bench._DIGITS.get(k, 1))


def render_markdown(report: dict) -> str:
    """The real suite as markdown: scores per case and track, means ± spread over cases, ratios,
    speed, the pseudo ground truth's quality and the calibration refinement."""
    cfg, s = report["config"], report.get("summary") or {}
    lines = [
        f"# physmotion bench — suite `real`, budget `{cfg['budget']}`"
        + (f" with `{json.dumps(cfg['optimize'])}`" if cfg.get("optimize") else ""),
        "",
        f"Cases: {', '.join(cfg['cases'])}; "
        + (
            f"seeds {cfg['seed']}–{cfg['seed'] + cfg['seeds'] - 1}, "
            if cfg.get("seeds", 1) > 1
            else f"seed {cfg['seed']}, "
        )
        + f"workers {cfg['workers'] or 'all cores'}, "
        + f"ground {'given (calibrated)' if cfg['known_ground'] else 'estimated'}, "
        + f"windows {cfg['windows']}"
        + (f", at most {cfg['max_frames']} frames" if cfg.get("max_frames") else "")
        + f". Machine: {cfg['machine']}.",
        "",
    ]
    lines += _score_table(report["clips"], s) + [""] + _speed_table(report["clips"], s) + [""]
    lines += (
        _truth_table(report["clips"])
        + [""]
        + _agreement_lines(report)
        + _calibration_table(report.get("calibration") or {})
    )
    lines += [
        "",
        "Protocol and metrics: docs/design/bench-real.md. Truth = 3-view triangulation of the detector's landmarks "
        "(pseudo ground truth); the held-out view is reconstructed. Scored joints: pelvis (mid-hip), hips, knees, "
        "ankles, shoulders, elbows, head (mid-ears). MPJPE-G in the held-out camera's coordinates; "
        "skate / float / pen. "
        "against the truth's feet on its ground; jitter = mean joint acceleration ÷ the truth's (smoothed at 6 Hz).",
        "",
    ]
    return "\n".join(lines)


def _score_table(clips: list[dict], s: dict) -> list[str]:
    keys = METRIC_KEYS
    lines = [
        "| case | track | " + " | ".join(bench.METRIC_LABELS[k] for k in keys) + " |",
        "|" + "---|" * (len(keys) + 2),
    ]
    for name, recs in bench.per_clip(clips).items():
        ok = [c for c in recs if c.get("error") is None]
        for c in recs:
            if c.get("error"):
                lines.append(
                    f"| {name} | FAILED | "
                    + c["error"].replace("|", "\\|").replace("\n", " ")[:200]
                    + " |"
                    + " |" * (len(keys) - 1)
                )
        if ok:
            m = bench._track_means(ok)
            for t in bench.TRACKS:
                if any(t in c["tracks"] for c in ok):
                    lines.append(f"| {name} | {t} | " + " | ".join(_f(m[t].get(k), k) for k in keys) + " |")
    if s.get("mean"):
        for t in [t for t in bench.TRACKS if any(t in c["tracks"] for c in clips)]:
            lines.append(
                f"| **mean ± sd** | {t} | "
                + " | ".join(f"{_f(s['mean'][t][k], k)} ± {_f(s['spread'][t][k], k)}" for k in keys)
                + " |"
            )
        lines.append(
            "| **physics / kinematic** | | "
            + " | ".join(bench._fmt(s["physics_over_kinematic"][k], 2) for k in keys)
            + " |"
        )
    return lines


def _speed_table(clips: list[dict], s: dict) -> list[str]:
    lines = [
        "| case | clip frames | scored | video s | wall s | wall s / video s | rollouts | rollout overhead "
        "| re-anchored at |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    several = len({c.get("seed", 0) for c in clips}) > 1
    for c in clips:
        case = c.get("case") or {}
        label = f"{c['clip']} seed {c.get('seed')}" if several else c["clip"]
        fr = case.get("frames")
        lines.append(
            f"| {label} | {f'{fr[0]}–{fr[1] - 1}' if fr else '–'} | {_f(case.get('scored_frames'))} | "
            f"{bench._fmt(c.get('video_s'), 2)} | {_f(c.get('wall_s'))} | {_f(c.get('wall_s_per_video_s'))} | "
            f"{_f(c.get('rollouts'))} | {bench._fmt(c.get('rollout_overhead'), 2)} | "
            f"{', '.join(str(r['frame']) for r in c.get('reanchors') or []) or '–'} |"
        )
    sp = s.get("speed")
    if sp:
        lines.append(
            f"| **all** | | | {bench._fmt(sp['video_s'], 2)} | {_f(sp['wall_s'])} | {_f(sp['wall_s_per_video_s'])} | "
            f"{_f(sp['rollouts'])} | {bench._fmt(sp['rollout_overhead'], 2)} | |"
        )
    return lines


def _truth_table(clips: list[dict]) -> list[str]:
    lines = [
        "Pseudo ground truth (per case: the three other views; reprojection median / 90th percentile px):",
        "",
        "| case | used views px | held-out view px | limb bones sd/mean % | all bones % | outlier view % | "
        "L/R repaired % | dropped % | not triangulated % | standing on |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    seen = set()
    for c in clips:
        q, fl = c.get("truth_quality"), c.get("floor") or {}
        if not q or c["clip"] in seen:
            continue
        seen.add(c["clip"])
        used = ", ".join(
            f"{v} {_f(r['median'])}/{_f(r['p90'])}" for v, r in q["reprojection_px"].items() if v != q["held_out"]
        )
        ho = q["reprojection_px"][q["held_out"]]
        ground = (
            f"{fl.get('on')} ({_f(fl.get('ground_z_cm'))} cm; feet at {_f(fl.get('lowest_foot_still_cm'))} cm)"
            if fl
            else "–"
        )
        lines.append(
            f"| {c['clip']} | {used} | {_f(ho['median'])}/{_f(ho['p90'])} | {_f(q['limb_spread_mean_pct'])} | "
            f"{_f(q['bone_spread_mean_pct'])} | {_f(q['outlier_view_pct'])} | {_f(q['swapped_pct'])} | "
            f"{_f(q['dropped_pct'])} | {_f(q['missing_pct'])} | {ground} |"
        )
    return lines


def _agreement_lines(report: dict) -> list[str]:
    ag = report.get("truth_agreement") or {}
    if not ag:
        return []
    return [
        "Two truths of one person, each pair sharing two of its three views, differ by "
        + "; ".join(f"{p} {_f(a['mpjpe_mm'])} mm, {_f(a['vel_m_s'], 'vel_err_m_s')} m/s" for p, a in ag.items())
        + " (mean over the six pairs): differences between tracks smaller than this are within the truth's own error.",
        "",
    ]


def _calibration_table(cal: dict) -> list[str]:
    if not cal:
        return []
    lines = [
        f"Calibration: each camera's rotation refined against the others on {cal.get('points')} points seen by all "
        "four views (median reprojection px of their 4-view triangulation):",
        "",
        "| camera | rotation correction deg | median px before | after |",
        "|---|---|---|---|",
    ]
    for cam, deg in cal["correction_deg"].items():
        lines.append(
            f"| {cam} | {bench._fmt(deg, 2)} | {_f(cal['median_px_before'][cam])} | {_f(cal['median_px_after'][cam])} |"
        )
    return lines


# --- command line ----------------------------------------------------------------------------


def main(args) -> int:
    """`physmotion bench --suite real` (options in bench.add_args)."""
    sample_dir = Path(args.samples) if getattr(args, "samples", None) else SAMPLE_DIR
    try:
        cases = parse_cases(args.cases)
        overrides = bench.parse_overrides(args.optimize, args.budget)
    except ValueError as e:
        print(f"error: {e}")
        return 2
    if args.seeds < 1:
        print(f"error: --seeds {args.seeds}: expected 1 or more")
        return 2
    try:
        if args.redetect or args.detect_only:
            redetect(sample_dir, on_log=print)
            if args.detect_only:
                return 0
        report = run_real(
            cases,
            budget=args.budget,
            out_dir=args.out,
            workers=args.workers,
            seed=args.seed,
            seeds=args.seeds,
            known_ground=args.known_ground,
            max_frames=args.max_frames,
            optimize=overrides,
            independent_windows=args.independent_windows,
            save_results=args.save_results,
            sample_dir=sample_dir,
            on_log=print,
        )
    except RealBenchError as e:
        print(f"error: {e}")
        return 2
    print((Path(args.out) / "bench.md").read_text())
    return 0 if all(c.get("error") is None for c in report["clips"]) else 1
