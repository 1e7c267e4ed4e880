"""Synthetic detections from motion capture: a virtual camera looks at a DeepMimic clip.

``make_clip(name)`` returns a ``physmotion.detections/1`` dict, as a detector would have written
it for a video of the clip, and the ground truth to score a reconstruction against.

Virtual camera (``CameraSetup``): 1280 x 720 pixels, 55 degree horizontal field of view
(fx = fy = 640 / tan(27.5 deg) = 1229 px, principal point at the image centre), no distortion.
It stands 1.2 m above the ground, 5 m (horizontally) from the look-at point, at an azimuth of
60 degrees about +y from the person's initial facing direction, and looks at the look-at point:
the mean pelvis position over the clip (horizontally) at the mean height of all body points.
If some body point of some frame would fall outside the image (5 % margin), the camera backs
off in 10 % steps, so the whole motion is always in view.

Noise model (``NoiseModel``; every draw from one generator seeded by (seed, clip name)):

* every keypoint: isotropic Gaussian pixel noise, sigma 2 px, score uniform in [0.6, 1.0];
* outliers: 3 % of keypoints are displaced by 20-60 px in a uniformly random direction and get a
  score uniform in [0.05, 0.3];
* occlusion: 5 % of frames lose 1-3 random keypoints (score 0, coordinates 0, 0); keypoints that
  fall outside the image also get score 0;
* 3d landmarks (``world_landmarks``): hip-centred (minus the midpoint of the hips), camera axes,
  metres; each frame scaled by 1 + N(0, 0.02) (a detector's global scale error), then per-axis
  Gaussian noise of sigma 3 cm per landmark.

In the ``default`` preset every frame's noise is drawn afresh, so a temporal smoother removes most
of it. A detector's error is not like that: it sees nearly the same image in consecutive frames and
makes nearly the same mistake. ``pixel_corr`` and ``landmark_corr`` make the pixel and landmark
noise (and the landmark scale error) a first-order autoregressive process over the frames,
x_t = rho x_t-1 + sqrt(1 - rho^2) e_t, which keeps each frame's standard deviation and correlates
frame t with frame t + k by rho^k. The ``detector`` preset uses them (see ``NOISE_PRESETS``).

Coordinates: world +y up, ground plane y = 0; camera OpenCV (x right, y down, z forward).
No quaternions in this module.
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass

import numpy as np

from ..body.skeleton import load_skeleton
from .mocap import CLIP_FPS, MocapMotion, available_clips, load_motion

TRAIN_CLIPS = ("walk", "run", "jump", "dance_a", "cartwheel", "spin")
"""Clips we tune on (and a pose prior may be fitted to)."""
HELDOUT_CLIPS = ("backflip", "crawl", "dance_b", "getup_facedown", "getup_faceup", "kick", "punch", "roll", "spinkick")
"""The other humanoid clips of pybullet_data, kept for evaluation only."""


@dataclass(frozen=True)
class NoiseModel:
    """Detector-like noise. Pixels for 2d, metres for 3d, scores in [0, 1]."""

    pixel_sigma_px: float = 2.0
    """std of the Gaussian noise added to each keypoint coordinate, pixels"""
    score_range: tuple[float, float] = (0.6, 1.0)
    """scores of ordinary keypoints, uniform"""
    outlier_fraction: float = 0.03
    """fraction of keypoints that are outliers"""
    outlier_px: tuple[float, float] = (20.0, 60.0)
    """outlier displacement, uniform, pixels, random direction"""
    outlier_score: tuple[float, float] = (0.05, 0.3)
    """outlier scores, uniform"""
    occluded_frame_fraction: float = 0.05
    """fraction of frames in which some keypoints are missing (score 0)"""
    occluded_keypoints: tuple[int, int] = (1, 3)
    """how many keypoints such a frame loses, inclusive range"""
    landmarks: bool = True
    """write root-relative 3d landmarks (world_landmarks)"""
    landmark_sigma_m: float = 0.03
    """per-axis Gaussian noise of each 3d landmark, metres"""
    landmark_scale_sigma: float = 0.02
    """per-frame global scale error of the 3d landmarks: scale = 1 + N(0, this)"""
    pixel_corr: float = 0.0
    """frame-to-frame correlation of the pixel noise (AR(1) coefficient in [0, 1); 0: independent)"""
    landmark_corr: float = 0.0
    """frame-to-frame correlation of the 3d landmark noise and scale error (AR(1) coefficient)"""

    def __post_init__(self):
        for name in ("pixel_corr", "landmark_corr"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(
                    f"noise {name} must be in [0, 1) (frame-to-frame correlation); got {getattr(self, name)}"
                )


NOISE_PRESETS = {
    "default": NoiseModel(),
    "none": NoiseModel(
        pixel_sigma_px=0.0,
        score_range=(1.0, 1.0),
        outlier_fraction=0.0,
        occluded_frame_fraction=0.0,
        landmark_sigma_m=0.0,
        landmark_scale_sigma=0.0,
    ),
    # Errors that persist over frames, as a detector's do (2d: correlation time ~5 frames; 3d
    # landmarks: ~10 frames): the kinematic stage can no longer smooth them away. Its MPJPE-PA here
    # is 34 mm on the first 40 frames of the training clips (seed 0; 17 mm at `default`), closer
    # to what monocular pipelines reach on Human3.6M (the paper's HUND+SO+GT: 56 mm).
    "detector": NoiseModel(
        pixel_sigma_px=4.0, pixel_corr=0.8, landmark_sigma_m=0.06, landmark_corr=0.9, landmark_scale_sigma=0.03
    ),
}


@dataclass(frozen=True)
class CameraSetup:
    """Placement and intrinsics of the virtual camera (see the module docstring)."""

    image_size: tuple[int, int] = (1280, 720)
    """width, height in pixels"""
    hfov_deg: float = 55.0
    """horizontal field of view, degrees"""
    height_m: float = 1.2
    """camera centre above the ground, metres"""
    distance_m: float = 5.0
    """horizontal distance from the look-at point, metres (grown if the motion does not fit)"""
    azimuth_deg: float = 60.0
    """camera direction about +y, from the person's initial facing direction, degrees"""
    margin: float = 0.05
    """fraction of the image size kept free at each border"""

    def intrinsics(self) -> dict:
        W, H = self.image_size
        f = 0.5 * W / np.tan(np.radians(0.5 * self.hfov_deg))
        return {"fx": float(f), "fy": float(f), "cx": 0.5 * W, "cy": 0.5 * H}


def _resolve_noise(noise) -> NoiseModel:
    if noise is None:
        return NOISE_PRESETS["default"]
    if isinstance(noise, NoiseModel):
        return noise
    if isinstance(noise, str):
        if noise not in NOISE_PRESETS:
            raise ValueError(f"unknown noise preset {noise!r}; expected one of {sorted(NOISE_PRESETS)} or a NoiseModel")
        return NOISE_PRESETS[noise]
    if isinstance(noise, dict):
        names = {f.name for f in dataclasses.fields(NoiseModel)}
        bad = sorted(set(noise) - names)
        if bad:
            raise ValueError(f"unknown noise fields {bad}; expected some of {sorted(names)}")
        return NoiseModel(**noise)
    raise TypeError(f"noise must be None, a preset name, a dict or a NoiseModel; got {type(noise).__name__}")


# --- camera -----------------------------------------------------------------------------------


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(3, 3) R_cam_world of an OpenCV camera at `eye` looking at `target`, world +y up, no roll."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])
    if np.linalg.norm(x) < 1e-9:
        raise ValueError(f"camera at {eye} looks straight up or down at {target}; move the camera or the target")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def project(p_cam: np.ndarray, camera: dict) -> np.ndarray:
    """(..., 3) camera-frame points (metres) -> (..., 2) pixels with pinhole intrinsics."""
    p = np.asarray(p_cam, dtype=float)
    z = np.maximum(p[..., 2], 1e-6)
    return np.stack([camera["fx"] * p[..., 0] / z + camera["cx"], camera["fy"] * p[..., 1] / z + camera["cy"]], axis=-1)


def to_camera(p_world: np.ndarray, T_cam_world: np.ndarray) -> np.ndarray:
    """(..., 3) world points -> camera frame with a (4, 4) transform."""
    return np.asarray(p_world) @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]


def _facing(motion: MocapMotion) -> np.ndarray:
    """(2,) unit horizontal (x, z) facing direction at frame 0 (the humanoid's +x axis)."""
    from ..body.rotation import quat_to_matrix

    fwd = quat_to_matrix(motion.root_quat[0])[:, 0]
    h = np.array([fwd[0], fwd[2]])
    n = np.linalg.norm(h)
    return h / n if n > 1e-6 else np.array([1.0, 0.0])


def place_camera(motion: MocapMotion, setup: CameraSetup = CameraSetup()) -> np.ndarray:
    """(4, 4) T_cam_world for the clip, following the placement rule in the module docstring."""
    pelvis = motion.point("pelvis")
    target = np.array([pelvis[:, 0].mean(), motion.points_world[..., 1].mean(), pelvis[:, 2].mean()])
    f = _facing(motion)
    a = np.radians(setup.azimuth_deg)
    d = np.array([f[0] * np.cos(a) + f[1] * np.sin(a), -f[0] * np.sin(a) + f[1] * np.cos(a)])
    cam = setup.intrinsics()
    W, H = setup.image_size
    dist = setup.distance_m
    for _ in range(40):
        eye = np.array([target[0] + dist * d[0], setup.height_m, target[2] + dist * d[1]])
        R = look_at(eye, target)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, -R @ eye
        pc = to_camera(motion.points_world, T)
        uv = project(pc, cam)
        inside = (
            (pc[..., 2] > 0.3).all()
            and (uv[..., 0] >= setup.margin * W).all()
            and (uv[..., 0] <= (1 - setup.margin) * W).all()
            and (uv[..., 1] >= setup.margin * H).all()
            and (uv[..., 1] <= (1 - setup.margin) * H).all()
        )
        if inside:
            return T
        dist *= 1.1
    raise ValueError(f"clip {motion.name!r} does not fit in a {W}x{H} image even from {dist:.0f} m; widen hfov_deg")


# --- detections -------------------------------------------------------------------------------


def _ar1(rng: np.random.Generator, sigma: float, rho: float, shape) -> np.ndarray:
    """Gaussian noise of std sigma, correlated over axis 0 (frames) by rho per frame. rho = 0 is one
    plain draw (the same numbers as rng.normal(0, sigma, shape))."""
    e = rng.normal(0.0, sigma, size=shape)
    if rho <= 0:
        return e
    x, c = e.copy(), np.sqrt(1.0 - rho * rho)
    for t in range(1, len(x)):
        x[t] = rho * x[t - 1] + c * e[t]
    return x


def _noisy_keypoints(uv: np.ndarray, rng: np.random.Generator, noise: NoiseModel, image_size) -> np.ndarray:
    """(T, K, 2) true pixels -> (T, K, 3) x, y, score with the noise model applied."""
    T, K, _ = uv.shape
    xy = uv + _ar1(rng, noise.pixel_sigma_px, noise.pixel_corr, uv.shape) if noise.pixel_sigma_px > 0 else uv.copy()
    score = rng.uniform(*noise.score_range, size=(T, K))
    out_mask = rng.random((T, K)) < noise.outlier_fraction
    n_out = int(out_mask.sum())
    if n_out:
        ang = rng.uniform(0, 2 * np.pi, n_out)
        r = rng.uniform(*noise.outlier_px, n_out)
        xy[out_mask] += np.stack([r * np.cos(ang), r * np.sin(ang)], -1)
        score[out_mask] = rng.uniform(*noise.outlier_score, n_out)
    W, H = image_size
    outside = (xy[..., 0] < 0) | (xy[..., 0] > W) | (xy[..., 1] < 0) | (xy[..., 1] > H)
    missing = outside.copy()
    occ_frames = np.flatnonzero(rng.random(T) < noise.occluded_frame_fraction)
    lo, hi = noise.occluded_keypoints
    for t in occ_frames:
        k = int(rng.integers(lo, hi + 1))
        missing[t, rng.choice(K, size=min(k, K), replace=False)] = True
    xy[missing] = 0.0
    score[missing] = 0.0
    return np.concatenate([xy, score[..., None]], -1)


def _noisy_landmarks(p_cam: np.ndarray, hip_cam: np.ndarray, rng: np.random.Generator, noise: NoiseModel) -> np.ndarray:
    """(T, K, 3) camera points, (T, 3) hip centre -> (T, K, 3) hip-centred, scaled, noisy landmarks."""
    T = p_cam.shape[0]
    rel = p_cam - hip_cam[:, None]
    rho = noise.landmark_corr
    scale = 1.0 + _ar1(rng, noise.landmark_scale_sigma, rho, (T, 1, 1)) if noise.landmark_scale_sigma > 0 else 1.0
    rel = rel * scale
    if noise.landmark_sigma_m > 0:
        rel = rel + _ar1(rng, noise.landmark_sigma_m, rho, rel.shape)
    return rel


def _rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(name.encode())])


def make_clip(
    name: str,
    seed: int = 0,
    layout: str = "halpe26",
    noise=None,
    camera: CameraSetup | None = None,
    max_frames: int | None = None,
    fps: float = CLIP_FPS,
) -> tuple[dict, dict]:
    """Synthetic detections of mocap clip `name` and its ground truth.

    noise: None (the default model), a preset name ("default", "none"), a dict of NoiseModel
    fields or a NoiseModel. max_frames: keep only the first frames (for quick runs).
    Returns (detections, gt): detections is a valid physmotion.detections/1 dict with intrinsics;
    gt holds numpy arrays:
      name, fps, image_size, camera (fx, fy, cx, cy), T_cam_world (4, 4),
      joint_names (J,) = skeleton result_joints, joints_cam / joints_world (T, J, 3) metres,
      point_names (P,), points_world / points_cam (T, P, 3) every body point,
      ground {"normal", "point"} in camera coordinates (normal up, away from the floor),
      ground_world {"normal": [0, 1, 0], "point": [0, 0, 0]},
      lowest_point_world / lowest_point_cam (T, 3): lowest point of the collision geometry,
      feet {point name: (T, 3) world} for shared/skeleton.json's foot_points,
      foot_points {"left": [...], "right": [...]} names, noise (the NoiseModel as a dict), seed.
    """
    sk = load_skeleton()
    nm = _resolve_noise(noise)
    setup = camera or CameraSetup()
    motion = load_motion(name, fps)
    T_total = motion.n_frames
    T = T_total if max_frames is None else max(2, min(int(max_frames), T_total))
    T_cw = place_camera(motion, setup)
    cam = setup.intrinsics()
    pts_w = np.asarray(motion.points_world[:T])
    pts_c = to_camera(pts_w, T_cw)
    names = motion.point_names

    if layout not in sk.layouts:
        raise ValueError(f"unknown layout {layout!r}; expected one of {sorted(sk.layouts)}")
    entries = sk.layouts[layout]
    idx = np.array([names.index(p) if p is not None and p in names else -1 for _, p in entries])
    used = idx >= 0
    kp_cam = np.zeros((T, len(entries), 3))
    kp_cam[:, used] = pts_c[:, idx[used]]
    rng = _rng(seed, name)
    kps = _noisy_keypoints(project(kp_cam, cam), rng, nm, setup.image_size)
    kps[:, ~used] = 0.0
    hip_c = 0.5 * (pts_c[:, names.index("l_hip")] + pts_c[:, names.index("r_hip")])
    lms = _noisy_landmarks(kp_cam, hip_c, rng, nm) if nm.landmarks else None
    if lms is not None:
        lms[:, ~used] = 0.0

    frames = []
    for t in range(T):
        fr = {"keypoints": np.round(kps[t], 3).tolist()}
        fr["world_landmarks"] = np.round(lms[t], 5).tolist() if lms is not None else None
        frames.append(fr)
    detections = {
        "schema": "physmotion.detections/1",
        "fps": float(fps),
        "image_size": list(setup.image_size),
        "layout": layout,
        "camera": cam,
        "frames": frames,
        "source": {
            "synthetic": name,
            "seed": int(seed),
            "noise": dataclasses.asdict(nm),
            "camera_setup": dataclasses.asdict(setup),
        },
    }

    jn = [n for n in sk.result_joints if n in names]
    jidx = [names.index(n) for n in jn]
    R, tvec = T_cw[:3, :3], T_cw[:3, 3]
    pelvis_w = pts_w[:, names.index("pelvis")]
    g_point_w = np.array([pelvis_w[:, 0].mean(), 0.0, pelvis_w[:, 2].mean()])
    low_w = np.asarray(motion.lowest_point_world[:T])
    gt = {
        "name": name,
        "fps": float(fps),
        "image_size": list(setup.image_size),
        "camera": cam,
        "T_cam_world": T_cw,
        "joint_names": jn,
        "joints_cam": pts_c[:, jidx],
        "joints_world": pts_w[:, jidx],
        "point_names": list(names),
        "points_world": pts_w,
        "points_cam": pts_c,
        "ground": {"normal": (R @ [0.0, 1.0, 0.0]).tolist(), "point": (R @ g_point_w + tvec).tolist()},
        "ground_world": {"normal": [0.0, 1.0, 0.0], "point": [0.0, 0.0, 0.0]},
        "lowest_point_world": low_w,
        "lowest_point_cam": to_camera(low_w, T_cw),
        "feet": {n: pts_w[:, names.index(n)] for side in sk.doc["foot_points"].values() for n in side if n in names},
        "foot_points": {k: list(v) for k, v in sk.doc["foot_points"].items()},
        "noise": dataclasses.asdict(nm),
        "seed": int(seed),
    }
    return detections, gt


def clip_names(spec: str | None) -> list[str]:
    """'walk,run' -> ['walk', 'run']; 'train' / 'heldout' / 'all' name the sets; None = train."""
    if spec is None or spec == "train":
        return list(TRAIN_CLIPS)
    if spec == "heldout":
        return list(HELDOUT_CLIPS)
    if spec == "all":
        return list(TRAIN_CLIPS) + list(HELDOUT_CLIPS)
    names = [s.strip() for s in spec.split(",") if s.strip()]
    known = set(available_clips())
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"unknown clips {bad}; expected names from {sorted(known)} (or train, heldout, all)")
    return names
