"""Mini benchmark for engine changes: the first N frames of the training clips, one physics
configuration given as JSON overrides of `config_for_budget`, scored like `physmotion bench`.

    .venv/bin/python -m physmotion.bench.tools.mini '{"weights": {"skate": 10}}' [--budget fast] [--frames 40]
        [--clips walk,run,...] [--seed 0] [--noise detector] [--kinematic '{"ground_roll_prior": 0}'] [--known-ground]
        [--cache DIR] [--body '{"inertia_floor_kgm2": 0}'] [--scene '{"ground": {"spinning_friction": 0.05}}']
        [--save DIR]

--cache keeps each clip's kinematic stage (pickled, keyed by the detections, ground and kinematic
settings) so that comparing physics settings does not redo it. --save writes each clip's detections and
result there (<clip>.detections.json, <clip>.result.json), as `physmotion bench --save-results` does.

Prints one line per clip and the mean of the physics and kinematic tracks (MPJPE-G, velocity
error, foot skate, jitter, re-anchorings). The physics is chaotic: compare with several --seed
values before trusting a difference (docs/design/engine.md).
"""

import argparse
import json
import sys

import numpy as np

from physmotion.bench.suite import run_clip
from physmotion.bench.synth import TRAIN_CLIPS
from physmotion.bench.tools import kinematic_cache
from physmotion.kinematic.fit import KinematicConfig
from physmotion.physics.optimize import config_for_budget
from physmotion.reconstruct import reconstruct

KEYS = ("mpjpe_g_mm", "mpjpe_pa_mm", "vel_err_m_s", "foot_skate_pct", "jitter_ratio", "float_pct")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "overrides", nargs="?", default="{}", help="JSON: OptimizeConfig fields; 'weights' a dict of LossWeights"
    )
    ap.add_argument("--budget", default="fast")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--clips", default=",".join(TRAIN_CLIPS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", default="default", help="noise preset of the synthetic detections (synth.NOISE_PRESETS)")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--kinematic", default="{}", help="JSON: KinematicConfig fields")
    ap.add_argument("--known-ground", action="store_true")
    ap.add_argument("--cache", default=None, help="directory to keep the kinematic stage in between runs")
    ap.add_argument("--body", default="{}", help="JSON: Body fields to set (inertia_floor_kgm2)")
    ap.add_argument("--scene", default=None, help="JSON: a physmotion.scene/1 document (without its schema key)")
    ap.add_argument("--save", default=None, help="directory to write each clip's detections and result to")
    args = ap.parse_args()
    over = json.loads(args.overrides)
    cfg = config_for_budget(args.budget, seed=args.seed, **over)
    kin = KinematicConfig(**json.loads(args.kinematic))

    def run(det, budget, workers, ground, seed):
        if not args.cache and args.body == "{}" and not args.scene:
            return reconstruct(
                det, budget=budget, workers=workers, ground=ground, seed=seed, optimize=cfg, kinematic=kin
            )
        rec = kinematic_cache.reconstruction(det, ground, json.loads(args.kinematic), args.cache)
        kinematic_cache.set_body(rec, json.loads(args.body))
        if args.scene:
            rec.set_scene({"schema": "physmotion.scene/1", **json.loads(args.scene)})
        return rec.result(cfg, rec.optimize(cfg, workers=workers), budget=budget)

    rows = []
    for name in args.clips.split(","):
        r = run_clip(
            name,
            args.budget,
            args.workers,
            args.seed,
            noise=args.noise,
            max_frames=args.frames,
            known_ground=args.known_ground,
            reconstruct=run,
            save_dir=args.save,
        )
        if r["error"]:
            print(f"{name}: FAILED {r['error']}", flush=True)
            continue
        rows.append(r)
        print(
            name,
            f"re-anchored {len(r['reanchors'])}",
            json.dumps({t: {k: round(r["tracks"][t][k], 3) for k in KEYS} for t in ("kinematic", "physics")}),
            flush=True,
        )
    for t in ("physics", "kinematic"):
        mean = {k: round(float(np.nanmean([r["tracks"][t][k] for r in rows])), 3) for k in KEYS}
        print(
            f"MEAN {t}",
            json.dumps(mean),
            f"re-anchored {sum(len(r['reanchors']) for r in rows)}" if t == "physics" else "",
        )
    return 0 if len(rows) == len(args.clips.split(",")) else 1


if __name__ == "__main__":
    sys.exit(main())
