"""DeepMimic clips posed on pybullet's humanoid: resampling, body points, heights, lowest point."""

import numpy as np
import pytest

from physmotion.bench import mocap
from physmotion.body.skeleton import load_skeleton


def test_slerp_endpoints_and_midpoint():
    q0 = np.array([[0.0, 0.0, 0.0, 1.0]])
    q1 = np.array([[0.0, np.sin(np.pi / 4), 0.0, np.cos(np.pi / 4)]])  # 90 deg about y, x,y,z,w
    assert np.allclose(mocap.slerp(q0, q1, np.array([0.0])), q0)
    assert np.allclose(mocap.slerp(q0, q1, np.array([1.0])), q1)
    mid = mocap.slerp(q0, q1, np.array([0.5]))[0]
    assert np.allclose(mid, [0.0, np.sin(np.pi / 8), 0.0, np.cos(np.pi / 8)])
    # the short way round: -q1 is the same rotation
    assert np.allclose(mocap.slerp(q0, -q1, np.array([0.5]))[0], mid)


def test_resample_to_30_fps_and_wxyz_order():
    frames = mocap.load_clip_frames("walk")
    pose = mocap.resample_clip(frames, 30.0)
    duration = frames[:-1, 0].sum()
    assert len(pose["root_pos"]) == int(np.floor(duration * 30 + 1e-9)) + 1
    assert np.allclose(pose["root_pos"][0], frames[0, 1:4])
    # the file stores w, x, y, z; we hand x, y, z, w on
    assert np.allclose(pose["root_quat"][0], np.r_[frames[0, 5:8], frames[0, 4]] / np.linalg.norm(frames[0, 4:8]))
    assert pose["right_knee"].shape == (len(pose["root_pos"]),)
    assert pose["chest"].shape == (len(pose["root_pos"]), 4)


def test_unknown_clip_says_what_exists():
    with pytest.raises(ValueError, match="unknown motion clip 'moonwalk'.*walk"):
        mocap.load_clip_frames("moonwalk")


def test_rest_pose_dimensions():
    """Unposed humanoid: pelvis 0.88 m above the soles, 1.62 m tall, left at -z, facing +x."""
    with mocap.Humanoid() as h:
        pts = mocap.pose_points(h)
        sole = h.lowest_point()[1]
    assert pts["pelvis"][1] - sole == pytest.approx(0.881, abs=0.005)
    assert pts["head_top"][1] - sole == pytest.approx(1.619, abs=0.005)
    assert pts["l_hip"][2] < 0 < pts["r_hip"][2]
    assert pts["nose"][0] > pts["head"][0] and pts["l_toe"][0] > pts["l_heel"][0]
    assert sole == pytest.approx(pts["l_ankle"][1] - 0.05, abs=1e-6)
    # trunk points where shared/skeleton.json puts them: pelvis-to-neck = torso, shoulders at 0.91 torso
    torso = pts["neck"][1] - pts["pelvis"][1]
    shoulders = 0.5 * (pts["l_shoulder"] + pts["r_shoulder"])
    assert torso == pytest.approx(0.527, abs=1e-3)
    assert shoulders[1] - pts["pelvis"][1] == pytest.approx(0.91 * torso, abs=1e-6)
    assert pts["chest"][1] - pts["pelvis"][1] == pytest.approx(0.55 * torso, abs=1e-6)
    assert pts["spine"][1] - pts["pelvis"][1] == pytest.approx(0.2 * torso, abs=1e-6)


def test_walk_ground_truth():
    m = mocap.load_motion("walk")
    sk = load_skeleton()
    assert set(sk.result_joints) <= set(m.point_names)
    assert m.points_world.shape == (m.n_frames, len(m.point_names), 3)
    assert not m.points_world.flags.writeable
    pelvis = m.point("pelvis")[:, 1]
    assert 0.8 < pelvis.mean() < 0.95  # pelvis about 0.9 m above the floor
    height = m.point("head_top")[:, 1] - m.lowest_point_world[:, 1]
    assert 1.5 < height.max() < 1.8
    # the DeepMimic floor is y = 0: the lowest point over the clip is within a centimetre of it
    assert abs(m.lowest_point_world[:, 1].min()) < 0.01
    # hips, thighs and shins keep their lengths
    thigh = np.linalg.norm(m.point("l_knee") - m.point("l_hip"), axis=-1)
    assert np.ptp(thigh) < 1e-6 and thigh[0] == pytest.approx(0.4215, abs=1e-3)
    # walk travels along +x
    assert m.root_pos[-1, 0] - m.root_pos[0, 0] > 1.0


def test_lowest_point_is_exact_within_the_aabbs():
    """The exact lowest collision point is never below pybullet's bounding boxes nor above any foot point."""
    pose = mocap.resample_clip(mocap.load_clip_frames("cartwheel"))
    with mocap.Humanoid() as h:
        for i in range(0, len(pose["root_pos"]), 20):
            h.set_pose(pose, i)
            low = h.lowest_point()
            aabb_min = min(h.p.getAABB(h.body, j, physicsClientId=h.client)[0][1] for j in range(15))
            pts = mocap.pose_points(h)
            assert aabb_min - 1e-6 <= low[1] <= aabb_min + 0.03
            assert low[1] <= min(pts[n][1] for n in mocap.FOOT_POINTS) + 1e-9
