"""What a run's velocity error is made of: camera axis (image plane or depth) and frequency (slow drift or fast wobble).

    .venv/bin/python -m physmotion.bench.tools.mini '{}' --budget default --save DIR [--seed S]
        [--noise none --known-ground]
    .venv/bin/python -m physmotion.bench.tools.vel_parts DIR [--seed S] [--noise none] [--frames 40]

DIR holds <clip>.result.json files (mini --save, or one seed's folder of `physmotion bench --save-results`);
the ground truth is made again from the clip name, seed, noise preset and frame count given (they must be the run's).
Per clip and track (kinematic, physics) against the ground truth, the velocity error (metrics.velocity_error:
mean over frame pairs and joints of |v - v_gt|, camera coordinates) and
- by axis: the mean |dv| along camera x, y (the image plane) and z (depth);
- by frequency: the track's position error p - p_gt split into a slow part (a Savitzky-Golay fit over `--window`
  frames, quadratic) and the fast rest, and the velocity error each part alone would give. A track that wobbles
  about the truth has a large fast part; one that drifts off and back, a large slow part.
The last rows are the means over the clips.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.signal import savgol_filter

from physmotion.bench.synth import TRAIN_CLIPS, make_clip
from physmotion.bench.tools.vel_where import _joints as joints_against_truth


def _vel(d: np.ndarray, fps: float) -> np.ndarray:
    """(T, J, 3) position error -> (T - 1, J, 3) its frame-to-frame velocity, m/s."""
    return np.diff(d, axis=0) * fps


def parts(track: np.ndarray, gt: np.ndarray, fps: float, window: int) -> dict:
    """Velocity error of track (T, J, 3) against gt: all, per camera axis, slow and fast parts, m/s."""
    d = track - gt
    v = _vel(d, fps)
    slow = savgol_filter(d, window, 2, axis=0, mode="interp") if len(d) >= window else d
    return {
        "all": float(np.linalg.norm(v, axis=-1).mean()),
        "x": float(np.abs(v[..., 0]).mean()),
        "y": float(np.abs(v[..., 1]).mean()),
        "z": float(np.abs(v[..., 2]).mean()),
        "slow": float(np.linalg.norm(_vel(slow, fps), axis=-1).mean()),
        "fast": float(np.linalg.norm(_vel(d - slow, fps), axis=-1).mean()),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", default="default")
    ap.add_argument("--frames", type=int, default=40, help="the run's frame count per clip (0: whole clips)")
    ap.add_argument("--clips", default=",".join(TRAIN_CLIPS))
    ap.add_argument("--window", type=int, default=9, help="frames of the slow part's Savitzky-Golay fit (odd)")
    args = ap.parse_args()
    rows = {"kinematic": [], "physics": []}
    keys = ("all", "x", "y", "z", "slow", "fast")
    print("clip       track      " + "  ".join(f"{k:>5s}" for k in keys) + "   (m/s)")
    for clip in args.clips.split(","):
        path = args.folder / f"{clip}.result.json"
        if not path.exists():
            print(f"{path} is missing", file=sys.stderr)
            return 2
        result = json.loads(path.read_text())
        _, gt = make_clip(clip, seed=args.seed, noise=args.noise, max_frames=args.frames or None)
        tracks, g, _ = joints_against_truth(result, gt)
        for t in rows:
            r = parts(tracks[t], g, float(result["fps"]), args.window)
            rows[t].append(r)
            print(f"{clip:10s} {t:10s} " + "  ".join(f"{r[k]:5.3f}" for k in keys))
    for t, rs in rows.items():
        print(f"{'MEAN':10s} {t:10s} " + "  ".join(f"{np.mean([r[k] for r in rs]):5.3f}" for k in keys))
    return 0


if __name__ == "__main__":
    sys.exit(main())
