"""Parallel segments against one segment, side by side in one run: wall time, rollouts per second
and the seam jumps, on a benchmark clip (synthetic detections of pybullet's motion capture).

    .venv/bin/python -m physmotion.bench.tools.segments [--clip walk] [--frames 0] [--budget fast]
                                                        [--workers 2] [--segments 1 2] [--iterations N]

One kinematic stage, then for each S the physics stage on the same local pool size: S = 1 is
`optimize.optimize_windows` (what `physmotion reconstruct` runs), S > 1 is
`segments.optimize_segments` (segments, one executor batch per generation for all of them, the
join and the continuous replay). `rollouts/s` = rollouts / physics wall time; `in batches` =
rollouts / time spent inside the executor's batch calls; the physics track is scored against the
motion capture (MPJPE-G) and by its own window losses.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time


class Timed:
    """Delegates to an executor; times its batch calls (one window's or several windows')."""

    def __init__(self, ex):
        self.ex, self.n_workers = ex, ex.n_workers
        self.t = 0.0
        self.batches = self.rows = 0

    def _timed(self, fn, n, *a):
        t = time.perf_counter()
        out = fn(*a)
        self.t += time.perf_counter() - t
        self.batches += 1
        self.rows += n
        return out

    def evaluate(self, X):
        return self._timed(self.ex.evaluate, len(X), X)

    def evaluate_many(self, items):
        return self._timed(self.ex.evaluate_many, sum(len(X) for _, X in items), items)

    def __getattr__(self, name):  # set_context(s), detail(_many), close
        return getattr(self.ex, name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clip", default="walk")
    ap.add_argument("--frames", type=int, default=0, help="first frames only (0: the whole clip)")
    ap.add_argument("--budget", default="fast")
    ap.add_argument("--iterations", type=int, default=None, help="override the budget's CMA-ES generations")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--segments", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=1, help="interleaved repeats; the fastest of each is shown")
    a = ap.parse_args(argv)

    from physmotion.bench.metrics import score_track
    from physmotion.bench.synth import make_clip
    from physmotion.physics.executors.local import LocalExecutor
    from physmotion.physics.optimize import config_for_budget, initial_state, optimize_windows
    from physmotion.physics.segments import optimize_segments
    from physmotion.reconstruct import Reconstruction

    det, gt = make_clip(a.clip, max_frames=a.frames or None)
    t0 = time.perf_counter()
    rec = Reconstruction(det)
    t_kin = time.perf_counter() - t0
    over = {} if a.iterations is None else {"iterations": a.iterations}
    cfg = config_for_budget(a.budget, **over)
    T = rec.prob.T
    video_s = T / rec.det.fps
    load0 = os.getloadavg()[0]
    rows, reports, first, again = {}, {}, {}, {}
    for S in [S for _ in range(a.repeats) for S in a.segments]:
        ex = Timed(LocalExecutor(rec.body, rec.scene, rec.dt_s(cfg), n_workers=a.workers))
        try:
            t1 = time.perf_counter()
            if S == 1:
                windows, report = optimize_windows(rec.prob, ex, cfg, start_state=initial_state(rec.prob, 0)), None
                own = windows
            else:
                run = optimize_segments(rec.prob, ex, cfg, S)
                windows, report, own = run.windows, run.report, run.runs[0]
            wall = time.perf_counter() - t1
        finally:
            ex.close()
        if S in first:
            again[S] = again.get(S, True) and first[S] == [w.loss_history for w in own]
        first[S] = [w.loss_history for w in own]
        rec.segments = report
        rec.timing["physics_s"] = wall
        rec.n_workers = a.workers
        res = rec.result(cfg, windows, budget=a.budget)
        sc = score_track(res["tracks"]["physics"], gt, det["camera"], det["fps"], res["joint_names"])
        n_rollouts = sum(w.evaluations for w in windows)
        row = dict(
            S=S,
            windows=sum(len(r["windows"]) for r in report["ranges"]) if report else len(windows),
            rollouts=n_rollouts,
            wall=wall,
            wall_video=wall / video_s,
            rps=n_rollouts / wall,
            rps_batch=ex.rows / ex.t,
            per_batch=ex.rows / ex.batches,
            batches=ex.batches,
            loss=sum(float(w.record.loss) for w in windows),
            mpjpe_g=sc["mpjpe_g_mm"],
            replay_s=report["timing"]["replay_s"] if report else 0.0,
        )
        if S not in rows or row["wall"] < rows[S]["wall"]:
            rows[S] = row
        reports[S] = report
        print(
            f"# S={S}: wall {wall:.1f} s, {n_rollouts} rollouts, {n_rollouts / wall:.1f}/s", file=sys.stderr, flush=True
        )

    same = all(first[S] == first[1][: len(first[S])] for S in first) if 1 in first else None
    print(
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
        f"{load0:.1f} before and {os.getloadavg()[0]:.1f} after. Clip {a.clip}: {T} frames ({video_s:.2f} s), "
        f"budget {a.budget} (popsize {cfg.popsize} x {cfg.iterations} generations, "
        f"windows of {cfg.at_fps(30.0).window_frames} "
        f"frames sharing {cfg.at_fps(30.0).overlap_frames} at 30 fps), local pool of {a.workers} workers; "
        f"kinematic stage {t_kin:.1f} s (once); "
        f"fastest of {a.repeats} interleaved repeat(s)."
    )
    if same is not None:
        diff = ""
        for S in first:
            for wi, (p, q) in enumerate(zip(first[1], first[S])):
                d = [g for g, (x, y) in enumerate(zip(p, q)) if x != y]
                if d:
                    diff += f" S={S}: window {wi} differs from generation {d[0]} on ({p[d[0]]!r} vs {q[d[0]]!r})."
                    break
        print(f"Segment 0's windows identical to the unsegmented run's: {'yes' if same else 'NO'}.{diff}")
    if again:
        print(
            "Repeats identical (same seed, same pool): "
            + ", ".join(f"S={S} {'yes' if v else 'NO'}" for S, v in again.items())
            + "."
        )
    print()
    print(
        "| segments | windows optimized | rollouts | batches | rollouts / batch | physics wall s | wall s / video s "
        "| rollouts/s | rollouts/s in batches | replay s | sum of window losses | MPJPE-G mm |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows.values():
        print(
            f"| {r['S']} | {r['windows']} | {r['rollouts']} | {r['batches']} | {r['per_batch']:.1f} | "
            f"{r['wall']:.1f} | {r['wall_video']:.1f} | {r['rps']:.1f} | {r['rps_batch']:.1f} | "
            f"{r['replay_s']:.2f} | {r['loss']:.3f} | {r['mpjpe_g']:.1f} |"
        )
    for S, rep in reports.items():
        if not rep:
            continue
        print()
        ranges = ", ".join(f"{g['start']}-{g['end']}" for g in rep["ranges"])
        print(
            f"S = {S}: segments (frames) {ranges}; "
            f"sum of window losses: replay {rep['loss']['replay']:.3f} "
            f"vs the segments' own {rep['loss']['segments']:.3f} "
            f"(x{rep['loss']['ratio']:.2f}); self-metrics replay / segments: "
            + ", ".join(
                f"{k} {rep['metrics']['replay'][k]:.3g} / {rep['metrics']['segments'][k]:.3g}"
                for k in rep["metrics"]["replay"]
            )
        )
        print()
        print("| seam frame | state compared | root cm | root deg | joints deg RMS | COM velocity m/s |")
        print("|---:|---|---:|---:|---:|---:|")
        for sm in rep["seams"]:
            for key, what in (
                ("jump", "later segment's own vs the replay"),
                ("stitched_jump", "earlier vs later segment's own (stitched)"),
                ("start_jump", f"kinematic restart at frame {sm['shared_frames'][0]} vs the replay"),
            ):
                j = sm[key]
                print(
                    f"| {sm['frame']} | {what} | {100 * j['root_pos_m']:.1f} | {j['root_orient_deg']:.1f} | "
                    f"{j['joint_rms_deg']:.1f} | {j['com_vel_mps']:.2f} |"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
