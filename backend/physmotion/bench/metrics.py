"""Benchmark metrics of a reconstructed track against ground truth (paper §4; Rempe et al. 2020).

Pure numpy. Shapes: joints (T, J, 3) metres, frames first; camera coordinates are OpenCV's
(x right, y down, z forward); world coordinates have the ground plane y = 0 and +y up.
No quaternions in this module.

Heights of the result. A result track carries ``joints_world`` in its *own* estimated world
frame, whose ground plane is y = 0; a joint's height is its y there. The ground truth's heights
are y in the mocap world, whose floor is also y = 0. Skate, float and penetration compare each
track in its own world, so an error of the estimated ground shows up in them, as it should.

The result gives joint centres, not its body surface. Its lowest body point is therefore taken
as its lowest joint (over the joints both share), lowered by what separates the ground truth's
lowest such joint from the ground truth's lowest collision-geometry point in the same frame:
``low_res = min_j y_res[j] - (min_j y_gt[j] - y_gt_surface)``. So "lowest point more than 5 cm
above the ground truth's" means exactly "lowest joint more than 5 cm above the ground truth's
lowest joint". A track that carries its own lowest surface point, ``lowest_point_world`` (T, 3)
or its height ``lowest_height_world`` (T,), in its world, is used as it is instead.
"""

from __future__ import annotations

import numpy as np

PLANT_HEIGHT_M = 0.05
"""a ground-truth foot point lower than this is near the ground"""
PLANT_MOVE_M = 0.02
"""... and planted when it moves less than this from one frame to the next"""
SKATE_MOVE_M = 0.02
"""the result slides when its foot point moves more than this horizontally in that frame"""
FLOAT_MARGIN_M = 0.05
"""float / penetration: lowest point more than this above / below the ground truth's lowest"""


# --- pose accuracy ----------------------------------------------------------------------------


def mpjpe(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean per-joint position error, no alignment: mean over frames and joints of ||pred - gt||, metres."""
    return float(np.linalg.norm(np.asarray(pred) - np.asarray(gt), axis=-1).mean())


def mpjpe_root_aligned(pred: np.ndarray, gt: np.ndarray, root: int) -> float:
    """MPJPE after subtracting each frame's root joint (index `root`) from both, metres."""
    pred, gt = np.asarray(pred), np.asarray(gt)
    return mpjpe(pred - pred[:, root : root + 1], gt - gt[:, root : root + 1])


def procrustes_align(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(T, J, 3) pred aligned to gt per frame by the best similarity (rotation, translation, scale; Umeyama)."""
    X, Y = np.asarray(pred, float), np.asarray(gt, float)
    mx, my = X.mean(1, keepdims=True), Y.mean(1, keepdims=True)
    Xc, Yc = X - mx, Y - my
    H = np.einsum("tji,tjk->tik", Xc, Yc)  # (T, 3, 3)
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("tij,tjk->tik", U, Vt)))
    D = np.ones((X.shape[0], 3))
    D[:, 2] = d
    R = np.einsum("tji,tj,tkj->tik", Vt, D, U)  # V D U^T
    var = (Xc**2).sum((1, 2))
    s = (S * D).sum(1) / np.where(var > 0, var, 1.0)
    return s[:, None, None] * np.einsum("tij,tkj->tki", R, Xc) + my


def mpjpe_pa(pred: np.ndarray, gt: np.ndarray) -> float:
    """MPJPE after per-frame Procrustes alignment with scale, metres."""
    return mpjpe(procrustes_align(pred, gt), gt)


def project(p_cam: np.ndarray, camera: dict) -> np.ndarray:
    """(..., 3) camera points -> (..., 2) pixels (pinhole fx, fy, cx, cy; depth clamped to 1 mm)."""
    p = np.asarray(p_cam, float)
    z = np.maximum(p[..., 2], 1e-3)
    return np.stack([camera["fx"] * p[..., 0] / z + camera["cx"], camera["fy"] * p[..., 1] / z + camera["cy"]], -1)


def error_2d_px(pred_cam: np.ndarray, gt_cam: np.ndarray, camera: dict) -> float:
    """Mean distance in pixels between the projections of pred and of gt (not of the noisy detections)."""
    return float(np.linalg.norm(project(pred_cam, camera) - project(gt_cam, camera), axis=-1).mean())


# --- motion quality ---------------------------------------------------------------------------


def _consecutive(frames: np.ndarray, k: int) -> np.ndarray:
    """Indices t such that frames[t .. t+k] are consecutive frame numbers."""
    f = np.asarray(frames)
    ok = np.ones(max(len(f) - k, 0), bool)
    for i in range(k):
        ok &= (f[i + 1 : len(f) - k + i + 1] - f[i : len(f) - k + i]) == 1
    return np.flatnonzero(ok)


def velocity_error(pred: np.ndarray, gt: np.ndarray, fps: float, frames=None) -> float:
    """Mean over frame pairs and joints of ||v_pred - v_gt||, v = (p[t+1] - p[t]) * fps, m/s.

    Computed in the coordinates given (camera coordinates in score_track). `frames`: frame
    numbers of the rows, only consecutive pairs count (default: all rows consecutive).
    """
    pred, gt = np.asarray(pred), np.asarray(gt)
    t = _consecutive(np.arange(len(pred)) if frames is None else frames, 1)
    if len(t) == 0:
        return float("nan")
    dv = (pred[t + 1] - pred[t]) - (gt[t + 1] - gt[t])
    return float(np.linalg.norm(dv, axis=-1).mean() * fps)


def mean_acceleration(p: np.ndarray, fps: float, frames=None) -> float:
    """Mean over frames and joints of ||p[t+1] - 2 p[t] + p[t-1]|| * fps^2, m/s^2."""
    p = np.asarray(p)
    t = _consecutive(np.arange(len(p)) if frames is None else frames, 2)
    if len(t) == 0:
        return float("nan")
    a = p[t + 2] - 2 * p[t + 1] + p[t]
    return float(np.linalg.norm(a, axis=-1).mean() * fps * fps)


def jitter_ratio(pred: np.ndarray, gt: np.ndarray, fps: float, frames=None) -> float:
    """Mean joint acceleration of pred divided by that of gt (1 = as smooth as the mocap)."""
    a_gt = mean_acceleration(gt, fps, frames)
    return float(mean_acceleration(pred, fps, frames) / a_gt) if a_gt > 0 else float("nan")


def planted_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Points (..., 3) at two consecutive frames -> planted over that pair: below PLANT_HEIGHT_M at
    both and moved less than PLANT_MOVE_M (3d). The benchmark applies it to the ground truth, the
    physics stage (optimize.planted) to the kinematic track."""
    return (a[..., 1] < PLANT_HEIGHT_M) & (b[..., 1] < PLANT_HEIGHT_M) & (np.linalg.norm(b - a, axis=-1) < PLANT_MOVE_M)


def planted_motion(gt_point: np.ndarray, res_point: np.ndarray) -> np.ndarray:
    """(T, 3) a ground-truth foot point and (T, 3) the result's matching point -> the result point's
    3d motion (m) over each frame pair where the truth point is planted (planted_between). Below the
    skate threshold this still shows a foot that creeps (a diagnostic, not a benchmark metric)."""
    g, r = np.asarray(gt_point, float), np.asarray(res_point, float)
    return np.linalg.norm(np.diff(r, axis=0), axis=-1)[planted_between(g[:-1], g[1:])]


def planted_and_slid(
    g_a: np.ndarray, g_b: np.ndarray, r_a: np.ndarray, r_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A ground-truth foot point at two consecutive frames (g_a, g_b) and the result's matching point
    (r_a, r_b), each (..., 3) -> (planted, slid): the truth point is planted over the pair
    (planted_between), and it is and the result point moves more than SKATE_MOVE_M horizontally."""
    planted = planted_between(g_a, g_b)
    return planted, planted & (np.linalg.norm((r_b - r_a)[..., [0, 2]], axis=-1) > SKATE_MOVE_M)


def foot_skate(gt_feet: dict, res_feet: dict, frames=None) -> tuple[float, int]:
    """Foot skate: percentage of planted ground-truth foot-frames in which the result slides.

    gt_feet: {foot: [(T, 3) gt world trajectory of each of its contact points (heel, toe)]};
    res_feet: {foot: [(T, 3) result world trajectory of the matching point]}, same order.
    A foot is planted over the frame pair (t, t+1) when one of its ground-truth points is below
    PLANT_HEIGHT_M at t and at t+1 and moves less than PLANT_MOVE_M (3d); the result slides
    there when the matching result point of a planted ground-truth point moves more than
    SKATE_MOVE_M horizontally (x, z) in the result's world. Returns (percent, planted count);
    percent is nan when nothing is planted.
    """
    planted = slid = 0
    for foot, gts in gt_feet.items():
        T = len(gts[0])
        t = _consecutive(np.arange(T) if frames is None else frames, 1)
        if len(t) == 0:
            continue
        plant_any = np.zeros(len(t), bool)
        slide_any = np.zeros(len(t), bool)
        for g, r in zip(gts, res_feet[foot]):
            g, r = np.asarray(g), np.asarray(r)
            p, s = planted_and_slid(g[t], g[t + 1], r[t], r[t + 1])
            plant_any |= p
            slide_any |= s
        planted += int(plant_any.sum())
        slid += int(slide_any.sum())
    return (100.0 * slid / planted if planted else float("nan")), planted


def ground_contact(res_low_y: np.ndarray, gt_low_y: np.ndarray) -> dict:
    """Float and penetration from per-frame lowest body point heights (T,), metres, each in its own world.

    float_pct: % of frames with res_low_y > max(gt_low_y, 0) + FLOAT_MARGIN_M;
    penetration_pct: % of frames with res_low_y < gt_low_y - FLOAT_MARGIN_M;
    penetration_cm: mean over all frames of max(0, -res_low_y), centimetres (depth below its ground).
    The truth's lowest point counts as on its ground where it is below it: a body cannot be under the floor,
    and the triangulated pseudo ground truth is, by up to 7 cm (the woman seen from cam01, frames 45-60),
    where a result standing on the floor would otherwise count as floating.
    """
    r, g = np.asarray(res_low_y, float), np.asarray(gt_low_y, float)
    g_float = np.maximum(g, 0.0)
    return {
        "float_pct": float(100.0 * np.mean(r > g_float + FLOAT_MARGIN_M)),
        "penetration_pct": float(100.0 * np.mean(r < g - FLOAT_MARGIN_M)),
        "penetration_cm": float(100.0 * np.mean(np.maximum(0.0, -r))),
    }


# --- one track ----------------------------------------------------------------------------------

# Result counterpart of each ground-truth foot contact point, best first.
_FOOT_MATCH = {"heel": ("heel", "ankle"), "toe": ("toe", "big_toe", "ankle")}


def _pelvis_index(names: list[str]) -> int | None:
    return names.index("pelvis") if "pelvis" in names else None


def score_track(track: dict, gt: dict, camera: dict, fps: float, joint_names) -> dict:
    """Every metric for one track against ground truth, on the joints both have.

    track: {"joints_cam": (T', J, 3), "joints_world": (T', J, 3), optional "frames": (T',) frame
    numbers covered, optional "lowest_point_world" (T', 3) or "lowest_height_world" (T',)}, lists or arrays;
    gt: synth.make_clip()'s ground truth (joint_names, joints_cam, joints_world, feet,
    lowest_point_world); camera: intrinsics; joint_names: the track's J joint names.
    Returns mm for the MPJPEs, px, m/s, % and cm as named, plus frames and joints used.
    """
    names = list(joint_names)
    gt_names = list(gt["joint_names"])
    common = [n for n in names if n in gt_names]
    if not common:
        raise ValueError(
            f"track and ground truth share no joints; track has {names[:5]}..., ground truth {gt_names[:5]}..."
        )
    P_cam = np.asarray(track["joints_cam"], float)
    frames = np.arange(len(P_cam)) if track.get("frames") is None else np.asarray(track["frames"], int)
    n_gt = len(gt["joints_cam"])
    if len(frames) != len(P_cam) or (len(frames) and (frames.min() < 0 or frames.max() >= n_gt)):
        raise ValueError(
            f"track has {len(P_cam)} frames covering frame numbers {frames[:1]}..{frames[-1:]}; "
            f"expected frame numbers within the ground truth's {n_gt} frames"
        )
    ri = [names.index(n) for n in common]
    gi = [gt_names.index(n) for n in common]
    pc, gc = P_cam[:, ri], np.asarray(gt["joints_cam"], float)[frames][:, gi]
    out = {
        "frames": int(len(frames)),
        "joints": len(common),
        "mpjpe_g_mm": 1000 * mpjpe(pc, gc),
        "mpjpe_pa_mm": 1000 * mpjpe_pa(pc, gc),
        "err_2d_px": error_2d_px(pc, gc, camera),
        "vel_err_m_s": velocity_error(pc, gc, fps, frames),
        "jitter_ratio": jitter_ratio(pc, gc, fps, frames),
    }
    root = _pelvis_index(common)
    out["mpjpe_mm"] = 1000 * mpjpe_root_aligned(pc, gc, root) if root is not None else float("nan")

    if track.get("joints_world") is None:
        out.update(
            foot_skate_pct=float("nan"),
            float_pct=float("nan"),
            penetration_pct=float("nan"),
            penetration_cm=float("nan"),
        )
        return out
    pw = np.asarray(track["joints_world"], float)[:, ri]
    gw = np.asarray(gt["joints_world"], float)[frames][:, gi]
    out.update(_skate(pw, common, names, np.asarray(track["joints_world"], float), gt, frames))
    gt_low = np.asarray(gt["lowest_point_world"], float)[frames, 1]
    if track.get("lowest_point_world") is not None:
        res_low = np.asarray(track["lowest_point_world"], float)[:, 1]
    elif track.get("lowest_height_world") is not None:
        res_low = np.asarray(track["lowest_height_world"], float)
    else:
        res_low = pw[..., 1].min(1) - (gw[..., 1].min(1) - gt_low)
    out.update(ground_contact(res_low, gt_low))
    return out


def _skate(pw, common, names, all_world, gt, frames) -> dict:
    gt_feet, res_feet = {}, {}
    for side, prefix in (("left", "l_"), ("right", "r_")):
        g_list, r_list = [], []
        for part, matches in _FOOT_MATCH.items():
            g_name = prefix + part
            if g_name not in gt["feet"]:
                continue
            match = next((prefix + m for m in matches if prefix + m in names), None)
            if match is None:
                continue
            g_list.append(np.asarray(gt["feet"][g_name], float)[frames])
            r_list.append(all_world[:, names.index(match)])
        if g_list:
            gt_feet[side], res_feet[side] = g_list, r_list
    pct, planted = foot_skate(gt_feet, res_feet, frames)
    return {"foot_skate_pct": pct, "planted_frames": planted}


METRIC_KEYS = (
    "mpjpe_g_mm",
    "mpjpe_mm",
    "mpjpe_pa_mm",
    "err_2d_px",
    "vel_err_m_s",
    "foot_skate_pct",
    "float_pct",
    "penetration_pct",
    "penetration_cm",
    "jitter_ratio",
)
"""The metrics a benchmark table shows, in order."""
