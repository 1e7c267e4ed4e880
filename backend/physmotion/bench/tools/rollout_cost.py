"""Cost of one scored rollout under several physics configurations, measured side by side.

    .venv/bin/python -m physmotion.bench.tools.rollout_cost '{"weights": {"joint_vel": 0}}' '{}' [--clip walk]
        [--rounds 10] [--batch 20] [--cache DIR]

The clip's first window (benchmark clip, seed 0, kinematic stage from --cache) is set up once per
configuration (JSON overrides of OptimizeConfig, 'weights' a dict of LossWeights) on its own
Evaluator; then the configurations take turns, `rounds` times, each scoring the same `batch` random
target offsets (the same for every configuration). Interleaving keeps a shared, noisy machine's
drift out of the ratios; repeat the first configuration at the end to see the noise left. Prints
per configuration the median ms per rollout, its ratio to the first configuration, and the rollout
overhead and bare step cost (rollout.measure_rollout_overhead) at the end.
"""

import argparse
import json
import sys
import time

import numpy as np

from physmotion.bench.synth import make_clip
from physmotion.bench.tools import kinematic_cache
from physmotion.physics.optimize import config_for_budget, control_base, initial_state, window_context
from physmotion.physics.rollout import Evaluator, measure_rollout_overhead


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("configs", nargs="+", help="JSON overrides of OptimizeConfig, one per configuration")
    ap.add_argument("--clip", default="walk")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--batch", type=int, default=20)
    ap.add_argument("--cache", default=None)
    args = ap.parse_args()
    det, _ = make_clip(args.clip, seed=0, max_frames=40)
    rec = kinematic_cache.reconstruction(det, None, {}, args.cache)
    prob = rec.prob
    offsets = np.random.default_rng(0).standard_normal((args.batch, 1000))
    setups = []
    for text in args.configs:
        cfg = config_for_budget("fast", **json.loads(text))
        prob.control_base = control_base(prob, cfg)
        dt = rec.dt_s(cfg)
        s0 = initial_state(prob, 0)
        ctx = window_context(
            prob, cfg, 0, 0, cfg.at_fps(prob.fps).window_frames, s0, np.repeat(prob.joints[:1], 2, 0), True
        )
        ev = Evaluator(prob.body, rec.scene, dt, cfg.solver_iterations)
        ev.set_context(ctx)
        x = cfg.sigma0 * offsets[:, : ctx.n_params]  # the same offsets for every configuration
        ev.evaluate(x[:2])  # warm up
        setups.append((text, cfg, dt, ctx, ev, x, []))
    for _ in range(args.rounds):
        for _, _, _, _, ev, x, times in setups:
            a = time.perf_counter()
            ev.evaluate(x)
            times.append((time.perf_counter() - a) / len(x))
    base = np.median(setups[0][6])
    for text, cfg, dt, ctx, ev, _x, times in setups:
        m = np.median(times)
        over = measure_rollout_overhead(prob.body, rec.scene, dt, ctx, cfg.solver_iterations)
        print(
            f"{text:50s} {1000 * m:7.2f} ms a rollout  x{m / base:.3f}  overhead {over['rollout_overhead']:.3f}  "
            f"step {over['step_us']:.0f} us",
            flush=True,
        )
        ev.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
