"""Ground-truth motion for the synthetic benchmark: DeepMimic clips posed on pybullet's humanoid.

A clip (``pybullet_data/data/motions/humanoid3d_<name>.txt``) has 44 numbers a frame: duration
(s), root position (3, metres), root rotation (4), then chest (4), neck (4), right hip (4),
right knee (1 angle), right ankle (4), right shoulder (4), right elbow (1), left hip (4),
left knee (1), left ankle (4), left shoulder (4), left elbow (1). World axes: +y up, ground
plane y = 0 (DeepMimic's own pybullet environment puts its plane there).

Quaternion order: the clip files store w, x, y, z; everything this module returns, and
everything it hands to pybullet, is x, y, z, w.

The humanoid (``humanoid/humanoid.urdf``, ``globalScaling=0.25``) has link axes x forward,
y up, z to the body's right. Standing, its pelvis (hip centre) is 0.88 m above the soles and
the top of its head 1.62 m. Our body points (``shared/skeleton.json``) are read from it as:

* joint centres: the link frame origin of the pybullet link of the same joint (hips, knees,
  ankles, shoulders, elbows, wrists); ``pelvis`` := midpoint of the two hips (which is also the
  root link origin).
* trunk, placed as shared/skeleton.json places them relative to the shoulders, so that our
  body can match them. The skeleton's chest link carries the shoulders 0.36 torso and the neck
  joint 0.45 torso straight above its chest joint, and the shoulders sit 0.91 torso above the
  pelvis; the humanoid's shoulders sit 0.4797 m above its pelvis (standing), 2.4 cm behind the
  chest axis, so torso := 0.527 m, and in the humanoid's chest link frame
  ``neck`` := shoulder midpoint + 0.09 torso up (4.7 cm above the shoulder line; the humanoid's
  own neck joint sits 2 cm *below* its shoulders), ``chest`` := shoulder midpoint - 0.36 torso
  (5.4 cm above the humanoid's chest joint); ``spine`` := 0.2 torso above the pelvis, 1 cm back,
  in the root link.
* head: the head is the neck link's collision sphere (centre 0.175 m above the neck joint,
  radius 0.1025 m). ``head`` (ear height) := the sphere centre; ``head_top`` := the sphere's
  top; face points on the sphere, ears 7 cm to each side (offsets in ``POINT_OFFSETS``, neck
  link frame).
* feet: the ankle link's collision box spans x in [-0.0435, 0.1335] (heel to toe tip), y in
  [-0.05, 0.005] (sole 5 cm below the ankle), z in [-0.045, 0.045]. ``heel`` := back face,
  1 cm above the sole; ``toe`` (the ball, our toes joint) := 0.09 m forward, 2 cm above the
  sole; ``big_toe`` := front face, 1 cm above the sole, 2 cm medial; ``small_toe`` := 2.35 cm
  behind the front face, 1 cm above the sole, 3.5 cm lateral.
* hands: offsets from the wrist (the wrist link's collision sphere has radius 4 cm).

The lowest body point per frame is computed exactly from the collision shapes (spheres,
capsules, boxes) of every link, not from their axis-aligned boxes.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CLIP_FPS = 30.0
URDF = "humanoid/humanoid.urdf"
GLOBAL_SCALING = 0.25

# Spherical joints (4 numbers in the clip) and revolute joints (1 number), in clip order:
# (pybullet joint name, first column in the clip row, number of columns).
CLIP_JOINTS = [
    ("chest", 8, 4),
    ("neck", 12, 4),
    ("right_hip", 16, 4),
    ("right_knee", 20, 1),
    ("right_ankle", 21, 4),
    ("right_shoulder", 25, 4),
    ("right_elbow", 29, 1),
    ("left_hip", 30, 4),
    ("left_knee", 34, 1),
    ("left_ankle", 35, 4),
    ("left_shoulder", 39, 4),
    ("left_elbow", 43, 1),
]

_HEAD_C = 0.175  # neck joint -> head sphere centre, metres (0.7 * 0.25)
_HEAD_R = 0.1025  # head sphere radius
_CHEST_Z = 0.236151  # the humanoid's chest joint above the root origin (0.944604 * 0.25)
_SHOULDER = (-0.02405, 0.2435)  # shoulder midpoint in the chest link frame (x, y), metres
_TORSO = (_CHEST_Z + _SHOULDER[1]) / 0.91  # the skeleton's torso (pelvis to neck joint): 0.527 m

# Our point name -> (pybullet link name, offset in that link's frame: x forward, y up, z right), metres.
# "left" points are at -z, "right" ones at +z. The pelvis (midpoint of the hips) is computed.
POINT_OFFSETS: dict[str, tuple[str, tuple[float, float, float]]] = {
    "l_hip": ("left_hip", (0, 0, 0)),
    "r_hip": ("right_hip", (0, 0, 0)),
    "l_knee": ("left_knee", (0, 0, 0)),
    "r_knee": ("right_knee", (0, 0, 0)),
    "l_ankle": ("left_ankle", (0, 0, 0)),
    "r_ankle": ("right_ankle", (0, 0, 0)),
    "l_shoulder": ("left_shoulder", (0, 0, 0)),
    "r_shoulder": ("right_shoulder", (0, 0, 0)),
    "l_elbow": ("left_elbow", (0, 0, 0)),
    "r_elbow": ("right_elbow", (0, 0, 0)),
    "l_wrist": ("left_wrist", (0, 0, 0)),
    "r_wrist": ("right_wrist", (0, 0, 0)),
    "spine": ("root", (-0.01, 0.2 * _TORSO, 0)),
    "chest": ("chest", (_SHOULDER[0], _SHOULDER[1] - 0.36 * _TORSO, 0)),
    "neck": ("chest", (_SHOULDER[0], _SHOULDER[1] + 0.09 * _TORSO, 0)),
    "head": ("neck", (0, _HEAD_C, 0)),
    "head_top": ("neck", (0, _HEAD_C + _HEAD_R, 0)),
    "nose": ("neck", (_HEAD_R + 0.005, _HEAD_C - 0.015, 0)),
    "l_eye": ("neck", (0.09, _HEAD_C + 0.025, -0.035)),
    "r_eye": ("neck", (0.09, _HEAD_C + 0.025, 0.035)),
    "l_eye_inner": ("neck", (0.095, _HEAD_C + 0.025, -0.02)),
    "r_eye_inner": ("neck", (0.095, _HEAD_C + 0.025, 0.02)),
    "l_eye_outer": ("neck", (0.08, _HEAD_C + 0.025, -0.055)),
    "r_eye_outer": ("neck", (0.08, _HEAD_C + 0.025, 0.055)),
    "l_ear": ("neck", (-0.005, _HEAD_C, -0.07)),
    "r_ear": ("neck", (-0.005, _HEAD_C, 0.07)),
    "mouth_l": ("neck", (0.092, _HEAD_C - 0.045, -0.025)),
    "mouth_r": ("neck", (0.092, _HEAD_C - 0.045, 0.025)),
    "l_heel": ("left_ankle", (-0.0435, -0.04, 0)),
    "r_heel": ("right_ankle", (-0.0435, -0.04, 0)),
    "l_toe": ("left_ankle", (0.09, -0.03, 0)),
    "r_toe": ("right_ankle", (0.09, -0.03, 0)),
    "l_big_toe": ("left_ankle", (0.1335, -0.04, 0.02)),
    "r_big_toe": ("right_ankle", (0.1335, -0.04, -0.02)),
    "l_small_toe": ("left_ankle", (0.11, -0.04, -0.035)),
    "r_small_toe": ("right_ankle", (0.11, -0.04, 0.035)),
    "l_index": ("left_wrist", (0.02, -0.075, 0)),
    "r_index": ("right_wrist", (0.02, -0.075, 0)),
    "l_pinky": ("left_wrist", (-0.02, -0.07, 0)),
    "r_pinky": ("right_wrist", (-0.02, -0.07, 0)),
    "l_thumb": ("left_wrist", (0.035, -0.035, 0)),
    "r_thumb": ("right_wrist", (0.035, -0.035, 0)),
}

FOOT_POINTS = (
    "l_heel",
    "l_toe",
    "l_big_toe",
    "l_small_toe",
    "l_ankle",
    "r_heel",
    "r_toe",
    "r_big_toe",
    "r_small_toe",
    "r_ankle",
)


@dataclass(frozen=True)
class MocapMotion:
    """One clip resampled and posed. Arrays are read-only; world axes +y up, ground y = 0.

    point_names: our body point names, P of them; points_world (T, P, 3) metres.
    lowest_point_world (T, 3): the lowest point of the humanoid's collision geometry per frame.
    root_pos (T, 3), root_quat (T, 4) x, y, z, w: the pybullet base pose.
    """

    name: str
    fps: float
    point_names: list[str]
    points_world: np.ndarray
    lowest_point_world: np.ndarray
    root_pos: np.ndarray
    root_quat: np.ndarray

    @property
    def n_frames(self) -> int:
        return self.points_world.shape[0]

    def point(self, name: str) -> np.ndarray:
        """(T, 3) world trajectory of one named point."""
        return self.points_world[:, self.point_names.index(name)]


# --- clip files -------------------------------------------------------------------------------


def motions_dir() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "data" / "motions"


def available_clips() -> list[str]:
    """Names of the humanoid clips that ship with pybullet_data (walk, run, ...)."""
    return sorted(p.stem[len("humanoid3d_") :] for p in motions_dir().glob("humanoid3d_*.txt"))


def load_clip_frames(name: str) -> np.ndarray:
    """(K, 44) raw keyframes of clip `name` (quaternions w, x, y, z, as in the file)."""
    path = motions_dir() / f"humanoid3d_{name}.txt"
    if not path.exists():
        raise ValueError(f"unknown motion clip {name!r} (no {path}); expected one of {available_clips()}")
    frames = np.asarray(json.loads(path.read_text())["Frames"], dtype=float)
    if frames.ndim != 2 or frames.shape[1] != 44 or len(frames) < 2:
        raise ValueError(f"{path}: frames have shape {frames.shape}; expected (K >= 2, 44)")
    return frames


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """(..., 4) w, x, y, z -> x, y, z, w."""
    return np.concatenate([q[..., 1:4], q[..., :1]], axis=-1)


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation of (N, 4) unit quaternions (any order, same for both) at (N,) t in [0, 1]."""
    q0 = q0 / np.linalg.norm(q0, axis=-1, keepdims=True)
    q1 = q1 / np.linalg.norm(q1, axis=-1, keepdims=True)
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot).clip(-1.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    near = sin < 1e-6
    safe = np.where(near, 1.0, sin)
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(near, t, np.sin(t * theta) / safe)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def resample_clip(frames: np.ndarray, fps: float = CLIP_FPS) -> dict:
    """Resample (K, 44) keyframes (column 0: duration of each keyframe, s) to `fps`, one pass.

    Returns {"root_pos": (T, 3), "root_quat": (T, 4) x,y,z,w, "<joint>": (T, 4) x,y,z,w or (T,)
    angle in radians for each pybullet joint in CLIP_JOINTS}. Positions and angles are linear,
    rotations slerped.
    """
    times = np.concatenate([[0.0], np.cumsum(frames[:-1, 0])])
    if np.any(np.diff(times) <= 0):
        raise ValueError(f"clip keyframe durations must be positive; got {frames[:-1, 0].min()}")
    n_out = int(np.floor(times[-1] * fps + 1e-9)) + 1
    t = np.arange(n_out) / fps
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    a = (t - times[k]) / (times[k + 1] - times[k])
    lerp = lambda x: x[k] + a[:, None] * (x[k + 1] - x[k]) if x.ndim == 2 else x[k] + a * (x[k + 1] - x[k])
    out = {
        "root_pos": lerp(frames[:, 1:4]),
        "root_quat": slerp(wxyz_to_xyzw(frames[k, 4:8]), wxyz_to_xyzw(frames[k + 1, 4:8]), a),
    }
    for joint, col, n in CLIP_JOINTS:
        if n == 4:
            out[joint] = slerp(wxyz_to_xyzw(frames[k, col : col + 4]), wxyz_to_xyzw(frames[k + 1, col : col + 4]), a)
        else:
            out[joint] = lerp(frames[:, col])
    return out


# --- the humanoid -----------------------------------------------------------------------------


@contextlib.contextmanager
def _quiet_stdout():
    """Silence pybullet's C-level URDF warnings ("no axis element for Joint ...") while loading."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real stdout (some test runners)
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
            yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


class Humanoid:
    """pybullet's DeepMimic humanoid in its own DIRECT client, posed kinematically (no stepping)."""

    def __init__(self):
        import pybullet
        import pybullet_data

        self.p = pybullet
        self.client = pybullet.connect(pybullet.DIRECT)
        pybullet.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        with _quiet_stdout():
            self.body = pybullet.loadURDF(URDF, globalScaling=GLOBAL_SCALING, physicsClientId=self.client)
        n = pybullet.getNumJoints(self.body, physicsClientId=self.client)
        self.link_index = {
            pybullet.getJointInfo(self.body, j, physicsClientId=self.client)[12].decode(): j for j in range(n)
        }
        # Collision shapes: (link, type, dims, local pos, local quat x,y,z,w) relative to the link's inertial frame.
        self.shapes = []
        for link in [-1] + list(range(n)):
            for s in pybullet.getCollisionShapeData(self.body, link, physicsClientId=self.client):
                self.shapes.append((link, s[2], np.asarray(s[3]), np.asarray(s[5]), np.asarray(s[6])))

    def close(self) -> None:
        if self.client is not None:
            self.p.disconnect(self.client)
            self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def set_pose(self, pose: dict, i: int) -> None:
        """Pose frame i of a resample_clip() dict."""
        p, c, b = self.p, self.client, self.body
        p.resetBasePositionAndOrientation(
            b, pose["root_pos"][i].tolist(), pose["root_quat"][i].tolist(), physicsClientId=c
        )
        for joint, _, n in CLIP_JOINTS:
            j = self.link_index[joint]
            if n == 4:
                p.resetJointStateMultiDof(b, j, targetValue=pose[joint][i].tolist(), physicsClientId=c)
            else:
                p.resetJointState(b, j, float(pose[joint][i]), physicsClientId=c)

    def link_frame(self, link: str | int) -> tuple[np.ndarray, np.ndarray]:
        """World (position (3,), rotation (3, 3)) of a link's URDF frame (at its joint); -1 or 'root' the base."""
        p, c = self.p, self.client
        j = link if isinstance(link, int) else self.link_index[link]
        if j == -1:
            pos, q = p.getBasePositionAndOrientation(self.body, physicsClientId=c)
        else:
            s = p.getLinkState(self.body, j, computeForwardKinematics=True, physicsClientId=c)
            pos, q = s[4], s[5]
        return np.asarray(pos), np.asarray(p.getMatrixFromQuaternion(q)).reshape(3, 3)

    def _inertial_frame(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        p, c = self.p, self.client
        if j == -1:
            pos, q = p.getBasePositionAndOrientation(self.body, physicsClientId=c)
            # the base's inertial frame: pybullet reports the base pose at its inertial frame
        else:
            s = p.getLinkState(self.body, j, computeForwardKinematics=True, physicsClientId=c)
            pos, q = s[0], s[1]
        return np.asarray(pos), np.asarray(p.getMatrixFromQuaternion(q)).reshape(3, 3)

    def lowest_point(self) -> np.ndarray:
        """(3,) world point of the collision geometry with the smallest y (exact for sphere, capsule, box)."""
        best_y, best = np.inf, None
        for link, kind, dims, lpos, lquat in self.shapes:
            pos, R = self._inertial_frame(link)
            Rs = R @ np.asarray(self.p.getMatrixFromQuaternion(lquat.tolist())).reshape(3, 3)
            c = pos + R @ lpos
            if kind == self.p.GEOM_SPHERE:
                pt = c - np.array([0.0, dims[0], 0.0])
            elif kind == self.p.GEOM_CAPSULE:
                half, r = 0.5 * dims[0], dims[1]
                ends = [c + Rs[:, 2] * half, c - Rs[:, 2] * half]
                pt = min(ends, key=lambda e: e[1]) - np.array([0.0, r, 0.0])
            elif kind == self.p.GEOM_BOX:
                h = 0.5 * dims
                pt = c - Rs @ (np.sign(Rs[1]) * h)
            else:
                raise ValueError(
                    f"humanoid collision shape type {kind} on link {link} is not handled; "
                    "expected sphere, capsule or box"
                )
            if pt[1] < best_y:
                best_y, best = pt[1], pt
        return best


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


def pose_points(h: Humanoid) -> dict[str, np.ndarray]:
    """World positions (3,) of every body point this humanoid defines, in its current pose."""
    out = {}
    frames = {}
    for name, (link, off) in POINT_OFFSETS.items():
        if link not in frames:
            frames[link] = h.link_frame(link)
        pos, R = frames[link]
        out[name] = pos + R @ np.asarray(off, dtype=float)
    out["pelvis"] = 0.5 * (out["l_hip"] + out["r_hip"])
    return out


@functools.lru_cache(maxsize=32)
def load_motion(name: str, fps: float = CLIP_FPS) -> MocapMotion:
    """Clip `name` resampled to `fps`, posed frame by frame; our body points and the lowest point.

    Cached (the arrays are read-only). Point order: shared/skeleton.json's point_names, keeping
    only those the humanoid defines (all of them).
    """
    from ..body.skeleton import load_skeleton

    pose = resample_clip(load_clip_frames(name), fps)
    T = len(pose["root_pos"])
    names = [n for n in load_skeleton().point_names if n in POINT_OFFSETS or n == "pelvis"]
    pts = np.empty((T, len(names), 3))
    low = np.empty((T, 3))
    with Humanoid() as h:
        for i in range(T):
            h.set_pose(pose, i)
            d = pose_points(h)
            pts[i] = [d[n] for n in names]
            low[i] = h.lowest_point()
    return MocapMotion(
        name=name,
        fps=float(fps),
        point_names=names,
        points_world=_readonly(pts),
        lowest_point_world=_readonly(low),
        root_pos=_readonly(pose["root_pos"]),
        root_quat=_readonly(pose["root_quat"]),
    )
