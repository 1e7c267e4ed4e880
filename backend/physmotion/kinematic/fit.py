"""Kinematic stage (paper §3.4): camera, body shape, per-frame pose, ground plane, smoothed track.

Stages (names as in the paper's table 2; `KinematicConfig.variant` picks how far to go):
  init  direct estimate per frame, vectorised: root orientation by Procrustes on the torso's 3d
        landmarks (or, without 3d landmarks, the best of 8 upright yaws against the 2d points),
        limbs by aiming each bone at its 3d landmarks, root position by linear least squares on
        the 2d reprojection. Stands in for the paper's per-frame network (HUND).
  +S    body shape (the 9 segment lengths, left = right by construction) fitted jointly with the
        poses of the n = 5 frames of highest mean score, then fixed; all frames re-initialised.
  +O    every frame's pose and root position by non-linear least squares: score-weighted,
        outlier-robust 2d reprojection, root-relative 3d landmarks, a weak pose prior, joint
        limits as bounds.
  +T    all frames at once with the temporal term (8) on body points and joint rotations.
  +G    ground plane by eq. (6)-(7) (k lowest body points per frame, clipped at delta, left foot +
        right foot + 2 x whole body) unless given, then used as term (6) when fitting poses.
  +C    (after +GT; not in the paper) contacts: the foot points (heel, toe, big and small toe)
        the track has planted are held still from one frame to the next, and such a foot's sole
        is level across, in one more fit (`foot_lock_sigma_m`, `foot_level_sigma`). A planted
        foot that creeps or rolls is a pose the physics stage cannot follow: its simulated foot
        stays put, flat, and the body falls behind.
Before all: the detector's left/right exchanges are undone (labels.py; `left_right_repair`).
Order: init -> +S -> +O -> (+T) -> ground -> (+G, with +T when asked) -> (+C). The plane is estimated
from the +T track when there is one (smoother feet, better planes), else from the +O track, and
in every variant (the track always carries a ground).
Gaps (frames with no person, observations.py): they have no image weight. Their poses start as the
interpolation of the poses on either side (root position and joint rotation vectors linearly, the
pelvis orientation along the shortest rotation; held at an end), are interpolated again after
every per-frame fit (nothing in them to fit), and in the temporal fits are free: the temporal term
carries the track through them on the smoothest path between the frames around. A video cut into
pieces by long gaps is fitted as one problem over the pieces' frames (one body shape, one ground)
with the first `max_gap_frames` of each long gap between them as such free frames, so that the
temporal term does not tie the end of one piece to the start of the next; frames outside the
pieces hold the nearest fitted pose (they are no part of the result).
Coordinates: camera = OpenCV (x right, y down, z forward, metres). World: y along the ground
normal (up), origin the ground point below frame 0's pelvis, z the camera's forward axis projected
onto the ground, x = y cross z.
Rotations are rotation vectors (axis * angle, radians) or 3x3 matrices; no quaternions here.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.linalg
import scipy.optimize

from ..bench.metrics import planted_between
from ..body.rotation import matrix_to_rotvec, rotvec_to_matrix
from ..body.skeleton import Skeleton, load_skeleton
from ..io.observations import MAX_GAP_S, Detections, estimate_camera, load_detections
from ..io.schema import SchemaError
from .labels import LabelRepair, repair_left_right

VARIANTS = ("S", "SO", "SO+G", "SO+T", "SO+GT", "SO+GTC")


@dataclass
class KinematicConfig:
    """Settings of the kinematic stage. Residuals are divided by their sigma (a 1-sigma error costs 1)."""

    variant: str = "SO+GTC"
    """How far to go, as in the paper's table 2: "S" (shape from seed frames, direct per-frame
    estimate), "SO" (+ per-frame non-linear fit), "SO+G" (+ ground term), "SO+T" (+ temporal term),
    "SO+GT" (+ both; the paper's full kinematic stage), "SO+GTC" (+ the contact term below; not in
    the paper). The ground plane is estimated (or taken as given) in every variant."""
    n_seed: int = 5
    """Seed frames (highest mean keypoint score) over which the body shape is fitted (paper: 5)."""
    height_prior_m: float = 1.70
    """Body height prior, metres; with 2d landmarks alone it is what fixes the scale."""
    height_sigma_m: float = 0.10
    """Width of the height prior (weak); a given `height_m` uses 2 mm instead."""
    proportion_sigma: float = 0.08
    """Relative width of the prior on segment proportions (segment / height against the
    anthropometric ratios in shared/skeleton.json)."""
    sigma_2d_px: float | None = None
    """2d reprojection noise, pixels; None: 1.5 % of the median person height in the image."""
    robust_scale: float = 2.0
    """Soft-L1 robust loss scale, in sigmas: a landmark error beyond it costs linearly, not
    quadratically (outliers)."""
    sigma_3d_m: float = 0.05
    """Noise of the root-relative 3d landmarks, metres."""
    pose_prior_sigma_rad: float = 1.0
    """Weak zero-mean prior on every joint rotation-vector component (rest = standing, arms down)."""
    ground_k: int = 20
    """k in eq. (6): the k lowest body points of each frame (and of each foot) count."""
    ground_delta_m: float = 0.2
    """delta in eq. (6): signed distances are clipped at this height, so frames in the air do not pull."""
    ground_sigma_m: float = 0.1
    """Weight of the ground term (6) when fitting poses (+G; whole body, T_g fixed): a lowest
    point this far off the plane costs 1 (per point). 0.04 pulled swing feet and jumps down:
    benchmark jump MPJPE-G 69 mm against 32 with 0.1."""
    ground_up_prior: float = 2.0
    """Prior tying the estimated ground normal to the pelvis's mean up direction: eq. (7) plus
    `ground_up_prior` x T x (1 - cos angle). Short clips leave the plane's tilt poorly fixed by
    the feet alone (measured on the benchmark clips: mean normal error 7.1 degrees without it,
    5.3 with 2.0); motions that are mostly upside down (cartwheels) prefer less."""
    ground_roll_prior: float = 50.0
    """Prior that the camera is level (its x axis horizontal, as on a tripod or a phone held
    upright): `ground_roll_prior` x T x n_x^2 on the ground normal n (camera coordinates). Set
    0 for a camera rolled on purpose."""
    temporal_order: int = 2
    """Finite difference of the temporal term: 1 = the paper's eq. (8) (frame-to-frame change; it
    penalises velocity, so fast motion lags: on the benchmark's run clip MPJPE-G grew from 69 to
    545 mm), 2 = second differences (penalises acceleration, not steady motion; default)."""
    temporal_sigma_m: float = 0.02
    """Temporal term on body points (the result joints): a difference this large, metres per
    frame^order at 30 fps, costs 1 (scaled by (30 / fps)^order at other rates, so that the same motion
    costs the same: unscaled, 60 fps footage was smoothed 4x less per frame and 5 fps 36x more)."""
    temporal_sigma_rad: float = 0.15
    """Temporal term on joint rotation vectors, radians per frame^order at 30 fps (scaled likewise)."""
    capsule_samples: int = 20
    """Samples along each capsule axis for the body points of eqs. (6)-(7) (lowest surface point of
    each sphere = centre minus radius along the normal)."""
    max_iter_seed: int = 40
    """Levenberg-Marquardt iterations of the seed-frame (shape) fit."""
    max_iter: int = 20
    """Levenberg-Marquardt iterations of each all-frames fit (+O, +G/+T); one finite-difference
    Jacobian is one batched evaluation of 61 poses of each frame (x, and each of its 60 parameters
    stepped; `_Problem.normal_equations`), counted as 61 evaluations of all frames."""
    max_iter_refine: int = 10
    """Iterations of the last fit of "SO+GT" (ground + temporal), which starts from the +T result."""
    foot_lock_sigma_m: float = 0.005
    """Contact term of "SO+GTC" (not in the paper; 0: off). After +GT, the heel, toe, big and
    small toe points that the fit has planted (below 5 cm over the plane and moving less than 2 cm
    from one frame to the next, the benchmark's rule, metrics.planted_between) are held still in
    one more fit: their motion between those frames costs 1 per this many metres. A planted foot
    that creeps (a few mm per frame, under the skate threshold but centimetres over a stance) is a
    pose the physics stage cannot follow: its simulated foot stays put and the body falls behind."""
    foot_level_sigma: float = 0.05
    """... and such a foot's sole is level across: the sine of its roll costs 1 per this much."""
    max_iter_contact: int = 10
    """Iterations of that fit (it starts from the +GT result)."""
    left_right_repair: bool = True
    """Undo the detector's left/right exchanges before fitting (labels.repair_left_right: per frame,
    the labelling of arms, legs and face that the motion continues best and whose shoulders face
    the way its hips do); the frames changed are in the track's info["left_right_repaired"]. Real
    suite: docs/design/kinematic.md "Left and right"."""
    max_gap_s: float = MAX_GAP_S
    """Gaps (frames with no person) of at most this many seconds are bridged: the track runs through
    them with no image weight and the physics simulates them; longer gaps cut the video into pieces
    reconstructed separately (observations.load_detections; 0: every gap cuts)."""
    temporal_chunk_frames: int = 150
    """Longest clip whose temporal fits (+T, and +G with +T) are one problem over all frames;
    longer clips are fitted in overlapping chunks of at most this many consecutive frames, solved
    in order (0: never chunk). One problem over all frames does not scale in memory (400 frames:
    1.3 GB peak, 3000 frames: past 8.8 GB); in chunks the temporal stages' memory is bounded by
    the chunk (400 frames: 0.5 GB peak for the whole fit). Time per frame is about the same either
    way (the LM runs its iterations per chunk; the overlap adds 25 %). 150 keeps the benchmark clips
    (at most 133 frames) one problem, fitted exactly as before. The per-frame fits (+O) of a longer
    clip run in blocks of this size too (independent frames: no overlap needed). Measurements:
    docs/design/kinematic.md "Long clips: chunks and blocks"."""
    temporal_chunk_overlap: int = 30
    """Frames shared by consecutive chunks (at most half a chunk): the next chunk starts from the
    previous one's solution there (its temporal term anchored to the previous solution's
    `temporal_order` frames before them), and the two solutions are crossfaded over these frames,
    so there is no jump at the join. Costs overlap / (chunk - overlap) extra frames (25 %)."""


@dataclass
class KinematicTrack:
    """The kinematic estimate of one clip. T frames, J joints, P named body points."""

    fps: float
    camera: dict
    """fx fy cx cy pixels (+ "estimated": bool)."""
    shape: np.ndarray
    """(S,) segment lengths, metres (skeleton.shape_names)."""
    height_m: float
    root_pos_cam: np.ndarray
    """(T, 3) pelvis position, camera coordinates, metres."""
    root_R_cam: np.ndarray
    """(T, 3, 3) pelvis orientation in camera coordinates."""
    joint_rotvec: np.ndarray
    """(T, J, 3) local joint rotations (child in parent frame), rotation vectors."""
    ground: dict
    """{"normal": [3], "point": [3]} camera coordinates, normal up (away from the floor)."""
    T_world_cam: np.ndarray
    """(4, 4) camera -> world (ground through the origin, +y = ground normal)."""
    info: dict = field(default_factory=dict)
    """Seed frames, per-stage loss and evaluations, timings (s), time per frame (ms), config."""

    @property
    def n_frames(self) -> int:
        return int(self.root_pos_cam.shape[0])

    @property
    def root_pos_world(self) -> np.ndarray:
        """(T, 3) pelvis in world coordinates."""
        return self.root_pos_cam @ self.T_world_cam[:3, :3].T + self.T_world_cam[:3, 3]

    @property
    def root_R_world(self) -> np.ndarray:
        """(T, 3, 3) pelvis orientation in world coordinates."""
        return self.T_world_cam[:3, :3] @ self.root_R_cam

    def link_frames_cam(self):
        """(R (T, L, 3, 3), p (T, L, 3)) of every link, camera coordinates."""
        return load_skeleton().fk(self.shape, self.root_pos_cam, self.root_R_cam, rotvec_to_matrix(self.joint_rotvec))

    def points_cam(self) -> np.ndarray:
        """(T, P, 3) every named body point (skeleton.point_names), camera coordinates."""
        return load_skeleton().points(self.shape, *self.link_frames_cam())

    def points_world(self) -> np.ndarray:
        """(T, P, 3) every named body point, world coordinates."""
        return self.points_cam() @ self.T_world_cam[:3, :3].T + self.T_world_cam[:3, 3]

    @property
    def joint_names(self) -> list[str]:
        """Names of the result file's joint centres (skeleton.result_joints)."""
        return list(load_skeleton().result_joints)

    @property
    def joints_cam(self) -> np.ndarray:
        """(T, len(joint_names), 3) the result file's joint centres, camera coordinates."""
        return self.points_cam()[:, load_skeleton().result_idx]

    @property
    def joints_world(self) -> np.ndarray:
        """(T, len(joint_names), 3) the result file's joint centres, world coordinates."""
        return self.points_world()[:, load_skeleton().result_idx]


# ---------------------------------------------------------------------------------------------
# entry point


def fit_kinematic(
    det,
    cfg: KinematicConfig | None = None,
    ground: dict | None = None,
    height_m: float | None = None,
    fx: float | None = None,
    progress=None,
    *,
    config: KinematicConfig | None = None,
) -> KinematicTrack:
    """Detections -> KinematicTrack (see the module docstring for the stages).

    det: `Detections`, or a detections dict / file path (read with `load_detections`).
    ground: known plane {"normal", "point"} in camera coordinates (normal up), replaces +G's
    estimate. height_m: known body height, fixes the shape's scale. fx: focal length override,
    pixels. progress: optional callable(stage: str, fraction_done: float). `config` is an alias
    of `cfg`.
    """
    cfg = cfg or config or KinematicConfig()
    if not isinstance(det, Detections):
        det = load_detections(det, max_gap_s=cfg.max_gap_s)
    if cfg.variant not in VARIANTS:
        raise ValueError(f"KinematicConfig.variant={cfg.variant!r}; expected one of {list(VARIANTS)}")
    repaired = LabelRepair({})
    if cfg.left_right_repair:
        det, repaired = repair_left_right(det)
    full, fitted = det, _fitted_frames(det)
    if len(fitted) < det.n_frames:
        det = _fit_subset(det, fitted)
    unobserved = ~det.frame_valid
    report = progress or (lambda stage, frac: None)
    skel = load_skeleton()
    cam = _camera(det, fx)
    t_start = time.perf_counter()
    losses = {}
    given = _ground_from_dict(ground) if ground is not None else None
    h0 = float(height_m) if height_m is not None else cfg.height_prior_m
    if not (math.isfinite(h0) and 0.5 < h0 < 2.6):
        raise ValueError(f"height_m={h0}: expected a body height in metres between 0.5 and 2.6")
    data = _Data(skel, det, cam, cfg)
    timed = _Stopwatch(report)

    shape0 = skel.default_shape(h0)
    seeds = _seed_frames(det, cfg.n_seed)
    h_sigma = 0.002 if height_m is not None else cfg.height_sigma_m
    shape, losses["seed"] = timed("seed_shape", 0.0, _fit_seed_shape, data, seeds, shape0, h0, h_sigma, given)
    state = _bridge(timed("init", 0.2, _direct_estimate, data, shape, np.arange(det.n_frames)), unobserved)
    if given is not None:
        _check_ground(data, shape, state, given)
    if cfg.variant != "S":
        state, losses["pose"] = timed("pose", 0.3, _fit_frames, data, shape, state, None, False)
        state = _bridge(state, unobserved)
    use_g, use_t = "G" in cfg.variant, "T" in cfg.variant
    if use_t:
        state, losses["temporal"] = timed("temporal", 0.5, _fit_frames, data, shape, state, None, True)
    plane = given if given is not None else timed("ground", 0.7, _fit_ground, data, shape, state)
    if use_g:
        state, losses["refine"] = timed(
            "refine", 0.8, _fit_frames, data, shape, state, plane, use_t, cfg.max_iter_refine if use_t else cfg.max_iter
        )
        if not use_t:
            state = _bridge(state, unobserved)
    locked = None
    if use_g and use_t and "C" in cfg.variant and cfg.foot_lock_sigma_m > 0 and det.n_frames > 1:
        locked = _planted_foot_points(data, shape, state, plane)
        if locked.any():
            state, losses["contact"] = timed(
                "contact", 0.9, _fit_frames, data, shape, state, plane, True, cfg.max_iter_contact, locked
            )
    report("done", 1.0)
    timings = timed.seconds

    total = time.perf_counter() - t_start
    timings["total_s"] = total
    info = {
        "variant": cfg.variant,
        "seed_frames": [int(s) for s in seeds],
        "loss": losses,
        "timings_s": timings,
        "time_per_frame_ms": 1000.0 * total / det.n_frames,
        "sigma_2d_px": data.sigma_2d,
        "ground_source": "given" if given is not None else "estimated",
        "config": asdict(cfg),
        "interpolated_frames": [int(i) for i in np.flatnonzero(~full.frame_valid & full.in_piece)],
        "pieces": [[int(a), int(b)] for a, b in full.pieces],
        "fitted_frames": int(len(fitted)),
        "locked_foot_points": 0 if locked is None else int(locked.sum()),
        "left_right_repaired": repaired.as_dict(),
    }
    if len(fitted) < full.n_frames:  # back on the video's frames: outside the pieces, the nearest fitted pose
        state = state.take(_nearest_rows(fitted, full.n_frames))
    return _make_track(det, cam, shape, state, plane, info)


def _fitted_frames(det: Detections) -> np.ndarray:
    """The video frames the fit runs on, in order: every frame of every piece, and between two pieces
    the first max(max_gap_frames, 8) frames of the gap (free frames: see the module docstring)."""
    if len(det.pieces) == 1 and det.pieces[0] == (0, det.n_frames - 1):
        return np.arange(det.n_frames)
    parts = []
    for k, (a, b) in enumerate(det.pieces):
        parts.append(np.arange(a, b + 1))
        if k + 1 < len(det.pieces):
            parts.append(np.arange(b + 1, min(det.pieces[k + 1][0], b + 1 + max(det.max_gap_frames, 8))))
    return np.concatenate(parts)


def _fit_subset(det: Detections, fitted: np.ndarray) -> Detections:
    """The detections of the fitted frames, the frames between pieces emptied (no image weight)."""
    sub = det.subset(fitted)
    between = ~det.in_piece[fitted]
    sub.scores[between] = 0.0
    sub.frame_valid[between] = False
    sub.interpolated[between] = True
    if sub.world_valid is not None:
        sub.world_valid[between] = False
    return sub


def _nearest_rows(fitted: np.ndarray, T: int) -> np.ndarray:
    """(T,) for each video frame the row of the nearest fitted frame."""
    t = np.arange(T)
    hi = np.clip(np.searchsorted(fitted, t), 0, len(fitted) - 1)
    lo = np.clip(hi - 1, 0, len(fitted) - 1)
    return np.where(np.abs(fitted[lo] - t) <= np.abs(fitted[hi] - t), lo, hi)


def _bridge(st: _State, unobserved: np.ndarray) -> _State:
    """The poses of the unobserved frames interpolated from the nearest observed frames on either side
    (root position and joint rotation vectors linearly, the root orientation along the shortest
    rotation between the two); held at the ends. Observed frames are unchanged."""
    if not unobserved.any() or unobserved.all():
        return st
    obs = np.flatnonzero(~unobserved)
    t = np.flatnonzero(unobserved)
    hi_i = np.clip(np.searchsorted(obs, t), 0, len(obs) - 1)
    lo_i = np.clip(hi_i - 1, 0, len(obs) - 1)
    lo, hi = obs[lo_i], obs[hi_i]
    lo = np.where(lo > t, hi, lo)  # before the first observed frame: hold it
    hi = np.where(hi < t, lo, hi)  # after the last: hold it
    w = np.where(hi > lo, (t - lo) / np.maximum(hi - lo, 1), 0.0)
    pos, R, rv = st.root_pos.copy(), st.root_R.copy(), st.joint_rv.copy()
    pos[t] = (1 - w)[:, None] * st.root_pos[lo] + w[:, None] * st.root_pos[hi]
    rv[t] = (1 - w)[:, None, None] * st.joint_rv[lo] + w[:, None, None] * st.joint_rv[hi]
    rel = matrix_to_rotvec(np.swapaxes(st.root_R[lo], 1, 2) @ st.root_R[hi])
    R[t] = st.root_R[lo] @ rotvec_to_matrix(w[:, None] * rel)
    return _State(pos, R, rv)


class _Stopwatch:
    """Runs one stage: reports progress(stage, fraction) first, records its wall time in seconds."""

    def __init__(self, report):
        self.report, self.seconds = report, {}

    def __call__(self, stage: str, fraction: float, fn, *args):
        self.report(stage, fraction)
        t0 = time.perf_counter()
        out = fn(*args)
        self.seconds[f"{stage}_s"] = time.perf_counter() - t0
        return out


# ---------------------------------------------------------------------------------------------
# inputs


def _camera(det: Detections, fx: float | None) -> dict:
    """Intrinsics: the file's, else estimated from the keypoints (`estimate_camera`: the person's
    vertical lines and horizon, or the prior); `fx` overrides the focal length (and its "focal" record)."""
    if det.camera is not None:
        cam = dict(det.camera)
        if fx is not None:
            cam.update(estimate_camera(det.image_size, fx), cx=cam["cx"], cy=cam["cy"])
            cam["estimated"] = False
            cam.pop("focal", None)
        return cam
    kps = np.concatenate([det.keypoints, det.scores[..., None]], axis=-1)
    cam = estimate_camera(det.image_size, fx, keypoints=kps, layout=det.layout, fps=det.fps)
    cam["estimated"] = fx is None
    return cam


def _ground_from_dict(g: dict) -> tuple[np.ndarray, float]:
    """{"normal", "point"} -> (unit normal (3,), d) with the plane n.x + d = 0, camera coordinates."""
    try:
        n = np.asarray(g["normal"], dtype=float).reshape(3)
        p = np.asarray(g["point"], dtype=float).reshape(3)
    except (KeyError, ValueError, TypeError) as e:
        raise SchemaError(
            f"ground: expected {{'normal': [nx, ny, nz], 'point': [px, py, pz]}} in camera coordinates ({e})",
            field="ground",
        ) from None
    if not (np.isfinite(n).all() and np.isfinite(p).all()):
        raise SchemaError(f"ground: normal {n.tolist()} / point {p.tolist()} must be finite numbers", field="ground")
    norm = np.linalg.norm(n)
    if norm < 1e-9:
        raise SchemaError(
            f"ground.normal: {n.tolist()} has zero length; give the up direction of the floor in camera "
            "coordinates, e.g. [0, -1, 0] for a level camera",
            field="ground.normal",
        )
    n = n / norm
    return n, -float(n @ p)


def _seed_frames(det: Detections, n: int) -> np.ndarray:
    """The n frames (sorted) with the highest mean score; filled-in frames never count."""
    mean = det.scores[:, det.kp_idx].mean(axis=1)
    mean = np.where(det.interpolated | ~det.frame_valid, -1.0, mean)
    return np.sort(np.argsort(-mean, kind="stable")[: min(n, det.n_frames)])


TEMPORAL_FPS = 30.0
"""The frame rate the per-frame sigmas (temporal term, foot lock) are given at."""


class _Data:
    """Observations of one clip arranged for the residuals (mapped keypoints only, M of them)."""

    def __init__(self, skel: Skeleton, det: Detections, cam: dict, cfg: KinematicConfig):
        self.skel, self.det, self.cam, self.cfg = skel, det, cam, cfg
        self.pt_idx = det.pt_idx
        self.uv = det.keypoints[:, det.kp_idx]  # (T, M, 2)
        self.w2d = np.sqrt(det.scores[:, det.kp_idx])  # (T, M)
        self.sigma_2d = float(cfg.sigma_2d_px) if cfg.sigma_2d_px else 0.015 * _person_height_px(det)
        # the per-frame sigmas below are set for 30 fps: a frame difference of the same motion is
        # (30 / fps) times as large at another rate, a second difference its square
        self.frame_scale = TEMPORAL_FPS / float(det.fps)
        self.has_3d = det.world is not None
        if self.has_3d:
            names = [skel.point_names[i] for i in det.pt_idx]
            hips = [names.index(h) for h in ("l_hip", "r_hip") if h in names]
            self.hip_cols = hips
            xyz = det.world[:, det.kp_idx]
            if len(hips) == 2:
                xyz = xyz - xyz[:, hips].mean(axis=1, keepdims=True)
            self.xyz = xyz  # (T, M, 3) root-relative
            self.w3d = self.w2d * det.world_valid[:, None]
        names = [skel.point_names[i] for i in det.pt_idx]
        self.col = {nm: i for i, nm in reversed(list(enumerate(names)))}  # point name -> first column
        self.caps = _capsule_sets(skel, cfg.capsule_samples)
        self.temporal_pts = skel.result_idx
        names = skel.point_names  # heel, toe, big and small toe of each foot: the foot's rigid motion
        self.lock_pts = np.array(
            [names.index(f"{s}_{p}") for s in "lr" for p in ("heel", "toe", "big_toe", "small_toe")]
        )
        self.foot_links = np.array([skel.link_names.index(f"{s}_foot") for s in "lr"])


def _person_height_px(det: Detections) -> float:
    """Median over frames of the vertical extent of the confident keypoints, pixels."""
    seen = det.scores > 0.3
    y = np.where(seen, det.keypoints[..., 1], np.nan)[seen.any(axis=1)]
    ext = np.nanmax(y, axis=1) - np.nanmin(y, axis=1) if len(y) else np.zeros(0)
    ext = ext[ext > 0]
    return float(np.median(ext)) if len(ext) else 0.3 * det.image_size[1]


# ---------------------------------------------------------------------------------------------
# parameters: per frame [root position (3), root rotation delta (3), joint rotation vectors (3J)]


@dataclass
class _State:
    """Per-frame pose: root_pos (T, 3) camera metres, root_R (T, 3, 3), joint_rv (T, J, 3)."""

    root_pos: np.ndarray
    root_R: np.ndarray
    joint_rv: np.ndarray

    def take(self, idx) -> "_State":
        return _State(self.root_pos[idx], self.root_R[idx], self.joint_rv[idx])


def _pack(state: _State) -> np.ndarray:
    T = state.root_pos.shape[0]
    return np.concatenate([state.root_pos, np.zeros((T, 3)), state.joint_rv.reshape(T, -1)], axis=1)


def _unpack(X: np.ndarray, R_ref: np.ndarray) -> _State:
    """X (T, 6 + 3J) -> state; the root rotation is R_ref @ exp(delta) (no wrap-around at pi)."""
    T = X.shape[0]
    return _State(X[:, :3], R_ref @ rotvec_to_matrix(X[:, 3:6]), X[:, 6:].reshape(T, -1, 3))


def _bounds(skel: Skeleton, T: int) -> tuple[np.ndarray, np.ndarray]:
    lim = skel.joint_limits  # (J, 3, 2)
    lo = np.concatenate([np.full(6, -np.inf), lim[..., 0].ravel()])
    hi = np.concatenate([np.full(6, np.inf), lim[..., 1].ravel()])
    return np.tile(lo, (T, 1)), np.tile(hi, (T, 1))


def _clip_inside(X: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    eps = 1e-6
    return np.clip(X, np.where(np.isfinite(lo), lo + eps, lo), np.where(np.isfinite(hi), hi - eps, hi))


# ---------------------------------------------------------------------------------------------
# residuals


def _capsule_sets(skel: Skeleton, n_samples: int) -> dict:
    """Sample points along every capsule: link (N,), fractions, capsule index, set masks."""
    link = np.array([c.link for c in skel.capsules])
    names = skel.link_names
    left = np.isin(link, [names.index("l_foot"), names.index("l_toes")])
    right = np.isin(link, [names.index("r_foot"), names.index("r_toes")])
    frac = np.linspace(0.0, 1.0, n_samples)
    n_c = len(link)
    cap = np.repeat(np.arange(n_c), n_samples)
    return {"cap": cap, "frac": np.tile(frac, n_c), "link": link[cap], "left": left[cap], "right": right[cap]}


def _capsule_local(skel: Skeleton, caps: dict, shape: np.ndarray):
    """For this shape: W (3L, N) with sample n's link-frame position in the rows of its link,
    and the radii (N,). With m (T, L, 3) the plane normal in each link frame, m.reshape(T, 3L) @ W
    is each sample's offset along the normal."""
    geo = skel.capsule_geometry(shape)
    a = np.array([g[1] for g in geo])[caps["cap"]]
    b = np.array([g[2] for g in geo])[caps["cap"]]
    r = np.array([g[3] for g in geo])[caps["cap"]]
    local = a + caps["frac"][:, None] * (b - a)
    N = len(r)
    W = np.zeros((3 * skel.n_links, N))
    for k in range(3):
        W[3 * caps["link"] + k, np.arange(N)] = local[:, k]
    return W, r


def _plane_distances(
    caps: dict, W: np.ndarray, radius: np.ndarray, R: np.ndarray, p: np.ndarray, n: np.ndarray, off: float
) -> np.ndarray:
    """(T, N) signed distance of each sample sphere's lowest point to the plane n.x + off = 0.

    R (T, L, 3, 3), p (T, L, 3) link frames in the plane's coordinates; the lowest point of a
    sphere of radius r at c is c - r n, so its distance is n.c + off - r.
    """
    T = R.shape[0]
    m = np.einsum("tlji,j->tli", R, n).reshape(T, -1)  # the normal in each link's frame
    return (p @ n)[:, caps["link"]] + m @ W + off - radius


def _ground_terms(dist: np.ndarray, caps: dict, k: int, delta: float) -> list[np.ndarray]:
    """Eq. (6) per frame for the sets of eq. (7): [(T, k_l), (T, k_r), (T, k_b)] clipped k lowest
    signed distances, each already multiplied by sqrt of its weight (1, 1, 2)."""
    out = []
    for mask, w in ((caps["left"], 1.0), (caps["right"], 1.0), (np.ones_like(caps["left"]), 2.0)):
        sub = dist[:, mask]
        kk = min(k, sub.shape[1])
        d = np.sort(np.partition(sub, kk - 1, axis=1)[:, :kk] if kk < sub.shape[1] else sub, axis=1)
        out.append(math.sqrt(w) * np.minimum(delta, d))
    return out


def _robust(e: np.ndarray, c: float) -> np.ndarray:
    """Soft-L1 on the norm of the last axis: e (..., D) -> scaled e whose squared norm is
    2c^2 (sqrt(1 + |e|^2/c^2) - 1)."""
    s = np.sum(e * e, axis=-1, keepdims=True)
    rho = 2.0 * c * c * (np.sqrt(1.0 + s / (c * c)) - 1.0)
    return e * np.sqrt(rho / np.maximum(s, 1e-12))


def _project(cam: dict, X: np.ndarray) -> np.ndarray:
    """(..., 3) camera coordinates -> (..., 2) pixels (points behind 5 cm are clamped)."""
    z = np.maximum(X[..., 2], 0.05)
    return np.stack([cam["fx"] * X[..., 0] / z + cam["cx"], cam["fy"] * X[..., 1] / z + cam["cy"]], axis=-1)


class _Problem:
    """One least-squares problem over frames `idx`: parameters [shape (S) if free] + (T, 6 + 3J)."""

    def __init__(
        self,
        data: _Data,
        idx: np.ndarray,
        R_ref: np.ndarray,
        shape: np.ndarray,
        free_shape: bool,
        plane=None,
        temporal: bool = False,
        height=None,
        context: _State | None = None,
        lock: np.ndarray | None = None,
    ):
        """context: fixed poses of the frames just before `idx` (a chunk's predecessor's solution),
        part of the temporal term only, so that the chunk continues them smoothly. lock: (T - 1, F)
        1 where foot point data.lock_pts[f] is held still from frame t to t + 1 (contact term)."""
        self.d, self.idx, self.R_ref = data, np.asarray(idx), R_ref
        self.lock = lock if lock is not None and len(idx) > 1 and np.any(lock) else None
        self.shape0, self.free_shape = np.asarray(shape, float), free_shape
        self.plane, self.temporal, self.height = plane, temporal, height  # height: (h0, sigma) if free shape
        self.T = len(self.idx)
        self.n_pf = 6 + 3 * data.skel.n_joints
        if self.lock is not None:  # a foot with a locked point stands: its sole is level (no roll)
            per_foot = self.lock.reshape(self.T - 1, 2, -1).max(-1)
            self.level = np.maximum(np.concatenate([per_foot, per_foot[-1:]]), np.concatenate([per_foot[:1], per_foot]))
        if free_shape and (temporal or self.lock is not None):
            raise ValueError("a free shape is fitted on independent frames only (no temporal or lock term)")
        self.S = len(shape) if free_shape else 0
        d = data
        self.uv, self.w2d = d.uv[self.idx], d.w2d[self.idx]
        self._caps_local = _capsule_local(d.skel, d.caps, self.shape0)
        if d.has_3d:
            self.xyz, self.w3d = d.xyz[self.idx], d.w3d[self.idx]
        self.ctx = None  # (C, m) the context frames' temporal quantities
        if context is not None and temporal and len(context.root_pos):
            R, p = d.skel.fk(self.shape0, context.root_pos, context.root_R, rotvec_to_matrix(context.joint_rv))
            self.ctx = self.temporal_quantities(d.skel.points(self.shape0, R, p), context.joint_rv)

    def split(self, x: np.ndarray):
        shape = x[: self.S] if self.free_shape else self.shape0
        return shape, x[self.S :].reshape(self.T, self.n_pf)

    def frame_residuals(self, shape, st: _State, rows: np.ndarray | None = None, joint_R: np.ndarray | None = None):
        """(N, n_frame) residuals of each frame, the body points (N, P, 3) and the link
        orientations (N, L, 3, 3). rows: which of the problem's frames each of st's N poses is
        (default: st holds the T frames in order); the Jacobian evaluates many poses per frame.
        joint_R: st's joint rotations as matrices (N, J, 3, 3) when the caller has them."""
        d, cfg, skel = self.d, self.d.cfg, self.d.skel
        rows = slice(None) if rows is None else rows
        N = len(st.root_pos)
        joint_R = rotvec_to_matrix(st.joint_rv) if joint_R is None else joint_R
        R, p = skel.fk(shape, st.root_pos, st.root_R, joint_R)
        pts = skel.points(shape, R, p)
        obs = pts[:, d.pt_idx]
        e2 = (_project(d.cam, obs) - self.uv[rows]) / d.sigma_2d
        parts = [(_robust(e2, cfg.robust_scale) * self.w2d[rows][..., None]).reshape(N, -1)]
        if d.has_3d:
            rel = obs - (obs[:, d.hip_cols].mean(axis=1, keepdims=True) if len(d.hip_cols) == 2 else p[:, None, 0])
            e3 = (rel - self.xyz[rows]) / cfg.sigma_3d_m
            parts.append((_robust(e3, cfg.robust_scale) * self.w3d[rows][..., None]).reshape(N, -1))
        parts.append(st.joint_rv.reshape(N, -1) / cfg.pose_prior_sigma_rad)
        if self.plane is not None:
            n, off = self.plane
            local, radius = self._caps_local if not self.free_shape else _capsule_local(skel, d.caps, shape)
            dist = _plane_distances(d.caps, local, radius, R, p, n, off)
            body = _ground_terms(dist, d.caps, cfg.ground_k, cfg.ground_delta_m)[2] / math.sqrt(2.0)
            parts.append(body / cfg.ground_sigma_m)  # eq. (6) on the whole body (T_g fixed)
        return np.concatenate(parts, axis=1), pts, R

    @property
    def order(self) -> int:
        """Temporal difference order in use (0: no temporal term)."""
        return min(self.d.cfg.temporal_order, self.T - 1 + self.n_ctx) if self.temporal else 0

    @property
    def n_ctx(self) -> int:
        return 0 if self.ctx is None else len(self.ctx)

    def temporal_quantities(self, pts: np.ndarray, rv: np.ndarray) -> np.ndarray:
        """(N, m) what (8) differences, per pose: the result joints' points, then the joint rotation vectors."""
        N = len(rv)
        return np.concatenate([pts[:, self.d.temporal_pts].reshape(N, -1), rv.reshape(N, -1)], axis=1)

    def temporal_differences(self, y: np.ndarray) -> np.ndarray:
        """(T + C - order, m) eq. (8) from the T frames' temporal quantities y (after the context's): first or
        second differences over consecutive frames (`KinematicConfig.temporal_order`), in sigmas."""
        if self.ctx is not None:
            y = np.concatenate([self.ctx, y])
        return np.diff(y, n=self.order, axis=0) / self._temporal_sigma()

    def _temporal_sigma(self) -> np.ndarray:
        """(m,) the sigma of each temporal quantity: metres for the points, radians for the rotations."""
        cfg, d = self.d.cfg, self.d
        scale = d.frame_scale**self.order  # the same motion costs the same at any frame rate
        return np.concatenate(
            [
                np.full(3 * len(d.temporal_pts), cfg.temporal_sigma_m * scale),
                np.full(3 * d.skel.n_joints, cfg.temporal_sigma_rad * scale),
            ]
        )

    def temporal_residuals(self, st: _State, pts: np.ndarray) -> np.ndarray:
        """(T - order, n_temporal) eq. (8) of the poses st (body points pts)."""
        return self.temporal_differences(self.temporal_quantities(pts, st.joint_rv))

    def lock_residuals(self, pts: np.ndarray) -> np.ndarray:
        """(T - 1, 3F) motion of the locked foot points between consecutive frames, in sigmas."""
        q = pts[:, self.d.lock_pts]
        sigma = self.d.cfg.foot_lock_sigma_m * self.d.frame_scale
        return (self.lock[..., None] * np.diff(q, axis=0) / sigma).reshape(self.T - 1, -1)

    def level_residuals(self, R: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """(T, 2) roll of each standing foot (R: link orientations): its lateral axis along the
        ground normal, in sigmas. rows: as in `frame_residuals`."""
        n = self.plane[0] / np.linalg.norm(self.plane[0])
        lateral = R[:, self.d.foot_links][..., 0]  # (T, 2, 3) the feet's x axes
        level = self.level if rows is None else self.level[rows]
        return level * (lateral @ n) / self.d.cfg.foot_level_sigma

    def shape_residuals(self, shape) -> np.ndarray:
        """Height prior and proportion prior (free shape only)."""
        skel, cfg = self.d.skel, self.d.cfg
        h = skel.height(shape)
        h0, sigma = self.height
        ratio = skel.shape_ratios / skel.height(skel.shape_ratios)
        prop = (shape / h - ratio) / (cfg.proportion_sigma * ratio)
        return np.concatenate([[(h - h0) / sigma], prop])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        shape, X = self.split(x)
        st = _unpack(X, self.R_ref)
        fr, pts, R = self.frame_residuals(shape, st)
        out = [fr.ravel()]
        if self.order > 0:
            out.append(self.temporal_residuals(st, pts).ravel())
        if self.lock is not None:
            out.append(self.lock_residuals(pts).ravel())
            out.append(self.level_residuals(R).ravel())
        if self.free_shape:
            out.append(self.shape_residuals(shape))
        return np.concatenate(out)

    def normal_equations(self, x: np.ndarray):
        """J^T J and J^T r at x from a forward-difference Jacobian taken frame by frame.

        Every residual depends on one frame's parameters (the frame terms, the sole level) or is a fixed
        linear combination of per-frame quantities of a few consecutive frames (the temporal term (8) on
        body points and joint rotations, the lock term on foot points). So the T x n_pf perturbed poses
        go through `frame_residuals` in one vectorised call, and differencing those per-frame quantities
        gives every block of the Jacobian. Frames couple at most `order` (or 1, for the lock) apart, so
        J^T J is a block band. Returns (_BandSystem, g (T * n_pf,), evaluations in passes over the T
        frames: n_pf + 1); with the shape free, `_normal_free_shape`'s dense system instead."""
        T, n, cfg = self.T, self.n_pf, self.d.cfg
        shape, X = self.split(x)
        h = _step(X)
        Xb = np.repeat(X[:, None, :], n + 1, axis=1)  # pose 0 of each frame at x, pose 1 + i: parameter i stepped
        Xb[:, 1 + np.arange(n), np.arange(n)] += h
        rows = np.repeat(np.arange(T), n + 1)
        st = _unpack(Xb.reshape(-1, n), self.R_ref[rows])
        fr, pts, R = self.frame_residuals(shape, st, rows, self._stepped_joint_R(X, h))

        def split(a):  # per-pose quantity (T (n + 1), m) -> value at x (T, m), transposed Jacobian (T, n, m)
            a = a.reshape(T, n + 1, -1)
            return a[:, 0], (a[:, 1:] - a[:, :1]) / h[..., None]

        local = [fr] if self.lock is None else [fr, self.level_residuals(R, rows)]
        r_loc, D_loc = split(np.concatenate(local, axis=1))
        if self.free_shape:
            return self._normal_free_shape(shape, _unpack(X, self.R_ref), r_loc, D_loc)
        K = max(self.order, 1 if self.lock is not None else 0)
        band = np.zeros((T, K + 1, n, n))
        band[:, 0] = D_loc @ D_loc.transpose(0, 2, 1)
        g = np.einsum("tnm,tm->tn", D_loc, r_loc)
        if self.order > 0:
            # scaled before differencing, as this Jacobian was when the figures were made (temporal_differences
            # divides after: the same terms, rounded differently)
            sigma = self._temporal_sigma()
            y0, Dy = split(self.temporal_quantities(pts, st.joint_rv) / sigma)
            if self.ctx is not None:
                y0 = np.concatenate([self.ctx / sigma, y0])
            coef = np.diff(np.eye(self.order + 1), n=self.order, axis=0)[0]  # np.diff's weights: [-1, 1], [1, -2, 1]
            _add_differences(band, g, Dy, np.diff(y0, n=self.order, axis=0), coef, self.n_ctx)
        if self.lock is not None:
            sigma = cfg.foot_lock_sigma_m * self.d.frame_scale
            q0, Dq = split(pts[:, self.d.lock_pts].reshape(len(rows), -1) / sigma)
            W = np.repeat(self.lock, 3, axis=1)  # (T - 1, 3F) each point's weight, on its x, y, z
            _add_differences(band, g, Dq, W * np.diff(q0, axis=0), np.array([-1.0, 1.0]), 0, W)
        return _BandSystem(band), g.ravel(), n + 1

    def _stepped_joint_R(self, X: np.ndarray, h: np.ndarray) -> np.ndarray:
        """(T (n_pf + 1), J, 3, 3) the joint rotations of `normal_equations`' poses: a stepped parameter
        changes one joint's rotation, so only those T x 3J matrices are computed besides each frame's own."""
        T, n = X.shape
        J = (n - 6) // 3
        rv = X[:, 6:].reshape(T, J, 3)
        out = np.repeat(rotvec_to_matrix(rv)[:, None], n + 1, axis=1)  # (T, n + 1, J, 3, 3)
        stepped = rv[:, :, None, :] + h[:, 6:].reshape(T, J, 3)[..., None] * np.eye(3)  # (T, J, axis, 3)
        j, a = np.divmod(np.arange(3 * J), 3)
        out[:, 7 + 3 * j + a, j] = rotvec_to_matrix(stepped)[:, j, a]
        return out.reshape(T * (n + 1), J, 3, 3)

    def _normal_free_shape(self, shape: np.ndarray, st: _State, r_loc: np.ndarray, D_loc: np.ndarray):
        """`normal_equations` with the shape free (the seed fit: a few independent frames). The shape's
        columns touch every frame, so the Jacobian is assembled dense: the frames' blocks (D_loc) on
        the diagonal, the shape's columns by stepping each shape parameter over all frames at once."""
        T, n, S = self.T, self.n_pf, self.S
        hs = _step(shape)
        cols = []
        for i in range(S):
            stepped = shape.copy()
            stepped[i] += hs[i]
            cols.append(
                np.concatenate(
                    [
                        (self.frame_residuals(stepped, st)[0] - r_loc).ravel(),
                        self.shape_residuals(stepped) - self.shape_residuals(shape),
                    ]
                )
                / hs[i]
            )
        nf = r_loc.shape[1]
        J = np.zeros((T * nf + 1 + S, S + T * n))
        J[:, :S] = np.stack(cols, axis=1)
        for t in range(T):
            J[t * nf : (t + 1) * nf, S + t * n : S + (t + 1) * n] = D_loc[t].T
        r = np.concatenate([r_loc.ravel(), self.shape_residuals(shape)])
        return _DenseSystem(J.T @ J), J.T @ r, n + 1 + S


def _step(x: np.ndarray) -> np.ndarray:
    """Forward-difference steps: 1e-6 relative (at least 1e-6), as represented in floating point."""
    return (x + 1e-6 * np.maximum(1.0, np.abs(x))) - x


def _add_differences(
    band: np.ndarray, g: np.ndarray, D: np.ndarray, r: np.ndarray, coef: np.ndarray, c: int, W: np.ndarray | None = None
) -> None:
    """Add to J^T J (band) and J^T r (g) the residual rows r_i = W_i * sum_j coef_j y_(i - c + j), where
    y_t is a per-frame quantity with transposed Jacobian D[t] (n, m); frames before 0 are the fixed
    context (no parameters). Row i's block at frame t is coef_j W_i D[t]^T, so frames t < s share
    coef_j coef_l D[t] W_i^2 D[s]^T; each row index i maps to one t per j, so no index repeats."""
    T = D.shape[0]
    i = np.arange(len(r))
    Wr = r if W is None else W * r
    for j, cj in enumerate(coef):
        t = i - c + j
        ok = (t >= 0) & (t < T)
        g[t[ok]] += cj * np.einsum("tnm,tm->tn", D[t[ok]], Wr[ok])
    if W is None:  # the product of frames t, t + d is the same for every row: form it once per d
        for d in range(len(coef)):
            w = np.zeros(T - d)  # sum over the rows that hold both frames of coef_j coef_(j + d)
            for j in range(len(coef) - d):
                t = i - c + j
                ok = (t >= 0) & (t + d < T)
                w[t[ok]] += coef[j] * coef[j + d]
            band[: T - d, d] += w[:, None, None] * (D[: T - d] @ D[d:].transpose(0, 2, 1))
        return
    for j, cj in enumerate(coef):
        t = i - c + j
        for l in range(j, len(coef)):
            both = (t >= 0) & (t + l - j < T)
            Dt = D[t[both]] * (W[both] ** 2)[:, None, :]
            band[t[both], l - j] += cj * coef[l] * (Dt @ D[t[both] + l - j].transpose(0, 2, 1))


class _BandSystem:
    """A symmetric positive semi-definite block band (T, K + 1, n, n), band[t, d] the block of frames
    (t, t + d), in LAPACK's lower band storage; solved by banded Cholesky (cost T n^3 K^2, against a
    general sparse LU's fill-in)."""

    def __init__(self, band: np.ndarray):
        # H[(t + d) n + a, t n + b] = band[t, d, b, a] goes to ab[d n + a - b, t n + b]: for each d the same
        # (a, b) pattern in every frame t (on or below the diagonal). The blocks of the last frames reach
        # past the matrix; they are zero, and LAPACK does not read those entries.
        T, K1, n, _ = band.shape
        ab = np.zeros((K1 * n, T, n))
        a, b = np.divmod(np.arange(n * n), n)
        for d in range(K1):
            A, B = (a[a >= b], b[a >= b]) if d == 0 else (a, b)
            ab[d * n + A - B, :, B] = band[:, d, B, A].T
        self.ab = ab.reshape(K1 * n, T * n)

    def diagonal(self) -> np.ndarray:
        return self.ab[0]

    def solve(self, damping: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """(H + diag(damping))^-1 rhs."""
        ab = self.ab.copy()
        ab[0] += damping
        return scipy.linalg.solveh_banded(ab, rhs, lower=True, check_finite=False)


class _DenseSystem:
    """J^T J as a dense matrix (the seed fit's few frames and the shape), Cholesky."""

    def __init__(self, H: np.ndarray):
        self.H = H

    def diagonal(self) -> np.ndarray:
        return np.diag(self.H).copy()

    def solve(self, damping: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        return scipy.linalg.solve(self.H + np.diag(damping), rhs, assume_a="pos", check_finite=False)


def _solve(prob: _Problem, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, max_iter: int):
    """Minimise |prob(x)|^2 within bounds. Returns (x, cost = 0.5 |r|^2, residual evaluations)."""
    return _levenberg_marquardt(prob, prob.normal_equations, np.clip(x0, lo, hi), lo, hi, max_iter)


def _levenberg_marquardt(fun, normal, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, max_iter: int, ftol: float = 1e-4):
    """Projected Levenberg-Marquardt. normal(x) -> (system with .diagonal() and .solve(damping, rhs)
    of J^T J, J^T r, evaluations it took). Steps are clipped to the bounds [lo, hi]. Returns (x, cost,
    evaluations)."""
    r = fun(x)
    cost, n_eval, lam = 0.5 * float(r @ r), 1, 1e-3
    for _ in range(max_iter):
        H, g, n = normal(x)
        n_eval += n
        d = H.diagonal() + 1e-9
        improved = False
        while lam < 1e10:
            try:
                dx = H.solve(lam * d, -g)
            except (np.linalg.LinAlgError, ValueError):  # not positive definite (or not finite): damp more
                lam *= 4.0
                continue
            x_new = np.clip(x + dx, lo, hi)
            r_new = fun(x_new)
            n_eval += 1
            c_new = 0.5 * float(r_new @ r_new)
            if np.isfinite(c_new) and c_new < cost:
                improved = True
                break
            lam *= 4.0
        if not improved:
            break
        rel = (cost - c_new) / max(cost, 1e-12)
        x, r, cost, lam = x_new, r_new, c_new, max(lam / 3.0, 1e-7)
        if rel < ftol:
            break
    return x, cost, n_eval


# ---------------------------------------------------------------------------------------------
# stages


def _fit_seed_shape(data: _Data, seeds: np.ndarray, shape0: np.ndarray, h0: float, h_sigma: float, plane):
    """+S: shape (S,) jointly with the seed frames' poses. Returns (shape, cost)."""
    skel = data.skel
    st = _direct_estimate(data, shape0, seeds)
    prob = _Problem(data, seeds, st.root_R, shape0, True, plane=plane, height=(h0, h_sigma))
    lo_f, hi_f = _bounds(skel, len(seeds))
    lo = np.concatenate([0.2 * shape0, lo_f.ravel()])
    hi = np.concatenate([3.0 * shape0, hi_f.ravel()])
    x0 = np.concatenate([shape0, _pack(st).ravel()])
    x, cost, _ = _solve(prob, x0, lo, hi, data.cfg.max_iter_seed)
    return x[: len(shape0)].copy(), cost


def _fit_frames(
    data: _Data,
    shape: np.ndarray,
    st: _State,
    plane,
    temporal: bool,
    max_iter: int | None = None,
    lock: np.ndarray | None = None,
):
    """+O / +G / +T (and the contact term, `lock`): all frames at once, shape fixed (temporal fits
    of long clips: in overlapping chunks, `_fit_chunks`). Returns (state, info dict)."""
    T = st.root_pos.shape[0]
    max_iter = max_iter or data.cfg.max_iter
    chunk = data.cfg.temporal_chunk_frames
    if 0 < chunk < T:
        if temporal:
            return _fit_chunks(data, shape, st, plane, max_iter, lock)
        return _fit_blocks(data, shape, st, plane, max_iter)
    prob = _Problem(data, np.arange(T), st.root_R, shape, False, plane=plane, temporal=temporal, lock=lock)
    lo, hi = _bounds(data.skel, T)
    t0 = time.perf_counter()
    x, cost, nfev = _solve(prob, _pack(st).ravel(), lo.ravel(), hi.ravel(), max_iter)
    new = _unpack(x.reshape(T, -1), st.root_R)
    return new, {"cost": cost, "evaluations": nfev, "s": time.perf_counter() - t0}


def _chunk_spans(T: int, chunk: int, overlap: int) -> list[tuple[int, int]]:
    """[(start, end)) of consecutive chunks of at most `chunk` frames covering 0..T, each sharing
    `overlap` frames with the previous one; the chunks are evened out (no short last chunk)."""
    if T <= chunk:
        return [(0, T)]
    overlap = max(0, min(overlap, chunk // 2))
    n = math.ceil((T - overlap) / (chunk - overlap))
    length = math.ceil((T - overlap) / n) + overlap  # <= chunk
    starts = [round(i * (T - length) / (n - 1)) for i in range(n)]
    return [(a, a + length) for a in starts]


def _fit_blocks(data: _Data, shape: np.ndarray, st: _State, plane, max_iter: int):
    """Per-frame fit (+O, +G without +T) of a long clip in blocks of at most temporal_chunk_frames:
    without the temporal term the frames are independent problems, so blocks need no overlap and
    no blend; they only bound the size of one Jacobian (the one-problem +O was what still grew with
    the clip once the temporal fits were chunked). Info: costs and evaluations summed."""
    T = st.root_pos.shape[0]
    t0 = time.perf_counter()
    X, cost, nfev = _pack(st), 0.0, 0
    spans = _chunk_spans(T, data.cfg.temporal_chunk_frames, 0)
    for a, b in spans:
        prob = _Problem(data, np.arange(a, b), st.root_R[a:b], shape, False, plane=plane, temporal=False)
        lo, hi = _bounds(data.skel, b - a)
        x, c, n = _solve(prob, X[a:b].ravel(), lo.ravel(), hi.ravel(), max_iter)
        X[a:b], cost, nfev = x.reshape(b - a, -1), cost + c, nfev + n
    return _unpack(X, st.root_R), {
        "cost": cost,
        "evaluations": nfev,
        "s": time.perf_counter() - t0,
        "chunks": len(spans),
    }


def _fit_chunks(data: _Data, shape: np.ndarray, st: _State, plane, max_iter: int, lock: np.ndarray | None = None):
    """Temporal fit of a long clip: overlapping chunks of consecutive frames, each its own problem,
    solved in order. A chunk starts from the previous chunk's solution on the shared frames, its
    temporal term also spans the `temporal_order` frames before it (held at the previous chunk's
    solution: the anchor, so it starts where the previous chunk is), and the two solutions are
    crossfaded over the shared frames (smoothstep weights; all chunks' parameters are relative to
    the same reference rotations st.root_R, so a blend of parameters is valid). Measured on
    synthetic walks (40 and 48 frames, chunks of 16 and 20, overlaps 6 and 8): the largest
    frame-to-frame jump of (chunked - one-problem track) at the joins was 1.1 / 1.4 mm, against
    1.7 / 1.8 mm when the new chunk instead took over in the middle of the shared frames; the
    acceleration excess over the one-problem track 0.5 / 0.35 against 0.9 / 1.0 mm/frame^2.
    Info: cost of the joined track on the all-frames problem (comparable with an unchunked fit),
    evaluations summed over the chunks (+ 1 for that cost), chunks."""
    cfg, skel = data.cfg, data.skel
    T = st.root_pos.shape[0]
    t0 = time.perf_counter()
    X = _pack(st)
    nfev, done = 0, 0  # frames [0, done) hold a solution
    spans = _chunk_spans(T, cfg.temporal_chunk_frames, cfg.temporal_chunk_overlap)
    for a, b in spans:
        c = min(cfg.temporal_order, a) if done else 0
        ctx = _unpack(X[a - c : a], st.root_R[a - c : a]) if c else None
        prob = _Problem(
            data,
            np.arange(a, b),
            st.root_R[a:b],
            shape,
            False,
            plane=plane,
            temporal=True,
            context=ctx,
            lock=None if lock is None else lock[a : b - 1],
        )
        lo, hi = _bounds(skel, b - a)
        x, _, n = _solve(prob, X[a:b].ravel(), lo.ravel(), hi.ravel(), max_iter)
        nfev += n
        Xc = x.reshape(b - a, -1)
        m = max(done - a, 0)  # frames shared with the previous chunk
        t = (np.arange(m) + 1.0)[:, None] / (m + 1.0)
        w = t * t * (3.0 - 2.0 * t)  # weight of the new chunk, smoothly 0 -> 1 (smoothstep)
        X[a:done] = (1.0 - w) * X[a:done] + w * Xc[:m]
        X[done:b] = Xc[m:]
        done = b
    full = _Problem(data, np.arange(T), st.root_R, shape, False, plane=plane, temporal=True, lock=lock)
    r = full(X.ravel())
    info = {"cost": 0.5 * float(r @ r), "evaluations": nfev + 1, "s": time.perf_counter() - t0, "chunks": len(spans)}
    return _unpack(X, st.root_R), info


# --- direct per-frame estimate (init) --------------------------------------------------------

# (link whose joint is set, point at its joint, point it aims at, bend partner point, bend sign)
_LIMBS = [
    ("l_thigh", "l_hip", "l_knee", "l_ankle", 1.0),
    ("r_thigh", "r_hip", "r_knee", "r_ankle", 1.0),
    ("l_shin", "l_knee", "l_ankle", None, 0.0),
    ("r_shin", "r_knee", "r_ankle", None, 0.0),
    ("l_upper_arm", "l_shoulder", "l_elbow", "l_wrist", -1.0),
    ("r_upper_arm", "r_shoulder", "r_elbow", "r_wrist", -1.0),
    ("l_forearm", "l_elbow", "l_wrist", None, 0.0),
    ("r_forearm", "r_elbow", "r_wrist", None, 0.0),
]
_TORSO = ("l_hip", "r_hip", "l_shoulder", "r_shoulder")


def _rest_points(skel: Skeleton, shape: np.ndarray) -> np.ndarray:
    """(P, 3) named points in the rest pose, pelvis at the origin, body axes."""
    J = skel.n_joints
    R, p = skel.fk(shape, np.zeros(3), np.eye(3), np.broadcast_to(np.eye(3), (J, 3, 3)))
    return skel.points(shape, R, p)


def _direct_estimate(data: _Data, shape: np.ndarray, idx: np.ndarray) -> _State:
    """Per-frame estimate without iterations, vectorised over frames `idx`."""
    skel, T = data.skel, len(idx)
    J = skel.n_joints
    rv = np.zeros((T, J, 3))
    root_R, pos = _best_yaw(data, shape, idx)
    if data.has_3d:  # frames without 3d landmarks keep the 2d-only estimate
        lifted = data.det.world_valid[idx]
        root_R = np.where(lifted[:, None, None], _procrustes_root(data, shape, idx), root_R)
        rv = _aim_limbs(data, shape, idx, root_R, rv)
        pos = np.where(lifted[:, None], _translation(data, shape, idx, root_R, rv), pos)
    lo, hi = skel.joint_limits[..., 0], skel.joint_limits[..., 1]
    return _State(pos, root_R, np.clip(rv, lo, hi))


def _procrustes_root(data: _Data, shape: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(T, 3, 3) root rotation aligning the rest torso to the 3d landmarks (weighted Kabsch)."""
    skel = data.skel
    cols = [data.col[n] for n in _TORSO if n in data.col]
    rest = _rest_points(skel, shape)[data.pt_idx[cols]]  # (n, 3)
    obs = data.xyz[idx][:, cols]  # (T, n, 3)
    w = data.w3d[idx][:, cols] + 1e-6
    ws = w / w.sum(axis=1, keepdims=True)
    a = rest[None] - np.einsum("tn,nj->tj", ws, rest)[:, None]
    b = obs - np.einsum("tn,tnj->tj", ws, obs)[:, None]
    H = np.einsum("tn,tni,tnj->tij", ws, a, b)
    U, _, Vt = np.linalg.svd(H)
    D = np.ones((len(idx), 3))
    D[:, 2] = np.sign(np.linalg.det(np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)))
    return np.swapaxes(Vt, 1, 2) @ (D[..., None] * np.swapaxes(U, 1, 2))


def _frame_from_axes(y: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotation with columns x, y, z from a y axis and an x hint (T, 3)."""
    y = y / np.maximum(np.linalg.norm(y, axis=-1, keepdims=True), 1e-9)
    x = x_hint - np.sum(x_hint * y, axis=-1, keepdims=True) * y
    x = x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-9)
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def _aim_limbs(data: _Data, shape: np.ndarray, idx: np.ndarray, root_R: np.ndarray, rv: np.ndarray) -> np.ndarray:
    """Set thigh, shin, upper-arm and forearm joints so each bone points at its 3d landmark.

    Upper links also take their twist from the bend plane (knees flex about +x, elbows about -x).
    """
    skel = data.skel
    T = len(idx)
    xyz, w = data.xyz[idx], data.w3d[idx]
    rest = _rest_points(skel, shape)
    for link, a, b, c, sign in _LIMBS:
        if a not in data.col or b not in data.col:
            continue
        li = skel.link_names.index(link)
        ca, cb = data.col[a], data.col[b]
        ok = (w[:, ca] > 0.1) & (w[:, cb] > 0.1)
        R_w, _ = skel.fk(shape, np.zeros((T, 3)), root_R, rotvec_to_matrix(rv))
        R_par = R_w[:, skel.parents[li]]
        bone = xyz[:, cb] - xyz[:, ca]
        u_rest = rest[data.pt_idx[cb]] - rest[data.pt_idx[ca]]
        u_rest = u_rest / np.linalg.norm(u_rest)
        y_world = -bone  # link -y runs along the bone in the rest pose (limbs hang down)
        x_hint = R_par[:, :, 0]
        if c is not None and c in data.col:
            bend = np.cross(bone, xyz[:, data.col[c]] - xyz[:, cb])
            strong = (np.linalg.norm(bend, axis=-1) > 0.2 * np.linalg.norm(bone, axis=-1) ** 2) & (
                w[:, data.col[c]] > 0.1
            )
            x_hint = np.where(strong[:, None], sign * bend, x_hint)
        R_link = _frame_from_axes(y_world, x_hint)
        # correct for the rest bone not being exactly along -y
        R_fix = _min_rotation(np.array([0.0, -1.0, 0.0]), u_rest)
        R_joint = np.swapaxes(R_par, 1, 2) @ R_link @ R_fix.T
        rv[:, li - 1] = np.where(ok[:, None], matrix_to_rotvec(R_joint), rv[:, li - 1])
    return rv


def _min_rotation(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(3, 3) smallest rotation taking unit vector u to unit vector v."""
    axis = np.cross(u, v)
    s, c = np.linalg.norm(axis), float(u @ v)
    if s < 1e-9:
        return np.eye(3)
    return rotvec_to_matrix(axis / s * math.atan2(s, c))


def _translation(data: _Data, shape, idx, root_R, rv) -> np.ndarray:
    """(T, 3) root positions minimising the linearised 2d reprojection of the posed body."""
    skel, cam = data.skel, data.cam
    T = len(idx)
    R, p = skel.fk(shape, np.zeros((T, 3)), root_R, rotvec_to_matrix(rv))
    X = skel.points(shape, R, p)[:, data.pt_idx]  # (T, M, 3) root-relative, camera axes
    return _solve_translation(cam, X, data.uv[idx], data.w2d[idx] ** 2)


def _solve_translation(cam: dict, X: np.ndarray, uv: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted linear least squares for t in fx (X + t)_x = (u - cx)(X + t)_z (and y). (T, 3)."""
    T, M = w.shape
    du, dv = uv[..., 0] - cam["cx"], uv[..., 1] - cam["cy"]
    A = np.zeros((T, M, 2, 3))
    A[..., 0, 0], A[..., 0, 2] = cam["fx"], -du
    A[..., 1, 1], A[..., 1, 2] = cam["fy"], -dv
    b = np.stack([du * X[..., 2] - cam["fx"] * X[..., 0], dv * X[..., 2] - cam["fy"] * X[..., 1]], axis=-1)
    A, b = A.reshape(T, 2 * M, 3), b.reshape(T, 2 * M)
    ww = np.repeat(w, 2, axis=1) + 1e-9
    N = np.einsum("tmi,tm,tmj->tij", A, ww, A) + 1e-9 * np.eye(3)
    t = np.linalg.solve(N, np.einsum("tmi,tm,tm->ti", A, ww, b)[..., None])[..., 0]
    t[:, 2] = np.maximum(t[:, 2], 0.5)
    return t


def _best_yaw(data: _Data, shape: np.ndarray, idx: np.ndarray):
    """Without 3d landmarks: upright body (level camera), the best of 8 yaws per frame."""
    skel, cam = data.skel, data.cam
    T = len(idx)
    rest = _rest_points(skel, shape)[data.pt_idx]  # (M, 3)
    upright = np.diag([1.0, -1.0, -1.0])  # body +y -> camera -y, body faces the camera
    best_err, best_R, best_t = np.full(T, np.inf), np.zeros((T, 3, 3)), np.zeros((T, 3))
    w = data.w2d[idx] ** 2
    for yaw in np.arange(8) * (np.pi / 4):
        Rr = upright @ rotvec_to_matrix(np.array([0.0, yaw, 0.0]))
        X = np.broadcast_to(rest @ Rr.T, (T,) + rest.shape)
        t = _solve_translation(cam, X, data.uv[idx], w)
        err = np.sum(w * np.sum((_project(cam, X + t[:, None]) - data.uv[idx]) ** 2, axis=-1), axis=1)
        better = err < best_err
        best_err = np.where(better, err, best_err)
        best_R[better], best_t[better] = Rr, t[better]
    return best_R, best_t


# --- ground -----------------------------------------------------------------------------------


def _link_frames(data: _Data, shape: np.ndarray, st: _State):
    """(R (T, L, 3, 3), p (T, L, 3)) link frames of a state, camera coordinates."""
    return data.skel.fk(shape, st.root_pos, st.root_R, rotvec_to_matrix(st.joint_rv))


def _planted_foot_points(data: _Data, shape: np.ndarray, st: _State, plane) -> np.ndarray:
    """(T - 1, F) 1.0 where foot point data.lock_pts[f] is planted from frame t to t + 1 on this
    track (the benchmark's rule, in the plane's frame: height n.x + off, motion in 3d)."""
    n, off = plane
    R, p = data.skel.fk(shape, st.root_pos, st.root_R, rotvec_to_matrix(st.joint_rv))
    q = data.skel.points(shape, R, p)[:, data.lock_pts]  # (T, F, 3) camera
    up = np.asarray(n, float) / np.linalg.norm(n)
    Rw = _frame_from_axes(up, np.array([1.0, 0.0, 0.0]))  # columns: x, up, z of a frame with y along n
    w = q @ Rw  # coordinates in that frame: w[..., 1] = up . q
    w[..., 1] += off / np.linalg.norm(n)
    return planted_between(w[:-1], w[1:]).astype(float)


def _fit_ground(data: _Data, shape: np.ndarray, st: _State) -> tuple[np.ndarray, float]:
    """Eq. (6)-(7) over the plane (unit normal n, offset d: n.x + d = 0), camera coordinates."""
    cfg = data.cfg
    R, p = _link_frames(data, shape, st)
    local, radius = _capsule_local(data.skel, data.caps, shape)
    up = _mean_up(st.root_R)
    e1 = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    T = p.shape[0]

    def plane(z):
        n = up + z[0] * e1 + z[1] * e2
        return n / np.linalg.norm(n), z[2]

    def objective(z):
        n, off = plane(z)
        terms = _ground_terms(
            _plane_distances(data.caps, local, radius, R, p, n, off), data.caps, cfg.ground_k, cfg.ground_delta_m
        )
        return (
            sum(np.linalg.norm(g, axis=1).sum() for g in terms)
            + cfg.ground_up_prior * T * (1.0 - n @ up)
            + cfg.ground_roll_prior * T * n[0] ** 2
        )

    lowest = np.min(_plane_distances(data.caps, local, radius, R, p, up, 0.0), axis=1)
    best = None
    for q in (10, 50):  # start from a low and a typical per-frame lowest point
        z0 = np.array([0.0, 0.0, -np.percentile(lowest, q)])
        res = scipy.optimize.minimize(
            objective,
            z0,
            method="Nelder-Mead",
            options={
                "xatol": 1e-5,
                "fatol": 1e-6,
                "maxiter": 2000,
                "initial_simplex": z0 + np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0, 0, 0.05]]),
            },
        )
        if best is None or res.fun < best.fun:
            best = res
    return plane(best.x)


def _mean_up(root_R: np.ndarray) -> np.ndarray:
    """(3,) mean of the pelvis's +y axis over frames, camera coordinates, unit length."""
    up = root_R[:, :, 1].mean(axis=0)
    norm = np.linalg.norm(up)
    return up / norm if norm > 1e-6 else np.array([0.0, -1.0, 0.0])


def _check_ground(data: _Data, shape: np.ndarray, st: _State, plane) -> None:
    """A given plane the body cannot stand on is an error, not a result: above the pelvis in most
    frames (normal pointing down, or a ceiling), or never within 0.5 m of the body (a wall, a
    wrong point). An estimated plane lies under the body's lowest points by construction."""
    n, off = plane
    pelvis_h = st.root_pos @ n + off
    frac_below = float(np.mean(pelvis_h < 0.0))
    if frac_below > 0.5:
        raise SchemaError(
            f"ground: the ground file's plane is above the person's pelvis in {100 * frac_below:.0f} % of "
            f"the frames (median pelvis height {np.median(pelvis_h):.2f} m); the normal must point up, away "
            "from the floor, in camera coordinates (OpenCV: y down, so a level camera's floor normal is about "
            "[0, -1, 0]) and the point must lie on the floor",
            field="ground.normal",
        )
    R, p = _link_frames(data, shape, st)
    W, radius = _capsule_local(data.skel, data.caps, shape)
    lowest = np.abs(np.min(_plane_distances(data.caps, W, radius, R, p, n, off), axis=1))
    if np.mean(lowest > 0.5) > 0.9:
        raise SchemaError(
            f"ground: the body never comes within 0.5 m of the ground file's plane (median distance of its "
            f"lowest point {np.median(lowest):.2f} m); the body cannot stand on it. Check the normal and point "
            "(camera coordinates, metres, normal pointing up) or leave the ground out to estimate it",
            field="ground",
        )


# --- output -----------------------------------------------------------------------------------


def _world_from_camera(n: np.ndarray, off: float, pelvis0: np.ndarray) -> np.ndarray:
    """(4, 4) camera -> world: y = n, origin below frame 0's pelvis, z = camera z on the ground."""
    origin = pelvis0 - (pelvis0 @ n + off) * n
    z = np.array([0.0, 0.0, 1.0]) - n[2] * n
    if np.linalg.norm(z) < 1e-6:  # camera looking straight down: use camera -y instead
        z = np.array([0.0, -1.0, 0.0]) - (-n[1]) * n
    z /= np.linalg.norm(z)
    x = np.cross(n, z)
    R = np.stack([x, n, z])  # rows: world axes in camera coordinates
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ origin
    return T


def _make_track(det: Detections, cam: dict, shape, st: _State, plane, info: dict) -> KinematicTrack:
    n, off = plane
    T_wc = _world_from_camera(n, off, st.root_pos[0])
    origin = -T_wc[:3, :3].T @ T_wc[:3, 3]
    return KinematicTrack(
        fps=det.fps,
        camera=dict(cam),
        shape=np.asarray(shape, float).copy(),
        height_m=load_skeleton().height(shape),
        root_pos_cam=st.root_pos.copy(),
        root_R_cam=st.root_R.copy(),
        joint_rotvec=st.joint_rv.copy(),
        ground={"normal": n.tolist(), "point": origin.tolist()},
        T_world_cam=T_wc,
        info=info,
    )
