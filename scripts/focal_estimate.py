#!/usr/bin/env python3
"""Focal length from the detections (physmotion.kinematic.focal) against the truth, case by case.

Cases: the synthetic benchmark's training clips (physmotion.bench.synth.make_clip, seed 0, the noise
preset given by --noise; true intrinsics of the virtual camera) and the Pose2Sim lab sample's eight
view/person detection files (true focal from the lab's Qualisys calibration). Prints a table (case,
true f, prior f and its error, the estimate, its error, its 68 % interval, method, evidence) and the
median absolute errors. A second estimate is measured beside it and not used by the product: the
detector's 3d landmarks (metric, camera axes) against the 2d keypoints, profiled over f (perspective
makes the body's near parts larger; `estimate_focal_landmarks` below). Light: one process, numpy,
about half a minute.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/focal_estimate.py [--noise default|none|detector]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "backend"))

from physmotion.bench.synth import TRAIN_CLIPS, make_clip  # noqa: E402
from physmotion.bench.triangulate import read_qualisys  # noqa: E402
from physmotion.kinematic.focal import (  # noqa: E402
    BOOTSTRAP,
    MAX_REL_SD,
    MIN_SCORE,
    MIN_UPRIGHT_FRAMES,
    FocalEstimate,
    estimate_focal,
    prior_estimate,
    prior_focal,
)

SAMPLE = ROOT / "backend/data/samples/pose2sim_multiperson"


# --- the alternative measured: the detector's 3d landmarks against the 2d keypoints -----------

PROFILE_SPAN = (0.25, 4.0)
"""Focal lengths tried by `landmark_profile`, as factors of the prior."""
PROFILE_STEPS = 49
MAX_PROFILE_FRAMES = 150


def landmark_profile(kps: np.ndarray, world: np.ndarray, image_size, fs: np.ndarray) -> np.ndarray:
    """(T, K, 3) keypoints, (T, K, 3) hip-centred 3d landmarks (camera axes, metres; all 0 where absent),
    focal lengths fs (F,) -> (N, F) each usable frame's mean squared reprojection error (px^2) with its
    best translation at each f.

    Why it can say anything about f: the landmarks are metric and in camera axes, so the only unknown per
    frame is the translation t; a far (long-focus) camera sees the body in weak perspective, a near one
    sees the body's near parts larger. The 3d scale cancels (f (kX + kt) / (kZ + kt_z))."""
    p = np.array([image_size[0] / 2.0, image_size[1] / 2.0])
    ok = (kps[..., 2] >= MIN_SCORE) & (np.abs(world).sum(-1) > 0)
    rows = np.flatnonzero(ok.sum(1) >= 8)
    if len(rows) > MAX_PROFILE_FRAMES:
        rows = rows[np.linspace(0, len(rows) - 1, MAX_PROFILE_FRAMES).astype(int)]
    out = np.full((len(rows), len(fs)), np.nan)
    for i, t in enumerate(rows):
        m = ok[t]
        xy, X = kps[t, m, :2] - p, world[t, m]
        out[i] = [_reprojection(xy, X, float(f)) for f in fs]
    return out


def _reprojection(xy: np.ndarray, X: np.ndarray, f: float, steps: int = 4) -> float:
    """Mean squared pixel error of points X (camera axes) + the best t for focal f; t from the linear
    (algebraic) solution, refined by Gauss-Newton on the pixel error."""
    n = len(xy)
    A = np.zeros((2 * n, 3))
    A[:n, 0], A[:n, 2] = f, -xy[:, 0]
    A[n:, 1], A[n:, 2] = f, -xy[:, 1]
    b = np.concatenate([xy[:, 0] * X[:, 2] - f * X[:, 0], xy[:, 1] * X[:, 2] - f * X[:, 1]])
    t = np.linalg.lstsq(A, b, rcond=None)[0]
    r = np.zeros(2 * n)
    for k in range(steps + 1):
        P = X + t
        z = np.maximum(P[:, 2], 1e-3)
        r = np.concatenate([f * P[:, 0] / z - xy[:, 0], f * P[:, 1] / z - xy[:, 1]])
        if k == steps:
            break
        J = np.zeros((2 * n, 3))
        J[:n, 0], J[:n, 2] = f / z, -f * P[:, 0] / z**2
        J[n:, 1], J[n:, 2] = f / z, -f * P[:, 1] / z**2
        t = t - np.linalg.lstsq(J, r, rcond=None)[0]
    return float(np.mean(r**2))


def profile_minimum(cost: np.ndarray, fs: np.ndarray) -> float:
    """The f minimising the summed cost (F,), parabola-refined in log f; nan at the ends of the range."""
    i = int(np.nanargmin(cost))
    if i == 0 or i == len(fs) - 1:
        return math.nan
    lf = np.log(fs[i - 1 : i + 2])
    c = cost[i - 1 : i + 2]
    den = c[0] - 2 * c[1] + c[2]
    shift = 0.5 * (c[0] - c[2]) / den if den > 0 else 0.0
    return float(np.exp(lf[1] + shift * (lf[2] - lf[1])))


def estimate_focal_landmarks(kps: np.ndarray, world: np.ndarray, image_size, fps: float = 30.0) -> FocalEstimate:
    """Focal length from the 3d landmarks' perspective (`landmark_profile`), block-bootstrapped."""
    W, H = float(image_size[0]), float(image_size[1])
    fp = prior_focal(W, H)
    fs = fp * np.exp(np.linspace(math.log(PROFILE_SPAN[0]), math.log(PROFILE_SPAN[1]), PROFILE_STEPS))
    C = landmark_profile(kps, world, (W, H), fs)
    ev: dict = {"landmark_frames": int(len(C))}
    if len(C) < MIN_UPRIGHT_FRAMES:
        return prior_estimate(W, H, f"{len(C)} frames with 3d landmarks; {MIN_UPRIGHT_FRAMES} needed", ev)
    f = profile_minimum(C.sum(0), fs)
    block = max(1, int(round(0.25 * fps * len(C) / max(1, kps.shape[0]))))
    rng = np.random.default_rng(0)
    starts = np.arange(0, len(C), block)
    samples = np.array(
        [
            profile_minimum(
                C[np.concatenate([np.arange(s, min(s + block, len(C))) for s in rng.choice(starts, len(starts))])].sum(
                    0
                ),
                fs,
            )
            for _ in range(BOOTSTRAP)
        ]
    )
    ok = np.isfinite(samples)
    if not np.isfinite(f) or ok.mean() < 0.8:
        return prior_estimate(W, H, "the reprojection is best at the end of the range tried (weak perspective)", ev)
    lo, hi = (float(x) for x in np.percentile(samples[ok], [16, 84]))
    sd = 0.5 * (hi - lo)
    ev.update(estimate_fx=round(f, 1), estimate_sd=round(sd, 1))
    if sd > MAX_REL_SD * f:
        return prior_estimate(W, H, f"weak evidence: {f:.0f} +- {sd:.0f} px (over {100 * MAX_REL_SD:.0f} %)", ev)
    return FocalEstimate(f, sd, (lo, hi), "landmark-perspective", "", ev)


def cases(noise: str):
    """(name, detections document, true fx) for every case."""
    for clip in TRAIN_CLIPS:
        doc, gt = make_clip(clip, seed=0, noise=noise)
        yield f"synth/{clip}", doc, float(gt["camera"]["fx"])
    cams = read_qualisys(SAMPLE / "Calib.qca.txt")
    for path in sorted((SAMPLE / "detections").glob("*.detections.json")):
        doc = json.loads(path.read_text())
        cam = path.name.split("_")[0]
        yield f"pose2sim/{path.name.split('.')[0]}", doc, float(cams[cam].K[0, 0])


def tiled_walk(cycles: int, camera_h: float, azimuth_deg: float, noise: str, f: float = 1000.0):
    """(keypoints (T, K, 3) halpe26, image size) of the DeepMimic walk repeated `cycles` times along its
    own stride (a straight walk of cycles x 1.2 m), seen from `camera_h` m up and 7 m away at
    `azimuth_deg` from the walking direction, looking at 0.9 m above the path's middle; focal f px."""
    from physmotion.bench.mocap import load_motion
    from physmotion.bench.synth import NOISE_PRESETS, _noisy_keypoints, look_at, project, to_camera
    from physmotion.body.skeleton import load_skeleton

    m = load_motion("walk")
    P, names = np.asarray(m.points_world), m.point_names
    pelvis = P[:, names.index("pelvis")]
    step = pelvis[-1] - pelvis[0]
    step[1] = 0.0
    pts = np.concatenate([P[:-1] + k * step for k in range(cycles)], 0)
    d = step / np.linalg.norm(step)
    a = math.radians(azimuth_deg)
    target = pts[:, names.index("pelvis")].mean(0)
    eye = target + 7.0 * (math.cos(a) * d + math.sin(a) * np.array([-d[2], 0.0, d[0]]))
    eye[1], target[1] = camera_h, 0.9
    R = look_at(eye, target)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ eye
    entries = load_skeleton().layouts["halpe26"]
    idx = np.array([names.index(q) if q in names else -1 for _, q in entries])
    kc = np.zeros((len(pts), len(entries), 3))
    kc[:, idx >= 0] = to_camera(pts, T)[:, idx[idx >= 0]]
    size = (1280, 720)
    uv = project(kc, {"fx": f, "fy": f, "cx": size[0] / 2, "cy": size[1] / 2})
    kps = _noisy_keypoints(uv, np.random.default_rng(0), NOISE_PRESETS[noise], size)
    kps[:, idx < 0] = 0.0
    return kps, size


def walking_checks(noise: str) -> None:
    """The estimate on a longer walk than the benchmark clips, with a tilted camera (not among the 14)."""
    from physmotion.kinematic.focal import estimate_focal_arrays

    print(f"\nDeepMimic walk x4 (4.8 m, 148 frames), f = 1000 px, noise {noise!r}:")
    for h, az in ((3.0, 45.0), (4.0, 45.0), (4.0, 20.0), (3.0, 90.0)):
        kps, size = tiled_walk(4, h, az, noise)
        e = estimate_focal_arrays(kps, "halpe26", size, 30.0)
        print(
            f"  camera {h} m up, {az:.0f} deg from the walk, tilt {e.evidence.get('tilt_deg', '-')} deg: "
            f"{e.fx:5.0f} px ({_err(e.fx, 1000.0):+5.1f} %) +- {e.sd:.0f}, {e.method} {e.reason}"
        )


def landmark_arrays(doc: dict) -> tuple[np.ndarray, np.ndarray]:
    """(T, K, 3) keypoints and (T, K, 3) 3d landmarks (zeros where a frame has none) of a document."""
    kps = np.array([fr["keypoints"] for fr in doc["frames"]], dtype=float)
    world = np.zeros_like(kps)
    for t, fr in enumerate(doc["frames"]):
        if fr.get("world_landmarks") is not None:
            world[t] = np.asarray(fr["world_landmarks"], dtype=float)
    return kps, world


def _err(f: float, f_true: float) -> float:
    return 100.0 * (f - f_true) / f_true


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--noise", default="default", help="synthetic noise preset (default, none, detector)")
    args = ap.parse_args(argv)
    rows = []
    print(
        f"{'case':22s} {'true':>6s} {'prior':>6s} {'err%':>6s} {'estimate':>8s} {'err%':>6s} {'68% interval':>12s}"
        f" {'method':>24s} | {'landmarks':>9s} {'err%':>6s} {'raw':>11s} | evidence / reason"
    )
    for name, doc, f_true in cases(args.noise):
        W, H = doc["image_size"]
        fp = prior_focal(W, H)
        e = estimate_focal(doc)
        kps, world = landmark_arrays(doc)
        b = estimate_focal_landmarks(kps, world, (W, H), float(doc["fps"]))
        rows.append((_err(fp, f_true), _err(e.fx, f_true), _err(b.fx, f_true)))
        ev = e.evidence
        info = f"upright {ev.get('upright_frames')}/{ev.get('frames')}"
        if "estimate_fx" in ev:
            info += f", raw {ev['estimate_fx']:.0f}+-{ev['estimate_sd']:.0f}"
        if "tilt_deg" in ev:
            info += f", tilt {ev['tilt_deg']} deg"
        if e.reason:
            info += f"; {e.reason}"
        braw = (
            f"{b.evidence['estimate_fx']:.0f}+-{b.evidence['estimate_sd']:.0f}" if "estimate_fx" in b.evidence else "-"
        )
        print(
            f"{name:22s} {f_true:6.0f} {fp:6.0f} {rows[-1][0]:+6.1f} {e.fx:8.0f} {rows[-1][1]:+6.1f}"
            f" {e.interval[0]:5.0f}-{e.interval[1]:<6.0f} {e.method:>24s}"
            f" | {b.fx:9.0f} {rows[-1][2]:+6.1f} {braw:>11s} | {info}"
        )
    a = np.abs(np.array(rows))
    n_s = len(TRAIN_CLIPS)
    for label, sl in (("all 14", slice(None)), ("synthetic", slice(0, n_s)), ("pose2sim", slice(n_s, None))):
        m = np.median(a[sl], axis=0)
        print(
            f"median |error| {label:10s}: prior {m[0]:5.1f} %   estimate {m[1]:5.1f} %   "
            f"landmark perspective (not used) {m[2]:5.1f} %"
        )
    walking_checks(args.noise)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
