"""Result (physmotion.result/1): both tracks in camera and world coordinates, contacts, COM,
per-window loss history, metrics. Also the metrics a result can give about itself without
ground truth (2d error against the detections, foot skate, float, penetration, jitter).
Quaternions: x, y, z, w.
"""

from __future__ import annotations

import numpy as np

from ..body.model import Body
from ..body.rotation import matrix_to_quat, quat_to_matrix, quat_to_rotvec, rotvec_to_matrix
from ..physics.losses import project

FOOT_LOW_M = 0.05
FOOT_STILL_M = 0.02
FLOAT_M = 0.05


def _r(a, nd=5):
    return np.round(np.asarray(a, dtype=float), nd).tolist()


def link_frames(body: Body, root_pos, root_R, joint_R):
    return body.skeleton.fk(body.shape, root_pos, root_R, joint_R)


def lowest_points(body: Body, R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(T,) world height of the lowest capsule surface point per frame."""
    low = np.full(R.shape[0], np.inf)
    for l, a, b, r in body.capsules:
        for e in (a, b):
            y = (p[:, l] + np.einsum("tij,j->ti", R[:, l], e))[:, 1] - r
            low = np.minimum(low, y)
    return low


def self_metrics(
    body: Body,
    points_world: np.ndarray,
    lowest: np.ndarray,
    fps: float,
    det_xy=None,
    det_score=None,
    det_points=None,
    T_cam_world=None,
    camera=None,
    frames=None,
) -> dict:
    """Plausibility of one track on its own, without ground truth (world frame: ground y = 0).
    frames: (T,) the video frame of each row when the track has holes (pieces): motion is measured
    only between rows of consecutive frames.

    foot_skate_pct: of the frame pairs in which a foot stays low (its lowest point below 5 cm in
      both frames), the share in which the foot moves more than 2 cm horizontally: sliding on the floor.
    float_pct: frames whose lowest body point is more than 5 cm above y = 0.
    penetration_cm: mean depth of the lowest body point below y = 0.
    accel_mps2: mean joint acceleration. reproj_px: score-weighted mean 2d distance to the detections.
    """
    sk = body.skeleton
    out = {}
    skates, planted = 0, 0
    T = len(points_world)
    step_ok = np.ones(max(T - 1, 0), dtype=bool) if frames is None else np.diff(np.asarray(frames)) == 1
    for idx in sk.foot_points.values():
        foot = points_world[:, idx]  # (T, n, 3)
        low = foot[..., 1].min(-1)
        horiz = foot[..., [0, 2]].mean(1)
        step = np.linalg.norm(np.diff(horiz, axis=0), axis=-1)
        on = (low[1:] < FOOT_LOW_M) & (low[:-1] < FOOT_LOW_M) & step_ok
        planted += int(on.sum())
        skates += int((on & (step > FOOT_STILL_M)).sum())
    out["foot_skate_pct"] = 100.0 * skates / max(planted, 1)
    out["float_pct"] = 100.0 * float(np.mean(lowest > FLOAT_M))
    out["penetration_cm"] = 100.0 * float(np.mean(np.maximum(0.0, -lowest)))
    joints = points_world[:, sk.result_idx]
    acc_ok = step_ok[1:] & step_ok[:-1]
    if len(joints) >= 3 and acc_ok.any():
        acc = np.linalg.norm(np.diff(joints, n=2, axis=0) * fps**2, axis=-1)[acc_ok]
        out["accel_mps2"] = float(np.mean(acc))
    if det_xy is not None:
        err = np.linalg.norm(project(points_world[:, det_points], T_cam_world, camera) - det_xy, axis=-1)
        out["reproj_px"] = float((err * det_score).sum() / max(det_score.sum(), 1e-9))
    return {k: round(v, 4) for k, v in out.items()}


def track_dict(
    body: Body,
    root_pos_w,
    root_R_w,
    joint_rotvec,
    T_cam_world,
    frames=None,
    contacts=None,
    world_extra: dict | None = None,
) -> tuple[dict, np.ndarray, np.ndarray]:
    """Arrays of one track for the result file; returns (dict, points_world (T,P,3), lowest (T,))."""
    sk = body.skeleton
    R, p = link_frames(body, root_pos_w, root_R_w, rotvec_to_matrix(joint_rotvec))
    pts = sk.points(body.shape, R, p)
    joints_w = pts[:, sk.result_idx]
    joints_c = joints_w @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    com = body.com(R, p)
    d = {
        "joints_cam": _r(joints_c),
        "joints_world": _r(joints_w),
        "root_pos_world": _r(root_pos_w),
        "root_quat_world": _r(matrix_to_quat(root_R_w)),
        "joint_rotvecs": _r(joint_rotvec),
        "com_world": _r(com),
    }
    if frames is not None:
        d["frames"] = [int(f) for f in frames]
    if contacts is not None:
        d["contacts"] = contacts
    low = lowest_points(body, R, p)
    d["lowest_height_world"] = _r(low)
    if world_extra:
        d.update(world_extra)
    return d, pts, low


def physics_arrays(prob, initial_state, windows) -> dict:
    """Stitch the kept frames of each window into one physics track (frame 0 = the start state)."""
    s0 = initial_state
    base_pos, base_quat, joint_quat, contacts, frames = (
        [s0.base_pos],
        [s0.base_quat],
        [s0.joint_quat],
        [[]],
        [windows[0].start],
    )
    for w in windows:
        n = w.keep_end - w.start
        base_pos += list(w.record.base_pos[:n])
        base_quat += list(w.record.base_quat[:n])
        joint_quat += list(w.record.joint_quat[:n])
        contacts += w.record.contacts[:n]
        frames += list(range(w.start + 1, w.keep_end + 1))
    return {
        "root_pos": np.array(base_pos),
        "root_R": quat_to_matrix(np.array(base_quat)),
        "joint_rotvec": quat_to_rotvec(np.array(joint_quat)),
        "contacts": contacts,
        "frames": frames,
    }


def window_summary(w) -> dict:
    return {
        "start": w.start,
        "end": w.end,
        "keep_end": w.keep_end,
        "loss": {k: round(float(v), 6) for k, v in w.record.terms.items()} | {"total": round(float(w.record.loss), 6)},
        "loss_history": [round(float(x), 6) for x in w.loss_history],
        "evaluations": int(w.evaluations),
        "wall_s": round(float(w.wall_s), 3),
        "params": [round(float(v), 7) for v in w.x],
        "end_state": w.record.states[w.keep_end - w.start - 1].to_dict(),
        "reanchored": getattr(w.handover, "reanchored", None),
        "start_velocity": _start_velocity(w),
        "root_assist": _root_assist(w),
    }


def _root_assist(w) -> dict | None:
    """The root assist's force over the window's kept frames, body weights (None: off)."""
    a = getattr(w.record, "assist_bw", None)
    if a is None:
        return None
    kept = np.asarray(a)[: max(1, w.keep_end - w.start)]
    return {"mean_bw": round(float(kept.mean()), 4), "max_bw": round(float(kept.max()), 4)}


def _start_velocity(w) -> dict | None:
    sv = getattr(w, "start_velocity", None)
    if sv is None:
        return None
    return {"linear_m_s": [round(float(v), 4) for v in sv[0]], "angular_rad_s": [round(float(v), 4) for v in sv[1]]}


def coverage(det) -> dict:
    """What of the video the result covers (the result's `coverage`): per frame whether the person was
    observed, every gap (bridged: reconstructed through with no image weight; else it cuts), the
    pieces reconstructed (inclusive frame ranges: the tracks' frames) and the trim, if any."""
    return {
        "n_frames": int(det.n_frames),
        "max_gap_frames": int(det.max_gap_frames),
        "observed": [bool(v) for v in det.frame_valid],
        "gaps": [{"first": int(a), "last": int(b), "bridged": bool(br)} for a, b, br in det.gaps],
        "pieces": [{"first": int(a), "last": int(b)} for a, b in det.pieces],
        "trim": None if det.trim is None else [int(det.trim[0]), int(det.trim[1])],
    }
