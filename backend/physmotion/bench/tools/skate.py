"""Where the physics track's foot skate comes from: every slide the benchmark counts, listed.

    .venv/bin/python -m physmotion.bench.tools.skate walk ['{"independent_windows": true}'] [--frames 40]
        [--budget fast] [--seed 0] [--scene '{"ground": {"spinning_friction": 0.05}}'] [--cache DIR]

Reconstructs the first N frames of one benchmark clip (OptimizeConfig overrides as JSON) and, for
each frame pair where a ground-truth heel or toe is planted and the result's matching point
(ankle for the heel, as the benchmark matches them) moves more than 2 cm horizontally, prints the
slide, the point's height, the truth's height and which links of that foot touch the ground then.
Last, the benchmark's skate % of both tracks twice: as the benchmark scores it (the result's ankle
joint stands in for the heel, the result format has no heel point) and with the heel point itself
(by forward kinematics of the track's root and joint rotations): how much the stand-in costs.
"""

import argparse
import json
import sys

import numpy as np

from physmotion.bench.metrics import foot_skate, planted_and_slid
from physmotion.bench.synth import make_clip
from physmotion.bench.tools import kinematic_cache
from physmotion.body.rotation import quat_to_matrix, rotvec_to_matrix
from physmotion.physics.optimize import config_for_budget


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("clip")
    ap.add_argument("overrides", nargs="?", default="{}", help="JSON: OptimizeConfig fields")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--budget", default="fast")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--scene", default=None, help="JSON: a physmotion.scene/1 document (without its schema key)")
    ap.add_argument("--cache", default=None, help="directory to keep the kinematic stage in between runs")
    args = ap.parse_args()
    det, gt = make_clip(args.clip, seed=args.seed, max_frames=args.frames)
    rec = kinematic_cache.reconstruction(det, None, {}, args.cache)
    if args.scene:
        rec.set_scene({"schema": "physmotion.scene/1", **json.loads(args.scene)})
    cfg = config_for_budget(args.budget, seed=args.seed, **json.loads(args.overrides))
    res = rec.result(cfg, rec.optimize(cfg, workers=args.workers))
    track, names = res["tracks"]["physics"], res["joint_names"]
    frames, world, contacts = np.array(track["frames"]), np.array(track["joints_world"]), track["contacts"]
    n_planted = n_slid = 0
    for prefix in ("l_", "r_"):
        for part, joint in (("heel", "ankle"), ("toe", "toe")):
            g = np.array(gt["feet"][prefix + part])[frames]
            r = world[:, names.index(prefix + joint)]
            planted, slid = planted_and_slid(g[:-1], g[1:], r[:-1], r[1:])
            n_planted += int(planted.sum())
            n_slid += int(slid.sum())
            for i in np.flatnonzero(slid):
                d = np.linalg.norm((r[i + 1] - r[i])[[0, 2]])
                touch = sorted({c["body"] for c in contacts[i + 1] if c["body"].startswith(prefix)})
                print(
                    f"{prefix}{part} frame {frames[i + 1]}: slid {100 * d:.1f} cm, height {100 * r[i + 1][1]:.1f} cm, "
                    f"truth's {100 * g[i + 1][1]:.1f} cm, on the ground: {', '.join(touch) or 'nothing'}"
                )
    print(f"{n_slid} of {n_planted} planted point-frames slid (the benchmark counts per foot, either point)")
    sk, shape = rec.body.skeleton, rec.body.shape
    for name, tr in res["tracks"].items():
        fr = np.arange(len(tr["joints_world"])) if tr.get("frames") is None else np.array(tr["frames"])
        R, p = sk.fk(
            shape,
            np.array(tr["root_pos_world"]),
            quat_to_matrix(np.array(tr["root_quat_world"])),
            rotvec_to_matrix(np.array(tr["joint_rotvecs"])),
        )
        pts, jw = sk.points(shape, R, p), np.array(tr["joints_world"])
        gt_feet = {
            side: [np.array(gt["feet"][pre + "heel"])[fr], np.array(gt["feet"][pre + "toe"])[fr]]
            for side, pre in (("left", "l_"), ("right", "r_"))
        }
        as_scored = {
            side: [jw[:, names.index(pre + "ankle")], jw[:, names.index(pre + "toe")]]
            for side, pre in (("left", "l_"), ("right", "r_"))
        }
        heel = {
            side: [pts[:, sk.point_names.index(pre + "heel")], jw[:, names.index(pre + "toe")]]
            for side, pre in (("left", "l_"), ("right", "r_"))
        }
        print(
            f"{name}: skate {foot_skate(gt_feet, as_scored, fr)[0]:.1f} % as scored (ankle for the heel), "
            f"{foot_skate(gt_feet, heel, fr)[0]:.1f} % with the heel point"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
