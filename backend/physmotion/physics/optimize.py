"""Trajectory optimization (paper §3.2): CMA-ES over B-spline control offsets, window by window.

Each window starts from the simulated state where the previous window's kept part ended (the
first from the kinematic track with finite-difference velocities). Control targets are the
kinematic joint rotations plus a cubic B-spline offset whose control points CMA-ES searches
(the `cma` package, ask/tell). The ask -> evaluate -> tell loop is ours: evaluation is batched
over the executor's warm workers, progress is reported every generation, cancellation is
checked between generations, and each finished window is handed over at once.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import cma
import numpy as np
from scipy.interpolate import BSpline
from scipy.signal import savgol_filter

from ..bench.metrics import planted_between
from ..body.dynamics import Dynamics
from ..body.model import Body
from ..body.rotation import (
    matrix_to_quat,
    matrix_to_rotvec,
    quat_angle,
    quat_conj,
    quat_mul,
    quat_nlerp,
    quat_to_matrix,
    quat_to_rotvec,
    rotvec_to_matrix,
    rotvec_to_quat,
)
from . import losses
from .rollout import WindowContext, WindowRecord
from .sim import SimState, SimulationDiverged
from .tracking import TrackingGains, frame_reference, step_reference

if TYPE_CHECKING:
    from .executors.local import Executor


class Cancelled(Exception):
    """The user cancelled; the windows finished so far were handed over already."""


@dataclass
class OptimizeConfig:
    """Settings of the physics stage. Presets by name: `BUDGETS`."""

    window_s: float = 16 / 30
    """Length of one optimization window, seconds (16 frames at 30 fps): windows are sized in time, so that a
    5 fps and a 60 fps video simulate the same span open loop."""
    overlap_s: float = 6 / 30
    """Time each window shares with the next, seconds; only the part before it is kept."""
    knot_every_s: float = 8 / 30
    """Spacing of the B-spline control points of the target offsets, seconds."""
    window_frames: int | None = None
    """The window in video frames; None: window_s at the clip's frame rate (see `at_fps`)."""
    overlap_frames: int | None = None
    """The overlap in frames; None: overlap_s at the clip's rate."""
    knot_every_frames: float | None = None
    """The knot spacing in frames; None: knot_every_s at the clip's rate."""
    popsize: int = 12
    """CMA-ES samples per generation."""
    iterations: int = 30
    """CMA-ES generations per window."""
    sigma0: float = 0.03
    """Initial CMA-ES step size, radians of target offset."""
    sim_hz: float = 100.0
    """Approximate physics rate; the step is 1 / (fps * round(sim_hz / fps)) so frames fall on steps."""
    solver_iterations: int = 30
    """Bullet constraint-solver iterations per step. The root assist's constraint, the motors and the contacts are
    solved together; at 10 the solve is left unconverged and the body chatters (figures and cost:
    docs/design/pybullet-facts.md, "The solver needs 30 iterations once the root assist is on")."""
    target_smoothing_frames: int = 0
    """Savitzky-Golay window (frames, odd; 0 = off) applied to the kinematic joint rotations before
    they become control targets: detector noise would otherwise drive the stiff motors."""
    lead_compensation: bool = True
    """Shift targets ahead by the motors' steady-state lag, (1 - a) / a steps with a = motor_gain * 0.2."""
    balance_kp: float = 0.0
    """Ankle feedback on the COM error, rad per m (0: pure open-loop targets, as in the paper)."""
    balance_kd: float = 0.0
    """Ankle feedback on the COM velocity error, rad per m/s."""
    motor_gain: float = 6.0
    """POSITION_CONTROL position gain of every joint motor. Bullet corrects kp * erp (erp = 0.2)
    of the angle error per step and damps joint velocity towards zero, so kp = 1 lags about 0.3 rad
    at walking speeds and sags under gravity. Measured on the walk clip (joint error against the
    targets, 90 Hz): kp 2.5: 20 mm, 5: 9 mm, 7: 7 mm, 10: 7 mm, 15: unstable."""
    opt_dofs: tuple = (
        "spine:xyz",
        "chest:xz",
        "l_hip:xyz",
        "r_hip:xyz",
        "l_knee:x",
        "r_knee:x",
        "l_ankle:xz",
        "r_ankle:xz",
        "l_shoulder:xz",
        "r_shoulder:xz",
    )
    """Degrees of freedom whose targets CMA-ES offsets ("joint:axes", axes of the joint's rotation
    vector: x lateral, y vertical, z forward); the others follow the kinematic track. The trunk, hips,
    knees and ankles carry balance; fewer dimensions let a small budget converge."""
    reanchor_com_m: float = 0.08
    """Re-anchoring (0: off): when a window ends with the simulated COM this far (m) from the
    kinematic COM, or the pelvis `reanchor_root_deg` off, the body has lost track (fallen, spun
    away) and no later window can bring it back; the next window then starts again from the
    kinematic state instead. Each re-anchoring is a state jump that the result reports (frame,
    COM and pelvis errors); the motion between two of them is physically consistent. The bound's
    measured trade-off (fewer jumps against a body that stays on the video): docs/design/engine.md,
    "Re-anchoring"."""
    reanchor_root_deg: float = 15.0
    """Pelvis orientation error that counts as lost track (with reanchor_com_m > 0)."""
    reanchor_retry: bool = True
    """When a window that started from its predecessor's simulated end state (within the bound above) ends
    lost, optimize it once more from the kinematic state at its own first frame, and keep that if it then
    ends within the bound: the state jump falls where the body was still close to its track rather than where
    it had already drifted away (figures: docs/design/engine.md, "Re-anchoring")."""
    reanchor_blend_s: float = 0.1
    """Crossfade a re-anchoring over this long (3 frames at 30 fps; at most the overlap - 1 frames; 0: a
    one-frame jump): the frames after the jump, which the lost window also simulated, show its pose fading
    into the restarted window's (positions linear, rotations nlerp). Shown poses only: every state stays the
    simulated one. Longer fades cost MPJPE-G (the lost pose is off), shorter ones jitter."""
    reanchor_blend_frames: int | None = None
    """The crossfade in frames; None: reanchor_blend_s at the clip's rate."""
    start_velocity_sigma: tuple = (0.08, 0.08)
    """Search the root's start velocity too (m/s, rad/s: the initial CMA-ES step of its 3 linear and 3
    angular components; () or 0: off) in every window that starts from the kinematic state (the first,
    and the one after a re-anchoring). That state's velocity is a finite difference of the kinematic
    track, a guess; the velocity is part of the unknown initial state, not a force: the motion from it on
    is simulated (figures: docs/design/engine.md, "The start velocity is searched")."""
    start_velocity_pivot: bool = True
    """Where the start frame has a planted foot, realize the searched start velocity as a rotation of the
    whole body about the planted sole points (a free root velocity would slide the foot; measured no
    different on the mini bench, kept for that reason)."""
    seam_rate: bool = True
    """Where a window continues the one before, fix its second B-spline control point too, so that the target
    offsets' rate, not only their value, is continuous at the seam (one control point less to search per degree
    of freedom). Off, each window's offsets left the seam at a rate of their own, the motors followed the kink
    and the swinging foot's acceleration spiked at every window start (figures: docs/design/engine.md, "Seams
    continuous in rate")."""
    independent_windows: bool = False
    """The paper's protocol for its Human3.6M table (§4): every window starts from the kinematic
    track at its first frame (not from the previous window's end), and the windows are joined by
    the crossfade above. Each window is physically simulated; the joins are not. Off (default):
    windows chain through their simulated end states, re-anchoring only where the body is lost."""
    controller: str = "aia"
    """How the joints are driven. "aia": Bullet's POSITION_CONTROL motors servo to the targets (the paper's;
    they ignore target velocities). "track": physmotion.physics.tracking, torques from the targets, their velocities and
    accelerations, with the contact forces planned so that the centre of mass follows (the pelvis is still
    moved by contact forces only)."""
    tracking: TrackingGains = field(default_factory=TrackingGains)
    """Gains and weights of the "track" controller."""
    root_assist_hz: float = 3.0
    """How fast the root assist pulls the pelvis back to its track (1/(2 pi) of the rate of a first-order pull,
    on top of the track's own velocity): slow enough to leave the video's frame noise out."""
    root_assist: float = 0.3
    """Bound of the root assist, in body weights (0: off, the paper's, and the `paper` preset's: the pelvis moves by
    contact forces only).
    The assist is a residual force on the pelvis (residual force control, Yuan & Kitani 2020): each step it pulls
    the pelvis towards the kinematic track's, as hard as this bound allows on each axis (the same number in N m
    bounds its torque's). It keeps the body on its track where the motors alone lose it (a fall, then a
    re-anchoring's jump), at the price of a force no muscle makes; the result reports it per window
    (docs/design/engine.md, "Root assist")."""
    optimizer: str = "cma"
    """How a window's controls are searched. "cma": CMA-ES (the paper's), popsize x iterations rollouts.
    "lm": Levenberg-Marquardt on the loss written as residuals (losses.py), its Jacobian by finite differences
    (n_params + 3 rollouts an iteration, in one batch), within the same number of rollouts; it stops early once
    a step no longer lowers the loss."""
    lm_step: float = 0.01
    """"lm": finite-difference step of each parameter (radians of target offset; the start velocity's are scaled
    as CMA-ES's)."""
    weights: losses.LossWeights = field(default_factory=losses.LossWeights)
    """Loss weights (paper eq. 1-5 and the joint-limit term)."""
    seed: int = 0
    """Seed of CMA-ES (each window adds its index)."""

    def at_fps(self, fps: float) -> "OptimizeConfig":
        """These settings for a clip at `fps`: the window, overlap and knot spacing in frames (the frames fields
        where given, else the seconds fields at this rate; at least 4 frames a window, the overlap at most the
        window - 2, knots at least a frame apart: what the cubic B-spline and the handover need)."""
        check_rate(fps)
        w = self.window_frames if self.window_frames is not None else max(4, int(round(self.window_s * fps)))
        o = (
            self.overlap_frames
            if self.overlap_frames is not None
            else min(w - 2, max(0, int(round(self.overlap_s * fps))))
        )
        k = self.knot_every_frames if self.knot_every_frames is not None else max(1.0, self.knot_every_s * fps)
        b = (
            self.reanchor_blend_frames
            if self.reanchor_blend_frames is not None
            else min(max(0, o - 1), int(round(self.reanchor_blend_s * fps)))
        )
        return replace(
            self, window_frames=int(w), overlap_frames=int(o), knot_every_frames=float(k), reanchor_blend_frames=int(b)
        )


# The budgets' measured trade-offs: docs/design/engine.md, "CMA-ES budgets".
BUDGETS = {
    "fast": dict(popsize=12, iterations=30),
    "default": dict(popsize=24, iterations=120),
    "paper": dict(popsize=100, iterations=2000, root_assist=0.0),  # the paper's protocol: no residual force
}


def config_for_budget(budget: str, **overrides) -> OptimizeConfig:
    """The preset `budget` with `overrides` (OptimizeConfig fields). `weights` may be a LossWeights or a dict
    of some of its fields over the default weights, as settings files and the engine scripts give them."""
    if budget not in BUDGETS:
        raise ValueError(f"unknown budget {budget!r}; expected one of {', '.join(BUDGETS)}")
    if isinstance(overrides.get("weights"), dict):
        overrides["weights"] = replace(losses.LossWeights(), **overrides["weights"])
    if isinstance(overrides.get("tracking"), dict):
        t = dict(overrides["tracking"])
        if "fade_m" in t:
            t["fade_m"] = tuple(t["fade_m"])
        overrides["tracking"] = replace(TrackingGains(), **t)
    cfg = replace(OptimizeConfig(**BUDGETS[budget]), **overrides)
    check_config(cfg)
    return cfg


CONTROLLERS = ("aia", "track")
OPTIMIZERS = ("cma", "lm")
FPS_RANGE = (5.0, 240.0)


def check_rate(fps: float) -> None:
    """The physics handles 5-240 fps: below, a frame spans too long for the 2d term to steer the body; above, the
    simulation would run at the video's rate (a step per frame) and cost accordingly."""
    if not (np.isfinite(fps) and FPS_RANGE[0] <= fps <= FPS_RANGE[1]):
        raise ValueError(
            f"fps: the video's frame rate {fps} is outside {FPS_RANGE[0]:g}-{FPS_RANGE[1]:g}; convert it "
            f"(e.g. ffmpeg -r 30) or give the detections' true rate"
        )


def check_config(cfg: OptimizeConfig) -> None:
    """Clear errors, naming the field, for settings the optimizer cannot run with."""
    if cfg.controller not in CONTROLLERS:
        raise ValueError(f"controller {cfg.controller!r}: expected one of {', '.join(CONTROLLERS)}")
    if cfg.optimizer not in OPTIMIZERS:
        raise ValueError(f"optimizer {cfg.optimizer!r}: expected one of {', '.join(OPTIMIZERS)}")
    if not cfg.lm_step > 0:
        raise ValueError(f"lm_step {cfg.lm_step}: the finite-difference step must be positive")
    if cfg.popsize < 2:
        raise ValueError(f"popsize {cfg.popsize}: CMA-ES needs at least 2 samples per generation")
    if cfg.iterations < 0:
        raise ValueError(f"iterations {cfg.iterations}: give 0 (no optimization, the kinematic targets) or more")
    for name in ("window_s", "overlap_s", "knot_every_s", "sigma0", "sim_hz", "reanchor_blend_s"):
        if not getattr(cfg, name) >= (0 if name in ("overlap_s", "reanchor_blend_s") else 1e-9):
            raise ValueError(f"{name} {getattr(cfg, name)}: must be positive")
    if cfg.window_s <= cfg.overlap_s:
        raise ValueError(f"overlap_s {cfg.overlap_s} must be shorter than window_s {cfg.window_s}")
    if cfg.solver_iterations < 1:
        raise ValueError(f"solver_iterations {cfg.solver_iterations}: Bullet needs at least 1")
    if not (np.isfinite(cfg.root_assist) and 0 <= cfg.root_assist <= 2):
        raise ValueError(f"root_assist {cfg.root_assist}: a bound in body weights, 0 (off) to 2")
    if not (np.isfinite(cfg.root_assist_hz) and 0 < cfg.root_assist_hz <= 30):
        raise ValueError(f"root_assist_hz {cfg.root_assist_hz}: a pull rate in Hz, above 0 and at most 30")
    check_gains(cfg.tracking)


def check_gains(g: TrackingGains) -> None:
    """Tracking gains and weights must be finite and non-negative, the friction and motor fraction in range."""
    for name, value in vars(g).items():
        vals = value if isinstance(value, tuple) else (value,)
        if not all(np.isfinite(v) and v >= 0 for v in vals):
            raise ValueError(f"tracking.{name} {value}: must be finite and >= 0")
    if not 0 < g.friction <= 2:
        raise ValueError(f"tracking.friction {g.friction}: expected 0 < friction <= 2")
    if g.motor_force > 1:
        raise ValueError(f"tracking.motor_force {g.motor_force}: a fraction of the torque limit, 0-1")
    if not g.fade_m[0] < g.fade_m[1]:
        raise ValueError(f"tracking.fade_m {g.fade_m}: the full-support height must be below the no-support one")


def substeps_for(fps: float, sim_hz: float) -> int:
    return max(1, int(round(sim_hz / fps)))


@dataclass
class PhysicsProblem:
    """The references of the physics stage, in world coordinates (ground y = 0, +y up)."""

    body: Body
    fps: float
    camera: dict
    T_cam_world: np.ndarray  # (4, 4)
    root_pos: np.ndarray  # (T, 3) kinematic pelvis
    root_R: np.ndarray  # (T, 3, 3)
    joint_rotvec: np.ndarray  # (T, J, 3)
    det_xy: np.ndarray  # (T, N, 2)
    det_score: np.ndarray  # (T, N)
    det_points: np.ndarray  # (N,)
    control_base: np.ndarray | None = None  # (T, J, 3) smoothed targets; set by optimize_windows

    def __post_init__(self):
        sk, b = self.body.skeleton, self.body
        self.T = self.root_pos.shape[0]
        self.root_quat = matrix_to_quat(self.root_R)
        self.joint_quat = rotvec_to_quat(self.joint_rotvec)
        R, p = sk.fk(b.shape, self.root_pos, self.root_R, rotvec_to_matrix(self.joint_rotvec))
        self.com = b.com(R, p)
        self.com_vel = np.gradient(self.com, axis=0) * self.fps if self.T > 1 else np.zeros_like(self.com)
        pts = sk.points(b.shape, R, p)
        self.joints = pts[:, sk.result_idx]
        self.feet = pts[:, sk.sole_points]  # (T, P, 3) heel and toe points
        self.feet_planted = planted(self.feet)

    @property
    def body_active(self) -> np.ndarray:
        """Skeleton indices of the joints the simulation actuates (the toes are welded)."""
        return np.flatnonzero(~self.body.skeleton.joint_fixed)

    def track_frames(self):
        """(Dynamics, (Q, V, A)): the body's pinocchio model and the kinematic track as a per-frame reference for
        the tracking controller (computed once)."""
        if getattr(self, "_track_frames", None) is None:
            dyn = Dynamics(self.body, self.body_active)
            active = self.body_active
            self._track_frames = (
                dyn,
                frame_reference(dyn, self.root_pos, self.root_quat, self.joint_quat[:, active], self.fps),
            )
        return self._track_frames

    def lowest_point(self, f: int) -> float:
        """World height of the lowest capsule surface point in kinematic frame f."""
        sk, b = self.body.skeleton, self.body
        R, p = sk.fk(b.shape, self.root_pos[f], self.root_R[f], rotvec_to_matrix(self.joint_rotvec[f]))
        return min(min((p[l] + R[l] @ a)[1], (p[l] + R[l] @ e)[1]) - r for l, a, e, r in b.capsules)


def planted(feet: np.ndarray) -> np.ndarray:
    """(T, P, 3) foot points -> (T, P) 1.0 where a point is planted over frames (t-1, t) by the
    benchmark's rule (metrics.planted_between), on the kinematic track instead of the ground
    truth; frame 0 copies frame 1."""
    if len(feet) < 2:
        return np.zeros(feet.shape[:2])
    p = planted_between(feet[:-1], feet[1:]).astype(float)
    return np.concatenate([p[:1], p], 0)


def initial_state(prob: PhysicsProblem, f: int = 0) -> SimState:
    """Kinematic pose at frame f, velocities by central differences over +-1/15 s (two frames at 30 fps: a
    span in time, so that a 60 fps track's frame noise does not double them), lifted or lowered onto the
    ground when it nearly touches it (the kinematic track is only accurate to cm)."""
    fps = prob.fps
    a, b = (int(i) for i in _rate_frames(prob, f))
    dt = (b - a) / fps if b > a else 1.0
    lin = (prob.root_pos[b] - prob.root_pos[a]) / dt
    ang = matrix_to_rotvec(prob.root_R[b] @ prob.root_R[a].T) / dt  # world frame
    Ja, Jb = rotvec_to_matrix(prob.joint_rotvec[a]), rotvec_to_matrix(prob.joint_rotvec[b])
    jvel = matrix_to_rotvec(np.swapaxes(Ja, -1, -2) @ Jb) / dt  # child frame
    pos = prob.root_pos[f].copy()
    low = prob.lowest_point(f)
    if -0.15 < low < 0.10:
        pos[1] += 0.002 - low
    return SimState(pos, prob.root_quat[f].copy(), lin, ang, prob.joint_quat[f].copy(), jvel)


def _rate_frames(prob: PhysicsProblem, f):
    """The frames (before, after) either side of frame(s) f that a kinematic velocity is taken over: +-1/15 s
    (two frames at 30 fps), cut at the clip's ends."""
    h = max(1, int(round(prob.fps / 15.0)))
    return np.maximum(f - h, 0), np.minimum(f + h, prob.T - 1)


def check_windows(cfg: OptimizeConfig) -> None:
    """The window rule (cfg resolved by `at_fps`): at least 4 frames a window (the cubic B-spline) and
    0 <= overlap < window - 1 (each window keeps at least one frame beyond its start)."""
    w, o = cfg.window_frames, cfg.overlap_frames
    if w is None or o is None:
        raise ValueError("window in seconds not yet resolved to frames: use cfg.at_fps(fps)")
    if w < 4:
        raise ValueError(f"window_frames {w}: a window needs at least 4 frames; lengthen it")
    if not 0 <= o < w - 1:
        raise ValueError(
            f"overlap_frames {o} must be at least 0 and smaller than window_frames - 1 = {w - 1} "
            f"(windows of {w} frames); shorten the overlap"
        )


def plan_windows(T: int, cfg: OptimizeConfig) -> list[tuple[int, int, int]]:
    """[(start, end, keep_end)]: simulate frames start..end-1, keep start+1..keep_end (cfg resolved by `at_fps`)."""
    check_windows(cfg)
    stride = cfg.window_frames - cfg.overlap_frames
    out, s = [], 0
    while s < T - 1:
        e = min(T, s + cfg.window_frames)
        keep = e - 1 if e == T else min(s + stride, e - 1)
        out.append((s, e, keep))
        s = keep
    return out


def _spline_knots(n_steps: int, n_frames: int, knot_every: float) -> np.ndarray:
    n_int = max(1, int(math.ceil((n_frames - 1) / knot_every)))
    inner = np.linspace(0, n_steps, n_int + 1)
    return np.concatenate([[0] * 3, inner, [n_steps] * 3]).astype(float)


def spline_basis(n_steps: int, n_frames: int, knot_every: float) -> np.ndarray:
    """(n_steps, C) clamped uniform cubic B-spline basis over the steps of a window (at the end of each step)."""
    knots = _spline_knots(n_steps, n_frames, knot_every)
    t = np.arange(1, n_steps + 1, dtype=float)
    t[-1] = min(t[-1], n_steps - 1e-9)
    return BSpline.design_matrix(t, knots, 3).toarray()


def spline_basis_rates(n_steps: int, n_frames: int, knot_every: float, step_s: float) -> np.ndarray:
    """(3, n_steps, C) the same basis at the start of each step, with its first and second time derivatives
    (per second, per second squared): what the tracking controller needs of the offsets."""
    knots = _spline_knots(n_steps, n_frames, knot_every)
    C = len(knots) - 4
    t = np.arange(n_steps, dtype=float)
    out = np.empty((3, n_steps, C))
    for c in range(C):
        b = BSpline(knots, np.eye(C)[c], 3)
        out[0, :, c], out[1, :, c], out[2, :, c] = b(t), b.derivative(1)(t) / step_s, b.derivative(2)(t) / step_s**2
    return out


def parse_dofs(specs, joint_names) -> tuple[np.ndarray, np.ndarray]:
    """("l_hip:xyz", ...) -> joint indices and axis indices of each optimized degree of freedom."""
    joints, axes = [], []
    for spec in specs:
        name, _, ax = spec.partition(":")
        if name not in joint_names or not ax or set(ax) - set("xyz"):
            raise ValueError(
                f"optimized degree of freedom {spec!r}: expected 'joint:axes' with a joint of "
                f"{joint_names} and axes from 'xyz'"
            )
        for a in ax:
            joints.append(joint_names.index(name))
            axes.append("xyz".index(a))
    return np.array(joints), np.array(axes)


BULLET_ERP = 0.2  # Bullet's default error reduction of joint motors per step


def control_base(prob: PhysicsProblem, cfg: OptimizeConfig) -> np.ndarray:
    """(T, J, 3) the kinematic joint rotations smoothed for use as motor targets."""
    rv = prob.joint_rotvec
    w = cfg.target_smoothing_frames
    if w and w >= 3 and prob.T >= w:
        rv = savgol_filter(rv, w if w % 2 else w + 1, 2, axis=0, mode="interp")
    return rv


def window_context(
    prob: PhysicsProblem,
    cfg: OptimizeConfig,
    wid: int,
    start: int,
    end: int,
    state: SimState,
    joints_prev: np.ndarray,
    kinematic_start: bool = False,
) -> WindowContext:
    """The window's rollout context; `kinematic_start`: `state` is a kinematic state (its root velocity is searched)."""
    cfg = cfg.at_fps(prob.fps)
    sk = prob.body.skeleton
    sub = substeps_for(prob.fps, cfg.sim_hz)
    n = (end - 1 - start) * sub
    a_step = min(1.0, cfg.motor_gain * BULLET_ERP)
    lead = (1 - a_step) / a_step if cfg.lead_compensation else 0.0
    t = start + (np.arange(1, n + 1) + lead) / sub  # fractional frame each step aims at
    t = np.clip(t, 0, prob.T - 1)
    i0 = np.clip(np.floor(t).astype(int), 0, prob.T - 1)
    i1 = np.clip(i0 + 1, 0, prob.T - 1)
    a = (t - i0)[:, None, None]
    base = prob.control_base if prob.control_base is not None else prob.joint_rotvec
    target = (1 - a) * base[i0] + a * base[i1]
    fr = slice(start + 1, end)
    prior = losses.PosePrior.from_limits(sk.joint_limits)
    dof_joint, dof_axis = parse_dofs(cfg.opt_dofs, sk.joint_names)
    sk_state_com = _state_com(prob, state)
    feet_prev = _state_points(prob, state)[sk.sole_points]
    on = prob.feet_planted[start] > 0
    pivot = feet_prev[on].mean(0) if cfg.start_velocity_pivot and on.any() else None
    return WindowContext(
        window_id=wid,
        start=start,
        end=end,
        substeps=sub,
        fps=prob.fps,
        gain=cfg.motor_gain,
        state=state,
        target_rotvec=target,
        basis=spline_basis(n, end - start, cfg.knot_every_frames),
        dof_joint=dof_joint,
        dof_axis=dof_axis,
        balance=(cfg.balance_kp, cfg.balance_kd),
        com_ref=prob.com[fr],
        com_vel_ref=prob.com_vel[fr],
        com_prev=sk_state_com,
        root_quat_ref=prob.root_quat[fr],
        joint_quat_ref=prob.joint_quat[fr],
        det_xy=prob.det_xy[fr],
        det_score=prob.det_score[fr],
        det_points=prob.det_points,
        T_cam_world=prob.T_cam_world,
        camera=prob.camera,
        weights=cfg.weights,
        prior_mean=prior.mean,
        prior_std=prior.std,
        joints_prev=joints_prev,
        feet_ref=prob.feet[fr],
        feet_planted=prob.feet_planted[fr],
        feet_prev=feet_prev,
        start_pivot=pivot,
        start_base_com=state.base_pos + quat_to_matrix(state.base_quat) @ prob.body.link_com[0],
        joints_ref=prob.joints[fr],
        joints_vel_ref=np.diff(prob.joints[start:end], axis=0) * prob.fps,
        start_velocity_scale=_start_velocity_scale(cfg) if kinematic_start or cfg.independent_windows else None,
        controller=cfg.controller,
        track=_track_context(prob, cfg, start, n, sub, dof_joint, dof_axis) if cfg.controller == "track" else None,
        assist=_assist_context(prob, cfg, start, n, sub) if cfg.root_assist > 0 else None,
    )


def _assist_context(prob: PhysicsProblem, cfg: OptimizeConfig, start: int, n: int, sub: int) -> dict:
    """The root assist's reference at the end of each of the window's n steps (the kinematic pelvis' centre of
    mass, pybullet's base position, its orientation, and their velocities over +-1/15 s, interpolated between
    frames), its pull rate and its bound in N (see Sim.assist_step)."""
    t = np.clip(start + np.arange(1, n + 1) / sub, 0, prob.T - 1)
    i0 = np.minimum(np.floor(t).astype(int), max(prob.T - 2, 0))
    i1 = np.minimum(i0 + 1, prob.T - 1)
    a = (t - i0)[:, None]
    pel = prob.root_pos + np.einsum("tij,j->ti", prob.root_R, prob.body.link_com[0])
    vel, omega = _root_rates(prob, pel)
    weight = float(prob.body.link_mass_kg.sum()) * 9.81  # a body weight at standard gravity
    return {  # plain lists: the per-step code reads single entries (Sim.assist_step)
        "com": ((1 - a) * pel[i0] + a * pel[i1]).tolist(),
        "vel": ((1 - a) * vel[i0] + a * vel[i1]).tolist(),
        "quat": quat_nlerp(prob.root_quat[i0], prob.root_quat[i1], a).tolist(),
        "omega": ((1 - a) * omega[i0] + a * omega[i1]).tolist(),
        "rate": 2 * np.pi * cfg.root_assist_hz,
        "max_force": cfg.root_assist * weight,
        "weight_n": weight,
    }


def _root_rates(prob: PhysicsProblem, pel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) velocity of the kinematic pelvis' centre of mass and (T, 3) its angular velocity (world), central
    differences over +-1/15 s (as the start state's, so that a 60 fps track's frame noise does not double them)."""
    if prob.T < 2:
        return np.zeros((prob.T, 3)), np.zeros((prob.T, 3))
    lo, hi = _rate_frames(prob, np.arange(prob.T))
    span = ((hi - lo) / prob.fps)[:, None]
    dq = quat_mul(prob.root_quat[hi], quat_conj(prob.root_quat[lo]))
    dq = np.where(dq[:, 3:] < 0, -dq, dq)
    return (pel[hi] - pel[lo]) / span, quat_to_rotvec(dq) / span


def _track_context(
    prob: PhysicsProblem, cfg: OptimizeConfig, start: int, n: int, sub: int, dof_joint, dof_axis
) -> dict:
    """What the tracking controller needs of one window (see WindowContext.track)."""
    dyn, (Qf, Vf, Af) = prob.track_frames()
    Q, V, A = step_reference(dyn, Qf, Vf, Af, start + np.arange(n) / sub, prob.fps)
    k = {int(j): i for i, j in enumerate(prob.body_active)}  # skeleton joint -> position among the actuated ones
    return {
        "q": Q,
        "v": V,
        "a": A,
        "gains": cfg.tracking,
        "basis": spline_basis_rates(n, n // sub + 1, cfg.knot_every_frames, 1.0 / (prob.fps * sub)),
        "dof_v": np.array([dyn.idx_v[k[int(j)]] + int(a) for j, a in zip(dof_joint, dof_axis)]),
        "dof_q": np.array([dyn.idx_q[k[int(j)]] for j in dof_joint]),
    }


def _start_velocity_scale(cfg: OptimizeConfig) -> tuple | None:
    """Start-velocity parameters scaled so that CMA-ES's sigma0 is `start_velocity_sigma`."""
    sig = tuple(cfg.start_velocity_sigma or ())
    return (sig[0] / cfg.sigma0, sig[1] / cfg.sigma0) if len(sig) == 2 and any(sig) else None


def _state_com(prob: PhysicsProblem, s: SimState) -> np.ndarray:
    return prob.body.com(*prob.body.fk_quat(s.base_pos, s.base_quat, s.joint_quat))


def _state_points(prob: PhysicsProblem, s: SimState) -> np.ndarray:
    b = prob.body
    return b.skeleton.points(b.shape, *b.fk_quat(s.base_pos, s.base_quat, s.joint_quat))


def _state_joints(prob: PhysicsProblem, s: SimState) -> np.ndarray:
    return _state_points(prob, s)[prob.body.skeleton.result_idx]


@dataclass
class Handover:
    """What a window passes to the next: the state where its kept part ends, the result joints of
    its last two kept frames (for the TV term), and its target offsets per step (for continuity and
    warm starts). Stored per window, it lets a job resume exactly where it stopped."""

    start: int  # first frame of the window that handed over
    state: SimState
    joints_prev: np.ndarray  # (2, R, 3)
    offsets: np.ndarray | None  # (N, D) the window's target offsets per step
    reanchored: dict | None = None  # set when `state` is the kinematic state, not the simulated one
    tail: dict | None = None  # re-anchored: the lost window's poses after the jump (for the crossfade)

    def to_dict(self) -> dict:
        return {
            "start": self.start,
            "state": self.state.to_dict(),
            "joints_prev": np.asarray(self.joints_prev).tolist(),
            "offsets": None if self.offsets is None else np.asarray(self.offsets).tolist(),
            "reanchored": self.reanchored,
            "tail": None if self.tail is None else {k: np.asarray(v).tolist() for k, v in self.tail.items()},
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Handover":
        tail = d.get("tail")
        return cls(
            int(d["start"]),
            SimState.from_dict(d["state"]),
            np.asarray(d["joints_prev"], dtype=float),
            None if d.get("offsets") is None else np.asarray(d["offsets"], dtype=float),
            d.get("reanchored"),
            None if tail is None else {k: np.asarray(v, dtype=float) for k, v in tail.items()},
        )


def _seam_offset(ctx: WindowContext, prev: Handover | None) -> np.ndarray | None:
    """The previous window's target offset at this window's first frame (keeps targets continuous)."""
    if prev is None or prev.offsets is None:
        return None
    k = (ctx.start - prev.start) * ctx.substeps - 1
    return prev.offsets[k].copy()


def _seam_rate_point(ctx: WindowContext, prev: Handover | None, cfg: OptimizeConfig) -> np.ndarray | None:
    """With `seam_rate`, the second control point that continues the previous window's offset rate at the seam
    (a clamped cubic B-spline leaves its first point at rate 3 (P1 - P0) / h, h the first knot span); None where
    the window starts afresh."""
    if not cfg.seam_rate or ctx.c0 is None or prev is None or prev.offsets is None:
        return None
    k = (ctx.start - prev.start) * ctx.substeps - 1
    if k < 1:
        return None
    h = _spline_knots(ctx.basis.shape[0], ctx.end - ctx.start, cfg.at_fps(ctx.fps).knot_every_frames)[4]
    return ctx.c0 + (prev.offsets[k] - prev.offsets[k - 1]) * h / 3.0


def _seam_points(ctx: WindowContext, prev: Handover | None, cfg: OptimizeConfig) -> None:
    """Fix the window's first control point (and, with `seam_rate`, its second) from the previous window."""
    ctx.c0 = _seam_offset(ctx, prev)
    ctx.c1 = _seam_rate_point(ctx, prev, cfg)


def _warm_start(ctx: WindowContext, prev: Handover | None) -> np.ndarray:
    """Least-squares fit of the new spline (first control point fixed) to the previous window's
    offsets over the overlap, decaying to zero beyond it."""
    if prev is None or prev.offsets is None:
        return np.zeros(ctx.n_params)
    return ctx.fit_params(_warm_spline(ctx, prev))


def _warm_spline(ctx: WindowContext, prev: Handover) -> np.ndarray:
    off_prev = prev.offsets  # (N_prev, D) per step of the previous window
    shift = (ctx.start - prev.start) * ctx.substeps
    overlap = off_prev[shift:]
    n_ov = min(len(overlap), ctx.basis.shape[0])
    B = ctx.basis
    target = np.zeros((B.shape[0], off_prev.shape[1]))
    target[:n_ov] = overlap[:n_ov]
    nf = ctx.n_fixed
    target -= B[:, :nf] @ ctx.control_points(np.zeros(ctx.n_spline))[:nf]
    B1 = B[:, nf:]
    lam = 1e-3
    C = np.linalg.solve(B1.T @ B1 + lam * np.eye(B1.shape[1]), B1.T @ target)
    return C.ravel()


def cma_options(cfg: OptimizeConfig, wid: int) -> dict:
    return {
        "popsize": cfg.popsize,
        "maxiter": cfg.iterations,
        "seed": cfg.seed * 1000 + wid + 1,
        "verbose": -10,
        "verb_log": 0,
        "verb_disp": 0,
        "tolfun": 1e-9,
        "tolx": 1e-9,
        "CMA_diagonal": cfg.popsize * cfg.iterations < 20000,
    }


@dataclass
class WindowResult:
    index: int
    start: int
    end: int
    keep_end: int
    record: WindowRecord
    loss_history: list
    evaluations: int
    wall_s: float
    x: np.ndarray
    handover: Handover | None = None
    start_velocity: tuple | None = None  # (linear, angular) added to the start state's root velocity, if searched
    restart: Handover | None = (
        None  # optimized again from the kinematic state (reanchor_retry): the window before's new handover
    )


def _kinematic_start(prev: Handover) -> bool:
    """Whether the next window starts from a kinematic state: the first of a run, or after a re-anchoring."""
    return prev.offsets is None or prev.reanchored is not None


def _start(prob: PhysicsProblem, windows, start_state: SimState | None, after: Handover | None) -> Handover | None:
    if after is not None:
        return after
    state = start_state or initial_state(prob, windows[0][0] if windows else 0)
    return Handover(windows[0][0] if windows else 0, state, np.stack([_state_joints(prob, state)] * 2), None)


def _handover(
    prob: PhysicsProblem,
    cfg: OptimizeConfig,
    ctx: WindowContext,
    x: np.ndarray,
    rec: WindowRecord,
    keep: int,
    prev: Handover,
) -> Handover:
    n = keep - ctx.start
    kept = _record_joints(prob, rec)[:n]
    # the poses after the kept part: what a re-anchoring at `keep` (now, or by a retry of the next window) fades from
    tail = {"base_pos": rec.base_pos[n:], "base_quat": rec.base_quat[n:], "joint_quat": rec.joint_quat[n:]}
    h = Handover(
        ctx.start, rec.states[n - 1], np.concatenate([prev.joints_prev, kept], 0)[-2:], ctx.offsets(x), tail=tail
    )
    if keep >= prob.T - 1 or not (cfg.reanchor_com_m > 0 or cfg.independent_windows):
        return h
    return _reanchor(prob, cfg, h, keep)


def crossfade_after(rec: WindowRecord, prev: Handover, frames: int) -> None:
    """Crossfade a window's record from the lost window's poses when it starts from a re-anchoring."""
    if prev.reanchored is not None:
        crossfade(rec, prev.tail, frames)


def crossfade(rec: WindowRecord, tail: dict | None, frames: int) -> None:
    """Blend the first n = min(frames, tail length) frames of a restarted window's record (in place,
    poses only) from the lost window's `tail` (the frames after the jump) to its own: weight
    j / (n + 1) of its own at frame j = 1..n. No tail (no re-anchoring) or frames = 0: nothing."""
    if tail is None or frames <= 0:
        return
    n = min(frames, len(tail["base_pos"]), len(rec.base_pos))
    a = (np.arange(n) + 1.0) / (n + 1)
    # New arrays, not writes into the record's: a record that came back from Ray holds read-only ones.
    rec.base_pos = np.concatenate(
        [(1 - a[:, None]) * tail["base_pos"][:n] + a[:, None] * rec.base_pos[:n], rec.base_pos[n:]]
    )
    rec.base_quat = np.concatenate(
        [quat_nlerp(tail["base_quat"][:n], rec.base_quat[:n], a[:, None]), rec.base_quat[n:]]
    )
    rec.joint_quat = np.concatenate(
        [quat_nlerp(tail["joint_quat"][:n], rec.joint_quat[:n], a[:, None, None]), rec.joint_quat[n:]]
    )


def tracking_error(prob: PhysicsProblem, s: SimState, f: int) -> tuple[float, float]:
    """(COM distance m, pelvis angle deg) of a simulated state from the kinematic frame f."""
    com = float(np.linalg.norm(_state_com(prob, s) - prob.com[f]))
    return com, float(np.degrees(2 * quat_angle(s.base_quat, prob.root_quat[f])))


def _reanchor(prob: PhysicsProblem, cfg: OptimizeConfig, h: Handover, keep: int) -> Handover:
    """The handover itself, or, when the body has lost track at frame `keep`, the kinematic state
    there (the targets stay continuous: offsets are kept)."""
    if not cfg.independent_windows and not lost(prob, cfg, h.state, keep):
        return h
    return restart(prob, h, keep)


def lost(prob: PhysicsProblem, cfg: OptimizeConfig, s: SimState, f: int) -> bool:
    """Whether a simulated state at frame f is past the re-anchoring bound (cfg.reanchor_com_m > 0)."""
    com_m, root_deg = tracking_error(prob, s, f)
    return com_m >= cfg.reanchor_com_m or root_deg >= cfg.reanchor_root_deg


def restart(prob: PhysicsProblem, h: Handover, f: int) -> Handover:
    """The handover `h` (its window kept frames up to f) with the kinematic state at f in place of the simulated
    one: a re-anchoring, reported with how far the simulated state was off (the targets stay continuous: the
    offsets are kept, and so are the poses after f, which the next window fades from)."""
    com_m, root_deg = tracking_error(prob, h.state, f)
    state = initial_state(prob, f)
    jumps = {"frame": f, "com_m": round(com_m, 4), "root_deg": round(root_deg, 2)}
    return Handover(
        h.start, state, np.stack([prob.joints[max(0, f - 1)], _state_joints(prob, state)]), h.offsets, jumps, h.tail
    )


def optimize_windows(
    prob: PhysicsProblem,
    executor: Executor,
    cfg: OptimizeConfig,
    *,
    on_progress=None,
    on_window=None,
    cancel: threading.Event | None = None,
    frames: tuple[int, int] | None = None,
    start_state: SimState | None = None,
    warm: dict | None = None,
    after: Handover | None = None,
) -> list[WindowResult]:
    """Optimize all windows in order (or those covering `frames` = (first, last), or those after
    the window that handed over `after`: resuming a job); returns them as they are finished.
    `warm` maps a window start frame to stored parameters to warm-start from."""
    cfg = cfg.at_fps(prob.fps)
    windows = plan_windows(prob.T, cfg)
    index = {w[0]: i for i, w in enumerate(windows)}  # a window's index (and CMA-ES seed) in the whole plan
    prob.control_base = control_base(prob, cfg)
    if frames is not None:
        windows = [w for w in windows if w[2] > frames[0] and w[0] < frames[1]]
    if after is not None:
        windows = [w for w in windows if w[0] > after.start]
    prev = _start(prob, windows, start_state, after)
    search = _Search(prob, executor, cfg, warm, cancel)
    results = []
    t_start = time.time()
    evals_total = 0
    for i, (s, e, keep) in enumerate(windows):
        k = index[s]
        t0 = time.time()

        def progress(it, n_it, best_f, evals):  # called during this window's search only
            if on_progress:
                elapsed = time.time() - t_start
                done = i + it / n_it  # noqa: B023  (windows of this run done so far)
                on_progress(
                    {
                        "window": k,  # noqa: B023
                        "n_windows": len(index),
                        "iteration": it,
                        "iterations": n_it,
                        "best_loss": best_f,
                        "evaluations": evals_total + evals,  # noqa: B023
                        "elapsed_s": elapsed,
                        "eta_s": elapsed / done * (len(windows) - done),
                    }
                )

        where, restarted = f"window {k + 1} of {len(index)}", None
        a = _attempt(search, k, (s, e, keep), prev, progress, where)
        evals = a.evaluations
        if (
            a.handover.reanchored is not None
            and cfg.reanchor_retry
            and not _kinematic_start(prev)
            and not cfg.independent_windows
        ):
            # lost from a chained start: once more from the kinematic state at this window's first frame
            again = restart(prob, prev, s)
            b = _attempt(search, k, (s, e, keep), again, progress, where)
            evals += b.evaluations
            if b.handover.reanchored is None:  # kept: the jump moves here; the window before hands over again
                a, prev, restarted = b, again, again
                if results:
                    results[-1].handover = prev
                    if on_window:
                        on_window(results[-1])
        crossfade_after(a.record, prev, cfg.reanchor_blend_frames)
        evals_total += evals
        prev = a.handover
        res = WindowResult(
            k, s, e, keep, a.record, a.history, evals, time.time() - t0, a.x, prev, a.ctx.start_velocity(a.x), restarted
        )
        results.append(res)
        if on_window:
            on_window(res)
    return results


@dataclass(frozen=True)
class _Search:
    """What every window's search in one run shares: the problem, the executor, the settings (at the clip's
    rate), stored controls to warm-start from and the cancel event."""

    prob: PhysicsProblem
    executor: Executor
    cfg: OptimizeConfig
    warm: dict | None
    cancel: threading.Event | None


@dataclass
class Attempt:
    """One optimization of a window from one start: its context, the best controls, their detailed rollout,
    the loss history, the rollouts it took and the handover it passes on."""

    ctx: WindowContext
    x: np.ndarray
    record: WindowRecord
    history: list
    evaluations: int
    handover: Handover


def _attempt(run: _Search, k: int, window: tuple[int, int, int], prev: Handover, progress, where: str) -> Attempt:
    """Optimize window k = (start, end, keep_end) from the handover `prev` (CMA-ES or Levenberg-Marquardt)."""
    prob, cfg = run.prob, run.cfg
    s, e, keep = window
    ctx = window_context(prob, cfg, k, s, e, prev.state, prev.joints_prev, _kinematic_start(prev))
    _seam_points(ctx, prev, cfg)
    search = _lm_window if cfg.optimizer == "lm" else _cma_window
    x, rec, history, evals = search(prob, run.executor, cfg, ctx, prev, run.warm, progress, run.cancel, where)
    _check_diverged(rec, k, s, e)
    return Attempt(ctx, x, rec, history, evals, _handover(prob, cfg, ctx, x, rec, keep, prev))


def _check_diverged(rec: WindowRecord, k: int, s: int, e: int) -> None:
    if rec.loss >= 1e6:
        raise SimulationDiverged(
            f"the simulation diverged in window {k + 1} (frames {s}-{e - 1}) for every sample; "
            "check the ground plane and the body size, or raise the budget"
        )


def _start_params(ctx, prev, warm) -> np.ndarray:
    """Where a window's search starts: the stored controls of a warm start, else the fit to the previous window's."""
    x0 = _warm_start(ctx, prev)
    if warm and ctx.start in warm:
        try:
            x0 = ctx.fit_params(warm[ctx.start])
        except ValueError:  # stored under other window or control settings: not a warm start
            pass
    return np.asarray(x0, dtype=float)


LM_DAMPING = (1e-6, 1e-2, 1e6)  # smallest, first and largest Levenberg-Marquardt damping (relative to diag(J^T J))


def _lm_window(prob, executor, cfg, ctx, prev, warm, progress, cancel, where):
    """Levenberg-Marquardt on the window's residuals (the loss's sum of squares): each iteration takes the
    Jacobian by forward differences (n_params rollouts) and tries three dampings (3 rollouts), in two batches
    the executor spreads over its workers; keeps the best step if it lowers the loss, else damps more. Stops at
    the budget (popsize x iterations rollouts) or when the damping runs out. Returns (x, record, history,
    evaluations); a start that diverges falls back to CMA-ES."""
    executor.set_context(ctx)
    x = _start_params(ctx, prev, warm)
    r = executor.residuals(x[None])[0]
    if r is None:
        return _cma_window(prob, executor, cfg, ctx, prev, warm, progress, cancel, where)
    f, lam, evals, D, h = float(r @ r), LM_DAMPING[1], 1, len(x), cfg.lm_step
    budget = cfg.popsize * cfg.iterations
    n_iter = max(1, (budget - 1) // (D + 3))
    history = [f]
    for it in range(n_iter):
        if cancel is not None and cancel.is_set():
            raise Cancelled(f"cancelled in {where}")
        if lam > LM_DAMPING[2]:
            break
        J = np.zeros((len(r), D))
        for i, ri in enumerate(executor.residuals(x[None] + h * np.eye(D))):
            if ri is not None:
                J[:, i] = (ri - r) / h
        JTJ, g = J.T @ J, J.T @ r
        lams = (lam / 10, lam, lam * 10)
        steps = [x - np.linalg.solve(JTJ + l * np.diag(np.diag(JTJ) + 1e-9), g) for l in lams]
        tried = executor.residuals(np.array(steps))
        evals += D + 3
        fs = [np.inf if t is None else float(t @ t) for t in tried]
        b = int(np.argmin(fs))
        if fs[b] < f:
            x, r, f, lam = steps[b], tried[b], fs[b], max(lams[b], LM_DAMPING[0])
        else:
            lam *= 100
        history.append(f)
        progress(it + 1, n_iter, f, evals)
    return x, executor.detail(x), history, evals


def _cma_window(prob, executor, cfg, ctx, prev, warm, progress, cancel, where):
    """CMA-ES (ask/tell) over the window's spline control points; returns (x, record, history, evaluations)."""
    executor.set_context(ctx)
    x0 = _start_params(ctx, prev, warm)
    es = cma.CMAEvolutionStrategy(np.asarray(x0, dtype=float), cfg.sigma0, cma_options(cfg, ctx.window_id))
    best_x, best_f = np.asarray(x0, dtype=float), float(executor.evaluate(np.asarray([x0]))[0])
    history, evals = [best_f], 1
    for it in range(cfg.iterations):
        if cancel is not None and cancel.is_set():
            raise Cancelled(f"cancelled in {where}")
        X = np.asarray(es.ask())
        L = executor.evaluate(X)
        es.tell(list(X), L.tolist())
        evals += len(X)
        b = int(np.argmin(L))
        if L[b] < best_f:
            best_f, best_x = float(L[b]), X[b].copy()
        history.append(best_f)
        progress(it + 1, cfg.iterations, best_f, evals)
    return best_x, executor.detail(best_x), history, evals


def _record_joints(prob: PhysicsProblem, rec: WindowRecord) -> np.ndarray:
    sk, b = prob.body.skeleton, prob.body
    return sk.points(b.shape, *b.fk_quat(rec.base_pos, rec.base_quat, rec.joint_quat))[:, sk.result_idx]


def replay_windows(
    prob: PhysicsProblem, executor: Executor, cfg: OptimizeConfig, params: dict, start_state: SimState | None = None
) -> list[WindowResult]:
    """Simulate stored controls ({window start frame: parameters}; missing windows: the kinematic
    targets) window by window, no optimization: the instant feedback for a scene or body edit."""
    cfg = cfg.at_fps(prob.fps)
    windows = plan_windows(prob.T, cfg)
    prob.control_base = control_base(prob, cfg)
    prev = _start(prob, windows, start_state, None)
    results = []
    for k, (s, e, keep) in enumerate(windows):
        t0 = time.time()
        ctx = window_context(prob, cfg, k, s, e, prev.state, prev.joints_prev, _kinematic_start(prev))
        _seam_points(ctx, prev, cfg)
        stored = params.get(s)
        if (
            stored is not None
            and len(stored) == ctx.n_spline + 6
            and not _kinematic_start(prev)
            and cfg.reanchor_retry
            and results
        ):
            # controls optimized from the kinematic state here (a retry): replayed from it, as they ran
            prev = results[-1].handover = restart(prob, prev, s)
            ctx = window_context(prob, cfg, k, s, e, prev.state, prev.joints_prev, True)
            _seam_points(ctx, prev, cfg)
        x = ctx.fit_params(stored if stored is not None else np.zeros(ctx.n_params))
        executor.set_context(ctx)
        rec = executor.detail(x)
        crossfade_after(rec, prev, cfg.reanchor_blend_frames)
        prev = _handover(prob, cfg, ctx, x, rec, keep, prev)
        results.append(
            WindowResult(k, s, e, keep, rec, [rec.loss], 0, time.time() - t0, x, prev, ctx.start_velocity(x))
        )
    return results
