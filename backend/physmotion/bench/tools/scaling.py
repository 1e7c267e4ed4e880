"""Scaling benchmark: rollouts per second of the local process pool and of Ray actors, against
the number of workers, on the same machine and the same problem (a standing body waving an arm,
the `fast` budget's windows). Prints a markdown table.

    .venv/bin/python -m physmotion.bench.tools.scaling [--workers 1 2] [--frames 31] [--iterations 10] [--repeats 2]

Per configuration: one full physics stage (optimize_windows) over the clip; `rollouts/s` counts
CMA-ES samples over the time spent inside `executor.evaluate` (one call = one batch = one
generation), `wall s / video s` is the stage's wall time over the clip's duration, `start s`
the executor's start-up (processes or actors, plus Ray itself for the first Ray run).
Configurations are interleaved and repeated; the best repeat is reported (this is a shared
machine). All configurations must give the same loss histories (checked).
Ray runs on a local Ray started here (no dashboard, no usage stats) unless RAY_ADDRESS is set.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
TESTS = Path(__file__).resolve().parents[3] / "tests"  # backend/tests: the problem is the tests' standing body


class Timed:
    """Delegates to an executor; times its evaluate calls."""

    def __init__(self, ex):
        self.ex, self.n_workers = ex, ex.n_workers
        self.t_eval = 0.0
        self.batches = self.samples = 0

    def set_context(self, ctx):
        self.ex.set_context(ctx)

    def evaluate(self, X):
        t = time.perf_counter()
        out = self.ex.evaluate(X)
        self.t_eval += time.perf_counter() - t
        self.batches += 1
        self.samples += len(X)
        return out

    def detail(self, x):
        return self.ex.detail(x)

    def close(self):
        self.ex.close()


def run_one(kind, n, prob, cfg, dt):
    from physmotion.physics.executors.local import LocalExecutor
    from physmotion.physics.optimize import optimize_windows

    t0 = time.perf_counter()
    if kind == "local":
        ex = LocalExecutor(prob.body, None, dt, n_workers=n)
    else:
        from physmotion.physics.executors.cluster import RayExecutor

        ex = RayExecutor(prob.body, None, dt, n_workers=n)
    t_start = time.perf_counter() - t0
    tex = Timed(ex)
    try:
        t1 = time.perf_counter()
        res = optimize_windows(prob, tex, cfg)
        wall = time.perf_counter() - t1
    finally:
        tex.close()
    return dict(
        start=t_start,
        wall=wall,
        rps=tex.samples / tex.t_eval,
        batch_ms=1e3 * tex.t_eval / tex.batches,
        batches=tex.batches,
        history=[w.loss_history for w in res],
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--frames", type=int, default=31, help="clip length, frames at 30 fps")
    ap.add_argument("--iterations", type=int, default=10, help="CMA-ES generations per window")
    ap.add_argument("--popsize", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args(argv)

    import ray

    sys.path.insert(0, str(TESTS))
    from test_optimize import standing_problem

    from physmotion.physics.executors import cluster
    from physmotion.physics.optimize import config_for_budget, substeps_for

    prob = standing_problem(T=a.frames)
    cfg = config_for_budget("fast", iterations=a.iterations, popsize=a.popsize)
    dt = 1.0 / (prob.fps * substeps_for(prob.fps, cfg.sim_hz))
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    started = cluster.connect(max(a.workers))  # one Ray for all Ray runs
    ray_start = time.perf_counter() - t0
    best: dict = {}
    try:
        for rep in range(a.repeats):
            for n in a.workers:
                for kind in ("local", "ray"):
                    r = run_one(kind, n, prob, cfg, dt)
                    print(
                        f"# rep {rep} {kind} n={n}: {r['rps']:.1f} rollouts/s, batch {r['batch_ms']:.1f} ms, "
                        f"wall {r['wall']:.2f} s",
                        file=sys.stderr,
                        flush=True,
                    )
                    k = (kind, n)
                    if k not in best or r["rps"] > best[k]["rps"]:
                        best[k] = r
    finally:
        if started:
            ray.shutdown()
    histories = {k: v["history"] for k, v in best.items()}
    same = all(h == next(iter(histories.values())) for h in histories.values())
    video_s = (a.frames - 1) / prob.fps

    print(
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; Ray {ray.__version__}; "
        f"clip {a.frames} frames ({video_s:.1f} s), windows of {cfg.at_fps(prob.fps).window_frames} frames, "
        f"popsize {cfg.popsize} × {cfg.iterations} generations, best of {a.repeats}."
    )
    print(
        f"Same loss histories in every configuration: {'yes' if same else 'NO'}. "
        f"Ray start-up (once): {ray_start:.1f} s. "
        f"Load average (1 min) before / after: {load0:.2f} / {os.getloadavg()[0]:.2f}.\n"
    )
    print(
        "| executor | workers | rollouts/s | batch ms | wall s / video s | start s | Ray / local rollouts/s "
        "| Ray overhead per batch |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for n in a.workers:
        for kind in ("local", "ray"):
            r = best[(kind, n)]
            if kind == "ray":
                loc = best[("local", n)]
                ratio = f"{r['rps'] / loc['rps']:.2f}"
                over = f"{r['batch_ms'] - loc['batch_ms']:+.1f} ms ({r['batch_ms'] / loc['batch_ms']:.2f}×)"
            else:
                ratio = over = ""
            print(
                f"| {kind} | {n} | {r['rps']:.1f} | {r['batch_ms']:.1f} | {r['wall'] / video_s:.2f} | "
                f"{r['start']:.2f} | {ratio} | {over} |"
            )
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
