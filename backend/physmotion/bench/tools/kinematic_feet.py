"""The kinematic stage alone, per clip, with how much its planted feet move.

    .venv/bin/python -m physmotion.bench.tools.kinematic_feet ['{"variant": "SO+GT"}'] [--clips walk,run] [--frames N]
        [--noise detector] [--seed 0]

Fits each benchmark clip's detections (KinematicConfig overrides as JSON; seed and noise preset as given)
and prints MPJPE-G, MPJPE-PA, velocity error and foot skate as the benchmark scores them, plus the
mean frame-to-frame motion of the track's ankles over the frames where the truth has that heel
planted (mm a frame; the truth's own ankle moves too, when the foot turns about a planted heel),
the contact term's locked foot-point frames and the fit's wall time. Last line: means.
"""

import argparse
import json
import sys
import time

import numpy as np

from physmotion.bench.metrics import planted_motion, score_track
from physmotion.bench.synth import TRAIN_CLIPS, make_clip
from physmotion.kinematic.fit import KinematicConfig, fit_kinematic


def ankle_motion_mm(joints_cam: np.ndarray, names: list, truth: dict) -> float:
    """Mean motion of both ankles over the truth's planted heel frames, mm a frame."""
    T = len(joints_cam)
    return 1000.0 * float(
        np.concatenate(
            [
                planted_motion(np.asarray(truth["feet"][f"{s}_heel"])[:T], joints_cam[:, names.index(f"{s}_ankle")])
                for s in "lr"
            ]
        ).mean()
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("overrides", nargs="?", default="{}", help="JSON: KinematicConfig fields")
    ap.add_argument("--clips", default=",".join(TRAIN_CLIPS))
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--noise", default="default", help="noise preset of the synthetic detections (synth.NOISE_PRESETS)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cfg = KinematicConfig(**json.loads(args.overrides))
    rows = []
    for name in args.clips.split(","):
        det, gt = make_clip(name, seed=args.seed, noise=args.noise, max_frames=args.frames)
        t0 = time.perf_counter()
        kin = fit_kinematic(det, cfg)
        wall = time.perf_counter() - t0
        m = score_track(
            {"joints_cam": kin.joints_cam, "joints_world": kin.joints_world},
            gt,
            det["camera"],
            det["fps"],
            kin.joint_names,
        )
        gt_names = list(gt["joint_names"])
        truth_motion = ankle_motion_mm(np.asarray(gt["joints_cam"]), gt_names, gt)
        row = [
            m["mpjpe_g_mm"],
            m["mpjpe_pa_mm"],
            m["vel_err_m_s"],
            m["foot_skate_pct"],
            ankle_motion_mm(kin.joints_cam, kin.joint_names, gt),
            truth_motion,
        ]
        rows.append(row)
        print(
            f"{name:10s} MPJPE-G {row[0]:.1f} mm, PA {row[1]:.1f}, vel {row[2]:.3f} m/s, skate {row[3]:.1f} %, "
            f"planted ankle {row[4]:.1f} mm/frame (truth {row[5]:.1f}), "
            f"locked {kin.info.get('locked_foot_points', 0)}, "
            f"{wall:.1f} s",
            flush=True,
        )
    mean = np.mean(rows, 0)
    print(
        f"MEAN       MPJPE-G {mean[0]:.1f} mm, PA {mean[1]:.1f}, vel {mean[2]:.3f} m/s, skate {mean[3]:.1f} %, "
        f"planted ankle {mean[4]:.1f} mm/frame (truth {mean[5]:.1f})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
