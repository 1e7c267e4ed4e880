"""Calibrated views: the lab's Qualisys calibration, projection with lens distortion, robust triangulation.

Used by the real-video benchmark (real.py) to build pseudo ground truth from several
synchronised views, and by physmotion.bench.tools.ground_sample for the true floor of the sample video.

Calibration (`read_qualisys`, the `Calib.qca.txt` that Qualisys writes and Pose2Sim reads):
focal lengths and principal points are stored in 1/64 pixel, the principal point relative to the
camera's `fov_video` window (its left / top are subtracted); `<transform>` x, y, z is the camera
centre in the world in millimetres and its rows r11..r33 (M) give the OpenCV world-to-camera
rotation R = diag(1, -1, -1) M (the file's camera looks along its -z with y up); distortion
coefficients are divided by 64 too (Pose2Sim's reading). The world's z is up, its floor z = 0.

Cameras here (`Camera`) use OpenCV's model: x_cam = R x_world + t (metres), pinhole K, distortion
(k1, k2, p1, p2, k3) applied to the normalised image point. Pixels are those of the video as stored.

Triangulation: weighted DLT on undistorted, normalised points (`triangulate`), with per-point
outlier-view rejection (`triangulate_robust`), per-view left/right swap repair (`fix_swaps`), and a
refinement of each camera's rotation against the others (`refine_rotations`; the file's rotations
are about 1 degree inconsistent, 10-25 px in some view). Shapes: V views, N points, (..., V, 2) pixels.
"""

from __future__ import annotations

import dataclasses
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

QUALISYS_UNIT = 64.0
"""Qualisys stores focal lengths, principal points and distortion coefficients times 64."""
FLIP_YZ = np.diag([1.0, -1.0, -1.0])
"""The file's camera axes (y up, looking along -z) -> OpenCV's (y down, looking along +z)."""


class CalibrationError(ValueError):
    """A calibration file cannot be used: says what is wrong and what to do."""


@dataclass(frozen=True)
class Camera:
    """One calibrated camera. size (W, H) pixels; K (3, 3); dist (5,) OpenCV k1, k2, p1, p2, k3;
    R (3, 3) world -> camera rotation; t (3,) metres, x_cam = R x_world + t."""

    name: str
    size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray

    @property
    def centre_m(self) -> np.ndarray:
        """(3,) the camera centre in the world, metres."""
        return -self.R.T @ self.t

    def intrinsics(self) -> dict:
        """The detections file's `camera` field: pinhole intrinsics in pixels, given (not estimated)."""
        return {
            "fx": float(self.K[0, 0]),
            "fy": float(self.K[1, 1]),
            "cx": float(self.K[0, 2]),
            "cy": float(self.K[1, 2]),
            "estimated": False,
        }

    def with_rotation(self, R: np.ndarray) -> "Camera":
        """The same camera centre, a new rotation (t follows: t = -R C)."""
        return dataclasses.replace(self, R=np.asarray(R, float), t=-np.asarray(R, float) @ self.centre_m)

    def to_camera(self, X_world: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 3) camera coordinates, metres."""
        return np.asarray(X_world, float) @ self.R.T + self.t

    def project(self, X_world: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 2) pixels, with distortion (depth clamped to 1 mm)."""
        Xc = self.to_camera(X_world)
        xn = Xc[..., :2] / np.maximum(Xc[..., 2:3], 1e-3)
        return self.pixels(distort(xn, self.dist))

    def pixels(self, xd: np.ndarray) -> np.ndarray:
        """(..., 2) distorted normalised points -> pixels."""
        return xd * [self.K[0, 0], self.K[1, 1]] + [self.K[0, 2], self.K[1, 2]]

    def normalize(self, uv: np.ndarray) -> np.ndarray:
        """(..., 2) pixels -> (..., 2) undistorted normalised image points (x/z, y/z)."""
        xd = (np.asarray(uv, float) - [self.K[0, 2], self.K[1, 2]]) / [self.K[0, 0], self.K[1, 1]]
        return undistort(xd, self.dist)

    def ground(self) -> dict:
        """The world floor (z = 0, normal +z) as a physmotion.ground/1 plane in this camera's coordinates."""
        return {"normal": (self.R @ [0.0, 0.0, 1.0]).tolist(), "point": self.t.tolist()}


# --- reading the Qualisys file ----------------------------------------------------------------


def read_qualisys(path: str | Path) -> dict[str, Camera]:
    """Calib.qca.txt -> {camera name (its `serial`): Camera}, in file order. CalibrationError if unusable."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: no such file; expected the lab's Qualisys calibration (Calib.qca.txt)")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise CalibrationError(
            f"{path}: not a Qualisys calibration (not XML: {e}); expected the Calib.qca.txt "
            "that Qualisys exports (Pose2Sim's calibration/ folder holds one)"
        ) from None
    cams = {}
    for node in root.iter("camera"):
        cam = _camera(node, path)
        cams[cam.name] = cam
    if not cams:
        raise CalibrationError(
            f"{path}: no <camera> elements; expected a Qualisys calibration with one <camera serial=...> per view"
        )
    return cams


def _attrs(node, tag: str, names: tuple, where: str) -> dict:
    """The float attributes `names` of node's child `tag`; CalibrationError naming what is missing."""
    child = node.find(tag)
    if child is None:
        raise CalibrationError(f"{where}: no <{tag}> element; the file is not a complete Qualisys calibration")
    missing = [n for n in names if n not in child.attrib]
    if missing:
        raise CalibrationError(
            f"{where}: <{tag}> lacks {', '.join(missing)}; the file is not a complete Qualisys calibration"
        )
    try:
        return {n: float(child.attrib[n]) for n in names}
    except ValueError as e:
        raise CalibrationError(f"{where}: <{tag}> has a value that is not a number ({e})") from None


def _camera(node, path: Path) -> Camera:
    name = node.get("serial") or f"camera{len(node.attrib)}"
    where = f"{path}, camera {name!r}"
    fov = _attrs(node, "fov_video", ("left", "top", "right", "bottom"), where)
    tr = _attrs(node, "transform", ("x", "y", "z") + tuple(f"r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)), where)
    intr = _attrs(
        node,
        "intrinsic",
        (
            "focalLengthU",
            "focalLengthV",
            "centerPointU",
            "centerPointV",
            "radialDistortion1",
            "radialDistortion2",
            "radialDistortion3",
            "tangentalDistortion1",
            "tangentalDistortion2",
        ),
        where,
    )
    M = np.array([[tr[f"r{i}{j}"] for j in (1, 2, 3)] for i in (1, 2, 3)])
    if abs(np.linalg.det(M) - 1.0) > 1e-3 or np.abs(M @ M.T - np.eye(3)).max() > 1e-3:
        raise CalibrationError(
            f"{where}: the transform's r11..r33 are not a rotation (det {np.linalg.det(M):.4f}); "
            "is this a Qualisys calibration?"
        )
    u = QUALISYS_UNIT
    K = np.array(
        [
            [intr["focalLengthU"] / u, 0.0, intr["centerPointU"] / u - fov["left"]],
            [0.0, intr["focalLengthV"] / u, intr["centerPointV"] / u - fov["top"]],
            [0.0, 0.0, 1.0],
        ]
    )
    dist = (
        np.array(
            [
                intr["radialDistortion1"],
                intr["radialDistortion2"],
                intr["tangentalDistortion1"],
                intr["tangentalDistortion2"],
                intr["radialDistortion3"],
            ]
        )
        / u
    )
    R = FLIP_YZ @ M
    C = np.array([tr["x"], tr["y"], tr["z"]]) / 1000.0
    size = (int(fov["right"] - fov["left"] + 1), int(fov["bottom"] - fov["top"] + 1))
    return Camera(name=name, size=size, K=K, dist=dist, R=R, t=-R @ C)


def floor_normal_cam(camera: Camera) -> np.ndarray:
    """(3,) the world floor's up normal (+z) in the camera's OpenCV coordinates."""
    return camera.R @ np.array([0.0, 0.0, 1.0])


# --- lens distortion --------------------------------------------------------------------------


def distort(xn: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(..., 2) undistorted normalised points -> distorted ones (OpenCV's k1, k2, p1, p2, k3)."""
    k1, k2, p1, p2, k3 = dist
    x, y = xn[..., 0], xn[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return np.stack(
        [x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], -1
    )


def undistort(xd: np.ndarray, dist: np.ndarray, iterations: int = 20) -> np.ndarray:
    """(..., 2) distorted normalised points -> undistorted (fixed-point iteration; exact to ~1e-9 for
    the small distortions of this lab, where k1 ~ -7e-4)."""
    xn = np.array(xd, float)
    for _ in range(iterations):
        xn = xn + (xd - distort(xn, dist))
    return xn


# --- triangulation ----------------------------------------------------------------------------


def _projections(cams: list[Camera]) -> np.ndarray:
    """(V, 3, 4) normalised projection matrices [R | t]."""
    return np.stack([np.hstack([c.R, c.t[:, None]]) for c in cams])


def triangulate(cams: list[Camera], xn: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted linear (DLT) triangulation. xn (..., V, 2) undistorted normalised points of the V
    cameras, w (..., V) weights (0: the view is not used) -> (..., 3) world points; NaN where fewer
    than two views have weight."""
    P = _projections(cams)  # (V, 3, 4)
    x, y = xn[..., 0:1], xn[..., 1:2]
    rows = np.concatenate([x * P[:, 2] - P[:, 0], y * P[:, 2] - P[:, 1]], -2)  # (..., 2V, 4)
    rows = rows * np.concatenate([w, w], -1)[..., None]
    rows = np.where(np.isfinite(rows), rows, 0.0)
    _, _, Vt = np.linalg.svd(rows)
    X = Vt[..., -1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        X = X[..., :3] / X[..., 3:4]
    X[(w > 0).sum(-1) < 2] = np.nan
    return X


def reprojection_px(cams: list[Camera], X: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """X (..., 3) world points, uv (..., V, 2) observed pixels -> (..., V) distances in pixels."""
    return np.stack([np.linalg.norm(c.project(X) - uv[..., v, :], axis=-1) for v, c in enumerate(cams)], -1)


@dataclass
class Triangulated:
    """Robust triangulation of N points seen by V views. X (N, 3) world metres (NaN: not triangulated);
    used (N, V) the views each point was triangulated from; rejected (N, V) views dropped as
    outliers (seen with a good score, but too far from the others); err_px (N, V) reprojection
    error of X in every view with a score."""

    X: np.ndarray
    used: np.ndarray
    rejected: np.ndarray
    err_px: np.ndarray


def triangulate_robust(
    cams: list[Camera], uv: np.ndarray, score: np.ndarray, min_score: float = 0.3, max_err_px: float = 15.0
) -> Triangulated:
    """uv (N, V, 2) pixels, score (N, V) -> Triangulated. Views below min_score are not used. While a
    point's mean reprojection error over its used views is above max_err_px and three or more views
    are used, the view whose removal leaves the smallest mean error is rejected (outlier-view
    rejection, Pose2Sim's rule); a point still above max_err_px with two views is dropped (NaN)."""
    xn = np.stack([c.normalize(uv[:, v]) for v, c in enumerate(cams)], 1)
    used = (score >= min_score) & np.isfinite(uv).all(-1)
    w = np.where(used, score, 0.0)
    X = triangulate(cams, xn, w)
    for _ in range(len(cams) - 2):
        bad = (_mean_err(cams, X, uv, used) > max_err_px) & (used.sum(-1) >= 3)
        if not bad.any():
            break
        X, used, w = _drop_worst_view(cams, xn, uv, w, used, X, bad)
    err = reprojection_px(cams, X, uv)
    bad = (_mean_err(cams, X, uv, used) > max_err_px) | (used.sum(-1) < 2)
    X[bad] = np.nan
    valid = (score >= min_score) & np.isfinite(uv).all(-1)
    return Triangulated(
        X=X, used=used & ~bad[:, None], rejected=valid & ~used & ~bad[:, None], err_px=np.where(valid, err, np.nan)
    )


def _mean_err(cams, X, uv, used) -> np.ndarray:
    """(N,) mean reprojection error over each point's used views (inf where none)."""
    err = np.where(used, reprojection_px(cams, X, uv), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(used.any(-1), err.sum(-1) / used.sum(-1), np.inf)


def _drop_worst_view(cams, xn, uv, w, used, X, bad):
    """For the points `bad`, try leaving out each used view; keep the one with the smallest mean error."""
    best_err = np.full(len(X), np.inf)
    best_X, best_v = X.copy(), np.full(len(X), -1)
    for v in range(len(cams)):
        cand = bad & used[:, v]
        if not cand.any():
            continue
        w_v = w[cand].copy()
        w_v[:, v] = 0.0
        X_v = triangulate(cams, xn[cand], w_v)
        u_v = used[cand].copy()
        u_v[:, v] = False
        err_v = _mean_err(cams, X_v, uv[cand], u_v)
        better = err_v < best_err[cand]
        idx = np.flatnonzero(cand)[better]
        best_err[idx], best_X[idx], best_v[idx] = err_v[better], X_v[better], v
    rows = np.flatnonzero(best_v >= 0)
    used, w = used.copy(), w.copy()
    used[rows, best_v[rows]] = False
    w[rows, best_v[rows]] = 0.0
    return best_X, used, w


# --- whose detection ------------------------------------------------------------------------


def stranger_views(
    cams: list[Camera],
    uv: np.ndarray,
    score: np.ndarray,
    torso: list[int],
    min_score: float = 0.3,
    max_err_px: float = 40.0,
) -> np.ndarray:
    """(T, V) bool: views whose detection in that frame is not the person the other views see.

    uv (T, V, K, 2) pixels, score (T, V, K); torso: keypoint indices (shoulders and hips). A
    detector that follows one subject per view can lose it to someone else where people cross.
    Each view's torso centre (the mean of its torso keypoints seen, which left/right confusions
    do not move) is triangulated robustly from all views (triangulate_robust, max_err_px): a view
    rejected as an outlier for it is someone else in that frame. Views that see only part of the
    torso do not vote and are not judged."""
    t_uv, t_sc = uv[:, :, torso], score[:, :, torso]
    seen = t_sc >= min_score
    n = seen.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        centre = np.where(seen[..., None], t_uv, 0.0).sum(-2) / n[..., None]
    full = np.where(n == len(torso), 1.0, 0.0)  # only views that see the whole torso vote
    return triangulate_robust(cams, centre, full, min_score=0.5, max_err_px=max_err_px).rejected


# --- left / right swaps -----------------------------------------------------------------------


def swap_hypotheses(V: int) -> np.ndarray:
    """(H, V) bool: which views a hypothesis swaps. None, each single view, and (four or more views)
    each pair of views that does not hold view 0: swapping a set of views or its complement gives
    the same consistent picture up to a mirror (fix_mirrors decides between the two)."""
    hyp = [np.zeros(V, bool)]
    for v in range(V):
        h = np.zeros(V, bool)
        h[v] = True
        hyp.append(h)
    if V >= 4:
        for a in range(1, V):
            for b in range(a + 1, V):
                h = np.zeros(V, bool)
                h[[a, b]] = True
                hyp.append(h)
    return np.array(hyp)


def fix_swaps(
    cams: list[Camera],
    uv: np.ndarray,
    score: np.ndarray,
    pairs: list[tuple[int, int]],
    min_score: float = 0.3,
    cap_px: float = 40.0,
    min_gain_px: float = 10.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undo a detector's left/right confusions, frame by frame and pair by pair.

    uv (T, V, K, 2) pixels, score (T, V, K); pairs: (left, right) keypoint indices. For each frame
    and pair, every hypothesis of `swap_hypotheses` (which views have the pair's labels exchanged)
    is scored by triangulating both points from all views and summing each view's reprojection
    error, capped at cap_px; a hypothesis other than "none" is taken when it lowers that sum by more
    than min_gain_px per view and point. When most views are swapped, the views end up consistent
    but mirrored: fix_mirrors then puts left and right back by their motion.
    Returns (uv, score, swapped (T, V, P) bool) with the chosen swaps applied.
    """
    T, V, K, _ = uv.shape
    li, ri = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    hyp = swap_hypotheses(V)
    costs = np.stack([_swap_cost(cams, uv, score, li, ri, h, min_score, cap_px) for h in hyp])  # (H, T, P)
    best = np.argmin(costs, 0)
    gain = costs[0] - np.take_along_axis(costs, best[None], 0)[0]
    best[~(gain > 2 * V * min_gain_px**2)] = 0
    swapped = hyp[best].transpose(0, 2, 1)  # (T, V, P)
    return (*swap_pairs(uv, score, li, ri, swapped), swapped)


def swap_pairs(uv: np.ndarray, score: np.ndarray, li, ri, swapped: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """uv (T, V, K, 2) and score (T, V, K) with the pairs (li[p], ri[p]) exchanged where swapped (T, V, P)."""
    uv, score = uv.copy(), score.copy()
    t, v, p = np.nonzero(swapped)
    a, b = np.asarray(li)[p], np.asarray(ri)[p]
    uv[t, v, a], uv[t, v, b] = uv[t, v, b].copy(), uv[t, v, a].copy()
    score[t, v, a], score[t, v, b] = score[t, v, b].copy(), score[t, v, a].copy()
    return uv, score


def _swap_cost(cams, uv, score, li, ri, h, min_score, cap_px) -> np.ndarray:
    """(T, P) capped squared reprojection error of each pair's two points with the views h (V,) swapped."""
    T, V = uv.shape[:2]
    sw = np.broadcast_to(h[None, :, None], (T, V, len(li)))
    u, s = swap_pairs(uv, score, li, ri, sw)
    pts = np.concatenate([li, ri])
    pu = u[:, :, pts].transpose(0, 2, 1, 3)  # (T, 2P, V, 2)
    ps = s[:, :, pts].transpose(0, 2, 1)
    ok = ps >= min_score
    xn = np.stack([c.normalize(pu[:, :, v]) for v, c in enumerate(cams)], 2)
    X = triangulate(cams, xn, np.where(ok, ps, 0.0))
    err = np.minimum(np.nan_to_num(reprojection_px(cams, X, pu), nan=cap_px), cap_px)
    cost = np.where(ok, err**2, 0.0).sum(-1)  # (T, 2P)
    return cost[:, : len(li)] + cost[:, len(li) :]


def fix_mirrors(X: np.ndarray, pairs: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """Left and right put back by their motion: X (T, K, 3) triangulated points -> (X, mirrored (T, P)).

    Where most views confused a pair's labels, the triangulation is consistent but has the pair's
    two points exchanged. Frame by frame (from the first where both are known, whose labels are
    taken as right), a pair is exchanged when that brings both points nearer to where they were
    in the last frame that had them (the crossed distances less than half the straight ones)."""
    X = X.copy()
    mirrored = np.zeros((len(X), len(pairs)), bool)
    for p, (a, b) in enumerate(pairs):
        prev = None
        for t in range(len(X)):
            la, rb = X[t, a], X[t, b]
            if not (np.isfinite(la).all() and np.isfinite(rb).all()):
                continue
            if prev is not None:
                straight = np.linalg.norm(la - prev[0]) + np.linalg.norm(rb - prev[1])
                crossed = np.linalg.norm(la - prev[1]) + np.linalg.norm(rb - prev[0])
                if crossed < 0.5 * straight:
                    X[t, a], X[t, b] = rb.copy(), la.copy()
                    mirrored[t, p] = True
            prev = (X[t, a].copy(), X[t, b].copy())
    return X, mirrored


# --- rotation refinement ----------------------------------------------------------------------


def _rotvec_matrix(r: np.ndarray) -> np.ndarray:
    """(3,) rotation vector -> (3, 3) matrix (Rodrigues)."""
    th = float(np.linalg.norm(r))
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def refine_rotations(
    cams: list[Camera],
    uv: np.ndarray,
    score: np.ndarray,
    min_score: float = 0.6,
    scale_px: float = 5.0,
    prior_deg: float = 2.0,
) -> tuple[list[Camera], dict]:
    """Each camera's rotation refined against the others (centres and intrinsics kept).

    uv (N, V, 2) pixels of points seen by all V views, score (N, V); points with every score at
    least min_score are used. The rotations' small corrections (a rotation vector per camera,
    applied in the camera frame) minimise the robust (soft-L1, scale_px) reprojection error of the
    points triangulated from all views with the corrected cameras, plus a weak prior of prior_deg
    on each correction (the problem has no exact gauge, but a weak direction: all cameras turning
    together). Returns the refined cameras and {"correction_deg": per camera, "median_px_before",
    "median_px_after": per view, "points": N used}.
    """
    from scipy.optimize import least_squares

    ok = (score >= min_score).all(-1) & np.isfinite(uv).all((-1, -2))
    uv, score = uv[ok], score[ok]
    if len(uv) < 20:
        raise ValueError(
            f"{len(uv)} points seen well by all {len(cams)} views; need at least 20 to refine the rotations"
        )
    V = len(cams)

    def corrected(r):
        return [c.with_rotation(_rotvec_matrix(r[3 * v : 3 * v + 3]) @ c.R) for v, c in enumerate(cams)]

    def residuals(r):
        cs = corrected(r)
        xn = np.stack([c.normalize(uv[:, v]) for v, c in enumerate(cs)], 1)
        X = triangulate(cs, xn, score)
        res = np.concatenate([(c.project(X) - uv[:, v]).ravel() for v, c in enumerate(cs)])
        prior = np.degrees(r) / prior_deg * scale_px * np.sqrt(len(uv) / V)
        return np.concatenate([res, prior])

    before = _median_err(cams, uv, score)
    sol = least_squares(residuals, np.zeros(3 * V), loss="soft_l1", f_scale=scale_px, x_scale=1e-3, max_nfev=200)
    refined = corrected(sol.x)
    return refined, {
        "correction_deg": {
            c.name: float(np.degrees(np.linalg.norm(sol.x[3 * v : 3 * v + 3]))) for v, c in enumerate(cams)
        },
        "median_px_before": dict(zip([c.name for c in cams], before)),
        "median_px_after": dict(zip([c.name for c in cams], _median_err(refined, uv, score))),
        "points": int(len(uv)),
    }


def _median_err(cams, uv, score) -> list[float]:
    xn = np.stack([c.normalize(uv[:, v]) for v, c in enumerate(cams)], 1)
    err = reprojection_px(cams, triangulate(cams, xn, score), uv)
    return [float(np.median(err[:, v])) for v in range(len(cams))]


# --- temporal smoothing -----------------------------------------------------------------------


def reject_spikes(
    X: np.ndarray, half_window: int = 5, k: float = 3.0, floor_m: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    """Hampel filter: X (T, K, 3) -> (X with spikes set to NaN, spikes (T, K) bool). A point is a spike
    when a coordinate is more than k robust standard deviations (1.4826 MAD, at least floor_m) from
    the median of the frames within half_window of it."""
    T = len(X)
    spikes = np.zeros(X.shape[:2], bool)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # windows where a point is never seen
        for t in range(T):
            w = X[max(0, t - half_window) : t + half_window + 1]
            med = np.nanmedian(w, 0)
            sd = np.maximum(1.4826 * np.nanmedian(np.abs(w - med), 0), floor_m)
            spikes[t] = (np.abs(X[t] - med) > k * sd).any(-1)
    out = X.copy()
    out[spikes] = np.nan
    return out, spikes


def fill_and_smooth(X: np.ndarray, fps: float, cutoff_hz: float = 10.0, max_gap: int = 10) -> np.ndarray:
    """X (T, K, 3) with NaN gaps -> the same, gaps of at most max_gap frames filled linearly and every
    run of at least 16 valid frames low-passed (4th-order Butterworth, zero phase, cutoff_hz).
    Longer gaps stay NaN."""
    from scipy.signal import butter, filtfilt

    out = np.array(X, float)
    b, a = butter(4, cutoff_hz / (fps / 2))
    for k in range(out.shape[1]):
        for d in range(3):
            out[:, k, d] = _fill(out[:, k, d], max_gap)
            for s, e in _runs(np.isfinite(out[:, k, d])):
                if e - s >= 16:
                    out[s:e, k, d] = filtfilt(b, a, out[s:e, k, d], padlen=min(15, e - s - 1))
    return out


def _fill(x: np.ndarray, max_gap: int) -> np.ndarray:
    """(T,) with NaN -> interior gaps of at most max_gap samples filled linearly."""
    x = x.copy()
    ok = np.isfinite(x)
    for s, e in _runs(~ok):
        if s > 0 and e < len(x) and e - s <= max_gap:
            x[s:e] = np.interp(np.arange(s, e), [s - 1, e], [x[s - 1], x[e]])
    return x


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(T,) bool -> [(start, end)] of its runs of True, end exclusive."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.flatnonzero(np.diff(m))
    return list(zip(d[::2], d[1::2]))
