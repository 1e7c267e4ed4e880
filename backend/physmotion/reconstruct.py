"""One reconstruction, from detections (or a video) to the result file.

    detections --(kinematic)--> KinematicTrack --(body)--> Body --(optimize + sim)--> physics track
                                                                         \\--> result.py --> result.json

Pieces: long gaps with no person cut the video into pieces (observations.load_detections). The
kinematic stage fits them together (one body, one ground); the physics runs each piece as its own
problem (its frames only: the first window of each piece starts from the kinematic state there),
and windows, handovers and frames are reported in the video's frame numbers throughout. The
result's tracks cover the pieces' frames (their `frames` say which) and `coverage` says what was
observed, bridged and cut. A video in one piece over all its frames runs exactly as before.
"""

from __future__ import annotations

import dataclasses
import sys
import threading
import time
from pathlib import Path

import numpy as np

from .body.model import build_body
from .io import schema
from .io.observations import load_detections
from .io.result import coverage, physics_arrays, self_metrics, track_dict, window_summary
from .io.schema import to_plain, write_json_atomic
from .kinematic.fit import KinematicConfig, fit_kinematic
from .physics.executors.local import InlineExecutor, LocalExecutor, MultiWindowExecutor, WorkerError, default_workers
from .physics.optimize import (
    BUDGETS,
    CONTROLLERS,
    OptimizeConfig,
    PhysicsProblem,
    check_rate,
    config_for_budget,
    initial_state,
    optimize_windows,
    plan_windows,
    replay_windows,
    substeps_for,
    window_context,
)
from .physics.rollout import measure_rollout_overhead
from .physics.sim import SimulationDiverged, resolve_scene


def make_executor(
    kind: str, body, scene, dt_s: float, workers: int | None, solver_iterations: int
) -> MultiWindowExecutor:
    if kind == "inline" or workers == 0:
        return InlineExecutor(body, scene, dt_s, solver_iterations)
    if kind == "local":
        return LocalExecutor(body, scene, dt_s, workers or default_workers(), solver_iterations)
    if kind == "ray":
        from .physics.executors.cluster import RayExecutor  # optional install group `cluster`

        return RayExecutor(body, scene, dt_s, workers or default_workers(), solver_iterations)
    raise ValueError(f"unknown executor {kind!r}; expected local, ray or inline")


def physics_problem(det, kin, body) -> PhysicsProblem:
    T_cam_world = np.linalg.inv(kin.T_world_cam)
    return PhysicsProblem(
        body=body,
        fps=det.fps,
        camera=kin.camera,
        T_cam_world=T_cam_world,
        root_pos=kin.root_pos_world,
        root_R=kin.root_R_world,
        joint_rotvec=kin.joint_rotvec,
        det_xy=det.keypoints[:, det.kp_idx],
        det_score=det.scores[:, det.kp_idx],
        det_points=det.pt_idx,
    )


class Reconstruction:
    """One reconstruction as steps a server can run separately: `prepare` (detections -> kinematic
    track -> body), `optimize` (all windows or a frame range, warm-started, streamed, cancellable),
    `replay` (stored controls under the current scene, no optimization) and `result`.
    trim: (first, last) frames to reconstruct (inclusive); the kinematic settings' max_gap_s decides
    which gaps are bridged and which cut pieces."""

    def __init__(
        self,
        detections,
        *,
        ground: dict | None = None,
        scene: dict | None = None,
        height_m: float | None = None,
        mass_kg: float | None = None,
        fx: float | None = None,
        kinematic: KinematicConfig | None = None,
        trim=None,
    ):
        t0 = time.time()
        self.kcfg = kinematic or KinematicConfig()
        self.det = load_detections(detections, max_gap_s=self.kcfg.max_gap_s, trim=trim)
        check_rate(self.det.fps)
        if ground is not None:
            schema.validate("ground", ground)
        self.kin = fit_kinematic(self.det, self.kcfg, ground=ground, height_m=height_m, fx=fx)
        self.mass_kg = mass_kg
        self.body = build_body(self.kin.shape, mass_kg=mass_kg)
        self.prob = physics_problem(self.det, self.kin, self.body)
        self.set_scene(scene)
        self.timing = {"kinematic_s": round(time.time() - t0, 3)}

    def set_scene(self, scene: dict | None) -> None:
        if scene is not None:
            schema.validate("scene", scene)
        self.scene = resolve_scene(scene)

    def set_body(self, height_m: float | None = None, mass_kg: float | None = None) -> None:
        """Resize the body (the kinematic track keeps its proportions) and rebuild the problem."""
        self.body = build_body(self.kin.shape, height_m=height_m, mass_kg=mass_kg)
        self.prob = physics_problem(self.det, self.kin, self.body)

    def dt_s(self, cfg: OptimizeConfig) -> float:
        return 1.0 / (self.det.fps * substeps_for(self.det.fps, cfg.sim_hz))

    # --- pieces ---------------------------------------------------------------------------------
    @property
    def pieces(self) -> list[tuple[int, int]]:
        """[(first, last)] video frames of each piece (inclusive)."""
        return list(self.det.pieces)

    @property
    def whole(self) -> bool:
        """One piece over every frame: the physics problem is `prob` itself, frame numbers unshifted."""
        return len(self.det.pieces) == 1 and tuple(self.det.pieces[0]) == (0, self.det.n_frames - 1)

    def piece_problems(self) -> list[tuple[int, PhysicsProblem]]:
        """[(first frame, problem)] one physics problem per piece, its frames only (rebuilt with `prob`)."""
        cached = getattr(self, "_pieces", None)
        if cached is not None and cached[0] is self.prob:
            return cached[1]
        prob = self.prob
        if self.whole:
            out = [(0, prob)]
        else:
            out = []
            for a, b in self.det.pieces:
                f = slice(a, b + 1)
                out.append(
                    (
                        a,
                        PhysicsProblem(
                            body=prob.body,
                            fps=prob.fps,
                            camera=prob.camera,
                            T_cam_world=prob.T_cam_world,
                            root_pos=prob.root_pos[f],
                            root_R=prob.root_R[f],
                            joint_rotvec=prob.joint_rotvec[f],
                            det_xy=prob.det_xy[f],
                            det_score=prob.det_score[f],
                            det_points=prob.det_points,
                        ),
                    )
                )
        self._pieces = (prob, out)
        return out

    def plan(self, cfg: OptimizeConfig) -> list[tuple[int, int, int]]:
        """[(start, end, keep_end)] of every window of every piece, video frames (plan_windows per piece)."""
        return plan_pieces(self.det.pieces, cfg.at_fps(self.det.fps))

    def _piece_of(self, frame: int) -> int:
        for i, (a, b) in enumerate(self.det.pieces):
            if a <= frame <= b:
                return i
        raise ValueError(f"frame {frame} is in no piece of this reconstruction (pieces: {self.det.pieces})")

    def _split(self, windows) -> list[list]:
        """Windows (video frames) grouped by piece, each shifted to its piece's own frames."""
        groups = [[] for _ in self.det.pieces]
        for w in windows:
            i = self._piece_of(w.start)
            groups[i].append(_shift_window(w, -self.det.pieces[i][0], 0))
        return groups

    def optimize(
        self,
        cfg: OptimizeConfig,
        *,
        executor: str = "local",
        workers: int | None = None,
        on_progress=None,
        on_window=None,
        cancel: threading.Event | None = None,
        frames: tuple[int, int] | None = None,
        start_state=None,
        warm: dict | None = None,
        segments: int = 1,
        segment_overlap: int = 1,
        after=None,
    ) -> list:
        """CMA-ES over the windows (those overlapping `frames` if given; those after the window that
        handed over `after`, resuming); returns WindowResults, in video frames.
        segments > 1: the whole clip in that many parallel segments sharing `segment_overlap`
        windows, joined and replayed continuously (physmotion.physics.segments; the report goes into the
        result's `segments`)."""
        t1 = time.time()
        if segments > 1 and (frames is not None or start_state is not None or warm is not None or after is not None):
            raise ValueError(
                "parallel segments optimize the whole clip from its start: "
                "no frame range, start state or warm start with segments > 1"
            )
        cfg = cfg.at_fps(self.det.fps)
        if segments > 1 and not self.whole:
            raise ValueError(
                f"parallel segments optimize one continuous clip; this one is in pieces {self.det.pieces} "
                "(long gaps with no person): run it without segments, or trim it to one piece"
            )
        ex = make_executor(executor, self.body, self.scene, self.dt_s(cfg), workers, cfg.solver_iterations)
        self.n_workers = ex.n_workers
        self.segments = None
        try:
            if not self.whole:
                windows = self._optimize_pieces(
                    ex,
                    cfg,
                    on_progress=on_progress,
                    on_window=on_window,
                    cancel=cancel,
                    frames=frames,
                    start_state=start_state,
                    warm=warm,
                    after=after,
                )
            elif segments > 1:
                from .physics.segments import optimize_segments

                run = optimize_segments(
                    self.prob,
                    ex,
                    cfg,
                    segments,
                    overlap_windows=segment_overlap,
                    on_progress=on_progress,
                    on_window=on_window,
                    cancel=cancel,
                )
                self.segments = run.report
                windows = run.windows
            else:
                windows = optimize_windows(
                    self.prob,
                    ex,
                    cfg,
                    on_progress=on_progress,
                    on_window=on_window,
                    cancel=cancel,
                    frames=frames,
                    after=after,
                    start_state=None if after is not None else start_state or initial_state(self.prob, 0),
                    warm=warm,
                )
        finally:
            ex.close()
        self.timing["physics_s"] = round(time.time() - t1, 3)
        return windows

    def _optimize_pieces(self, ex, cfg, *, on_progress, on_window, cancel, frames, start_state, warm, after) -> list:
        """optimize_windows on each piece in turn (those overlapping `frames`; after `after`'s window when
        resuming), windows and handovers shifted to video frames and numbered across the pieces."""
        out, k0 = [], 0
        resume_piece = self._piece_of(after.start) if after is not None else None
        total = len(self.plan(cfg))
        for i, (a, prob) in enumerate(self.piece_problems()):
            n_windows = len(plan_windows(prob.T, cfg))
            b = a + prob.T - 1
            skip = (frames is not None and (frames[1] < a or frames[0] > b)) or (
                resume_piece is not None and i < resume_piece
            )
            if not skip:
                local_frames = None if frames is None else (max(frames[0], a) - a, min(frames[1], b) - a)
                local_warm = None if warm is None else {s - a: x for s, x in warm.items() if a <= s <= b}
                local_after = _shift_handover(after, -a) if resume_piece == i else None
                first = start_state if (i == 0 and start_state is not None) else None
                out += [
                    _shift_window(w, a, k0)
                    for w in optimize_windows(
                        prob,
                        ex,
                        cfg,
                        on_progress=_shift_progress(on_progress, k0, total),
                        on_window=None
                        if on_window is None
                        else (lambda w, a=a, k0=k0: on_window(_shift_window(w, a, k0))),
                        cancel=cancel,
                        frames=local_frames,
                        warm=local_warm,
                        after=local_after,
                        start_state=None if local_after is not None else first or initial_state(prob, 0),
                    )
                ]
            k0 += n_windows
        return out

    def replay(self, cfg: OptimizeConfig, params: dict) -> list:
        """Simulate stored controls ({window start frame: parameters}) under the current scene and body."""
        cfg = cfg.at_fps(self.det.fps)
        ex = InlineExecutor(self.body, self.scene, self.dt_s(cfg), cfg.solver_iterations)
        try:
            if self.whole:
                return replay_windows(self.prob, ex, cfg, params)
            out, k0 = [], 0
            for a, prob in self.piece_problems():
                b = a + prob.T - 1
                local = {s - a: x for s, x in params.items() if a <= s <= b}
                out += [_shift_window(w, a, k0) for w in replay_windows(prob, ex, cfg, local)]
                k0 += len(plan_windows(prob.T, cfg))
            return out
        finally:
            ex.close()

    def physics_arrays(self, windows: list) -> dict:
        """The physics track's arrays stitched from windows (video frames), piece by piece: each piece
        starts at its first window's kinematic start state (result.physics_arrays)."""
        if self.whole:
            return physics_arrays(self.prob, initial_state(self.prob, windows[0].start), windows)
        parts = []
        for (a, prob), ws in zip(self.piece_problems(), self._split(windows)):
            if ws:
                arr = physics_arrays(prob, initial_state(prob, ws[0].start), ws)
                arr["frames"] = [f + a for f in arr["frames"]]
                parts.append(arr)
        return {
            "root_pos": np.concatenate([p["root_pos"] for p in parts]),
            "root_R": np.concatenate([p["root_R"] for p in parts]),
            "joint_rotvec": np.concatenate([p["joint_rotvec"] for p in parts]),
            "contacts": [c for p in parts for c in p["contacts"]],
            "frames": [f for p in parts for f in p["frames"]],
        }

    def result(self, cfg: OptimizeConfig, windows: list, *, budget: str = "custom", executor: str = "local") -> dict:
        det, kin, body, prob = self.det, self.kin, self.body, self.prob
        cfg = cfg.at_fps(det.fps)
        T_cam_world = prob.T_cam_world
        sel = None if self.whole else np.flatnonzero(det.in_piece)  # the pieces' frames
        take = (lambda a: a) if sel is None else (lambda a: a[sel])
        kin_track, kin_pts, kin_low = track_dict(
            body, take(prob.root_pos), take(prob.root_R), take(prob.joint_rotvec), T_cam_world, frames=sel
        )
        det_args = dict(
            det_xy=prob.det_xy,
            det_score=prob.det_score,
            det_points=prob.det_points,
            T_cam_world=T_cam_world,
            camera=prob.camera,
        )
        metrics = {
            "kinematic": self_metrics(
                body,
                kin_pts,
                kin_low,
                det.fps,
                frames=sel,
                **{**det_args, **{k: take(v) for k, v in det_args.items() if k in ("det_xy", "det_score")}},
            )
        }
        tracks = {"kinematic": kin_track}
        timing = dict(self.timing)
        if windows:
            arr = self.physics_arrays(windows)
            phys_track, phys_pts, phys_low = track_dict(
                body,
                arr["root_pos"],
                arr["root_R"],
                arr["joint_rotvec"],
                T_cam_world,
                frames=arr["frames"],
                contacts=arr["contacts"],
            )
            tracks["physics"] = phys_track
            metrics["physics"] = self_metrics(
                body,
                phys_pts,
                phys_low,
                det.fps,
                frames=None if self.whole else arr["frames"],
                **{**det_args, **{k: v[arr["frames"]] for k, v in det_args.items() if k in ("det_xy", "det_score")}},
            )
            rollouts = sum(w.evaluations for w in windows)
            p0 = self.piece_problems()[0][1]
            s, e, _ = plan_windows(p0.T, cfg)[0]
            s0 = initial_state(p0, s)
            ctx = window_context(p0, cfg, 0, s, e, s0, np.stack([p0.joints[s]] * 2))
            timing.update(
                rollouts=int(rollouts),
                sim_steps=int(rollouts * (e - 1 - s) * substeps_for(det.fps, cfg.sim_hz)),
                **measure_rollout_overhead(body, self.scene, self.dt_s(cfg), ctx, cfg.solver_iterations),
            )
            if "physics_s" in timing:
                timing["rollouts_per_s"] = round(rollouts / max(timing["physics_s"], 1e-9), 2)
        video_s = int(det.in_piece.sum()) / det.fps  # the video reconstructed (all of it unless trimmed or cut)
        wall = timing.get("kinematic_s", 0) + timing.get("physics_s", 0)
        timing.update(
            wall_s=round(wall, 3),
            video_s=round(video_s, 3),
            wall_s_per_video_s=round(wall / video_s, 3),
            workers=getattr(self, "n_workers", 0),
        )
        metrics["timing"] = timing
        out = {
            "schema": "physmotion.result/1",
            "fps": det.fps,
            "image_size": list(det.image_size),
            "camera": kin.camera,
            "ground": kin.ground,
            "T_world_cam": np.round(kin.T_world_cam, 6).tolist(),
            "joint_names": list(body.skeleton.result_joints),
            "link_names": list(body.skeleton.link_names),
            "tracks": tracks,
            "body": body.to_dict(),
            "scene": self.scene,
            "config": {
                "budget": budget,
                "optimize": _jsonable(dataclasses.asdict(cfg)),
                "kinematic": _jsonable(dataclasses.asdict(self.kcfg)),
                "executor": executor,
                "workers": getattr(self, "n_workers", 0),
            },
            "windows": [window_summary(w) for w in windows],
            "metrics": metrics,
            "kinematic_info": _jsonable(kin.info),
            "coverage": coverage(det),
        }
        seg = getattr(self, "segments", None)
        if windows and seg:  # parallel segments: ranges, seam jumps, replay against the segments' own
            out["config"]["segments"] = seg["count"]
            out["segments"] = _jsonable(seg)
        return out


def reconstruct(
    detections,
    budget: str = "fast",
    workers: int | None = None,
    ground: dict | None = None,
    scene: dict | None = None,
    seed: int | None = None,
    on_progress=None,
    on_window=None,
    cancel: threading.Event | None = None,
    executor: str = "local",
    height_m: float | None = None,
    mass_kg: float | None = None,
    fx: float | None = None,
    optimize: OptimizeConfig | None = None,
    kinematic: KinematicConfig | None = None,
    physics: bool = True,
    segments: int = 1,
    trim=None,
) -> dict:
    """Detections (a physmotion.detections/1 dict or path) -> physmotion.result/1 dict.
    segments > 1: parallel segments (physmotion.physics.segments). trim: (first, last) frames to reconstruct."""
    rec = Reconstruction(
        detections,
        ground=ground,
        scene=scene,
        height_m=height_m,
        mass_kg=mass_kg,
        fx=fx,
        kinematic=kinematic,
        trim=trim,
    )
    if optimize is None:
        cfg = config_for_budget(budget, seed=seed or 0)
    else:  # a seed given beside a config wins over the config's
        cfg = optimize if seed is None else dataclasses.replace(optimize, seed=seed)
    seg = {"segments": segments} if segments > 1 else {}
    windows = (
        rec.optimize(
            cfg, executor=executor, workers=workers, on_progress=on_progress, on_window=on_window, cancel=cancel, **seg
        )
        if physics
        else []
    )
    return rec.result(cfg, windows, budget=budget, executor=executor)


def _jsonable(x):
    return to_plain(x, decimals=6)


def plan_pieces(pieces, cfg: OptimizeConfig) -> list[tuple[int, int, int]]:
    """The windows [(start, end, keep_end)] of pieces [(first, last)], video frames (cfg at the video's fps)."""
    return [(s + a, e + a, k + a) for a, b in pieces for s, e, k in plan_windows(b - a + 1, cfg)]


def _shift_handover(h, d: int):
    """A Handover (or None) with its frame numbers moved by d (a piece's frames <-> the video's)."""
    if h is None or d == 0:
        return h
    re = h.reanchored
    if isinstance(re, dict) and "frame" in re:
        re = {**re, "frame": re["frame"] + d}
    return dataclasses.replace(h, start=h.start + d, reanchored=re)


def _shift_window(w, d: int, k0: int):
    """A WindowResult moved by d frames and k0 window numbers (a new object: the optimizer keeps its own)."""
    if d == 0 and k0 == 0:
        return w
    return dataclasses.replace(
        w,
        index=w.index + k0,
        start=w.start + d,
        end=w.end + d,
        keep_end=w.keep_end + d,
        handover=_shift_handover(w.handover, d),
        restart=_shift_handover(w.restart, d),
    )


def _shift_progress(on_progress, k0: int, total: int):
    if on_progress is None:
        return None
    return lambda p: on_progress({**p, "window": p["window"] + k0, "n_windows": total})


# --- CLI -------------------------------------------------------------------------------------
VIDEO_SUFFIXES = {".mp4", ".mov", ".m4v", ".webm", ".mkv", ".avi"}


def add_args(p):
    p.add_argument("input", help="a video file or a physmotion.detections/1 JSON file")
    p.add_argument("-o", "--output", required=True, help="result JSON to write (physmotion.result/1)")
    p.add_argument("--ground", help="known ground plane (physmotion.ground/1 JSON, camera coordinates)")
    p.add_argument("--scene", help="physical scene (physmotion.scene/1 JSON): friction, stiffness, obstacles")
    p.add_argument("--budget", choices=list(BUDGETS), default="default", help="time/quality preset (default: default)")
    p.add_argument("--workers", type=int, default=None, help="rollout worker processes (default: number of cores)")
    p.add_argument("--executor", choices=["local", "ray"], default="local", help="where rollouts run")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--segments",
        type=int,
        default=1,
        help="cut the clip into S overlapping segments optimized in parallel, joined and replayed "
        "continuously; the result reports the state jump at each seam (default 1: off)",
    )
    p.add_argument(
        "--reanchor",
        type=float,
        default=None,
        metavar="M",
        help="start a window again from the kinematic state when the body ends the previous one this "
        "far (m) from its track, a reported jump (default 0.08; 0: never)",
    )
    p.add_argument(
        "--controller",
        choices=list(CONTROLLERS),
        default=None,
        help="how the joints are driven: aia, Bullet's motors servo to the targets (the paper's); track, "
        "torques from the targets, their velocities and accelerations, with planned contact forces",
    )
    p.add_argument(
        "--root-assist",
        type=float,
        default=None,
        metavar="BW",
        help="bound of the root assist, in body weights: a residual force on the pelvis towards the kinematic "
        "track's, reported per window (default 0.3; 0: off, the paper's pure physics, as --budget paper)",
    )
    p.add_argument(
        "--independent-windows",
        action="store_true",
        help="the paper's protocol for its Human3.6M table: every window starts from the kinematic track "
        "and the windows are joined by a crossfade (each window is simulated, the joins are not)",
    )
    p.add_argument("--height", type=float, default=None, help="the person's height in metres (default: estimated)")
    p.add_argument("--mass", type=float, default=None, help="body mass in kg (default: BMI 22 at the height)")
    p.add_argument(
        "--fx", type=float, default=None, help="focal length in pixels (default: from the file or estimated)"
    )
    p.add_argument("--no-physics", action="store_true", help="stop after the kinematic stage")
    p.add_argument(
        "--max-gap",
        type=float,
        default=None,
        metavar="S",
        help="bridge gaps with no person up to S seconds (default 1): the reconstruction runs through them; "
        "longer gaps cut the video into pieces reconstructed separately",
    )
    p.add_argument(
        "--trim",
        type=int,
        nargs=2,
        default=None,
        metavar=("FIRST", "LAST"),
        help="reconstruct only frames FIRST..LAST (inclusive)",
    )


def _progress_printer(stream=None):
    """(on_progress, on_window) printing to `stream` (stderr): on a terminal one line rewritten in place each
    generation; into a file or pipe only a line per finished window, so that a log stays a log."""
    stream = stream or sys.stderr
    live = stream.isatty()

    def on_progress(p):
        if live:
            print(
                f"\r  window {p['window'] + 1}/{p['n_windows']}  iteration {p['iteration']}/{p['iterations']}  "
                f"best loss {p['best_loss']:.4f}  evaluations {p['evaluations']}  eta {p['eta_s']:.0f} s   ",
                end="",
                file=stream,
                flush=True,
            )

    def on_window(w):
        print(
            ("\r" if live else "") + f"  window frames {w.start}-{w.end - 1}: loss {w.loss_history[0]:.4f} -> "
            f"{w.loss_history[-1]:.4f}, {w.evaluations} rollouts, {w.wall_s:.1f} s" + (" " * 20 if live else ""),
            file=stream,
            flush=True,
        )

    return on_progress, on_window


def _load_optional(path, kind):
    return schema.read_json(path, kind) if path else None


def main(args) -> int:
    src = Path(args.input)
    if not src.exists():
        print(f"error: {src}: no such file", file=sys.stderr)
        return 2
    try:
        ground = _load_optional(args.ground, "ground")
        scene = _load_optional(args.scene, "scene")
        if src.suffix.lower() in VIDEO_SUFFIXES:
            from .video.detect import detect_video  # optional install group `detect`

            print(f"detecting landmarks in {src} ...", file=sys.stderr)
            detections = detect_video(str(src), fx=args.fx)
            det_path = Path(args.output).with_suffix(".detections.json")
            write_json_atomic(det_path, detections)
            print(f"detections written to {det_path}", file=sys.stderr)
        else:
            detections = schema.read_json(src, "detections")
        on_progress, on_window = _progress_printer()
        reanchor = {} if args.reanchor is None else {"reanchor_com_m": args.reanchor}
        if args.independent_windows:
            reanchor["independent_windows"] = True
        if args.controller:
            reanchor["controller"] = args.controller
        if args.root_assist is not None:
            reanchor["root_assist"] = args.root_assist
        kcfg = KinematicConfig(max_gap_s=args.max_gap) if args.max_gap is not None else None
        result = reconstruct(
            detections,
            budget=args.budget,
            workers=args.workers,
            ground=ground,
            scene=scene,
            seed=args.seed,
            executor=args.executor,
            height_m=args.height,
            mass_kg=args.mass,
            fx=args.fx,
            on_progress=on_progress,
            on_window=on_window,
            physics=not args.no_physics,
            segments=args.segments,
            optimize=config_for_budget(args.budget, seed=args.seed, **reanchor),
            kinematic=kcfg,
            trim=tuple(args.trim) if args.trim else None,
        )
    except (schema.SchemaError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (SimulationDiverged, WorkerError) as e:
        print(f"error: {e}; nothing written", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\ncancelled; nothing written", file=sys.stderr)
        return 130
    write_json_atomic(args.output, result)
    print_summary(result, args.output)
    return 0


def print_summary(result: dict, path) -> None:
    m = result["metrics"]
    print(f"result written to {path}")
    cov = result.get("coverage")
    if cov and cov["gaps"]:
        bridged = [g for g in cov["gaps"] if g["bridged"]]
        span = lambda r: f"{r['first']}-{r['last']}"
        print(
            f"  no person in {sum(not o for o in cov['observed'])} of {cov['n_frames']} frames: "
            f"{sum(g['last'] - g['first'] + 1 for g in bridged)} bridged in {len(bridged)} gap(s) "
            f"({', '.join(span(g) for g in bridged) or 'none'})"
            + (
                f"; {len(cov['pieces'])} pieces ({', '.join(span(p) for p in cov['pieces'])}) reconstructed separately"
                if len(cov["pieces"]) > 1
                else ""
            )
        )
    if cov and cov.get("trim"):
        print(f"  trimmed to frames {cov['trim'][0]}-{cov['trim'][1]}")
    for track in ("kinematic", "physics"):
        if track in m:
            print(f"  {track:9s} " + "  ".join(f"{k} {v:.3g}" for k, v in m[track].items()))
    for sm in (result.get("segments") or {}).get("seams", []):
        j = sm["jump"]
        print(
            f"  seam at frame {sm['frame']}: replay vs segment's own state: root {100 * j['root_pos_m']:.1f} cm, "
            f"{j['root_orient_deg']:.1f} deg, joints {j['joint_rms_deg']:.1f} deg RMS, "
            f"COM velocity {j['com_vel_mps']:.2f} m/s"
        )
    if result.get("segments"):
        lo = result["segments"]["loss"]
        re = (result["segments"].get("reanchored") or {}).get("replay") or []
        print(
            f"  loss of the replay of the joined controls {lo['replay']:.3f} vs the segments' own {lo['segments']:.3f} "
            f"(x{lo['ratio']:.2f})" + (f"; it re-anchored after frame(s) {', '.join(map(str, re))}" if re else "")
        )
    t = m["timing"]
    print(
        f"  wall {t['wall_s']:.1f} s for {t['video_s']:.2f} s of video ({t['wall_s_per_video_s']:.1f} s per second)"
        + (
            f", {t['rollouts']} rollouts, {t['rollouts_per_s']:.0f}/s, "
            f"overhead x{t.get('rollout_overhead', float('nan')):.2f}"
            if "rollouts" in t
            else ""
        )
    )
