"""Where a benchmark run's velocity error sits: by frame within the window, and pelvis or limbs.

    .venv/bin/physmotion bench --clips train --budget default --save-results --out DIR [--seeds N]
    .venv/bin/python -m physmotion.bench.tools.vel_where DIR

DIR is a `physmotion bench --save-results` folder (one seed<S>/ folder per seed with `--seeds N`).
Two tables, over every clip (and seed):
- the velocity error of both tracks (mean over joints of |v - v_gt|, camera coordinates, frame pair
  (t, t+1)) by where t falls in its window: t - start of the last window starting at or before t. A seam
  problem shows as a larger error in the first rows;
- per clip, the velocity difference of track A from track B split into the pelvis's own (the whole body
  carried along) and the rest (each joint relative to the pelvis), for physics / ground truth, kinematic /
  ground truth and physics / kinematic.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from physmotion.bench.tools.saved_bench import saved_clips


def _joints(result: dict, gt: dict) -> tuple[dict, np.ndarray, int]:
    """({track: (T, J, 3) camera joints}, (T, J, 3) ground truth, pelvis index) on the joints both have."""
    names, gt_names = result["joint_names"], list(gt["joint_names"])
    common = [n for n in names if n in gt_names]
    ri, gi = [names.index(n) for n in common], [gt_names.index(n) for n in common]
    tracks = {t: np.asarray(result["tracks"][t]["joints_cam"], float)[:, ri] for t in ("physics", "kinematic")}
    T = min(min(len(p) for p in tracks.values()), len(gt["joints_cam"]))
    return {t: p[:T] for t, p in tracks.items()}, np.asarray(gt["joints_cam"], float)[:T][:, gi], common.index("pelvis")


def vel_diff(a: np.ndarray, b: np.ndarray, fps: float) -> np.ndarray:
    """(T - 1, J, 3) frame-to-frame velocity of joint tracks a (T, J, 3) less b's, m/s."""
    return (np.diff(a, axis=0) - np.diff(b, axis=0)) * fps


def split(a: np.ndarray, b: np.ndarray, fps: float, pelvis: int) -> tuple[float, float, float]:
    """Velocity difference of joint tracks a from b (T, J, 3): (all joints, the pelvis, pelvis-relative), m/s."""
    d = vel_diff(a, b, fps)
    return (
        float(np.linalg.norm(d, axis=-1).mean()),
        float(np.linalg.norm(d[:, pelvis], axis=-1).mean()),
        float(np.linalg.norm(d - d[:, pelvis : pelvis + 1], axis=-1).mean()),
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    args = ap.parse_args()
    by_pos = {"physics": {}, "kinematic": {}}
    print(
        "clip seed: velocity difference m/s, all joints (pelvis, pelvis-relative) — "
        "physics/GT | kinematic/GT | physics/kinematic"
    )
    for seed, clip, result, gt in saved_clips(args.folder):
        tracks, g, pelvis = _joints(result, gt)
        fps = result["fps"]
        starts = sorted(w["start"] for w in result["windows"])
        for t, p in tracks.items():
            err = np.linalg.norm(vel_diff(p, g, fps), axis=-1).mean(-1)
            for f, e in enumerate(err):
                pos = f - max((s for s in starts if s <= f), default=0)
                by_pos[t].setdefault(pos, []).append(float(e))
        cells = [
            split(tracks["physics"], g, fps, pelvis),
            split(tracks["kinematic"], g, fps, pelvis),
            split(tracks["physics"], tracks["kinematic"], fps, pelvis),
        ]
        print(f"{clip:10s} {seed}: " + " | ".join("%.3f (%.3f, %.3f)" % c for c in cells))
    print("\nframe in window: frame pairs, velocity error m/s physics / kinematic, ratio")
    for pos in sorted(by_pos["physics"]):
        p, k = np.mean(by_pos["physics"][pos]), np.mean(by_pos["kinematic"][pos])
        print(f"{pos:3d}: {len(by_pos['physics'][pos]):4d}  {p:.3f} / {k:.3f}  {p / k:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
