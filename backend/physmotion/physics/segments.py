"""Parallel segments: a long clip cut into S overlapping segments optimized side by side, then
joined honestly.

Plan. The segments are cut from the whole clip's own window plan (`optimize.plan_windows`), so
every segment window is a window of that plan (same frames, same CMA-ES seed). Consecutive
segments share `overlap_windows` windows (default 1: `window_frames` frames, of which
`window_frames - overlap_frames` are kept). Segment 0 starts like the unsegmented run; every
other segment's first window starts from the kinematic track at its first frame, with
finite-difference velocities (`optimize.initial_state`), as the very first window does.

Interleaving. Each segment runs the ordinary `optimize.optimize_windows` over its windows, in its
own thread, against a proxy executor. The proxies do not evaluate anything: a coordinator waits
until every active segment has asked for its generation, then evaluates all their samples in ONE
call of the shared executor (`evaluate_many`: the rows of all segments cut into equal chunks over
the workers) and hands each segment its losses; the window-end detailed rollouts go out together
the same way (`detail_many`). A pool therefore gets S x popsize rollouts per batch instead of
popsize, which is what lets more workers than the popsize be busy. Every rollout restores its
window's saved state and CMA-ES draws from each segment's own generator (see `_Batcher`): same
seed, same result; Ray gives the local pool's result for the same number of workers; in one
process segment 0's windows are bit-identical to the unsegmented run's first windows. Across
worker counts the losses agree to the last bit, as the unsegmented run's do (a rollout's loss can
differ in its last bit with what its process simulated before, and CMA-ES may carry that on).

Join. Over the shared windows the two segments' control points are crossfaded (weight of the
later segment 0 at its first frame, 1 at the seam frame = the end of the shared windows' kept
part; a control point's position is the centroid of its B-spline basis function). The joined
controls ({window start: parameters}, the whole plan) are then REPLAYED from frame 0 through
the seams in one continuous simulation (`optimize.replay_windows`, under the same re-anchoring
policy as an unsegmented run: where the body has lost its track the next window starts again
from the kinematic state, reported; `reanchor_com_m = 0`: never). The physics track is that
replay, not stitched pieces. Per seam the report gives the state jump at the seam frame between
the later segment's own optimized state and the continuous replay (root position m, root
orientation deg, joint angle RMS deg, COM velocity m/s; COM velocity by the backward difference
over the frame before), the same between the two segments' own states (what a stitched track
would jump by), and at the later segment's first frame between its kinematic start state and the
replay; and the losses and self-metrics of the replay against the stitched segments' own.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..body.rotation import quat_angle, rotvec_to_matrix
from ..io.result import physics_arrays, self_metrics, track_dict
from .executors.local import MultiWindowExecutor
from .optimize import (
    Cancelled,
    OptimizeConfig,
    PhysicsProblem,
    WindowResult,
    initial_state,
    optimize_windows,
    parse_dofs,
    plan_windows,
    replay_windows,
    spline_basis,
    substeps_for,
)


@dataclass
class Segment:
    index: int
    windows: list  # indices into the whole plan, consecutive
    start: int  # first frame (its first window's start)
    end: int  # last kept frame
    shared: list = field(default_factory=list)  # window indices shared with the next segment


def _lengths(n: int, S: int, ov: int) -> list:
    """Windows per segment (shared ones counted in both): as equal as possible."""
    return [len(a) for a in np.array_split(np.arange(n + (S - 1) * ov), S)]


def _fits(n: int, S: int, ov: int) -> bool:
    """Every segment keeps at least one window that it shares with no other."""
    return all(L >= ov * (1 + (0 < k < S - 1)) + 1 for k, L in enumerate(_lengths(n, S, ov)))


def plan_segments(T: int, cfg: OptimizeConfig, n_segments: int, overlap_windows: int = 1):
    """(whole plan, [Segment]): the plan's windows cut into n_segments runs of about equal length,
    consecutive runs sharing `overlap_windows` windows."""
    windows = plan_windows(T, cfg)
    n, S, ov = len(windows), int(n_segments), int(overlap_windows)
    if S < 1:
        raise ValueError(f"segments must be >= 1, got {S}")
    if S == 1:
        return windows, [Segment(0, list(range(n)), windows[0][0], windows[-1][2])]
    if ov < 1:
        raise ValueError(f"segments overlap by at least one window, got overlap_windows={ov}")
    if not _fits(n, S, ov):
        least = next(m for m in range(1, 10 * S * (ov + 1)) if _fits(m, S, ov))
        raise ValueError(
            f"{T} frames make {n} windows of {cfg.window_frames} frames; {S} segments sharing {ov} "
            f"window(s) need at least {least} windows: use fewer segments or a longer clip"
        )
    lengths = _lengths(n, S, ov)
    segs, first = [], 0
    for k, L in enumerate(lengths):
        idx = list(range(first, first + L))
        segs.append(Segment(k, idx, windows[idx[0]][0], windows[idx[-1]][2], [] if k == S - 1 else idx[-ov:]))
        first += L - ov
    assert segs[-1].windows[-1] == n - 1
    return windows, segs


# --- interleaving -------------------------------------------------------------------------------
class _Aborted(Exception):
    """Another segment (or the executor) failed: stop this one."""


class _Batcher:
    """Collects one request per active segment, then serves them all with one executor call.

    Between two requests a segment runs its own CMA-ES code (ask/tell: milliseconds). `cma` draws
    from numpy's global random generator, so the segments take turns (a baton handed round in
    segment order) and each turn runs on that segment's own saved generator state: every segment
    draws exactly what it would draw alone, whatever the thread scheduling."""

    def __init__(self, executor: MultiWindowExecutor, segments: list):
        self.ex = executor
        self.cv = threading.Condition()
        self.order = sorted(segments)
        self.pending: dict = {}
        self.answers: dict = {}
        self.active = set(segments)
        self.abort: BaseException | None = None
        self.turn = None
        self.rng = {s: np.random.get_state() for s in segments}
        self.loaded: set = set()
        self.batches = self.rows = 0
        self.eval_s = 0.0

    def _wait_turn(self, seg: int) -> None:  # with self.cv held
        self.cv.wait_for(lambda: self.turn == seg or self.abort is not None)
        if self.abort is not None:
            raise _Aborted()
        np.random.set_state(self.rng[seg])

    def begin(self, seg: int) -> None:
        with self.cv:
            self._wait_turn(seg)

    def submit(self, seg: int, req: tuple):
        with self.cv:
            if self.abort is not None:
                raise _Aborted()
            self.rng[seg] = np.random.get_state()
            self.pending[seg] = req
            self.turn = None  # hand the baton back
            self.cv.notify_all()
            self._wait_turn(seg)
            return self.answers.pop(seg)

    def finished(self, seg: int, error: BaseException | None) -> None:
        with self.cv:
            self.active.discard(seg)
            if self.turn == seg:
                self.turn = None
            if error is not None and not isinstance(error, _Aborted) and self.abort is None:
                self.abort = error
            self.cv.notify_all()

    def _turns(self, segs) -> bool:
        """Hand the baton to each segment in turn until it asks again or ends; False on abort."""
        for seg in segs:
            with self.cv:
                self.turn = seg
                self.cv.notify_all()
                self.cv.wait_for(lambda: seg in self.pending or seg not in self.active or self.abort is not None)  # noqa: B023
                self.turn = None
                if self.abort is not None:
                    return False
        return True

    def serve(self) -> None:
        saved = np.random.get_state()
        try:
            turns = self.order
            while self._turns(turns):
                with self.cv:
                    if not self.active:
                        return
                    reqs = dict(sorted(self.pending.items()))
                    self.pending.clear()
                try:
                    out = self._dispatch(reqs)
                except BaseException as e:  # the executor failed: every segment stops
                    with self.cv:
                        self.abort = self.abort or e
                        self.cv.notify_all()
                    return
                with self.cv:
                    self.answers.update(out)
                turns = list(reqs)
        finally:
            np.random.set_state(saved)

    def _dispatch(self, reqs: dict) -> dict:
        ex, out = self.ex, {}
        evals = [(s, r) for s, r in reqs.items() if r[0] == "eval"]
        details = [(s, r) for s, r in reqs.items() if r[0] == "detail"]
        if not hasattr(ex, "evaluate_many"):  # an executor with the one-window protocol: correct, not interleaved
            for s, (kind, _, ctx, X) in reqs.items():
                ex.set_context(ctx)
                out[s] = ex.evaluate(X) if kind == "eval" else ex.detail(X)
            return out
        if any(r[1] not in self.loaded for r in reqs.values()):
            ex.set_contexts({r[1]: r[2] for r in reqs.values()})
            self.loaded = {r[1] for r in reqs.values()}
        if evals:
            t = time.perf_counter()
            losses = ex.evaluate_many([(r[1], r[3]) for _, r in evals])
            self.eval_s += time.perf_counter() - t
            self.batches += 1
            self.rows += sum(len(r[3]) for _, r in evals)
            out.update({s: L for (s, _), L in zip(evals, losses)})
        if details:
            out.update({s: rec for (s, _), rec in zip(details, ex.detail_many([(r[1], r[3]) for _, r in details]))})
        return out


class _SegmentExecutor:
    """What one segment's optimize_windows sees: the Executor protocol, served by the batcher."""

    def __init__(self, batcher: _Batcher, seg: int, n_workers: int):
        self.b, self.seg, self.n_workers = batcher, seg, n_workers
        self.ctx, self.version = None, 0

    def set_context(self, ctx) -> None:
        self.ctx, self.version = ctx, self.version + 1

    def evaluate(self, X):
        return self.b.submit(self.seg, ("eval", (self.seg, self.version), self.ctx, np.asarray(X)))

    def detail(self, x):
        return self.b.submit(self.seg, ("detail", (self.seg, self.version), self.ctx, np.asarray(x)))

    def residuals(self, X):
        raise ValueError("parallel segments batch CMA-ES generations together; the residuals are not batched")

    def close(self) -> None:
        pass


def optimize_segment_windows(
    prob: PhysicsProblem,
    executor: MultiWindowExecutor,
    cfg: OptimizeConfig,
    windows: list,
    segs: list,
    *,
    on_progress=None,
    on_window=None,
    cancel: threading.Event | None = None,
):
    """Optimize every segment's windows side by side, one executor batch per generation for all
    of them. Returns ([WindowResult] per segment, batch statistics)."""
    batcher = _Batcher(executor, [s.index for s in segs])
    results: dict = {}
    errors: dict = {}
    lock = threading.Lock()
    last: dict = {}

    def progress(k):
        def cb(p):
            with lock:
                last[k] = p
                if on_progress:
                    on_progress(
                        {
                            **p,
                            "segment": k,
                            "segments": len(segs),
                            "evaluations": sum(q["evaluations"] for q in last.values()),
                            "eta_s": max(q["eta_s"] for q in last.values()),
                        }
                    )

        return cb

    def window_done(res):
        if on_window:
            with lock:
                on_window(res)

    def run(seg: Segment):
        err = None
        try:
            batcher.begin(seg.index)
            first, last_w = windows[seg.windows[0]], windows[seg.windows[-1]]
            results[seg.index] = optimize_windows(
                prob,
                _SegmentExecutor(batcher, seg.index, executor.n_workers),
                cfg,
                frames=(first[0], last_w[2]),
                start_state=initial_state(prob, first[0]),
                on_progress=progress(seg.index),
                on_window=window_done,
                cancel=cancel,
            )
        except BaseException as e:  # noqa: BLE001 (re-raised by the caller)
            errors[seg.index] = err = e
        finally:
            batcher.finished(seg.index, err)

    threads = [threading.Thread(target=run, args=(s,), name=f"segment-{s.index}", daemon=True) for s in segs]
    for t in threads:
        t.start()
    try:
        batcher.serve()
    finally:
        with batcher.cv:
            if batcher.active and batcher.abort is None:
                batcher.abort = _Aborted()
            batcher.cv.notify_all()
        for t in threads:
            t.join()
    if batcher.abort is not None and not isinstance(batcher.abort, _Aborted) and not errors:
        raise batcher.abort  # the executor failed
    for k in sorted(errors):  # the first real error, in segment order (a cancel: Cancelled)
        if not isinstance(errors[k], _Aborted):
            raise errors[k]
    if batcher.abort is not None and not isinstance(batcher.abort, _Aborted):
        raise batcher.abort
    for s in segs:
        got = [w.index for w in results[s.index]]
        assert got == s.windows, (s.index, got, s.windows)
    stats = {"batches": batcher.batches, "rows": batcher.rows, "eval_s": batcher.eval_s}
    return [results[s.index] for s in segs], stats


# --- the join -----------------------------------------------------------------------------------
def control_positions(cfg: OptimizeConfig, fps: float, window: tuple) -> np.ndarray:
    """Frame position of each optimized control point of a window (all but the fixed first one):
    the centroid of its B-spline basis function over the window's steps."""
    s, e, _ = window
    sub = substeps_for(fps, cfg.sim_hz)
    B = spline_basis((e - 1 - s) * sub, e - s, cfg.at_fps(fps).knot_every_frames)
    t = s + np.arange(1, B.shape[0] + 1) / sub
    return (t @ B / B.sum(0))[1:]


def join_params(prob: PhysicsProblem, cfg: OptimizeConfig, windows: list, segs: list, runs: list) -> dict:
    """{window start frame: parameters} for the whole plan: each window's own segment's, and over
    shared windows a crossfade from the earlier segment (weight 0 at the later segment's first
    frame) to the later one (weight 1 at the seam frame)."""
    by_window: dict = {}
    for seg, run in zip(segs, runs):
        for w in run:
            by_window.setdefault(w.index, []).append((seg.index, w))
    D = len(parse_dofs(cfg.opt_dofs, prob.body.skeleton.joint_names)[0])
    params = {}
    for i, win in enumerate(windows):
        own = by_window[i]
        if len(own) == 1:
            params[win[0]] = own[0][1].x.copy()
            continue
        (ka, a), (kb, b) = sorted(own, key=lambda t: t[0])
        f0, f1 = segs[kb].start, windows[segs[ka].shared[-1]][2]
        # the continuous replay chains this window to the one before, which fixes its first control point
        # (and its second, with seam_rate): only the others are blended
        pos = control_positions(cfg, prob.fps, win)[(2 if cfg.seam_rate else 1) - 1 :]
        w = np.clip((pos - f0) / max(f1 - f0, 1e-9), 0.0, 1.0)
        C = len(w)
        # each version's spline part, its last C control points; a later segment's first window started from
        # the kinematic state (one control point more free, and its start velocity, which the replay does not use)
        xa, xb = (x[: (len(x) // D) * D].reshape(-1, D)[-C:] for x in (a.x, b.x))
        params[win[0]] = ((1 - w)[:, None] * xa + w[:, None] * xb).ravel()
    return params


def simulated_state(w: WindowResult, f: int):
    """The simulated state at frame f of a window's record (a handover's state may be a kinematic
    re-anchor instead; the seams compare what was simulated)."""
    return w.record.states[f - w.start - 1]


def _quat_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(2 * quat_angle(a, b))


def state_jump(prob: PhysicsProblem, a, b, com_vel_a: np.ndarray, com_vel_b: np.ndarray) -> dict:
    """Difference of two SimStates: root position (m), root orientation (deg), RMS over the
    actuated joints of the joint rotation angle (deg), COM velocity (m/s)."""
    act = ~prob.body.skeleton.joint_fixed
    j = _quat_angle_deg(a.joint_quat[act], b.joint_quat[act])
    return {
        "root_pos_m": round(float(np.linalg.norm(np.asarray(a.base_pos) - b.base_pos)), 5),
        "root_orient_deg": round(float(_quat_angle_deg(a.base_quat, b.base_quat)), 4),
        "joint_rms_deg": round(float(np.sqrt(np.mean(j**2))), 4),
        "com_vel_mps": round(float(np.linalg.norm(np.asarray(com_vel_a) - com_vel_b)), 5),
    }


class _Track:
    """A stitched run of windows as per-frame arrays: COM velocity, metrics."""

    def __init__(self, prob: PhysicsProblem, s0, wins: list):
        self.prob, self.wins = prob, wins
        self.arr = physics_arrays(prob, s0, wins)
        sk, b = prob.body.skeleton, prob.body
        R, p = sk.fk(b.shape, self.arr["root_pos"], self.arr["root_R"], rotvec_to_matrix(self.arr["joint_rotvec"]))
        self.com = b.com(R, p)
        self.pos = {f: i for i, f in enumerate(self.arr["frames"])}

    def com_vel(self, f: int) -> np.ndarray:
        i = self.pos[f]
        return (self.com[i] - self.com[i - 1]) * self.prob.fps

    def metrics(self) -> dict:
        prob = self.prob
        _, pts, low = track_dict(
            prob.body, self.arr["root_pos"], self.arr["root_R"], self.arr["joint_rotvec"], prob.T_cam_world
        )
        fr = self.arr["frames"]
        return self_metrics(
            prob.body,
            pts,
            low,
            prob.fps,
            det_xy=prob.det_xy[fr],
            det_score=prob.det_score[fr],
            det_points=prob.det_points,
            T_cam_world=prob.T_cam_world,
            camera=prob.camera,
        )


def _reanchors(wins: list) -> list:
    return [int(r["frame"]) for r in (getattr(w.handover, "reanchored", None) for w in wins) if r]


@dataclass
class SegmentRun:
    windows: list  # the whole plan: the replay's records, the joined parameters, the segments' evaluations
    report: dict  # the result file's `segments`
    runs: list  # [WindowResult] per segment (their own optimization)
    replay: list  # the continuous replay's WindowResults
    stats: dict


def optimize_segments(
    prob: PhysicsProblem,
    executor: MultiWindowExecutor,
    cfg: OptimizeConfig,
    n_segments: int,
    *,
    overlap_windows: int = 1,
    on_progress=None,
    on_window=None,
    cancel: threading.Event | None = None,
) -> SegmentRun:
    """Optimize in n_segments parallel segments, join, replay continuously, report the seams."""
    t0 = time.time()
    if cfg.optimizer != "cma":
        raise ValueError(
            f"optimizer {cfg.optimizer!r}: parallel segments batch CMA-ES generations together; "
            "use optimizer cma with segments, or one segment"
        )
    cfg = cfg.at_fps(prob.fps)
    windows, segs = plan_segments(prob.T, cfg, n_segments, overlap_windows)
    runs, stats = optimize_segment_windows(
        prob, executor, cfg, windows, segs, on_progress=on_progress, on_window=on_window, cancel=cancel
    )
    t_opt = time.time() - t0
    if cancel is not None and cancel.is_set():
        raise Cancelled("cancelled before the replay of the joined segments")
    params = join_params(prob, cfg, windows, segs, runs)
    t1 = time.time()
    replay = replay_windows(prob, executor, cfg, params)
    t_replay = time.time() - t1

    # the windows of the result: the replay's records; each window's own optimization (the earlier
    # segment's over shared windows: the stitched view), evaluations of every segment that ran it
    own: dict = {}
    evals: dict = {}
    for run in runs:
        for w in run:
            own.setdefault(w.index, w)
            evals[w.index] = evals.get(w.index, 0) + w.evaluations
    joined = [
        WindowResult(
            r.index,
            r.start,
            r.end,
            r.keep_end,
            r.record,
            own[r.index].loss_history,
            evals[r.index],
            own[r.index].wall_s + r.wall_s,
            r.x,
            r.handover,
            r.start_velocity,
        )
        for r in replay
    ]

    replay_track = _Track(prob, initial_state(prob, windows[0][0]), replay)
    stitched = [
        w for seg, run in zip(segs, runs) for w in run if seg.index == 0 or w.index > segs[seg.index - 1].shared[-1]
    ]
    stitched_track = _Track(prob, initial_state(prob, windows[0][0]), stitched)
    seams = []
    for a, b in zip(segs, segs[1:]):
        i_last, i_first = a.shared[-1], b.windows[0]
        f = windows[i_last][2]
        own_b = next(w for w in runs[b.index] if w.index == i_last)
        own_a = next(w for w in runs[a.index] if w.index == i_last)
        rep = replay[i_last]
        tb = _Track(prob, initial_state(prob, b.start), runs[b.index])
        ta = _Track(prob, initial_state(prob, a.start), runs[a.index])
        s_b = initial_state(prob, b.start)
        seams.append(
            {
                "frame": int(f),
                "shared_frames": [int(b.start), int(f)],
                "shared_windows": [int(i) for i in a.shared],
                "jump": state_jump(
                    prob, simulated_state(own_b, f), simulated_state(rep, f), tb.com_vel(f), replay_track.com_vel(f)
                ),
                "stitched_jump": state_jump(
                    prob, simulated_state(own_a, f), simulated_state(own_b, f), ta.com_vel(f), tb.com_vel(f)
                ),
                "start_jump": state_jump(
                    prob,
                    s_b,
                    simulated_state(replay[i_first - 1], b.start),
                    prob.com_vel[b.start],
                    replay_track.com_vel(b.start),
                ),
                # the replay's body was off its track at the seam and its next window started again from the
                # kinematic state (re-anchoring, as for one segment): the jump above is measured before that
                "replay_reanchored": bool(getattr(rep.handover, "reanchored", None)),
            }
        )
    own_loss = sum(float(w.record.loss) for w in stitched)
    replay_loss = sum(float(w.record.loss) for w in replay)
    report = {
        "count": len(segs),
        "overlap_windows": int(overlap_windows),
        "ranges": [
            {
                "index": s.index,
                "start": int(s.start),
                "end": int(s.end),
                "windows": [int(windows[i][0]) for i in s.windows],
                "evaluations": int(sum(w.evaluations for w in run)),
            }
            for s, run in zip(segs, runs)
        ],
        "seams": seams,
        "loss": {
            "segments": round(own_loss, 6),
            "replay": round(replay_loss, 6),
            "ratio": round(replay_loss / max(own_loss, 1e-12), 4),
            "per_window": [
                {
                    "start": int(w.start),
                    "segments": round(float(o.record.loss), 6),
                    "replay": round(float(w.record.loss), 6),
                }
                for w, o in zip(replay, stitched)
            ],
        },
        "metrics": {"segments": stitched_track.metrics(), "replay": replay_track.metrics()},
        # windows after which the body had lost its track and the next window started again from the
        # kinematic state (optimize.OptimizeConfig.reanchor_com_m; the same policy as one segment)
        "reanchored": {"replay": _reanchors(replay), "segments": [_reanchors(run) for run in runs]},
        "timing": {
            "optimize_s": round(t_opt, 3),
            "replay_s": round(t_replay, 3),
            "batches": stats["batches"],
            "rollouts_per_batch": round(stats["rows"] / max(stats["batches"], 1), 2),
            "rollouts_per_s_in_batches": round(stats["rows"] / max(stats["eval_s"], 1e-9), 2),
        },
    }
    return SegmentRun(joined, report, runs, replay, stats)
