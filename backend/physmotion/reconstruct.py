"""One reconstruction, from detections (or a video) to the result file.

    detections --(kinematic)--> KinematicTrack --(body)--> Body --(optimize + sim)--> physics track
                                                                         \\--> result.py --> result.json
"""
from __future__ import annotations

import dataclasses
import sys
import threading
import time
from pathlib import Path

import numpy as np

from . import schema
from .schema import to_plain, write_json_atomic
from .body import build_body
from .observations import load_detections
from .executor import InlineExecutor, LocalExecutor, default_workers
from .kinematic import KinematicConfig, fit_kinematic
from .optimize import (BUDGETS, CONTROLLERS, OptimizeConfig, PhysicsProblem, config_for_budget, initial_state,
                       check_rate, optimize_windows, plan_windows, replay_windows, substeps_for, window_context)
from .result import physics_arrays, self_metrics, track_dict, window_summary
from .rollout import measure_rollout_overhead
from .executor import WorkerError
from .sim import SimulationDiverged, resolve_scene


def make_executor(kind: str, body, scene, dt_s: float, workers: int | None, solver_iterations: int):
    if kind == "inline" or workers == 0:
        return InlineExecutor(body, scene, dt_s, solver_iterations)
    if kind == "local":
        return LocalExecutor(body, scene, dt_s, workers or default_workers(), solver_iterations)
    if kind == "ray":
        from .cluster import RayExecutor  # optional install group `cluster`
        return RayExecutor(body, scene, dt_s, workers or default_workers(), solver_iterations)
    raise ValueError(f"unknown executor {kind!r}; expected local, ray or inline")


def physics_problem(det, kin, body) -> PhysicsProblem:
    T_cam_world = np.linalg.inv(kin.T_world_cam)
    return PhysicsProblem(body=body, fps=det.fps, camera=kin.camera, T_cam_world=T_cam_world,
                          root_pos=kin.root_pos_world, root_R=kin.root_R_world, joint_rotvec=kin.joint_rotvec,
                          det_xy=det.keypoints[:, det.kp_idx], det_score=det.scores[:, det.kp_idx], det_points=det.pt_idx)


class Reconstruction:
    """One reconstruction as steps a server can run separately: `prepare` (detections -> kinematic
    track -> body), `optimize` (all windows or a frame range, warm-started, streamed, cancellable),
    `replay` (stored controls under the current scene, no optimization) and `result`."""

    def __init__(self, detections, *, ground: dict | None = None, scene: dict | None = None,
                 height_m: float | None = None, mass_kg: float | None = None, fx: float | None = None,
                 kinematic: KinematicConfig | None = None):
        t0 = time.time()
        self.det = load_detections(detections)
        check_rate(self.det.fps)
        if ground is not None:
            schema.validate("ground", ground)
        self.kcfg = kinematic or KinematicConfig()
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

    def optimize(self, cfg: OptimizeConfig, *, executor: str = "local", workers: int | None = None, on_progress=None,
                 on_window=None, cancel: threading.Event | None = None, frames: tuple[int, int] | None = None,
                 start_state=None, warm: dict | None = None, segments: int = 1, segment_overlap: int = 1) -> list:
        """CMA-ES over the windows (those overlapping `frames` if given); returns WindowResults.
        segments > 1: the whole clip in that many parallel segments sharing `segment_overlap`
        windows, joined and replayed continuously (physmotion.segments; the report goes into the
        result's `segments`)."""
        t1 = time.time()
        if segments > 1 and (frames is not None or start_state is not None or warm is not None):
            raise ValueError("parallel segments optimize the whole clip from its start: "
                             "no frame range, start state or warm start with segments > 1")
        cfg = cfg.at_fps(self.det.fps)
        ex = make_executor(executor, self.body, self.scene, self.dt_s(cfg), workers, cfg.solver_iterations)
        self.n_workers = ex.n_workers
        self.segments = None
        try:
            if segments > 1:
                from .segments import optimize_segments
                run = optimize_segments(self.prob, ex, cfg, segments, overlap_windows=segment_overlap,
                                        on_progress=on_progress, on_window=on_window, cancel=cancel)
                self.segments = run.report
                windows = run.windows
            else:
                windows = optimize_windows(self.prob, ex, cfg, on_progress=on_progress, on_window=on_window,
                                           cancel=cancel, frames=frames,
                                           start_state=start_state or initial_state(self.prob, 0), warm=warm)
        finally:
            ex.close()
        self.timing["physics_s"] = round(time.time() - t1, 3)
        return windows

    def replay(self, cfg: OptimizeConfig, params: dict) -> list:
        """Simulate stored controls ({window start frame: parameters}) under the current scene and body."""
        cfg = cfg.at_fps(self.det.fps)
        ex = InlineExecutor(self.body, self.scene, self.dt_s(cfg), cfg.solver_iterations)
        try:
            return replay_windows(self.prob, ex, cfg, params)
        finally:
            ex.close()

    def result(self, cfg: OptimizeConfig, windows: list, *, budget: str = "custom", executor: str = "local") -> dict:
        det, kin, body, prob = self.det, self.kin, self.body, self.prob
        cfg = cfg.at_fps(det.fps)
        T_cam_world = prob.T_cam_world
        kin_track, kin_pts, kin_low = track_dict(body, prob.root_pos, prob.root_R, prob.joint_rotvec, T_cam_world)
        det_args = dict(det_xy=prob.det_xy, det_score=prob.det_score, det_points=prob.det_points, T_cam_world=T_cam_world,
                        camera=prob.camera)
        metrics = {"kinematic": self_metrics(body, kin_pts, kin_low, det.fps, **det_args)}
        tracks = {"kinematic": kin_track}
        timing = dict(self.timing)
        if windows:
            s0 = initial_state(prob, windows[0].start)
            arr = physics_arrays(prob, s0, windows)
            phys_track, phys_pts, phys_low = track_dict(body, arr["root_pos"], arr["root_R"], arr["joint_rotvec"], T_cam_world,
                                                        frames=arr["frames"], contacts=arr["contacts"])
            tracks["physics"] = phys_track
            metrics["physics"] = self_metrics(body, phys_pts, phys_low, det.fps, **{**det_args, **{
                k: v[arr["frames"]] for k, v in det_args.items() if k in ("det_xy", "det_score")}})
            rollouts = sum(w.evaluations for w in windows)
            s, e, _ = plan_windows(prob.T, cfg)[0]
            ctx = window_context(prob, cfg, 0, s, e, s0, np.stack([prob.joints[0]] * 2))
            timing.update(rollouts=int(rollouts), sim_steps=int(rollouts * (e - 1 - s) * substeps_for(det.fps, cfg.sim_hz)),
                          **measure_rollout_overhead(body, self.scene, self.dt_s(cfg), ctx, cfg.solver_iterations))
            if "physics_s" in timing:
                timing["rollouts_per_s"] = round(rollouts / max(timing["physics_s"], 1e-9), 2)
        video_s = det.n_frames / det.fps
        wall = timing.get("kinematic_s", 0) + timing.get("physics_s", 0)
        timing.update(wall_s=round(wall, 3), video_s=round(video_s, 3), wall_s_per_video_s=round(wall / video_s, 3),
                      workers=getattr(self, "n_workers", 0))
        metrics["timing"] = timing
        out = {
            "schema": "physmotion.result/1", "fps": det.fps, "image_size": list(det.image_size), "camera": kin.camera,
            "ground": kin.ground, "T_world_cam": np.round(kin.T_world_cam, 6).tolist(),
            "joint_names": list(body.skeleton.result_joints), "link_names": list(body.skeleton.link_names),
            "tracks": tracks, "body": body.to_dict(), "scene": self.scene,
            "config": {"budget": budget, "optimize": _jsonable(dataclasses.asdict(cfg)),
                       "kinematic": _jsonable(dataclasses.asdict(self.kcfg)), "executor": executor,
                       "workers": getattr(self, "n_workers", 0)},
            "windows": [window_summary(w) for w in windows], "metrics": metrics,
            "kinematic_info": _jsonable(kin.info),
        }
        seg = getattr(self, "segments", None)
        if windows and seg:  # parallel segments: ranges, seam jumps, replay against the segments' own
            out["config"]["segments"] = seg["count"]
            out["segments"] = _jsonable(seg)
        return out


def reconstruct(detections, budget: str = "fast", workers: int | None = None, ground: dict | None = None,
                scene: dict | None = None, seed: int = 0, on_progress=None, on_window=None,
                cancel: threading.Event | None = None, executor: str = "local", height_m: float | None = None,
                mass_kg: float | None = None, fx: float | None = None, optimize: OptimizeConfig | None = None,
                kinematic: KinematicConfig | None = None, physics: bool = True, segments: int = 1) -> dict:
    """Detections (a physmotion.detections/1 dict or path) -> physmotion.result/1 dict.
    segments > 1: parallel segments (physmotion.segments)."""
    rec = Reconstruction(detections, ground=ground, scene=scene, height_m=height_m, mass_kg=mass_kg, fx=fx,
                         kinematic=kinematic)
    cfg = optimize or config_for_budget(budget, seed=seed)
    seg = {"segments": segments} if segments > 1 else {}
    windows = rec.optimize(cfg, executor=executor, workers=workers, on_progress=on_progress, on_window=on_window,
                           cancel=cancel, **seg) if physics else []
    return rec.result(cfg, windows, budget=budget, executor=executor)


def _jsonable(x):
    return to_plain(x, decimals=6)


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
    p.add_argument("--segments", type=int, default=1,
                   help="cut the clip into S overlapping segments optimized in parallel, joined and replayed "
                        "continuously; the result reports the state jump at each seam (default 1: off)")
    p.add_argument("--reanchor", type=float, default=None, metavar="M",
                   help="start a window again from the kinematic state when the body ends the previous one this "
                        "far (m) from its track, a reported jump (default 0.08; 0: never)")
    p.add_argument("--controller", choices=list(CONTROLLERS), default=None,
                   help="how the joints are driven: aia, Bullet's motors servo to the targets (the paper's); track, "
                        "torques from the targets, their velocities and accelerations, with planned contact forces")
    p.add_argument("--independent-windows", action="store_true",
                   help="the paper's protocol for its Human3.6M table: every window starts from the kinematic track "
                        "and the windows are joined by a crossfade (each window is simulated, the joins are not)")
    p.add_argument("--height", type=float, default=None, help="the person's height in metres (default: estimated)")
    p.add_argument("--mass", type=float, default=None, help="body mass in kg (default: BMI 22 at the height)")
    p.add_argument("--fx", type=float, default=None, help="focal length in pixels (default: from the file or estimated)")
    p.add_argument("--no-physics", action="store_true", help="stop after the kinematic stage")


def _progress_printer(stream=None):
    """(on_progress, on_window) printing to `stream` (stderr): on a terminal one line rewritten in place each
    generation; into a file or pipe only a line per finished window, so that a log stays a log."""
    stream = stream or sys.stderr
    live = stream.isatty()

    def on_progress(p):
        if live:
            print(f"\r  window {p['window'] + 1}/{p['n_windows']}  iteration {p['iteration']}/{p['iterations']}  "
                  f"best loss {p['best_loss']:.4f}  evaluations {p['evaluations']}  eta {p['eta_s']:.0f} s   ",
                  end="", file=stream, flush=True)

    def on_window(w):
        print(("\r" if live else "") + f"  window frames {w.start}-{w.end - 1}: loss {w.loss_history[0]:.4f} -> "
              f"{w.loss_history[-1]:.4f}, {w.evaluations} rollouts, {w.wall_s:.1f} s" + (" " * 20 if live else ""),
              file=stream, flush=True)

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
            from .detect import detect_video  # optional install group `detect`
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
        result = reconstruct(detections, budget=args.budget, workers=args.workers, ground=ground, scene=scene,
                             seed=args.seed, executor=args.executor, height_m=args.height, mass_kg=args.mass,
                             fx=args.fx, on_progress=on_progress, on_window=on_window, physics=not args.no_physics,
                             segments=args.segments, optimize=config_for_budget(args.budget, seed=args.seed, **reanchor))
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
    for track in ("kinematic", "physics"):
        if track in m:
            print(f"  {track:9s} " + "  ".join(f"{k} {v:.3g}" for k, v in m[track].items()))
    for sm in (result.get("segments") or {}).get("seams", []):
        j = sm["jump"]
        print(f"  seam at frame {sm['frame']}: replay vs segment's own state: root {100 * j['root_pos_m']:.1f} cm, "
              f"{j['root_orient_deg']:.1f} deg, joints {j['joint_rms_deg']:.1f} deg RMS, COM velocity {j['com_vel_mps']:.2f} m/s")
    if result.get("segments"):
        lo = result["segments"]["loss"]
        re = (result["segments"].get("reanchored") or {}).get("replay") or []
        print(f"  loss of the replay of the joined controls {lo['replay']:.3f} vs the segments' own {lo['segments']:.3f} "
              f"(x{lo['ratio']:.2f})" + (f"; it re-anchored after frame(s) {', '.join(map(str, re))}" if re else ""))
    t = m["timing"]
    print(f"  wall {t['wall_s']:.1f} s for {t['video_s']:.2f} s of video ({t['wall_s_per_video_s']:.1f} s per second)"
          + (f", {t['rollouts']} rollouts, {t['rollouts_per_s']:.0f}/s, overhead x{t.get('rollout_overhead', float('nan')):.2f}"
             if "rollouts" in t else ""))
