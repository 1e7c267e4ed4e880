"""Error budget of the physics stage: on exact input, how much of the physics track's error is the
controller's, the optimizer's and the objective's (docs/design/error-budget.md).

    .venv/bin/python -m physmotion.bench.budget [--clips walk,run,...] [--frames 40]
        [--budgets fast,default,paper,paper4x] [--max-rollouts 7200] [--big-clips dance_a]
        [--optimize JSON] [--seed 0] [--workers N] [--out DIR]

Input: the benchmark clips (synth.make_clip) without noise (preset "none") and with the known ground,
their first `--frames` frames. The kinematic stage runs once per clip; every part uses its track.

1. controller: the kinematic targets played open loop (no optimization, one window over every frame,
   no re-anchoring, the start velocity a finite difference): COM distance and pelvis angle from the
   kinematic track at 0.1 / 0.33 / 0.67 / 1.0 s, mean joint angle error against the kinematic joint
   rotations the targets come from, and the track's MPJPE-G / velocity error against the mocap.
2. optimizer: CMA-ES on the first window alone (from the kinematic state, as a real run starts) at
   each budget; the window loss it reaches, its loss history, and the window's MPJPE-G / velocity
   error against the mocap. Budgets above `default`'s rollouts run only on `--big-clips` and are cut
   to `--max-rollouts` rollouts (generations dropped, popsize kept); the report says what was cut.
3. objective: the same window's loss, term by term, of trajectories that no rollout produced (the
   kinematic track, and the truth: the pose of this body closest to the mocap's points, fitted here),
   beside the open-loop and optimized rollouts: whether the loss minimum sits on the truth.

`--optimize` takes OptimizeConfig fields as JSON, as `physmotion bench --optimize` does (weights by
name); they pass through `config_for_budget` into every part, so a controller setting is budgeted by
the same command. Prints the three tables and writes DIR/budget.md and DIR/budget.json.
Quaternions: x, y, z, w.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..body.rotation import matrix_to_quat, quat_angle, quat_to_matrix, quat_to_rotvec, rotvec_to_matrix, rotvec_to_quat
from ..io.result import track_dict
from ..io.schema import to_plain, write_atomic
from ..physics.executors.local import InlineExecutor
from ..physics.optimize import (
    BUDGETS,
    OptimizeConfig,
    PhysicsProblem,
    config_for_budget,
    initial_state,
    plan_windows,
    replay_windows,
    tracking_error,
    window_context,
)
from ..physics.rollout import Evaluator, WindowRecord
from ..physics.sim import SimState
from ..reconstruct import Reconstruction
from .metrics import score_track
from .synth import TRAIN_CLIPS, clip_names, make_clip

AT_S = (0.1, 0.33, 0.67, 1.0)
"""Times (s) at which the open-loop body's distance from its track is read."""
PRESETS = {**{k: (v["popsize"], v["iterations"]) for k, v in BUDGETS.items()}, "paper4x": (200, 4000)}
"""Budget names -> (popsize, generations). paper4x: four times the paper's rollouts per window."""
DEFAULT_BUDGETS = "fast,default,paper,paper4x"
BIG_ROLLOUTS = BUDGETS["default"]["popsize"] * BUDGETS["default"]["iterations"]
"""Budgets with more rollouts per window than `default` run only on --big-clips."""
METRICS = ("mpjpe_g_mm", "vel_err_m_s")
ENGINE = (
    "body/model",
    "physics/sim",
    "physics/rollout",
    "physics/optimize",
    "physics/losses",
    "physics/executors/local",
    "reconstruct",
    "kinematic/fit",
    "bench/synth",
    "bench/mocap",
    "bench/metrics",
    "io/result",
)
"""The modules whose state the figures depend on (the report names those that differ from the commit)."""

Poses = tuple  # (base_pos (F, 3), base_quat (F, 4), joint_quat (F, J, 4)): one pose per frame


# --- budgets ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Budget:
    label: str
    """As asked: a preset name (fast, default, paper, paper4x) or POPSIZExGENERATIONS."""
    popsize: int
    iterations: int
    """Generations asked for."""
    run_iterations: int
    """Generations run (fewer where --max-rollouts cut the budget; 0: not run at all)."""

    @property
    def rollouts(self) -> int:
        return self.popsize * self.run_iterations

    @property
    def cut(self) -> bool:
        return self.run_iterations < self.iterations

    @property
    def big(self) -> bool:
        return self.popsize * self.iterations > BIG_ROLLOUTS

    @property
    def name(self) -> str:
        asked = f"{self.popsize}×{self.iterations}"
        if not self.cut:
            return asked if self.label == asked.replace("×", "x") else f"{self.label} ({asked})"
        return f"{self.label} cut to {self.popsize}×{self.run_iterations} (of {asked})"

    def to_dict(self) -> dict:
        return {
            "label": self.label,
            "name": self.name,
            "popsize": self.popsize,
            "iterations": self.iterations,
            "run_iterations": self.run_iterations,
            "rollouts": self.rollouts,
            "cut": self.cut,
            "big": self.big,
        }


def parse_budgets(spec: str, max_rollouts: int | None) -> list[Budget]:
    """'fast,default,48x240' -> Budgets, each cut to at most `max_rollouts` rollouts per window (None: uncut)."""
    out = []
    for label in [s.strip() for s in spec.split(",") if s.strip()]:
        if label in PRESETS:
            p, i = PRESETS[label]
        else:
            m = re.fullmatch(r"(\d+)x(\d+)", label)
            if not m or int(m[1]) < 2 or int(m[2]) < 1:
                raise ValueError(
                    f"budget {label!r}: expected one of {', '.join(PRESETS)} or POPSIZExGENERATIONS "
                    "(popsize at least 2), e.g. 48x240"
                )
            p, i = int(m[1]), int(m[2])
        run = i if max_rollouts is None else min(i, max_rollouts // p)
        out.append(Budget(label, p, i, run))
    if not out:
        raise ValueError(f"--budgets {spec!r} names no budget; expected e.g. {DEFAULT_BUDGETS}")
    return out


def parse_optimize(text: str | None) -> dict:
    """--optimize JSON -> OptimizeConfig overrides, checked now (a typo fails before the first clip)."""
    if not text:
        return {}
    try:
        over = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"--optimize is not JSON ({e.msg} at character {e.pos}): {text!r}") from None
    if not isinstance(over, dict):
        raise ValueError(
            f'--optimize: expected a JSON object of OptimizeConfig fields, e.g. {{"motor_gain": 8}}; got {text!r}'
        )
    fixed = sorted({"popsize", "iterations", "seed"} & set(over))
    if fixed:
        raise ValueError(
            f"--optimize sets {fixed}: the budgets set popsize and iterations (--budgets 48x240) and --seed the seed"
        )
    try:
        config_for_budget("default", **json.loads(text))
    except TypeError as e:  # dataclasses.replace names the unknown field
        raise ValueError(
            f"--optimize: {e}; the fields are those of physmotion.physics.optimize.OptimizeConfig "
            "(weights: of physmotion.physics.losses.LossWeights)"
        ) from None
    return over


def budget_config(b: Budget, overrides: dict, seed: int) -> OptimizeConfig:
    """The optimizer's settings for budget b: `default` with b's popsize and generations run, then `overrides`."""
    return config_for_budget(
        "default", **{**overrides, "popsize": b.popsize, "iterations": b.run_iterations, "seed": seed}
    )


def _at_fps(cfg: OptimizeConfig, fps: float) -> OptimizeConfig:
    """cfg with its window in frames at `fps` (OptimizeConfig.at_fps where the settings size windows in seconds)."""
    at = getattr(cfg, "at_fps", None)
    return at(fps) if at is not None else cfg


# --- one clip ---------------------------------------------------------------------------------------


@dataclass
class Case:
    """One clip on exact input: its kinematic stage (the Reconstruction) and its mocap truth (synth.make_clip)."""

    name: str
    rec: Reconstruction
    gt: dict

    @property
    def prob(self) -> PhysicsProblem:
        return self.rec.prob


def load_case(name: str, frames: int, seed: int = 0) -> Case:
    det, gt = make_clip(name, seed=seed, noise="none", max_frames=frames)
    return Case(name, Reconstruction(det, ground=gt["ground"]), gt)


def kinematic_poses(prob: PhysicsProblem, frames) -> Poses:
    f = np.asarray(frames)
    return prob.root_pos[f], prob.root_quat[f], prob.joint_quat[f]


def rollout_poses(start: SimState, rec: WindowRecord) -> Poses:
    """The start state's pose, then every frame the rollout recorded (its whole window, overlap included)."""
    return (
        np.concatenate([start.base_pos[None], rec.base_pos]),
        np.concatenate([start.base_quat[None], rec.base_quat]),
        np.concatenate([start.joint_quat[None], rec.joint_quat]),
    )


def pose_points(prob: PhysicsProblem, base_pos, base_quat, joint_quat) -> np.ndarray:
    """(..., P, 3) every named body point of a pose (or of a pose per frame)."""
    sk, b = prob.body.skeleton, prob.body
    R, p = sk.fk(b.shape, base_pos, quat_to_matrix(base_quat), quat_to_matrix(joint_quat))
    return sk.points(b.shape, R, p)


def score_poses(case: Case, frames, poses: Poses) -> dict:
    """The benchmark's metrics (metrics.score_track) of a pose sequence covering `frames`, against the mocap."""
    prob = case.prob
    track, _, _ = track_dict(
        prob.body, poses[0], quat_to_matrix(poses[1]), quat_to_rotvec(poses[2]), prob.T_cam_world, frames=list(frames)
    )
    m = score_track(track, case.gt, prob.camera, prob.fps, prob.body.skeleton.result_joints)
    return {k: float(m[k]) for k in ("mpjpe_g_mm", "mpjpe_pa_mm", "vel_err_m_s", "err_2d_px", "jitter_ratio")}


# --- 1. the controller ----------------------------------------------------------------------------


def open_loop_config(T: int, overrides: dict | None = None) -> OptimizeConfig:
    """Settings of an open-loop run over T frames: one window over all of them, no re-anchoring."""
    return config_for_budget(
        "fast", **{**(overrides or {}), "reanchor_com_m": 0, "window_frames": T, "overlap_frames": 0}
    )


def open_loop(rec: Reconstruction, cfg: OptimizeConfig, scene: dict | None = None) -> WindowRecord:
    """The kinematic targets played with zero offsets from the kinematic state at frame 0 (cfg from
    open_loop_config): what the controller does on its own. scene: another scene (default: the reconstruction's)."""
    ex = InlineExecutor(rec.body, rec.scene if scene is None else scene, rec.dt_s(cfg), cfg.solver_iterations)
    try:
        return replay_windows(rec.prob, ex, cfg, {})[0].record
    finally:
        ex.close()


def controller_row(case: Case, overrides: dict) -> tuple[dict, WindowRecord]:
    """Part 1 for one clip: (its row, the open-loop record)."""
    prob = case.prob
    T = prob.T
    cfg = open_loop_config(T, overrides)
    r = open_loop(case.rec, cfg)
    at = {}
    for t in AT_S:
        f = int(round(t * prob.fps))
        if 1 <= f < T:
            com, root = tracking_error(prob, r.states[f - 1], f)
            at[f"{t:g}"] = {"frame": f, "com_cm": 100 * com, "pelvis_deg": root}
        else:
            at[f"{t:g}"] = None
    moving = ~prob.body.skeleton.joint_fixed  # the toes are locked in the simulation
    err = np.degrees(2 * quat_angle(r.joint_quat, prob.joint_quat[1:]))[:, moving]  # (T - 1, J moving)
    n = max(1, min(len(err), int(round(0.33 * prob.fps))))
    frames = list(range(T))
    start = initial_state(prob, 0)
    row = {
        "clip": case.name,
        "frames": T,
        "at": at,
        "joint_err_deg_first": float(err[:n].mean()),
        "joint_err_first_frames": n,
        "joint_err_deg_all": float(err.mean()),
        "open_loop": score_poses(case, frames, rollout_poses(start, r)),
        "kinematic": score_poses(case, frames, kinematic_poses(prob, frames)),
    }
    return row, r


# --- the truth on the body ----------------------------------------------------------------------------


def truth_on_body(
    prob: PhysicsProblem, gt: dict, frames, iterations: int = 30, reg_m_per_rad: float = 0.05, points=None
) -> dict:
    """The mocap mapped to this body (its shape fixed), per frame: the pose whose named points (default: the
    result joints, which the benchmark matches to the mocap by name) are closest to the mocap's. Damped
    Gauss-Newton from the kinematic pose, joint rotations within the body's limits, and a pull of
    `reg_m_per_rad` towards the kinematic rotations, which keeps what the joint centres leave free (a limb's
    twist, the wrists, the neck against the head) where the kinematic track has it instead of letting it
    wander for a fraction of a millimetre. Returns {"poses": (base_pos, base_quat, joint_quat) per frame,
    "residual_mm": the mean distance left to the mocap's points, "points": how many}."""
    sk, shape = prob.body.skeleton, prob.body.shape
    f = np.asarray(frames)
    names = list(gt["point_names"])
    want = sk.result_joints if points is None else points
    common = [n for n in want if n in names]
    si, gi = np.array([sk.point_names.index(n) for n in common]), np.array([names.index(n) for n in common])
    T_world_cam = np.linalg.inv(prob.T_cam_world)
    target = np.asarray(gt["points_cam"], float)[f][:, gi] @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]  # (F, n, 3)
    F, J = len(f), sk.n_joints
    n = 6 + 3 * J
    lim = sk.joint_limits
    lo = np.concatenate([np.full(6, -np.inf), lim[..., 0].ravel()])
    hi = np.concatenate([np.full(6, np.inf), lim[..., 1].ravel()])
    R_ref = prob.root_R[f]
    X0 = np.clip(np.concatenate([prob.root_pos[f], np.zeros((F, 3)), prob.joint_rotvec[f].reshape(F, -1)], 1), lo, hi)

    def pose(X):
        return X[:, :3], R_ref @ rotvec_to_matrix(X[:, 3:6]), rotvec_to_matrix(X[:, 6:].reshape(F, J, 3))

    def residuals(X):
        pts = sk.points(shape, *sk.fk(shape, *pose(X)))[:, si]
        return np.concatenate([(pts - target).reshape(F, -1), reg_m_per_rad * (X[:, 6:] - X0[:, 6:])], 1)

    X, lam, h = X0.copy(), np.full(F, 1e-3), 1e-6
    r0 = residuals(X)
    cost = (r0**2).sum(1)
    eye = np.eye(n)
    for _ in range(iterations):
        Jac = np.empty((F, r0.shape[1], n))
        for k in range(n):
            Xk = X.copy()
            Xk[:, k] += h
            Jac[:, :, k] = (residuals(Xk) - r0) / h
        H = np.einsum("tmi,tmj->tij", Jac, Jac) + lam[:, None, None] * eye
        g = np.einsum("tmi,tm->ti", Jac, r0)
        act = ((X <= lo + 1e-9) & (g > 0)) | ((X >= hi - 1e-9) & (g < 0))  # at a limit and pushing out: held
        H = np.where(act[:, :, None] | act[:, None, :], 0.0, H) + act[:, :, None] * eye
        dX = -np.linalg.solve(H, np.where(act, 0.0, g)[..., None])[..., 0]
        Xn = np.clip(X + dX, lo, hi)
        rn = residuals(Xn)
        cn = (rn**2).sum(1)
        ok = cn < cost
        X[ok], r0[ok], cost[ok] = Xn[ok], rn[ok], cn[ok]
        lam = np.where(ok, lam / 3, lam * 10)
    pos, R, joint_R = pose(X)
    pts = sk.points(shape, *sk.fk(shape, pos, R, joint_R))[:, si]
    return {
        "poses": (pos, matrix_to_quat(R), rotvec_to_quat(X[:, 6:].reshape(F, J, 3))),
        "residual_mm": float(1000 * np.linalg.norm(pts - target, axis=-1).mean()),
        "points": len(common),
    }


# --- 3. the objective -----------------------------------------------------------------------------------


class Scorer:
    """The objective of one window on any pose sequence, as if a rollout had produced it: the rollout
    Evaluator's own terms and weights (so a changed term is scored here too), with the window's references
    (the kinematic track and the detections) and the sequence's own first frame as the start (what the COM,
    feet, joint velocity and TV terms difference against)."""

    def __init__(self, rec: Reconstruction, cfg: OptimizeConfig):
        self.prob, self.cfg = rec.prob, cfg
        self.ev = Evaluator(rec.body, rec.scene, rec.dt_s(cfg), cfg.solver_iterations)
        if not hasattr(self.ev, "_loss"):
            raise RuntimeError(
                "rollout.Evaluator has no _loss(params, base_pos, base_quat, joint_quat) any more; "
                "bench_budget scores trajectories through it: update Scorer.__call__"
            )

    def __call__(self, start: int, end: int, poses: Poses, params: np.ndarray | None = None) -> dict:
        """poses: frames start .. end-1 (the first one the start). Returns {"loss", "terms", "weighted"}."""
        prob = self.prob
        bp, bq, jq = (np.asarray(a, float) for a in poses)
        if len(bp) != end - start:
            raise ValueError(f"{len(bp)} poses for the window of frames {start}..{end - 1}; expected {end - start}")
        J = jq.shape[1]
        state = SimState(bp[0], bq[0], np.zeros(3), np.zeros(3), jq[0], np.zeros((J, 3)))
        j0 = pose_points(prob, bp[0], bq[0], jq[0])[prob.body.skeleton.result_idx]
        ctx = window_context(prob, self.cfg, 0, start, end, state, np.stack([j0, j0]), kinematic_start=True)
        self.ev.set_context(ctx)
        x = np.zeros(ctx.n_params) if params is None else np.asarray(params, float)
        loss, terms = self.ev._loss(x, bp[1:], bq[1:], jq[1:])  # no public way to score given poses
        w = self.cfg.weights
        weighted = {k: float(getattr(w, k) * v) for k, v in terms.items() if hasattr(w, k)}
        return {"loss": float(loss), "terms": {k: float(v) for k, v in terms.items()}, "weighted": weighted}

    def close(self):
        self.ev.close()


def objective_row(scorer: Scorer, case: Case, window: tuple, poses: Poses, params=None) -> dict:
    s, e = window[0], window[1]
    return {**scorer(s, e, poses, params), **score_poses(case, range(s, e), poses)}


# --- the whole run ------------------------------------------------------------------------------------------


def _code_state() -> dict:
    """The commit the engine ran from, and which of the engine's files differed from it (figures belong to a code
    state)."""
    import subprocess

    root = Path(__file__).resolve().parents[3]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "diff", "--name-only", "HEAD", "--", *(f"backend/physmotion/{m}.py" for m in ENGINE)],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.split()
    except (OSError, subprocess.SubprocessError):
        return {}
    return {"commit": head, "modified": sorted(Path(d).stem for d in dirty)}


def _mean(vals) -> float | None:
    v = [x for x in vals if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else None


def run_budget(
    clips,
    frames: int = 40,
    budgets: str = DEFAULT_BUDGETS,
    overrides: dict | None = None,
    seed: int = 0,
    workers: int | None = None,
    max_rollouts: int | None = 7200,
    big_clips=("dance_a",),
    on_log=print,
    on_update=None,
) -> dict:
    """All three parts on `clips`; returns the report (see render_markdown). on_update(report) after every step."""
    t_all = time.time()
    overrides = dict(overrides or {})
    plan = parse_budgets(budgets, max_rollouts)
    cfg0 = budget_config(plan[0], overrides, seed)
    report = {
        "config": {
            "clips": list(clips),
            "frames": frames,
            "seed": seed,
            "optimize": overrides,
            "budgets": [b.to_dict() for b in plan],
            "max_rollouts": max_rollouts,
            "big_clips": [c for c in big_clips if c in clips],
            "workers": workers,
            "noise": "none",
            "ground": "known",
            "load_start": list(os.getloadavg()),
            "code": _code_state(),
        },
        "controller": {"rows": []},
        "optimizer": {"rows": {}, "not_run": []},
        "objective": {"rows": {}},
        "truth": {},
        "checks": {},
    }
    cases, scorers, windows = {}, {}, {}

    def update():
        report["wall_s"] = time.time() - t_all
        if on_update:
            on_update(report)

    try:
        for name in clips:
            t0 = time.time()
            case = cases[name] = load_case(name, frames, seed)
            prob = case.prob
            row, ol = controller_row(case, overrides)
            report["controller"]["rows"].append(row)
            win = windows[name] = plan_windows(prob.T, _at_fps(cfg0, prob.fps))[0]
            s, e = win[0], win[1]
            truth = truth_on_body(prob, case.gt, range(s, e))
            report["truth"][name] = {
                "residual_mm": truth["residual_mm"],
                "points": truth["points"],
                "frames": [s, e - 1],
            }
            sc = scorers[name] = Scorer(case.rec, cfg0)
            start = initial_state(prob, s)
            ol_poses = tuple(a[: e - s] for a in rollout_poses(start, ol))
            report["objective"]["rows"][name] = {
                "kinematic": objective_row(sc, case, win, kinematic_poses(prob, range(s, e))),
                "truth": objective_row(sc, case, win, truth["poses"]),
                "open loop": objective_row(sc, case, win, ol_poses),
            }
            report["optimizer"]["rows"][name] = {}
            on_log(
                f"[budget] {name}: kinematic stage, open loop and truth fit in {time.time() - t0:.1f} s "
                f"(truth {truth['residual_mm']:.1f} mm from the mocap's points)"
            )
            update()
        order = [b for b in plan if not b.big] + [b for b in plan if b.big]
        for b in order:
            names = [c for c in clips if not b.big or c in big_clips]
            if b.run_iterations < 1 or not names:
                report["optimizer"]["not_run"].append(
                    {
                        "budget": b.name,
                        "why": "fewer rollouts allowed (--max-rollouts) than one generation"
                        if b.run_iterations < 1
                        else "no --big-clips among --clips",
                    }
                )
                continue
            if b.big and len(names) < len(clips):
                report["optimizer"]["not_run"].append(
                    {
                        "budget": b.name,
                        "clips": [c for c in clips if c not in names],
                        "why": "over default's rollouts: only on --big-clips",
                    }
                )
            cfg = budget_config(b, overrides, seed)
            for name in names:
                case, win, sc = cases[name], windows[name], scorers[name]
                t0 = time.time()
                w = case.rec.optimize(cfg, workers=workers, frames=(0, 1))[0]
                wall = time.time() - t0
                start = initial_state(case.prob, w.start)
                poses = rollout_poses(start, w.record)
                obj = objective_row(sc, case, win, poses, w.x)
                report["objective"]["rows"][name][b.name] = obj
                report["optimizer"]["rows"][name][b.name] = {
                    "loss": float(w.record.loss),
                    "history": [float(v) for v in w.loss_history],
                    "evaluations": int(w.evaluations),
                    "wall_s": wall,
                    "rollouts_per_s": w.evaluations / max(wall, 1e-9),
                    **{k: obj[k] for k in METRICS},
                }
                report["checks"].setdefault(name, {})[b.name] = {
                    "rescored_minus_loss": obj["loss"] - float(w.record.loss),
                    "open_loop_minus_first": report["objective"]["rows"][name]["open loop"]["loss"]
                    - float(w.loss_history[0]),
                }
                on_log(
                    f"[budget] {name} {b.name}: loss {w.loss_history[0]:.4f} -> {w.record.loss:.4f}, "
                    f"MPJPE-G {obj['mpjpe_g_mm']:.1f} mm, vel {obj['vel_err_m_s']:.3f} m/s, {w.evaluations} rollouts "
                    f"in {wall:.0f} s"
                )
                update()
    finally:
        for sc in scorers.values():
            sc.close()
    report["config"]["load_end"] = list(os.getloadavg())
    update()
    return report


def _summaries(report: dict) -> dict:
    """Means over clips: part 1 per column, part 3 per trajectory (over the clips that have it)."""
    rows = report["controller"]["rows"]
    ctl = {}
    if rows:
        for t in AT_S:
            k = f"{t:g}"
            ctl[k] = {q: _mean([(r["at"][k] or {}).get(q) for r in rows]) for q in ("com_cm", "pelvis_deg")}
        for q in ("joint_err_deg_first", "joint_err_deg_all"):
            ctl[q] = _mean([r[q] for r in rows])
        for tr in ("open_loop", "kinematic"):
            ctl[tr] = {m: _mean([r[tr][m] for r in rows]) for m in METRICS}
    obj = {}
    by_clip = report["objective"]["rows"]
    trajs = list(dict.fromkeys(t for r in by_clip.values() for t in r))
    for t in trajs:
        have = [r[t] for r in by_clip.values() if t in r]
        keys = list(dict.fromkeys(k for h in have for k in h["weighted"]))
        obj[t] = {
            "clips": len(have),
            "loss": _mean([h["loss"] for h in have]),
            "weighted": {k: _mean([h["weighted"].get(k) for h in have]) for k in keys},
            **{m: _mean([h[m] for h in have]) for m in METRICS},
        }
    return {"controller": ctl, "objective": obj}


# --- the report ---------------------------------------------------------------------------------------------


def _f(v, nd=1) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def _curve_points(runs: dict, pops: dict) -> list[int]:
    """Rollout counts at which the loss histories are read: 0, 100, 300, 1000, 3000, ... and each run's end."""
    ends = {(len(r["history"]) - 1) * pops[k] for k, r in runs.items()}
    grid, v = {0}, 100
    while v < max(ends):
        grid.update(x for x in (v, 3 * v) if x < max(ends))
        v *= 10
    return sorted(grid | ends)


def render_markdown(report: dict) -> str:
    c = report["config"]
    summ = _summaries(report)
    L = [
        "# Error budget of the physics stage",
        "",
        f"Exact input: the first {c['frames']} frames of {', '.join(c['clips'])}, noise `none`, the known ground, "
        f"seed {c['seed']}. Optimize overrides: `{json.dumps(c['optimize'])}`. "
        f"Wall time {report.get('wall_s', 0):.0f} s; load average {c['load_start'][0]:.1f} at the start"
        + (f", {c['load_end'][0]:.1f} at the end" if c.get("load_end") else "")
        + "."
        + (
            f" Code: {c['code']['commit']}"
            + (f" with uncommitted changes to {', '.join(c['code']['modified'])}" if c["code"]["modified"] else "")
            + "."
            if c.get("code")
            else ""
        ),
        "",
    ]
    # part 1
    L += [
        "## 1. The controller (open loop, no optimization)",
        "",
        "COM distance (cm) / pelvis angle (°) from the kinematic track at each time; mean joint angle error against "
        "the kinematic joint rotations (°, actuated joints); MPJPE-G mm / velocity error m/s against the mocap, "
        "open loop and (for reference) the kinematic track, over all frames.",
        "",
    ]
    head = (
        "| clip | "
        + " | ".join(f"{t:g} s" for t in AT_S)
        + " | joints first 0.33 s | joints all | open loop vs mocap | kinematic vs mocap |"
    )
    L += [head, "|" + "---|" * (head.count("|") - 1)]

    def at_cell(a):
        return "—" if not a or a.get("com_cm") is None else f"{_f(a['com_cm'])} / {_f(a['pelvis_deg'], 0)}"

    for r in report["controller"]["rows"]:
        L.append(
            f"| {r['clip']} | "
            + " | ".join(at_cell(r["at"][f"{t:g}"]) for t in AT_S)
            + f" | {_f(r['joint_err_deg_first'])} | {_f(r['joint_err_deg_all'])} | "
            f"{_f(r['open_loop']['mpjpe_g_mm'])} / {_f(r['open_loop']['vel_err_m_s'], 3)} | "
            f"{_f(r['kinematic']['mpjpe_g_mm'])} / {_f(r['kinematic']['vel_err_m_s'], 3)} |"
        )
    s1 = summ["controller"]
    if s1:
        L.append(
            "| **mean** | "
            + " | ".join(at_cell(s1[f"{t:g}"]) for t in AT_S)
            + f" | {_f(s1['joint_err_deg_first'])} | {_f(s1['joint_err_deg_all'])} | "
            f"{_f(s1['open_loop']['mpjpe_g_mm'])} / {_f(s1['open_loop']['vel_err_m_s'], 3)} | "
            f"{_f(s1['kinematic']['mpjpe_g_mm'])} / {_f(s1['kinematic']['vel_err_m_s'], 3)} |"
        )
    # part 2
    opt = report["optimizer"]
    run_names = [b["name"] for b in c["budgets"] if any(b["name"] in r for r in opt["rows"].values())]
    win = next(iter(report["truth"].values()), {}).get("frames", [0, 0])
    L += [
        "",
        "## 2. The optimizer (CMA-ES on the first window)",
        "",
        f"The first window (frames {win[0]}–{win[1]}) alone, from the kinematic state, at each budget: the window loss "
        "CMA-ES ends with · MPJPE-G mm · velocity error m/s of the window against the mocap. `open loop` is the "
        "zero-offset start every budget begins from (its first loss).",
        "",
    ]
    head = "| clip | kinematic | open loop | " + " | ".join(run_names) + " |"
    L += [head, "|" + "---|" * (head.count("|") - 1)]
    obj = report["objective"]["rows"]
    for name, runs in opt["rows"].items():
        o = obj[name]
        cells = [
            f"{_f(o['kinematic']['loss'], 4)} · {_f(o['kinematic']['mpjpe_g_mm'])} · "
            f"{_f(o['kinematic']['vel_err_m_s'], 3)}",
            f"{_f(o['open loop']['loss'], 4)} · {_f(o['open loop']['mpjpe_g_mm'])} · "
            f"{_f(o['open loop']['vel_err_m_s'], 3)}",
        ]
        cells += [
            f"{_f(runs[b]['loss'], 4)} · {_f(runs[b]['mpjpe_g_mm'])} · {_f(runs[b]['vel_err_m_s'], 3)}"
            if b in runs
            else "not run"
            for b in run_names
        ]
        L.append(f"| {name} | " + " | ".join(cells) + " |")
    s3 = summ["objective"]
    mean_cells = []
    for t in ["kinematic", "open loop"] + run_names:
        m = s3.get(t)
        mean_cells.append(
            "—"
            if not m
            else f"{_f(m['loss'], 4)} · {_f(m['mpjpe_g_mm'])} · {_f(m['vel_err_m_s'], 3)}"
            + ("" if m["clips"] == len(opt["rows"]) else f" ({m['clips']} clip{'s' if m['clips'] > 1 else ''})")
        )
    if opt["rows"]:
        L.append("| **mean** | " + " | ".join(mean_cells) + " |")
    timing = []
    for b in c["budgets"]:
        rs = [r[b["name"]] for r in opt["rows"].values() if b["name"] in r]
        if rs:
            timing.append(
                f"{b['name']}: {b['rollouts']} rollouts a window, {_f(_mean([r['wall_s'] for r in rs]), 0)} s a "
                f"window ({_f(_mean([r['rollouts_per_s'] for r in rs]), 0)} rollouts/s)"
            )
    if timing:
        L += ["", "Cost: " + "; ".join(timing) + "."]
    for nr in opt["not_run"]:
        L.append(
            f"Not run: {nr['budget']}"
            + (f" on {', '.join(nr['clips'])}" if nr.get("clips") else "")
            + f" ({nr['why']})."
        )
    cut = [b for b in c["budgets"] if b["cut"] and b["run_iterations"] > 0]
    if cut:
        L.append(
            "Cut budgets keep their popsize and run fewer generations; CMA-ES's covariance is diagonal below 20 000 "
            "rollouts a window (optimize.cma_options), so a cut run is not the start of its uncut run where that one "
            "would be full."
        )
    for name in c["big_clips"]:
        runs = opt["rows"].get(name, {})
        if not runs:
            continue
        pops = {b["name"]: b["popsize"] for b in c["budgets"]}
        pts = _curve_points(runs, pops)
        L += [
            "",
            f"Loss history on {name} (best window loss after that many rollouts):",
            "",
            "| rollouts | " + " | ".join(runs) + " |",
            "|" + "---|" * (len(runs) + 1),
        ]
        for p in pts:
            cells = []
            for k, r in runs.items():
                g = p // pops[k]
                cells.append(_f(r["history"][g], 4) if g < len(r["history"]) else "")
            L.append(f"| {p} | " + " | ".join(cells) + " |")
    # part 3
    L += [
        "",
        "## 3. The objective (the window's loss on trajectories no rollout produced)",
        "",
        "Mean over the clips of the first window's loss and its weighted terms (as the optimizer sees them), and the "
        "window's MPJPE-G mm / velocity error m/s against the mocap. `truth`: the mocap mapped to this body, the pose "
        "whose joint centres are closest to the mocap's (fitted per frame; "
        + ", ".join(f"{k} {_f(v['residual_mm'])} mm" for k, v in report["truth"].items())
        + " from them: the body's proportions are the kinematic stage's).",
        "",
    ]
    keys = list(dict.fromkeys(k for m in s3.values() for k in m["weighted"]))
    head = "| trajectory | clips | loss | " + " | ".join(keys) + " | MPJPE-G | vel |"
    L += [head, "|" + "---|" * (head.count("|") - 1)]
    for t, m in s3.items():
        L.append(
            f"| {t} | {m['clips']} | {_f(m['loss'], 4)} | "
            + " | ".join(_f(m["weighted"].get(k), 4) for k in keys)
            + f" | {_f(m['mpjpe_g_mm'])} | {_f(m['vel_err_m_s'], 3)} |"
        )
    trajs = list(s3)
    L += [
        "",
        "Per clip, loss (MPJPE-G mm):",
        "",
        "| clip | " + " | ".join(trajs) + " |",
        "|" + "---|" * (len(trajs) + 1),
    ]
    for name, rows in obj.items():
        L.append(
            f"| {name} | "
            + " | ".join(f"{_f(rows[t]['loss'], 4)} ({_f(rows[t]['mpjpe_g_mm'])})" if t in rows else "" for t in trajs)
            + " |"
        )
    worst = max((abs(v["rescored_minus_loss"]) for ch in report["checks"].values() for v in ch.values()), default=0.0)
    worst_ol = max(
        (abs(v["open_loop_minus_first"]) for ch in report["checks"].values() for v in ch.values()), default=0.0
    )
    L += [
        "",
        f"Checks: the optimized rollouts rescored here differ from the optimizer's own loss by at most {worst:.2g}; "
        f"the open-loop rollout's loss from each run's first loss by at most {worst_ol:.2g}.",
    ]
    return "\n".join(L) + "\n"


def write_report(report: dict, out_dir) -> None:
    out = Path(out_dir)
    write_atomic(out / "budget.json", json.dumps(to_plain(_json_safe(report)), indent=1).encode())
    write_atomic(out / "budget.md", render_markdown(report).encode())


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (float, np.floating)) and not np.isfinite(x):
        return None
    return x


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m physmotion.bench.budget", description=__doc__.splitlines()[0])
    ap.add_argument("--clips", default=",".join(TRAIN_CLIPS), help="comma-separated clips, or train / heldout / all")
    ap.add_argument("--frames", type=int, default=40, help="first N frames of each clip (part 1 runs over all of them)")
    ap.add_argument(
        "--budgets",
        default=DEFAULT_BUDGETS,
        help=f"comma-separated: {', '.join(f'{k} ({p}x{i})' for k, (p, i) in PRESETS.items())} or POPSIZExGENERATIONS",
    )
    ap.add_argument(
        "--max-rollouts",
        type=int,
        default=7200,
        help="cut any budget to at most this many rollouts per window (fewer generations); 0: no cut",
    )
    ap.add_argument(
        "--big-clips", default="dance_a", help=f"the clips on which budgets over {BIG_ROLLOUTS} rollouts run"
    )
    ap.add_argument(
        "--optimize", default=None, help="JSON: OptimizeConfig fields over every budget, as bench --optimize"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--workers", type=int, default=None, help="rollout worker processes (default: one per core; 0: inline)"
    )
    ap.add_argument("--out", default="budget-out")
    args = ap.parse_args(argv)
    try:
        clips = clip_names(args.clips)
        overrides = parse_optimize(args.optimize)
        parse_budgets(args.budgets, None)
    except ValueError as e:
        ap.error(str(e))
    if args.frames < 4:
        ap.error(f"--frames {args.frames}: need at least 4")
    big = [s.strip() for s in args.big_clips.split(",") if s.strip()]
    report = run_budget(
        clips,
        args.frames,
        args.budgets,
        overrides,
        args.seed,
        args.workers,
        args.max_rollouts or None,
        big,
        on_log=lambda m: print(m, file=sys.stderr, flush=True),
        on_update=lambda r: write_report(r, args.out),
    )
    print(render_markdown(report))
    print(f"written: {Path(args.out) / 'budget.md'}, {Path(args.out) / 'budget.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
