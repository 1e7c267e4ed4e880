"""Benchmark metrics on tiny hand-made inputs whose answers are known."""

import numpy as np
import pytest

from physmotion.bench import metrics as M
from physmotion.body.rotation import rotvec_to_matrix

CAM = {"fx": 1000.0, "fy": 1000.0, "cx": 640.0, "cy": 360.0}
FPS = 30.0


def _body(T=4):
    """(T, 4, 3) four joints 5 m in front of the camera, standing still."""
    base = np.array([[0.0, 0.0, 5.0], [0.1, 0.0, 5.0], [0.0, -0.5, 5.1], [0.0, 0.4, 4.9]])
    return np.repeat(base[None], T, axis=0)


def test_translation_gives_mpjpe_g_but_no_aligned_error():
    gt = _body()
    pred = gt + np.array([0.3, 0.0, 0.4])  # 0.5 m offset
    assert M.mpjpe(pred, gt) == pytest.approx(0.5)
    assert M.mpjpe_root_aligned(pred, gt, root=0) == pytest.approx(0.0, abs=1e-12)
    assert M.mpjpe_pa(pred, gt) == pytest.approx(0.0, abs=1e-9)


def test_procrustes_removes_rotation_and_scale_but_not_shape():
    gt = _body()
    R = rotvec_to_matrix(np.array([0.3, -0.5, 0.2]))
    pred = 1.7 * gt @ R.T + 2.0
    assert M.mpjpe_pa(pred, gt) == pytest.approx(0.0, abs=1e-9)
    bent = gt.copy()
    bent[:, 3] += [0.1, 0.0, 0.0]
    assert M.mpjpe_pa(bent, gt) > 0.01
    # a mirror image is not a rotation: Procrustes must not reflect
    chiral = np.array([[[0.0, 0.0, 5.0], [0.3, 0.0, 5.0], [0.0, 0.5, 5.0], [0.0, 0.0, 5.2]]])
    assert M.mpjpe_pa(chiral * np.array([-1.0, 1.0, 1.0]), chiral) > 0.03


def test_pelvis_aligned_mpjpe():
    gt = _body()
    pred = gt.copy()
    pred[:, 1] += [0.0, 0.2, 0.0]  # one of four joints 20 cm off
    assert M.mpjpe_root_aligned(pred, gt, root=0) == pytest.approx(0.05)


def test_2d_error_in_pixels():
    gt = _body()
    assert M.error_2d_px(gt * 1.3, gt, CAM) == pytest.approx(0.0, abs=1e-9)  # along the rays: invisible in 2d
    pred = gt + np.array([0.01, 0.0, 0.0])  # 1 cm sideways at ~5 m
    expected = np.mean(1000 * 0.01 / gt[0, :, 2])
    assert M.error_2d_px(pred, gt, CAM) == pytest.approx(expected)


def test_velocity_error_and_jitter():
    T = 10
    gt = _body(T) + (np.arange(T) * 0.01)[:, None, None] * np.array([1.0, 0.0, 0.0])  # 0.3 m/s walk
    assert M.velocity_error(gt + 0.2, gt, FPS) == pytest.approx(0.0, abs=1e-12)
    still = _body(T)
    assert M.velocity_error(still, gt, FPS) == pytest.approx(0.3)
    # zig-zag of +-1 cm on a constant-acceleration truth
    acc_gt = _body(T) + (0.5 * 2.0 * (np.arange(T) / FPS) ** 2)[:, None, None] * np.array([1.0, 0, 0])
    assert M.mean_acceleration(acc_gt, FPS) == pytest.approx(2.0)
    zig = acc_gt + (0.01 * (-1.0) ** np.arange(T))[:, None, None] * np.array([0.0, 1.0, 0.0])
    a_zig = np.hypot(2.0, 0.04 * FPS * FPS)
    assert M.jitter_ratio(zig, acc_gt, FPS) == pytest.approx(a_zig / 2.0)
    assert M.jitter_ratio(acc_gt, acc_gt, FPS) == pytest.approx(1.0)


def test_velocity_skips_gaps_in_frames():
    gt = np.zeros((4, 1, 3))
    pred = np.zeros((4, 1, 3))
    pred[2:] = 1.0  # a jump between rows 1 and 2, which are frames 1 and 5: not a velocity
    assert M.velocity_error(pred, gt, FPS, frames=[0, 1, 5, 6]) == pytest.approx(0.0)


def _planted_foot(T=6):
    heel = np.tile([0.0, 0.01, 0.0], (T, 1))
    toe = np.tile([0.15, 0.02, 0.0], (T, 1))
    return heel, toe


def test_sliding_planted_foot_is_100_percent_skate():
    heel, toe = _planted_foot()
    slide = np.arange(6)[:, None] * np.array([0.03, 0.0, 0.0])  # 3 cm a frame
    pct, planted = M.foot_skate({"left": [heel, toe]}, {"left": [heel + slide, toe + slide]})
    assert planted == 5 and pct == pytest.approx(100.0)
    pct, _ = M.foot_skate({"left": [heel, toe]}, {"left": [heel, toe]})
    assert pct == 0.0
    # 1 cm a frame is under the 2 cm threshold; lifting straight up is not sliding
    small = np.arange(6)[:, None] * np.array([0.01, 0.0, 0.0])
    lift = np.arange(6)[:, None] * np.array([0.0, 0.05, 0.0])
    assert M.foot_skate({"left": [heel, toe]}, {"left": [heel + small, toe + small]})[0] == 0.0
    assert M.foot_skate({"left": [heel, toe]}, {"left": [heel + lift, toe + lift]})[0] == 0.0


def test_foot_in_the_air_or_moving_is_not_planted():
    heel, toe = _planted_foot()
    pct, planted = M.foot_skate({"left": [heel + [0, 0.2, 0], toe + [0, 0.2, 0]]}, {"left": [heel, toe]})
    assert planted == 0 and np.isnan(pct)
    moving = np.arange(6)[:, None] * np.array([0.05, 0.0, 0.0])
    assert M.foot_skate({"left": [heel + moving, toe + moving]}, {"left": [heel, toe]})[1] == 0


def test_float_and_penetration():
    gt_low = np.zeros(4)
    assert M.ground_contact(gt_low + 0.1, gt_low) == {"float_pct": 100.0, "penetration_pct": 0.0, "penetration_cm": 0.0}
    r = M.ground_contact(np.array([-0.1, 0.0, 0.0, -0.02]), gt_low)
    assert r["float_pct"] == 0.0 and r["penetration_pct"] == 25.0
    assert r["penetration_cm"] == pytest.approx((10 + 2) / 4)
    # a truth under its own floor (triangulation error) counts as on it: a result on the floor does not float
    under = np.array([-0.07, -0.07, 0.0, 0.0])
    assert M.ground_contact(np.zeros(4), under)["float_pct"] == 0.0
    assert M.ground_contact(np.full(4, 0.06), under)["float_pct"] == 100.0


def _gt(T=6):
    names = ["pelvis", "l_ankle", "l_toe", "head"]
    world = np.zeros((T, 4, 3))
    world[:, 0] = [0.0, 0.9, 0.0]
    world[:, 1] = [0.0, 0.06, 0.0]
    world[:, 2] = [0.15, 0.02, 0.0]
    world[:, 3] = [0.0, 1.6, 0.0]
    T_cw = np.diag([1.0, -1.0, -1.0, 1.0])  # camera looks along world -z, upside-down axes
    T_cw[:3, 3] = [0.0, 1.2, 5.0]
    cam = world @ T_cw[:3, :3].T + T_cw[:3, 3]
    heel = np.tile([-0.05, 0.01, 0.0], (T, 1))
    return {
        "joint_names": names,
        "joints_cam": cam,
        "joints_world": world,
        "lowest_point_world": np.tile([0.0, 0.0, 0.0], (T, 1)),
        "feet": {"l_heel": heel, "l_toe": world[:, 2]},
    }


def test_score_track_perfect_and_shifted():
    gt = _gt()
    perfect = {"joints_cam": gt["joints_cam"], "joints_world": gt["joints_world"]}
    s = M.score_track(perfect, gt, CAM, FPS, gt["joint_names"])
    for k in (
        "mpjpe_g_mm",
        "mpjpe_mm",
        "mpjpe_pa_mm",
        "err_2d_px",
        "vel_err_m_s",
        "foot_skate_pct",
        "float_pct",
        "penetration_cm",
    ):
        assert s[k] == pytest.approx(0.0, abs=1e-9), k
    assert s["planted_frames"] == 5 and s["joints"] == 4
    # 10 cm floating, sliding 3 cm a frame, with an extra joint the truth does not have
    slide = np.arange(6)[:, None, None] * np.array([0.03, 0.0, 0.0])
    world = gt["joints_world"] + [0.0, 0.1, 0.0] + slide
    extra = np.zeros((6, 1, 3))
    track = {
        "joints_cam": np.concatenate([gt["joints_cam"], extra], 1),
        "joints_world": np.concatenate([world, extra], 1),
    }
    s = M.score_track(track, gt, CAM, FPS, gt["joint_names"] + ["r_wrist"])
    assert s["joints"] == 4
    assert s["foot_skate_pct"] == 100.0 and s["float_pct"] == 100.0 and s["penetration_cm"] == 0.0
    # sunk 10 cm: the lowest joint is 2 cm above the truth's surface, so 8 cm below the ground
    sunk = {"joints_cam": gt["joints_cam"], "joints_world": gt["joints_world"] - [0.0, 0.1, 0.0]}
    s = M.score_track(sunk, gt, CAM, FPS, gt["joint_names"])
    assert s["penetration_pct"] == 100.0 and s["penetration_cm"] == pytest.approx(10.0)


def test_score_track_on_a_subset_of_frames_and_errors():
    gt = _gt()
    part = {"joints_cam": gt["joints_cam"][2:5], "joints_world": gt["joints_world"][2:5], "frames": [2, 3, 4]}
    s = M.score_track(part, gt, CAM, FPS, gt["joint_names"])
    assert s["frames"] == 3 and s["mpjpe_g_mm"] == 0.0
    with pytest.raises(ValueError, match="share no joints"):
        M.score_track(part, gt, CAM, FPS, ["a", "b", "c", "d"])
    with pytest.raises(ValueError, match="frame numbers"):
        M.score_track({"joints_cam": gt["joints_cam"], "frames": [0, 1, 2, 3, 4, 9]}, gt, CAM, FPS, gt["joint_names"])
    lp = {"joints_cam": gt["joints_cam"], "joints_world": gt["joints_world"], "lowest_height_world": np.full(6, -0.06)}
    s = M.score_track(lp, gt, CAM, FPS, gt["joint_names"])
    assert s["penetration_pct"] == 100.0 and s["penetration_cm"] == pytest.approx(6.0)


def test_planted_motion_counts_only_the_truths_planted_frames():
    """The result point's motion is returned for the frame pairs where the truth point is planted
    (low and still), and only there."""
    from physmotion.bench.metrics import planted_motion

    gt = np.zeros((5, 3))
    gt[3:, 1] = 0.3  # the truth lifts its foot after frame 2: pairs (0,1), (1,2) planted
    res = np.zeros((5, 3))
    res[:, 0] = [0.0, 0.003, 0.009, 0.5, 1.0]
    assert np.allclose(planted_motion(gt, res), [0.003, 0.006])
