"""Shared fixtures: a small synthetic clip with known truth, made from the skeleton's own FK.

`make_synthetic_clip(...)` -> (detections dict, truth dict). Truth (camera coordinates, OpenCV
axes, metres): shape (S,), height_m, camera, ground {"normal", "point"}, T_cam_world (4, 4),
root_pos_cam (T, 3), root_R_cam (T, 3, 3), joint_rotvec (T, J, 3), points_cam (T, P, 3).
The person walks across the view 4 m in front of a camera 1.5 m high pitched 12 degrees down and
rolled 3 degrees, on a level floor; every frame has its lowest body point on the floor.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from physmotion.body.rotation import rotvec_to_matrix
from physmotion.body.skeleton import load_skeleton


def _camera_pose(height_m=1.5, pitch_deg=12.0, roll_deg=3.0, distance_m=4.0):
    """(R_cam_world (3, 3), t_cam_world (3,)): world y up, camera looks along world +z at the origin area."""
    base = np.diag([-1.0, -1.0, 1.0])  # world x -> camera -x, world y (up) -> camera -y (down), z -> z
    pitch = rotvec_to_matrix(np.array([np.radians(pitch_deg), 0.0, 0.0]))  # camera tilts down
    roll = rotvec_to_matrix(np.array([0.0, 0.0, np.radians(roll_deg)]))
    R = roll @ pitch @ base
    cam_pos_world = np.array([0.0, height_m, -distance_m])
    return R, -R @ cam_pos_world


def _walk_pose(skel, T, fps, speed=0.9):
    """World-frame walking: root yaw faces +x, sinusoidal hips/knees/arms. Returns
    (root_xz (T, 2), root_R_world (T, 3, 3), joint_rotvec (T, J, 3))."""
    J = skel.n_joints
    t = np.arange(T) / fps
    ph = 2 * np.pi * 0.9 * t
    rv = np.zeros((T, J, 3))
    j = {n: i for i, n in enumerate(skel.joint_names)}
    rv[:, j["l_hip"], 0] = -0.45 * np.sin(ph)
    rv[:, j["r_hip"], 0] = 0.45 * np.sin(ph)
    rv[:, j["l_knee"], 0] = 0.35 + 0.3 * np.sin(ph + 1.2)
    rv[:, j["r_knee"], 0] = 0.35 - 0.3 * np.sin(ph + 1.2)
    rv[:, j["l_ankle"], 0] = 0.1 * np.sin(ph)
    rv[:, j["r_ankle"], 0] = -0.1 * np.sin(ph)
    rv[:, j["l_shoulder"], 0] = 0.35 * np.sin(ph)
    rv[:, j["r_shoulder"], 0] = -0.35 * np.sin(ph)
    rv[:, j["l_shoulder"], 2] = 0.15
    rv[:, j["r_shoulder"], 2] = -0.15
    rv[:, j["l_elbow"], 0] = -0.4
    rv[:, j["r_elbow"], 0] = -0.4
    rv[:, j["spine"], 1] = 0.1 * np.sin(ph)
    rv[:, j["neck"], 1] = 0.3
    yaw = np.pi / 2 + 0.25 * np.sin(0.5 * ph)  # facing world +x, slightly turning
    root_R = rotvec_to_matrix(np.stack([np.zeros(T), yaw, np.zeros(T)], -1))
    root_xz = np.stack([-0.8 + speed * t, 0.3 * np.sin(0.3 * ph)], -1)
    return root_xz, root_R, rv


def make_synthetic_clip(
    T=40, fps=30.0, layout="halpe26", noise_px=1.0, world_noise_m=0.02, with_world=True, height_m=1.78, seed=0
):
    """A detections dict (physmotion.detections/1) and its truth (see the module docstring)."""
    skel = load_skeleton()
    rng = np.random.default_rng(seed)
    shape = skel.default_shape(height_m)
    shape = shape * np.array([1.0, 1.04, 0.98, 1.0, 1.02, 0.95, 0.96, 1.03, 1.0])  # not the average proportions
    root_xz, R_w, rv = _walk_pose(skel, T, fps)
    # put the lowest capsule surface point of each frame on the floor (y = 0)
    Rj = rotvec_to_matrix(rv)
    Rl, pl = skel.fk(shape, np.zeros((T, 3)), R_w, Rj)
    lowest = np.full(T, np.inf)
    for link, a, b, r in skel.capsule_geometry(shape):
        for q in (a, b):
            y = pl[:, link, 1] + (Rl[:, link] @ q)[:, 1] - r
            lowest = np.minimum(lowest, y)
    root_w = np.stack([root_xz[:, 0], -lowest, root_xz[:, 1]], -1)
    R_cw, t_cw = _camera_pose()
    root_c = root_w @ R_cw.T + t_cw
    R_c = R_cw @ R_w
    Rl, pl = skel.fk(shape, root_c, R_c, Rj)
    pts = skel.points(shape, Rl, pl)
    cam = {"fx": 1000.0, "fy": 1000.0, "cx": 640.0, "cy": 360.0}
    kp_idx, pt_idx = skel.layout_map(layout)
    K = len(skel.layouts[layout])
    X = pts[:, pt_idx]
    uv = np.stack([cam["fx"] * X[..., 0] / X[..., 2] + cam["cx"], cam["fy"] * X[..., 1] / X[..., 2] + cam["cy"]], -1)
    uv += rng.normal(0.0, noise_px, uv.shape)
    score = rng.uniform(0.7, 1.0, (T, len(kp_idx)))
    names = [skel.point_names[i] for i in pt_idx]
    hips = [names.index("l_hip"), names.index("r_hip")]
    rel = X - X[:, hips].mean(axis=1, keepdims=True) + rng.normal(0.0, world_noise_m, X.shape)
    frames = []
    for t in range(T):
        kp = np.zeros((K, 3))
        kp[kp_idx, :2], kp[kp_idx, 2] = uv[t], score[t]
        wl = np.zeros((K, 3))
        wl[kp_idx] = rel[t]
        frames.append(
            {"keypoints": kp.round(3).tolist(), "world_landmarks": wl.round(4).tolist() if with_world else None}
        )
    doc = {
        "schema": "physmotion.detections/1",
        "fps": fps,
        "image_size": [1280, 720],
        "layout": layout,
        "camera": cam,
        "frames": frames,
        "source": {"generator": "tests/conftest.py make_synthetic_clip"},
    }
    T_cw = np.eye(4)
    T_cw[:3, :3], T_cw[:3, 3] = R_cw, t_cw
    truth = {
        "shape": shape,
        "height_m": skel.height(shape),
        "camera": cam,
        "T_cam_world": T_cw,
        "ground": {"normal": (R_cw @ [0.0, 1.0, 0.0]).tolist(), "point": t_cw.tolist()},
        "root_pos_cam": root_c,
        "root_R_cam": R_c,
        "joint_rotvec": rv,
        "points_cam": pts,
    }
    return doc, truth


@pytest.fixture(scope="session")
def _synthetic_clip_cached():
    return make_synthetic_clip()


@pytest.fixture
def synthetic_clip(_synthetic_clip_cached):
    """(detections dict, truth dict) of a 40-frame walk (halpe26, 3d landmarks, 1 px noise); a fresh copy per test."""
    doc, truth = _synthetic_clip_cached
    return copy.deepcopy(doc), truth


@pytest.fixture
def synthetic_detections(synthetic_clip):
    """Just the detections dict of `synthetic_clip` (fresh copy, safe to modify)."""
    return synthetic_clip[0]
