"""Synthetic detections from mocap: schema, camera, noise model, seeding, ground truth."""

import numpy as np
import pytest

from physmotion.bench import synth
from physmotion.body.skeleton import load_skeleton
from physmotion.io.schema import validate


@pytest.fixture(scope="module")
def walk():
    return synth.make_clip("walk", seed=0)


def _kp(det):
    return np.array([f["keypoints"] for f in det["frames"]])


def test_detections_are_valid_and_carry_the_camera(walk):
    det, gt = walk
    validate("detections", det)
    assert det["layout"] == "halpe26" and det["fps"] == 30.0
    assert det["camera"]["fx"] == pytest.approx(640 / np.tan(np.radians(27.5)))
    assert len(det["frames"]) == gt["joints_cam"].shape[0]
    assert gt["joint_names"] == load_skeleton().result_joints


def test_noise_free_keypoints_are_the_projections():
    det, gt = synth.make_clip("walk", noise="none", max_frames=5)
    sk = load_skeleton()
    kp = _kp(det)
    names = gt["point_names"]
    for k, (_, point) in enumerate(sk.layouts["halpe26"]):
        uv = synth.project(gt["points_cam"][:, names.index(point)], det["camera"])
        assert np.allclose(kp[:, k, :2], uv, atol=2e-3)
    assert np.all(kp[..., 2] == 1.0)
    wl = np.array([f["world_landmarks"] for f in det["frames"]])
    hip = 0.5 * (gt["points_cam"][:, names.index("l_hip")] + gt["points_cam"][:, names.index("r_hip")])
    nose = names.index("nose")
    assert np.allclose(wl[:, 0], gt["points_cam"][:, nose] - hip, atol=1e-4)


def test_noise_model_statistics():
    det, gt = synth.make_clip("spin", seed=3)  # 133 frames x 26 keypoints
    kp = _kp(det)
    s = kp[..., 2]
    assert 0.0 < (s == 0).mean() < 0.03  # a few occluded keypoints
    low = (s > 0) & (s < 0.5)
    assert 0.015 < low.mean() < 0.05  # about 3 % outliers with scores 0.05-0.3
    assert s[low].min() >= 0.05 and s[low].max() <= 0.3
    assert s[s >= 0.5].min() >= 0.6
    clean, _ = synth.make_clip("spin", seed=3, noise="none")
    err = np.linalg.norm(kp[..., :2] - _kp(clean)[..., :2], axis=-1)
    normal = s >= 0.6
    assert 1.5 < np.median(err[normal]) < 3.5  # 2 px per axis -> median radius 2.35 px
    assert err[low].min() > 10  # outliers moved 20-60 px (less 2 px noise)
    wl = np.array([f["world_landmarks"] for f in det["frames"]])
    wl0 = np.array([f["world_landmarks"] for f in clean["frames"]])
    assert 0.02 < np.std(wl - wl0) < 0.045


def _lag1(x: np.ndarray, ok: np.ndarray | None = None) -> float:
    """Lag-1 autocorrelation along axis 0 of zero-mean noise x (T, ...), over the frame pairs where
    ok (T, ...) holds at both frames."""
    pair = np.ones(x[1:].shape, bool) if ok is None else np.broadcast_to(ok[1:] & ok[:-1], x[1:].shape)
    a, b = x[1:][pair], x[:-1][pair]
    return float(np.sum(a * b) / np.sqrt(np.sum(a * a) * np.sum(b * b)))


def test_detector_noise_persists_over_frames_with_the_stated_size():
    clean, _ = synth.make_clip("spin", seed=3, noise="none")
    model = synth.NOISE_PRESETS["detector"]
    for preset, rho_px, rho_lm in (("default", 0.0, 0.0), ("detector", model.pixel_corr, model.landmark_corr)):
        det, _ = synth.make_clip("spin", seed=3, noise=preset)
        kp, kp0 = _kp(det), _kp(clean)
        ok = (kp[..., 2] >= 0.6)[..., None]  # neither an outlier nor occluded
        d = kp[..., :2] - kp0[..., :2]
        assert _lag1(d, ok) == pytest.approx(rho_px, abs=0.1)
        sigma = synth.NOISE_PRESETS[preset].pixel_sigma_px
        assert np.std(d[np.broadcast_to(ok, d.shape)]) == pytest.approx(sigma, rel=0.25)  # the per-frame size is kept
        wl = np.array([f["world_landmarks"] for f in det["frames"]]) - np.array(
            [f["world_landmarks"] for f in clean["frames"]]
        )
        assert _lag1(wl) == pytest.approx(rho_lm, abs=0.1)
    with pytest.raises(ValueError, match="landmark_corr must be in"):
        synth.make_clip("walk", noise={"landmark_corr": 1.0}, max_frames=2)


def test_same_seed_same_clip_other_seed_other_noise():
    a, _ = synth.make_clip("run", seed=1)
    b, _ = synth.make_clip("run", seed=1)
    c, _ = synth.make_clip("run", seed=2)
    assert a == b
    assert a["frames"] != c["frames"]


def test_camera_sees_the_whole_motion_and_the_ground(walk):
    det, gt = walk
    W, H = det["image_size"]
    clean, _ = synth.make_clip("walk", noise="none")
    uv = _kp(clean)[..., :2]
    assert uv[..., 0].min() > 0.05 * W - 1 and uv[..., 0].max() < 0.95 * W + 1
    assert uv[..., 1].min() > 0.05 * H - 1 and uv[..., 1].max() < 0.95 * H + 1
    # camera 1.2 m above the ground, about 5 m from the look-at point
    n, p = np.array(gt["ground"]["normal"]), np.array(gt["ground"]["point"])
    assert np.linalg.norm(n) == pytest.approx(1.0)
    assert -n @ p == pytest.approx(1.2, abs=1e-6)  # camera centre's height above the plane
    assert n[1] < -0.9  # "up" is camera -y
    # heights from the plane in camera coordinates match world heights
    h_cam = (gt["joints_cam"] - p) @ n
    assert np.allclose(h_cam, gt["joints_world"][..., 1], atol=1e-9)
    assert 4.0 < gt["joints_cam"][..., 2].mean() < 6.5


def test_ground_truth_contents(walk):
    _, gt = walk
    T = gt["joints_cam"].shape[0]
    assert gt["joints_world"].shape == (T, 20, 3)
    assert gt["lowest_point_world"].shape == (T, 3)
    assert np.all(gt["lowest_point_world"][:, 1] <= gt["joints_world"][..., 1].min(1))
    assert set(gt["feet"]) >= {"l_heel", "l_toe", "r_heel", "r_toe"}
    assert np.allclose(synth.to_camera(gt["joints_world"], gt["T_cam_world"]), gt["joints_cam"])


@pytest.mark.parametrize("layout", ["coco17", "mediapipe33", "body25"])
def test_other_layouts(layout):
    det, _ = synth.make_clip("jump", layout=layout, max_frames=3)
    validate("detections", det)
    assert len(det["frames"][0]["keypoints"]) == len(load_skeleton().layouts[layout])


def test_clip_sets_and_errors():
    assert synth.clip_names(None) == list(synth.TRAIN_CLIPS)
    assert not set(synth.TRAIN_CLIPS) & set(synth.HELDOUT_CLIPS)
    assert set(synth.TRAIN_CLIPS) | set(synth.HELDOUT_CLIPS) == set(synth.available_clips())
    assert synth.clip_names("walk, run") == ["walk", "run"]
    with pytest.raises(ValueError, match="unknown clips \\['moonwalk'\\]"):
        synth.clip_names("walk,moonwalk")
    with pytest.raises(ValueError, match="unknown noise preset"):
        synth.make_clip("walk", noise="loud")
    with pytest.raises(ValueError, match="unknown layout"):
        synth.make_clip("walk", layout="coco18")
    det, _ = synth.make_clip("walk", noise={"pixel_sigma_px": 0.5}, max_frames=2)
    assert det["source"]["noise"]["pixel_sigma_px"] == 0.5
