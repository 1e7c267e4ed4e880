"""Focal length from the detections alone: single-view metrology on an upright person.

Why: with no calibration the focal length comes from a fixed field-of-view prior
(io.keypoints.camera_prior, f = image diagonal), which can be tens of per cent off (the Pose2Sim lab's
phones: 2206 px against the true 1669-1681 px). A standing or walking person carries the evidence to do
better when the camera looks down (or up) at them:

1. Vertical vanishing point v. In a frame where the body is upright, the image line through the
   mid-ankle, mid-hip, mid-shoulder and mid-ear points is the image of a vertical line, so it passes
   through v. v is the robust (IRLS on angles) least-squares intersection of these lines over frames.
2. Horizon distance. Along the image of a vertical line, 1/|x - v| is an affine function of the 3d
   height Z (v is the image of Z = inf), so for the foot (Z_b), the head (Z_t) and the horizon (the image
   of Z = camera height Zc), (1/r_t - 1/r_b) / (1/r_h - 1/r_b) = (Z_t - Z_b) / (Zc - Z_b): one
   constant over frames for a person of constant height. With square pixels and the principal point p
   at the image centre the horizon is perpendicular to v - p at an unknown distance d from p on the
   far side (the polar of v), so r_h = (|v - p| + d) / cos(a), a the angle between the frame's line and
   v - p. That makes one equation per frame, linear in two unknowns; frames at different depths
   separate them (Criminisi, Reid & Zisserman, "Single view metrology", IJCV 2000; Lv, Zhao & Nevatia,
   "Camera calibration from video of a walking human", PAMI 2006).
3. f^2 = |v - p| * d (orthogonality of the vertical and the ground: v and the horizon are pole and
   polar under the image of the absolute conic).

Uncertainty: a block bootstrap over the upright frames (blocks of a quarter second, since neighbouring
frames repeat each other's errors); the 16th-84th percentiles are the 68 % interval. A nearly level
camera puts v far away and the horizon near p, and the product is ill-conditioned: the bootstrap
spread says so, and the estimate falls back to the prior (method "prior", with a wide interval and a
reason). So do too few upright frames, a person who never changes depth, a horizon on the wrong side,
and a result outside a 5-170 degree field of view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..body.skeleton import load_skeleton
from ..io.keypoints import camera_prior

PRIOR_FOV_RANGE_DEG = (80.0, 40.0)
"""The prior's 68 % interval as diagonal fields of view: phone main cameras and webcams are 70-80 deg
(26-28 mm equivalent), standard lenses 45-55 deg, short zooms 40 deg; the prior (53 deg) is inside."""
MAX_REL_SD = 0.15
"""An estimate whose bootstrap spread (half the 68 % interval, relative) is over this is not used."""
MIN_UPRIGHT_FRAMES = 12
MIN_SCORE = 0.5
MAX_LEAN_DEG = 40.0
"""Upright: the body line within this of the image's vertical (a rolled camera tilts it)."""
MAX_BEND = 0.06
"""Upright: the four body points at most this fraction of the body's length off their line."""
MIN_FOV_DEG, MAX_FOV_DEG = 5.0, 170.0
WALK_LEAN_DEG = 4.0
"""Mean forward lean of a walker's ankle-to-ear line, degrees, taken out before the final estimate: the
centre of mass rides over the mid-foot, ahead of the ankle joints, and the trunk leans a little (the
DeepMimic walk: the ears 10.7 cm ahead of the mid-ankle at 1.38 m above it, 4.4 degrees)."""
LEAN_DEG = 2.0
"""Unknown part of the mean forward lean of a walker's foot-to-head line (degrees): a systematic error the bootstrap
cannot see (a 4 degree lean makes f 14 % long under a 20 degree tilt, 29 % under 10); see lean_sensitivity."""
BOOTSTRAP = 64
MAX_FRAMES = 2000
"""Upright frames used at most (evenly spread): about a second of compute."""

# (foot, hip, shoulder, head) pairs of keypoint names per layout: the mid-points are used.
CHAIN = {
    "mediapipe33": [
        ("left_ankle", "right_ankle"),
        ("left_hip", "right_hip"),
        ("left_shoulder", "right_shoulder"),
        ("left_ear", "right_ear"),
    ],
    "coco17": [("l_ankle", "r_ankle"), ("l_hip", "r_hip"), ("l_shoulder", "r_shoulder"), ("l_ear", "r_ear")],
    "halpe26": [("l_ankle", "r_ankle"), ("l_hip", "r_hip"), ("l_shoulder", "r_shoulder"), ("l_ear", "r_ear")],
    "body25": [("LAnkle", "RAnkle"), ("LHip", "RHip"), ("LShoulder", "RShoulder"), ("LEar", "REar")],
}


@dataclass(frozen=True)
class FocalEstimate:
    """A focal length in pixels (fx = fy) with its 1-sd and 68 % interval, and how it was found.

    method: "vertical-vanishing-point" (the metrology above) or "prior" (the field-of-view prior; then
    `reason` says why the evidence was not used). evidence: counts and the geometry found (frames,
    upright frames, vanishing point distance, horizon distance, camera tilt, the estimate before a
    fallback)."""

    fx: float
    sd: float
    interval: tuple[float, float]
    method: str
    reason: str
    evidence: dict = field(default_factory=dict)

    def camera(self, width: float, height: float) -> dict:
        """A detections/result `camera` (principal point at the image centre, "estimated": True) whose
        "focal" records how fx was found: method, 1-sd and 68 % interval in pixels, why (a fallback)
        and the evidence counts."""
        focal = {
            "method": self.method,
            "sd_px": round(float(self.sd), 1),
            "interval_px": [round(float(self.interval[0]), 1), round(float(self.interval[1]), 1)],
            "evidence": {k: v for k, v in self.evidence.items() if isinstance(v, (int, float)) and math.isfinite(v)},
        }
        if self.reason:
            focal["reason"] = self.reason
        f = float(self.fx)
        return {**camera_prior(width, height), "fx": f, "fy": f, "focal": focal}


def prior_focal(width: float, height: float) -> float:
    """The field-of-view prior's focal length, pixels (io.keypoints.camera_prior: the image diagonal)."""
    return camera_prior(width, height)["fx"]


def fov_deg(f: float, width: float, height: float) -> float:
    """Diagonal field of view in degrees of focal length f (pixels)."""
    return math.degrees(2.0 * math.atan(0.5 * math.hypot(width, height) / f))


def focal_of_fov(fov: float, width: float, height: float) -> float:
    """Focal length in pixels of a diagonal field of view `fov` degrees."""
    return 0.5 * math.hypot(width, height) / math.tan(math.radians(0.5 * fov))


def prior_estimate(width: float, height: float, reason: str, evidence: dict | None = None) -> FocalEstimate:
    """The prior, marked as such, with its wide interval (PRIOR_FOV_RANGE_DEG) and the reason it was used."""
    f = prior_focal(width, height)
    lo, hi = (focal_of_fov(a, width, height) for a in PRIOR_FOV_RANGE_DEG)
    return FocalEstimate(f, 0.5 * (hi - lo), (lo, hi), "prior", reason, dict(evidence or {}))


def estimate_focal(doc: dict) -> FocalEstimate:
    """A physmotion.detections/1 document -> FocalEstimate (its `camera` is ignored: this is the
    estimate for when there is none). Keypoints are [x, y, score] per layout; score 0 = missing."""
    W, H = (float(v) for v in doc["image_size"])
    layout = doc.get("layout")
    if layout not in CHAIN:
        return prior_estimate(W, H, f"layout {layout!r} has no foot-to-head chain for the estimate")
    kps = np.array([fr["keypoints"] for fr in doc["frames"]], dtype=float)
    if kps.ndim != 3 or kps.shape[0] == 0:
        return prior_estimate(W, H, "no frames")
    return estimate_focal_arrays(kps, layout, (W, H), float(doc.get("fps") or 30.0))


def estimated_camera(kps, layout: str, image_size, fps: float = 30.0) -> dict:
    """The `camera` of detections with no calibrated camera (the detector, the importers, a file
    without one): this estimate, or the prior with the reason; never raises on odd keypoints."""
    W, H = float(image_size[0]), float(image_size[1])
    arr = np.asarray(kps, dtype=float)
    if layout not in CHAIN:
        e = prior_estimate(W, H, f"layout {layout!r} has no foot-to-head chain for the estimate")
    elif arr.ndim != 3 or arr.shape[0] == 0 or arr.shape[2] < 3 or not np.isfinite(arr).all():
        e = prior_estimate(W, H, "no usable keypoints")
    else:
        try:
            e = estimate_focal_arrays(arr, layout, (W, H), fps)
        except (ValueError, np.linalg.LinAlgError) as err:
            e = prior_estimate(W, H, f"the estimate failed ({err})")
    return e.camera(W, H)


def estimate_focal_arrays(kps: np.ndarray, layout: str, image_size, fps: float = 30.0) -> FocalEstimate:
    """(T, K, 3) keypoints [x, y, score] of `layout` -> FocalEstimate; the steps of the module docstring."""
    W, H = float(image_size[0]), float(image_size[1])
    chain = body_chain(kps, layout)
    up = upright_frames(chain)
    ev: dict = {"frames": int(kps.shape[0]), "upright_frames": int(up.sum())}
    if up.sum() < MIN_UPRIGHT_FRAMES:
        return prior_estimate(W, H, f"{int(up.sum())} upright, well-detected frames; {MIN_UPRIGHT_FRAMES} needed", ev)
    pts = chain[up]
    if len(pts) > MAX_FRAMES:  # evenly spread, in time order: the cost grows with the frames
        pts = pts[np.linspace(0, len(pts) - 1, MAX_FRAMES).astype(int)]
    p = np.array([W / 2.0, H / 2.0])
    f, geo = focal_from_chain(pts, p)
    ev.update(geo)
    if not np.isfinite(f):
        return prior_estimate(W, H, geo.get("why", "no finite estimate"), ev)
    samples = _bootstrap(pts, p, max(1, int(round(0.25 * fps))))
    ok = np.isfinite(samples)
    if ok.mean() < 0.8:
        return prior_estimate(
            W,
            H,
            f"unstable: {100 * (1 - ok.mean()):.0f} % of bootstrap resamples find no horizon or vanishing point",
            ev,
        )
    lo, hi = (float(x) for x in np.percentile(samples[ok], [16, 84]))
    f_raw = f
    f, geo, pts = correct_walking_lean(pts, p, f, geo)
    lo, hi = lo * f / f_raw, hi * f / f_raw
    ev.update(geo, uncorrected_fx=round(f_raw, 1))
    lean = lean_sensitivity(pts, p, f, geo)
    sd = math.hypot(0.5 * (hi - lo), lean)
    lo, hi = min(lo, f - sd), max(hi, f + sd)
    ev.update(estimate_fx=round(f, 1), estimate_sd=round(sd, 1), lean_sd=round(lean, 1))
    fov = fov_deg(f, W, H)
    if not MIN_FOV_DEG <= fov <= MAX_FOV_DEG:
        return prior_estimate(W, H, f"estimate {f:.0f} px is a {fov:.1f} deg field of view, outside 5-170 deg", ev)
    if sd > MAX_REL_SD * f:
        return prior_estimate(
            W,
            H,
            f"weak evidence: {f:.0f} +- {sd:.0f} px (over {100 * MAX_REL_SD:.0f} %): the person keeps to one place, "
            "or the camera is nearly level",
            ev,
        )
    return FocalEstimate(f, sd, (lo, hi), "vertical-vanishing-point", "", ev)


def body_chain(kps: np.ndarray, layout: str) -> np.ndarray:
    """(T, 4, 3) mid-ankle, mid-hip, mid-shoulder, mid-ear: x, y and the lower score of each pair."""
    names = [n for n, _ in load_skeleton().layouts[layout]]
    out = np.zeros((kps.shape[0], 4, 3))
    for j, (a, b) in enumerate(CHAIN[layout]):
        ka, kb = kps[:, names.index(a)], kps[:, names.index(b)]
        out[:, j, :2] = 0.5 * (ka[:, :2] + kb[:, :2])
        out[:, j, 2] = np.minimum(ka[:, 2], kb[:, 2])
    return out


def upright_frames(chain: np.ndarray) -> np.ndarray:
    """(T,) bool: every chain point well detected, head above foot, the chain straight (MAX_BEND) and
    within MAX_LEAN_DEG of the image vertical. Only such frames show a vertical line."""
    ok = (chain[..., 2] >= MIN_SCORE).all(axis=1)
    xy = chain[..., :2]
    axis = xy[:, 0] - xy[:, 3]  # head -> foot, pointing down the image for an upright person
    length = np.linalg.norm(axis, axis=1)
    ok &= length > 1.0
    d = axis / np.maximum(length, 1e-9)[:, None]
    ok &= d[:, 1] >= math.cos(math.radians(MAX_LEAN_DEG))
    off = xy - xy[:, 3:4]
    bend = np.abs(off[..., 0] * d[:, None, 1] - off[..., 1] * d[:, None, 0]).max(axis=1)
    return ok & (bend <= MAX_BEND * np.maximum(length, 1e-9))


def focal_from_chain(pts: np.ndarray, p: np.ndarray) -> tuple[float, dict]:
    """(N, 4, 3) upright chains, principal point p -> (f or nan, geometry). Steps 1-3 of the docstring."""
    xy = pts[..., :2]
    v = vanishing_point(xy)
    if v is None:
        return math.nan, {"why": "the body lines are parallel: camera level (vertical vanishing point at infinity)"}
    D = float(np.linalg.norm(v - p))
    geo = {"vanishing_point_px": [round(float(v[0]), 1), round(float(v[1]), 1)], "vanishing_distance_px": round(D, 1)}
    hz = horizon_distance(xy[:, 0], xy[:, 3], v, p)
    if hz is None or not hz[0] > 0:
        return math.nan, {**geo, "why": "no horizon: the person does not change depth, or it is on the wrong side"}
    d, ratio = hz
    f = math.sqrt(D * d)
    geo.update(
        horizon_distance_px=round(d, 1),
        tilt_deg=round(math.degrees(math.atan2(f, D)), 1),
        height_in_camera_heights=round(ratio, 3),
    )
    return f, geo


def vanishing_point(xy: np.ndarray, iterations: int = 8, sigma_deg: float = 2.0) -> np.ndarray | None:
    """(N, 4, 2) body points -> the point (2,) pixels the N body lines meet at, or None at infinity.

    Each frame's line is the total-least-squares line of its points. The intersection minimises the
    weighted sum of sin^2 of the angle between each line and the direction from its centroid to v
    (homogeneous, so a far v is no special case), Cauchy-weighted against leaning frames."""
    c = xy.mean(axis=1)
    scale = float(np.abs(xy).max()) or 1.0
    cn = c / scale
    dirs = np.linalg.svd(xy - c[:, None], full_matrices=False)[2][:, 0]
    n = np.stack([-dirs[:, 1], dirs[:, 0]], axis=1)
    lines = np.concatenate([n, -(n * cn).sum(1, keepdims=True)], axis=1)
    w = np.ones(len(lines))
    V = np.zeros(3)
    for _ in range(iterations):
        V = np.linalg.svd(lines * w[:, None], full_matrices=False)[2][-1]
        to_v = V[None, :2] - cn * V[2]
        dist = np.maximum(np.linalg.norm(to_v, axis=1), 1e-12)
        sin = (lines @ V) / dist
        robust = 1.0 / (1.0 + (sin / math.sin(math.radians(sigma_deg))) ** 2)
        w = np.sqrt(robust) / dist
    if abs(V[2]) < 1e-9 or abs(V[2]) * 1e4 < np.linalg.norm(V[:2]):  # beyond 10^4 image sizes
        return None
    return V[:2] / V[2] * scale


def horizon_distance(foot: np.ndarray, head: np.ndarray, v: np.ndarray, p: np.ndarray) -> tuple[float, float] | None:
    """(N, 2) foot and head points, vanishing point v, principal point p -> the horizon's distance d
    from p (pixels, positive on the side away from v) and B = (Z_t - Z_b) / (Zc - Z_b) (the head's height
    in camera heights), or None when the frames cannot separate them.

    Per frame: A cos(a) - B / r_b = 1/r_t - 1/r_b, with A = B / (D + d), B = (Z_t - Z_b)/(Zc - Z_b);
    solved by least squares (Huber-reweighted) in r / D units."""
    u = (v - p) / np.linalg.norm(v - p)
    D = float(np.linalg.norm(v - p))
    rb = np.linalg.norm(foot - v, axis=1) / D
    rt = np.linalg.norm(head - v, axis=1) / D
    cos_a = -((foot - v) @ u) / (rb * D)
    M = np.stack([cos_a, -1.0 / rb], axis=1)
    y = 1.0 / rt - 1.0 / rb
    if np.ptp(1.0 / rb) < 1e-6 or np.linalg.cond(M) > 1e8:
        return None
    w = np.ones(len(y))
    sol = np.zeros(2)
    for _ in range(6):
        sol = np.linalg.lstsq(M * w[:, None], y * w, rcond=None)[0]
        res = y - M @ sol
        s = 1.4826 * float(np.median(np.abs(res))) + 1e-12
        w = np.sqrt(np.minimum(1.0, 1.5 * s / np.maximum(np.abs(res), 1e-15)))
    A, B = sol
    if not (A != 0 and np.isfinite(A) and np.isfinite(B)):
        return None
    return float((B / A - 1.0) * D), float(B)


def lean_sensitivity(pts: np.ndarray, p: np.ndarray, f: float, geo: dict) -> float:
    """How far f moves (pixels, half the difference) if the person leaned LEAN_DEG more or less along
    their walk (`lean_shift`); inf when a leaned estimate fails. The bootstrap cannot see this error."""
    out = []
    for sign in (1.0, -1.0):
        shift = lean_shift(pts, p, f, geo, sign * LEAN_DEG)
        if shift is None:
            return math.inf
        moved = pts.copy()
        moved[..., :2] += shift
        out.append(focal_from_chain(moved, p)[0])
    diff = 0.5 * abs(out[0] - out[1])
    return float(diff) if math.isfinite(diff) else math.inf


def correct_walking_lean(pts: np.ndarray, p: np.ndarray, f: float, geo: dict) -> tuple[float, dict, np.ndarray]:
    """Re-estimate with the walker's mean forward lean (WALK_LEAN_DEG) taken out of the chains, twice
    (the lean's image depends on the camera being estimated). Returns (f, geo, corrected chains); the
    input unchanged where a step fails."""
    cur_f, cur_geo, cur = f, geo, pts
    for _ in range(2):
        shift = lean_shift(pts, p, cur_f, cur_geo, -WALK_LEAN_DEG)
        if shift is None:
            break
        moved = pts.copy()
        moved[..., :2] += shift
        f2, geo2 = focal_from_chain(moved, p)
        if not math.isfinite(f2):
            break
        cur_f, cur_geo, cur = f2, geo2, moved
    return cur_f, cur_geo, cur


def lean_shift(pts: np.ndarray, p: np.ndarray, f: float, geo: dict, lean_deg: float) -> np.ndarray | None:
    """(N, 4, 2) image shift of each chain point if the body leaned `lean_deg` forwards along its walk.

    The frames are lifted to 3d with the estimated camera: each foot onto the floor (camera height 1),
    the other points onto the vertical above it; the travel direction is the first-to-last foot
    displacement. None when a foot's ray misses the floor or the person does not travel."""
    K = np.array([[f, 0.0, p[0]], [0.0, f, p[1]], [0.0, 0.0, 1.0]])
    Kinv = np.linalg.inv(K)
    v = np.array(geo["vanishing_point_px"])
    down = Kinv @ [v[0], v[1], 1.0]
    down /= np.linalg.norm(down)
    xy = pts[..., :2]
    if np.linalg.norm(xy[:, 0] - v, axis=1).mean() > np.linalg.norm(xy[:, 3] - v, axis=1).mean():
        down = -down  # camera looking up: v is above the head
    up = -down
    ray = np.concatenate([xy[:, 0], np.ones((len(xy), 1))], axis=1) @ Kinv.T
    along = ray @ up
    if not (along < 0).all():
        return None
    ground = ray * (-1.0 / along)[:, None]  # on the plane up . X = -1
    heights = _heights_on_verticals(xy, ground, up, K)
    travel = ground[-1] - ground[0]
    travel -= (travel @ up) * up
    if np.linalg.norm(travel) < 1e-6:
        return None
    travel /= np.linalg.norm(travel)

    def image(t: float) -> np.ndarray:
        uv = (ground[:, None] + heights[..., None] * (up + t * travel)[None, None]) @ K.T
        return uv[..., :2] / uv[..., 2:3]

    return image(math.tan(math.radians(lean_deg))) - image(0.0)


def _heights_on_verticals(xy: np.ndarray, ground: np.ndarray, up: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 4) heights (camera heights) of the chain points on the vertical above each foot's ground point:
    the height whose projection is nearest each point, found by a 1-d least squares on a linearisation."""
    h = np.zeros(xy.shape[:2])
    for j in range(1, xy.shape[1]):
        for _ in range(3):
            X = ground + h[:, j, None] * up
            uv = X @ K.T
            z = uv[:, 2]
            proj = uv[:, :2] / z[:, None]
            Ku = up @ K.T
            dproj = (Ku[None, :2] - proj * Ku[2]) / z[:, None]
            h[:, j] += ((xy[:, j] - proj) * dproj).sum(1) / np.maximum((dproj**2).sum(1), 1e-12)
    return h


def _bootstrap(pts: np.ndarray, p: np.ndarray, block: int) -> np.ndarray:
    """BOOTSTRAP focal lengths from block-resampled frames (deterministic seed); nan where one fails."""
    rng = np.random.default_rng(0)
    N = len(pts)
    starts = np.arange(0, N, block)
    out = np.full(BOOTSTRAP, np.nan)
    for i in range(BOOTSTRAP):
        pick = rng.choice(starts, size=len(starts), replace=True)
        idx = np.concatenate([np.arange(s, min(s + block, N)) for s in pick])
        out[i] = focal_from_chain(pts[idx], p)[0]
    return out
