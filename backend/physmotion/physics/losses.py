"""Objective terms of the physics stage (paper §3.3), pure functions of a simulated window.

Each function takes arrays and returns a scalar per term, so a term can be changed or
ablated without touching the simulator or the optimizer. All terms are means over the frames of
the window (so weights do not depend on window length). Quaternions: x, y, z, w.

    (1) com      mean_t ||c_t - c^k_t||^2            (m^2)
        com_vel  mean_t ||ċ_t - ċ^k_t||^2            ((m/s)^2)
    (2) pose     mean_t sum_j arccos |<q_tj, q^k_tj>|  over all joints and the root (rad)
    (3) 2d       mean_t sum_n s_tn ||C l_tn - l^d_tn|| / sum_n s_tn  (px, score-weighted mean)
    (4) prior    mean_t ||z(q_t)||_2 with z the whitened joint rotation vector (substitute for
                 the paper's normalizing-flow prior, see `PosePrior`)
    (5) tv       1/J mean_t sum_j ||ẍ_tj - ẍ_t-1,j||_1   (m/s^2)
        limit    mean_t sum exp-penalty outside the anthropometric joint limits
    (+) feet     mean_t mean_p ||f_tp - f^k_tp||^2, heel and toe points in the world (m^2)
        skate    mean_t sum_p π_tp ||Δ_xz f_tp||, horizontal motion of the points the kinematic
                 track has planted (π = 1) over the frame before (m per frame)
        joints   mean_t mean_j ||x_tj - x^k_tj||^2, result joints in the world (m^2)
        joint_vel mean_t mean_j ||ẋ_tj - ẋ^k_tj||^2, their frame-to-frame velocities ((m/s)^2)
    The (+) terms are not in the paper. Its long CMA-ES budget finds foot timing from (1)-(3)
    alone; a small budget does not: the simulated foot lands late and the metric counts it as
    sliding. They pull on where the feet are, not on how the body gets there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..body.rotation import quat_angle, quat_to_rotvec


@dataclass
class LossWeights:
    """Weights of the terms; every one can be set in the settings (0 switches a term off)."""

    com: float = 40.0
    """(1) COM position, per m^2."""
    com_vel: float = 0.5
    """(1) COM velocity, per (m/s)^2."""
    pose: float = 0.4
    """(2) joint and root orientation, per rad (summed over joints)."""
    root: float = 1.0
    """(2) extra multiplier of the root (global) orientation inside the pose term: balance."""
    reproj: float = 0.03
    """(3) 2d reprojection, per pixel."""
    prior: float = 0.01
    """(4) pose prior, per unit of whitened distance."""
    tv: float = 0.005
    """(5) total variation of joint acceleration, per m/s^2."""
    limit: float = 1.0
    """joint-limit penalty."""
    feet: float = 40.0
    """(+) heel and toe positions against the kinematic track's, per m^2."""
    skate: float = 0.0
    """(+) sliding of the feet the kinematic track has planted, per m per frame."""
    joints: float = 0.0
    """(+) all result joints' world positions against the kinematic track's, per m^2."""
    joint_vel: float = 1.0
    """(+) result joints' frame-to-frame velocities against the kinematic track's, per (m/s)^2. The
    velocity error sat at the window seams: a window that starts from a state a little off its track
    was free to yank the body back in its first frames (cartwheel, first 40 frames, `fast`: 0.45-0.53
    m/s in the frame pairs after the first seam against 0.21 just before it, 0.58-0.86 after the
    second, 1.02 after the third; with this term 0.32-0.35, 0.38-0.46 and 0.80). Mini bench
    (first 40 frames, six clips, `fast`), mean of seeds 0-3, MPJPE-G / velocity error / skate /
    jitter: 0 73.7 mm / 0.564 m/s / 9.9 % / 1.21; 1 70.2 / 0.513 / 7.2 / 1.14 (each better on every
    seed); 3 74.7 / 0.496 / 8.1 / 1.11; 0.5 (seed 0 only) 60.6 / 0.538 / 11.7 against 1's 58.0 / 0.492 / 5.4."""
    terminal: float = 0.0
    """The window's last frame again (COM position m^2, COM velocity (m/s)^2 x 0.1, root angle rad):
    the state the next window inherits; a terminal cost as in receding-horizon control. Mini bench at
    `default`, seeds 0-3, MPJPE-G / velocity error / skate / jitter: 1 54.9 mm / 0.393 m/s / 4.0 % / 0.97
    against 0's 54.3 / 0.391 / 3.8 / 0.96 (skate 2.0 and 2.9 % on seeds 0-1, 8.8 on seed 3)."""
    offset: float = 0.0
    """(+) size of the CMA-ES target offsets: mean square of the window's free control points, per rad^2
    (control effort). It would pull the offsets CMA-ES leaves in directions the loss does not care about back
    to zero. Mini bench at `default`, seeds 0/1: 10 gives 40.5 / 79.3 mm, 0.390 / 0.389 m/s, 3.2 / 3.5 %
    against 0's 40.3 / 74.7, 0.388 / 0.393, 3.4 / 7.0."""
    assist: float = 0.0
    """(+) the root assist's force (OptimizeConfig.root_assist), mean square over the frames, per body weight^2:
    what leaning on a force no muscle makes costs the search."""


@dataclass
class PosePrior:
    """Substitute for the paper's flow prior (4): a diagonal Gaussian on each joint's rotation
    vector, centred in its anthropometric range with a standard deviation of a quarter of the
    range. z(q) = (rotvec - mean) / std; the loss is ||z||_2 (like the paper's ||z(q)||)."""

    mean: np.ndarray  # (J, 3)
    std: np.ndarray  # (J, 3)

    @classmethod
    def from_limits(cls, limits: np.ndarray) -> "PosePrior":
        lo, hi = limits[..., 0], limits[..., 1]
        return cls(mean=(lo + hi) / 2, std=np.maximum((hi - lo) / 4, 0.05))

    def z(self, rotvec: np.ndarray) -> np.ndarray:
        return (rotvec - self.mean) / self.std


def com_terms(com: np.ndarray, com_ref: np.ndarray, com_prev: np.ndarray, com_vel_ref: np.ndarray, fps: float):
    """com (F, 3), com_ref (F, 3), com_prev (3,) at the frame before, com_vel_ref (F, 3) m/s."""
    vel = np.diff(np.concatenate([com_prev[None], com], 0), axis=0) * fps
    return float(np.mean(np.sum((com - com_ref) ** 2, -1))), float(np.mean(np.sum((vel - com_vel_ref) ** 2, -1)))


def pose_term(root_quat, root_quat_ref, joint_quat, joint_quat_ref, root_weight: float = 1.0) -> float:
    """(F, 4), (F, 4), (F, J, 4), (F, J, 4) -> mean over frames of the summed angles, eq. (2)."""
    a = root_weight * quat_angle(root_quat, root_quat_ref) + quat_angle(joint_quat, joint_quat_ref).sum(-1)
    return float(np.mean(a))


def project(points_world: np.ndarray, T_cam_world: np.ndarray, camera: dict) -> np.ndarray:
    """(..., 3) world points -> (..., 2) pixels (OpenCV pinhole)."""
    pc = points_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = np.maximum(pc[..., 2], 1e-3)
    return np.stack([camera["fx"] * pc[..., 0] / z + camera["cx"], camera["fy"] * pc[..., 1] / z + camera["cy"]], -1)


def reproj_term(points_world, det_xy, det_score, T_cam_world, camera) -> float:
    """points_world (F, N, 3) the body points the detector saw, det_xy (F, N, 2), det_score (F, N)."""
    err = np.linalg.norm(project(points_world, T_cam_world, camera) - det_xy, axis=-1)
    w = det_score.sum(-1)
    per_frame = (det_score * err).sum(-1) / np.maximum(w, 1e-9)
    return float(np.mean(np.where(w > 0, per_frame, 0.0)))


def prior_term(joint_quat, prior: PosePrior) -> float:
    return float(np.mean(np.linalg.norm(prior.z(quat_to_rotvec(joint_quat)).reshape(joint_quat.shape[0], -1), axis=-1)))


def tv_term(joints: np.ndarray, fps: float) -> float:
    """joints (F, J, 3), F >= 4 -> 1/J mean_t sum_j ||ẍ_t - ẍ_t-1||_1 with ẍ in m/s^2, eq. (5)."""
    if joints.shape[0] < 4:
        return 0.0
    acc = np.diff(joints, n=2, axis=0) * fps**2
    return float(np.mean(np.abs(np.diff(acc, axis=0)).sum(-1).sum(-1)) / joints.shape[1])


def limit_term(joint_quat, limits: np.ndarray, sharpness: float = 5.0, cap: float = 6.0) -> float:
    """Exponential penalty on rotation-vector components outside [lo, hi] (J, 3, 2). The exponent
    is capped so that one flipped joint cannot swamp every other term in CMA-ES's ranking."""
    rv = quat_to_rotvec(joint_quat)
    over = np.maximum(0, rv - limits[..., 1]) + np.maximum(0, limits[..., 0] - rv)
    return float(np.mean(np.sum(np.expm1(np.minimum(sharpness * over, cap)), axis=(-1, -2))))


def terminal_term(com, com_ref, com_prev, com_vel_ref, root_quat, root_quat_ref, fps: float) -> float:
    """Deviation of the last frame: COM position, COM velocity and root orientation."""
    prev = com[-2] if len(com) > 1 else com_prev
    vel = (com[-1] - prev) * fps
    return float(
        np.sum((com[-1] - com_ref[-1]) ** 2)
        + 0.1 * np.sum((vel - com_vel_ref[-1]) ** 2)
        + quat_angle(root_quat[-1], root_quat_ref[-1])
    )


def feet_terms(feet: np.ndarray, feet_ref: np.ndarray, feet_prev: np.ndarray, planted: np.ndarray):
    """feet (F, P, 3), feet_ref (F, P, 3), feet_prev (P, 3) at the frame before, planted (F, P) 0/1."""
    d = np.diff(np.concatenate([feet_prev[None], feet], 0), axis=0)[..., [0, 2]]
    return (
        float(np.mean(np.sum((feet - feet_ref) ** 2, -1))),
        float(np.mean(np.sum(planted * np.linalg.norm(d, axis=-1), -1))),
    )


def joints_term(joints: np.ndarray, joints_ref: np.ndarray) -> float:
    return float(np.mean(np.sum((joints - joints_ref) ** 2, -1)))


def joint_vel_term(joints: np.ndarray, joints_prev: np.ndarray, vel_ref: np.ndarray, fps: float) -> float:
    """joints (F, R, 3), joints_prev (R, 3) at the frame before, vel_ref (F, R, 3) m/s."""
    vel = np.diff(np.concatenate([joints_prev[None], joints], 0), axis=0) * fps
    return float(np.mean(np.sum((vel - vel_ref) ** 2, -1)))


def offset_term(control_points: np.ndarray, n_fixed: int = 1) -> float:
    """control_points (C, D), the first n_fixed fixed (the seam) -> mean square of the others, rad^2."""
    return float(np.mean(control_points[n_fixed:] ** 2))


def total(terms: dict, w: LossWeights) -> float:
    return (
        w.com * terms["com"]
        + w.com_vel * terms["com_vel"]
        + w.pose * terms["pose"]
        + w.reproj * terms["reproj"]
        + w.prior * terms["prior"]
        + w.tv * terms["tv"]
        + w.limit * terms["limit"]
        + w.feet * terms.get("feet", 0.0)
        + w.skate * terms.get("skate", 0.0)
        + w.joints * terms.get("joints", 0.0)
        + w.joint_vel * terms.get("joint_vel", 0.0)
        + w.assist * terms.get("assist", 0.0)
        + w.terminal * terms.get("terminal", 0.0)
        + w.offset * terms.get("offset", 0.0)
    )


# --- the same terms as residual vectors, for least-squares optimizers ---------------------------
# Each returns a flat vector r with sum(r**2) equal to the weighted term as `total` adds it (to a
# relative 1e-3 where a term sums norms: those rows are scaled by 1 / sqrt(norm + eps)), so that a
# Gauss-Newton step on r is a step on the loss itself.
RESIDUAL_EPS = 1e-6


def squared_residual(v: np.ndarray, weight: float) -> np.ndarray:
    """A term weight * sum(v**2) as a residual vector."""
    return np.sqrt(weight) * np.ravel(v)


def norm_residual(v: np.ndarray, weight) -> np.ndarray:
    """A term sum(weight * ||row||) over the rows (last axis) of v as a residual vector; weight may broadcast
    against the rows (e.g. per-row scores)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    w = np.asarray(weight, dtype=float)
    if w.ndim:
        w = w[..., None]
    return (np.sqrt(w) * v / np.sqrt(n + RESIDUAL_EPS)).ravel()


def pose_residual(
    root_quat, root_quat_ref, joint_quat, joint_quat_ref, weight: float, root_weight: float
) -> np.ndarray:
    """(2): arccos |<q, q_ref>| is half the relative rotation angle, the norm of half its rotation vector."""
    from ..body.rotation import quat_conj, quat_mul

    F = len(root_quat)
    root = quat_to_rotvec(quat_mul(quat_conj(root_quat_ref), root_quat)) / 2
    joints = quat_to_rotvec(quat_mul(quat_conj(joint_quat_ref), joint_quat)) / 2
    return np.concatenate([norm_residual(root, weight * root_weight / F), norm_residual(joints, weight / F)])


def reproj_residual(points_world, det_xy, det_score, T_cam_world, camera, weight: float) -> np.ndarray:
    """(3): per frame the score-weighted mean pixel error, as rows of pixel errors."""
    err = project(points_world, T_cam_world, camera) - det_xy
    s = det_score.sum(-1, keepdims=True)
    share = np.where(s > 0, det_score / np.maximum(s, 1e-9), 0.0) / len(err)
    return norm_residual(err, weight * share)


def tv_residual(joints: np.ndarray, fps: float, weight: float) -> np.ndarray:
    """(5): the L1 norm of the change of joint acceleration, elementwise."""
    if joints.shape[0] < 4:
        return np.zeros(0)
    d = np.diff(np.diff(joints, n=2, axis=0) * fps**2, axis=0)
    return norm_residual(d[..., None], weight / (d.shape[0] * joints.shape[1]))


def limit_residual(
    joint_quat, limits: np.ndarray, weight: float, sharpness: float = 5.0, cap: float = 6.0
) -> np.ndarray:
    rv = quat_to_rotvec(joint_quat)
    over = np.maximum(0, rv - limits[..., 1]) + np.maximum(0, limits[..., 0] - rv)
    return np.sqrt(weight / len(joint_quat) * np.expm1(np.minimum(sharpness * over, cap))).ravel()
