"""Open-loop tracking: how fast the simulated body leaves the kinematic track with no optimization.

    .venv/bin/python -m physmotion.bench.tools.open_loop ['{"solver_iterations": 30}' ...] [--clips walk,run]
        [--frames 40] [--noise none] [--known-ground] [--no-gravity] [--no-ground] [--cache DIR]
        [--body '{"inertia_floor_kgm2": 0}']

Each clip's kinematic track (first N frames of the benchmark clip) drives the motors as one window
of zero target offsets, from the kinematic state at frame 0, re-anchoring off. Per configuration
(JSON overrides of OptimizeConfig; several give several columns) it prints the COM distance and the
pelvis angle from the kinematic track at frames 4, 10, 20 and 30, and the mean joint error against
the targets over the first 10 frames (simulated joints; and the joint that is worst on average), the mean
rotation acceleration of the simulated joints over all frames (and its ratio to the kinematic track's), the COM
height error at frame 6 (sag) and the cost of a bare physics step. --noise none with --known-ground takes
estimation errors away (what is left is the physics); --no-gravity / --no-ground take the world's forces away.
"""

import argparse
import json
import sys

import numpy as np

from physmotion.bench.budget import open_loop, open_loop_config
from physmotion.bench.synth import TRAIN_CLIPS, make_clip
from physmotion.bench.tools import kinematic_cache
from physmotion.body.rotation import matrix_to_rotvec, quat_angle, quat_to_matrix
from physmotion.physics.optimize import _state_com, initial_state, tracking_error, window_context
from physmotion.physics.rollout import measure_rollout_overhead

AT = (4, 10, 20, 30)


def _rotation_acceleration(q: np.ndarray, fps: float) -> np.ndarray:
    """(T, J, 4) joint quaternions -> (T - 2, J) rotation acceleration, rad/s² (second difference of rotation
    vectors)."""
    rv = matrix_to_rotvec(quat_to_matrix(q))
    return np.linalg.norm(rv[2:] - 2 * rv[1:-1] + rv[:-2], axis=-1) * fps**2


def run(rec, over: dict, scene: dict) -> str:
    T = rec.prob.T
    cfg = open_loop_config(T, over)
    r = open_loop(rec, cfg, scene)
    cells = []
    for f in AT:
        if f < T:
            com, root = tracking_error(rec.prob, r.states[f - 1], f)
            cells.append(f"{f}: {100 * com:.0f} cm {root:.0f}°")
    n = min(10, len(r.states))
    err = np.degrees(2 * quat_angle(r.joint_quat[:n], rec.prob.joint_quat[1 : n + 1]))  # (n, J)
    moving = np.flatnonzero(~rec.body.skeleton.joint_fixed)  # the toes are locked in the simulation
    worst = int(moving[np.argmax(err.mean(0)[moving])])
    sag = 100 * (_state_com(rec.prob, r.states[5]) - rec.prob.com[6])[1]
    acc = _rotation_acceleration(np.concatenate([rec.prob.joint_quat[:1], r.joint_quat]), rec.prob.fps)[
        :, moving
    ].mean()
    acc_kin = _rotation_acceleration(rec.prob.joint_quat[: len(r.joint_quat) + 1], rec.prob.fps)[:, moving].mean()
    s0 = initial_state(rec.prob, 0)
    ctx = window_context(rec.prob, cfg, 0, 0, min(T, 16), s0, np.stack([rec.prob.joints[0]] * 2))
    step = measure_rollout_overhead(rec.body, scene, rec.dt_s(cfg), ctx, cfg.solver_iterations)["step_us"]
    return (
        " ".join(cells) + f" | joints {err[:, moving].mean():.1f}°, worst {rec.body.skeleton.joint_names[worst]} "
        f"{err.mean(0)[worst]:.1f}° | joint acc {acc:.0f} rad/s² ({acc / acc_kin:.2f}× kin) | "
        f"COM height at 6: {sag:+.1f} cm | step {step:.0f} µs"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("overrides", nargs="*", default=["{}"], help="JSON: OptimizeConfig fields, one per column")
    ap.add_argument("--clips", default=",".join(TRAIN_CLIPS))
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--noise", default="default")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--known-ground", action="store_true")
    ap.add_argument("--no-gravity", action="store_true")
    ap.add_argument("--no-ground", action="store_true", help="the floor 5 m below: free flight")
    ap.add_argument("--cache", default=None, help="directory to keep the kinematic stage in between runs")
    ap.add_argument("--body", default="{}", help="JSON: Body fields to set (inertia_floor_kgm2)")
    args = ap.parse_args()
    overs = [json.loads(o) for o in args.overrides or ["{}"]]
    for name in args.clips.split(","):
        det, gt = make_clip(name, seed=args.seed, noise=args.noise, max_frames=args.frames)
        rec = kinematic_cache.reconstruction(det, gt["ground"] if args.known_ground else None, {}, args.cache)
        kinematic_cache.set_body(rec, json.loads(args.body))
        scene = dict(rec.scene)
        if args.no_gravity:
            scene["gravity_mps2"] = 0.0
        if args.no_ground:
            scene["ground"] = {**scene["ground"], "height_m": -5.0}
        print(f"{name:10s}", " || ".join(run(rec, o, scene) for o in overs), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
