"""One rollout implementation, used by every executor (local processes, Ray actors, inline).

A `WindowContext` is everything a worker needs to score control parameters for one window:
the start state, the kinematic control targets per simulation step, the B-spline basis that turns
parameters into target offsets, and the references of the loss terms. An `Evaluator` owns one
warm `Sim`; per window it sets the start state once and saves it, per rollout it restores it
(microseconds), runs the window and returns the loss.
Quaternions: x, y, z, w.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..body.model import Body
from ..body.rotation import quat_mul, quat_to_matrix, quat_to_rotvec, rotvec_to_quat
from . import losses
from .sim import Sim, SimState
from .tracking import Tracker

DIVERGED_LOSS = 1e6


def _horizontal(v: np.ndarray) -> np.ndarray:
    """Unit vector of v projected on the ground plane (world y up)."""
    h = np.array([v[0], 0.0, v[2]])
    n = np.linalg.norm(h)
    return h / n if n > 1e-6 else h


@dataclass
class WindowContext:
    """Frames [start, end) of one window; the rollout records frames start+1 .. end-1."""

    window_id: int
    start: int
    end: int
    substeps: int
    fps: float
    gain: float
    state: SimState  # at frame `start`
    target_rotvec: np.ndarray  # (N, J, 3) kinematic targets at each step, N = (end-1-start) * substeps
    basis: np.ndarray  # (N, C) B-spline basis
    dof_joint: np.ndarray  # (D,) joint index of each optimized degree of freedom
    dof_axis: np.ndarray  # (D,) rotation-vector axis (0 x, 1 y, 2 z) of each
    # references, frames start+1 .. end-1 (F frames)
    com_ref: np.ndarray  # (F, 3)
    com_vel_ref: np.ndarray  # (F, 3)
    com_prev: np.ndarray  # (3,) COM at frame `start` of the start state
    root_quat_ref: np.ndarray  # (F, 4)
    joint_quat_ref: np.ndarray  # (F, J, 4)
    det_xy: np.ndarray  # (F, N2d, 2)
    det_score: np.ndarray  # (F, N2d)
    det_points: np.ndarray  # (N2d,) body point index per detector keypoint
    T_cam_world: np.ndarray  # (4, 4)
    camera: dict
    weights: losses.LossWeights
    prior_mean: np.ndarray
    prior_std: np.ndarray
    joints_prev: np.ndarray  # (2, R, 3) result joints of the two frames before the first recorded one
    feet_ref: np.ndarray  # (F, P, 3) kinematic heel and toe points
    feet_planted: np.ndarray  # (F, P) 1 where the kinematic track has them planted
    feet_prev: np.ndarray  # (P, 3) the start state's heel and toe points
    joints_ref: np.ndarray  # (F, R, 3) kinematic result joints
    joints_vel_ref: np.ndarray  # (F, R, 3) their velocities, m/s (frame f minus frame f-1)
    balance: tuple = (0.0, 0.0)  # (kp rad/m, kd rad/(m/s)) ankle feedback on the COM error; (0, 0): open loop
    c0: np.ndarray | None = None  # (D,) first control point, fixed: the previous window's offset at the seam
    c1: np.ndarray | None = None  # (D,) second control point, fixed where given: the offsets' rate continuous there
    start_velocity_scale: tuple | None = None
    """(m/s, rad/s) per unit of the 6 start-velocity parameters, when the window starts from a kinematic
    state (whose finite-difference velocity is a guess); None: it starts from a simulated one."""
    start_pivot: np.ndarray | None = None
    """(3,) centroid of the start state's planted sole points (None: no foot planted): there the start
    velocity is a rotation of the whole body about this point, so that a planted foot does not slide."""
    start_base_com: np.ndarray | None = None  # (3,) COM of the start state's root link (pybullet's base frame)
    controller: str = "aia"
    """"aia": Bullet's POSITION_CONTROL motors driven to the targets (the paper's); "track": the tracking
    controller (physmotion.physics.tracking) following the targets with their velocities and accelerations."""
    assist: dict | None = None
    """The root assist's per-step reference and bound (optimize._assist_context); None: off."""
    track: dict | None = None
    """controller "track": the kinematic reference at each step ("q" (N, nq), "v" and "a" (N, nv)), the offsets'
    B-spline basis at each step with its first and second time derivatives ("basis" (3, N, C), per second), the
    velocity-space index of each optimized degree of freedom ("dof_v" (D,)), the configuration-space index of the
    quaternion of its joint ("dof_q" (D,)) and the gains ("gains", a TrackingGains)."""

    @property
    def n_fixed(self) -> int:
        """Control points not searched: the first (targets continuous at seams), and the second where c1 is set."""
        return 1 if self.c1 is None else 2

    @property
    def n_spline(self) -> int:
        """Spline parameters: every control point but the fixed ones."""
        return (self.basis.shape[1] - self.n_fixed) * len(self.dof_joint)

    @property
    def n_params(self) -> int:
        """What CMA-ES searches: the spline parameters, then 6 start-velocity ones where the window has them."""
        return self.n_spline + (6 if self.start_velocity_scale else 0)

    def fit_params(self, params: np.ndarray) -> np.ndarray:
        """Stored parameters of this window made to fit it: start-velocity entries added (zero) or dropped
        when the window now starts from another kind of state (a replay after an edit re-anchors elsewhere)."""
        x = np.asarray(params, dtype=float)
        if len(x) not in (self.n_spline, self.n_spline + 6):
            raise ValueError(
                f"stored controls of the window at frame {self.start} have {len(x)} values, the settings "
                f"need {self.n_params}; re-optimize after changing window or control settings"
            )
        spline, vel = x[: self.n_spline], x[self.n_spline :]
        if not self.start_velocity_scale:
            return spline
        return np.concatenate([spline, vel if len(vel) else np.zeros(6)])

    def start_velocity(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(linear m/s, angular rad/s) added to the start state's root velocity, world frame; None: nothing."""
        if not self.start_velocity_scale:
            return None
        v = np.asarray(params)[self.n_spline : self.n_spline + 6]
        dv, dw = v[:3] * self.start_velocity_scale[0], v[3:] * self.start_velocity_scale[1]
        if self.start_pivot is None:
            return dv, dw
        # Planted: the COM velocity change dv as a rotation about the pivot (its component along the
        # pivot-COM line cannot be one and is dropped), plus the angular change dw about the pivot too.
        r = self.com_prev - self.start_pivot
        w = dw + np.cross(r, dv) / max(float(r @ r), 1e-6)
        return np.cross(w, self.start_base_com - self.start_pivot), w

    def control_points(self, params: np.ndarray) -> np.ndarray:
        """(C, D) all control points: the fixed first one (and second), then the parameters."""
        c0 = np.zeros(len(self.dof_joint)) if self.c0 is None else self.c0
        fixed = [c0[None]] if self.c1 is None else [c0[None], self.c1[None]]
        free = np.asarray(params)[: self.n_spline].reshape(self.basis.shape[1] - self.n_fixed, -1)
        return np.concatenate([*fixed, free], 0)

    def offsets(self, params: np.ndarray) -> np.ndarray:
        """(N, D) target offsets at every step."""
        return self.basis @ self.control_points(params)

    def target_rotvecs(self, params: np.ndarray) -> np.ndarray:
        """(N, J, 3) joint targets as rotation vectors for a parameter vector."""
        rv = self.target_rotvec.copy()
        rv[:, self.dof_joint, self.dof_axis] += self.offsets(params)
        return rv

    def targets(self, params: np.ndarray) -> np.ndarray:
        """(N, J, 4) joint target quaternions for a parameter vector."""
        return rotvec_to_quat(self.target_rotvecs(params))


@dataclass
class WindowRecord:
    """A detailed rollout: per recorded frame, the pose, the full state, contacts and loss terms."""

    base_pos: np.ndarray  # (F, 3)
    base_quat: np.ndarray  # (F, 4)
    joint_quat: np.ndarray  # (F, J, 4)
    states: list  # F SimStates
    contacts: list  # F lists of contact dicts
    terms: dict
    loss: float
    assist_bw: np.ndarray | None = None  # (F,) mean root-assist force over each frame, in body weights


class Evaluator:
    """A warm physics world that scores parameter vectors for the current window."""

    def __init__(self, body: Body, scene: dict | None, dt_s: float, solver_iterations: int = 10):
        self.body = body
        self.sim = Sim(body, scene, dt_s=dt_s, solver_iterations=solver_iterations)
        self.sk = body.skeleton
        self.ctx: WindowContext | None = None
        self.ankles = [self.sk.joint_names.index("l_ankle"), self.sk.joint_names.index("r_ankle")]
        self.state_id: int | None = None
        self.prior = None
        self.tracker: Tracker | None = None
        self.diverged = False  # the last tracked rollout blew up
        self.assist_bw: np.ndarray | None = None  # the last rollout's root assist per frame, body weights

    def set_context(self, ctx: WindowContext) -> None:
        if self.state_id is not None:
            self.sim.forget(self.state_id)
        self.ctx = ctx
        self.prior = losses.PosePrior(ctx.prior_mean, ctx.prior_std)
        # The same saved state in every worker whatever ran before: no contact history.
        self.sim.drop_contacts()
        self.sim.set_state(ctx.state)
        self.state_id = self.sim.save()

    def _simulate(self, params: np.ndarray, on_frame=None):
        self.diverged = False
        # The assist's force is read back only where something uses it: the detailed rollout's report, or a
        # loss that weighs it (a pybullet call a step otherwise, on every rollout CMA-ES asks for).
        a = self.ctx.assist
        measure = a is not None and (on_frame is not None or self.ctx.weights.assist > 0)
        sim = self._simulate_tracked if self.ctx.controller == "track" else self._simulate_aia
        out = sim(params, on_frame, measure)
        self.assist_bw = self.sim.assist_force_n / a["weight_n"] if measure else None
        return out

    def _tracker(self, gains) -> Tracker:
        if self.tracker is None or self.tracker.g != gains:
            self.tracker = Tracker(self.sim, gains)
        return self.tracker

    def _simulate_tracked(self, params: np.ndarray, on_frame=None, measure: bool = False):
        """Run the window under the tracking controller, step by step. A rollout that blows up (a NaN state, a
        failed solve, the pelvis 3 m off its track) stops there: its later frames repeat the last sound pose and
        the loss scores it as diverged."""
        ctx, sim = self.ctx, self.sim
        tracker = self._tracker(ctx.track["gains"])
        Q, V, A = self._track_reference(params)
        sub = ctx.substeps
        F = len(Q) // sub
        bp, bq, jq = np.empty((F, 3)), np.empty((F, 4)), np.empty((F, self.sk.n_joints, 4))
        sim.restore(self.state_id)
        dv = ctx.start_velocity(params)
        if dv is not None:
            sim.add_base_velocity(*dv)
        tracker.start()
        assist = ctx.assist
        sim.assist_begin(assist, F)
        f = 0
        try:
            for f in range(F):
                for k in range(f * sub, (f + 1) * sub):
                    tracker.control(Q[k], V[k], A[k])
                    if assist is None:
                        sim.step()
                    else:
                        sim.assisted_step(assist, k, f, sub, measure)
                bp[f], bq[f], jq[f] = sim.read_pose()
                if not np.all(np.isfinite(bp[f])) or np.linalg.norm(bp[f] - ctx.com_ref[f]) > 3.0:
                    raise FloatingPointError
                if on_frame is not None:
                    on_frame(f)
        except (FloatingPointError, np.linalg.LinAlgError, ValueError, RuntimeError):
            self.diverged = True
            last = f - 1 if f > 0 else None
            for g in range(f, F):
                if last is None:
                    bp[g], bq[g], jq[g] = ctx.state.base_pos, ctx.state.base_quat, ctx.state.joint_quat
                else:
                    bp[g], bq[g], jq[g] = bp[last], bq[last], jq[last]
                if on_frame is not None:
                    on_frame(g)
        return bp, bq, jq

    def _track_reference(self, params: np.ndarray):
        """(Q (N, nq), V, A (N, nv)): the kinematic reference at each step with the spline offsets of `params`
        on the optimized degrees of freedom (a rotation in the joint's frame; its derivatives added to v, a)."""
        tk = self.ctx.track
        off = tk["basis"] @ self.ctx.control_points(params)  # (3, N, D): offsets, rates, accelerations
        Q, V, A = tk["q"].copy(), tk["v"].copy(), tk["a"].copy()
        np.add.at(V, (slice(None), tk["dof_v"]), off[1])
        np.add.at(A, (slice(None), tk["dof_v"]), off[2])
        for qi in np.unique(tk["dof_q"]):
            rv = np.zeros((len(Q), 3))
            sel = tk["dof_q"] == qi
            rv[:, self.ctx.dof_axis[sel]] = off[0][:, sel]
            Q[:, qi : qi + 4] = quat_mul(Q[:, qi : qi + 4], rotvec_to_quat(rv))
        return Q, V, A

    def _simulate_aia(self, params: np.ndarray, on_frame=None, measure: bool = False):
        """Run the window; returns base_pos (F, 3), base_quat (F, 4), joint_quat (F, J, 4).
        Open loop: one call into the simulator. With balance feedback (or `on_frame`, called after
        each frame), frame by frame: the ankle targets of the next frame lean the body towards the
        kinematic COM (an ankle strategy; the root itself is never pushed)."""
        ctx, sim = self.ctx, self.sim
        sim.restore(self.state_id)
        dv = ctx.start_velocity(params)
        if dv is not None:
            sim.add_base_velocity(*dv)
        kp, kd = ctx.balance
        if not (kp or kd) and on_frame is None:
            return sim.rollout(ctx.targets(params), ctx.substeps, ctx.gain, ctx.assist, measure=measure)
        rv = ctx.target_rotvecs(params)
        sub = ctx.substeps
        F = rv.shape[0] // sub
        bp, bq, jq = np.empty((F, 3)), np.empty((F, 4)), np.empty((F, rv.shape[1], 4))
        lean = np.zeros(2)  # (forward, lateral) radians
        com_prev = ctx.com_prev
        force = np.zeros(F)
        for f in range(F):
            seg = rv[f * sub : (f + 1) * sub]
            if lean.any():
                seg = seg.copy()
                seg[:, self.ankles, 0] -= lean[0]
                seg[:, self.ankles, 2] += lean[1]
            p_, q_, j_ = sim.rollout(rotvec_to_quat(seg), sub, ctx.gain, ctx.assist, f * sub, measure)
            bp[f], bq[f], jq[f] = p_[0], q_[0], j_[0]
            force[f] = sim.assist_force_n[0]
            if on_frame is not None:
                on_frame(f)
            if kp or kd:
                com = self._com(bp[f], bq[f], jq[f])
                e = ctx.com_ref[f] - com
                de = ctx.com_vel_ref[f] - (com - com_prev) * ctx.fps
                com_prev = com
                R = quat_to_matrix(bq[f])
                fwd, lat = _horizontal(R[:, 2]), _horizontal(R[:, 0])
                lean = np.clip([kp * e @ fwd + kd * de @ fwd, kp * e @ lat + kd * de @ lat], -0.3, 0.3)
        sim.assist_force_n = force
        return bp, bq, jq

    def _com(self, base_pos, base_quat, joint_quat) -> np.ndarray:
        R, p = self.body.fk_quat(base_pos, base_quat, joint_quat)
        return self.body.com(R, p)

    def _terms(self, base_pos, base_quat, joint_quat) -> dict:
        ctx, sk, body = self.ctx, self.sk, self.body
        R, p = body.fk_quat(base_pos, base_quat, joint_quat)
        pts = sk.points(body.shape, R, p)
        com = body.com(R, p)
        t = {}
        t["com"], t["com_vel"] = losses.com_terms(com, ctx.com_ref, ctx.com_prev, ctx.com_vel_ref, ctx.fps)
        t["pose"] = losses.pose_term(base_quat, ctx.root_quat_ref, joint_quat, ctx.joint_quat_ref, ctx.weights.root)
        t["reproj"] = losses.reproj_term(pts[:, ctx.det_points], ctx.det_xy, ctx.det_score, ctx.T_cam_world, ctx.camera)
        t["prior"] = losses.prior_term(joint_quat, self.prior)
        joints = np.concatenate([ctx.joints_prev, pts[:, sk.result_idx]], 0)  # the two frames before, then the window's
        t["tv"] = losses.tv_term(joints, ctx.fps)
        t["limit"] = losses.limit_term(joint_quat, sk.joint_limits)
        w = ctx.weights
        if w.feet or w.skate:
            t["feet"], t["skate"] = losses.feet_terms(
                pts[:, sk.sole_points], ctx.feet_ref, ctx.feet_prev, ctx.feet_planted
            )
        if w.joints:
            t["joints"] = losses.joints_term(joints[2:], ctx.joints_ref)
        if w.joint_vel:
            t["joint_vel"] = losses.joint_vel_term(joints[2:], joints[1], ctx.joints_vel_ref, ctx.fps)
        if self.assist_bw is not None:
            t["assist"] = float(np.mean(self.assist_bw**2))
        if w.terminal:
            t["terminal"] = losses.terminal_term(
                com, ctx.com_ref, ctx.com_prev, ctx.com_vel_ref, base_quat, ctx.root_quat_ref, ctx.fps
            )
        return t

    def _residuals(self, params, base_pos, base_quat, joint_quat) -> np.ndarray | None:
        """The window's loss as a residual vector (sum of squares = the loss, see losses.py), None if diverged."""
        ctx, sk, body, w = self.ctx, self.sk, self.body, self.ctx.weights
        if self.diverged or not (np.all(np.isfinite(base_pos)) and np.all(np.isfinite(joint_quat))):
            return None
        if np.max(np.abs(base_pos - ctx.com_ref)) > 5.0:
            return None
        R, p = body.fk_quat(base_pos, base_quat, joint_quat)
        pts = sk.points(body.shape, R, p)
        com = body.com(R, p)
        F = len(base_pos)
        vel = np.diff(np.concatenate([ctx.com_prev[None], com], 0), axis=0) * ctx.fps
        joints = np.concatenate([ctx.joints_prev, pts[:, sk.result_idx]], 0)
        out = [
            losses.squared_residual((com - ctx.com_ref) / np.sqrt(F), w.com),
            losses.squared_residual((vel - ctx.com_vel_ref) / np.sqrt(F), w.com_vel),
            losses.pose_residual(base_quat, ctx.root_quat_ref, joint_quat, ctx.joint_quat_ref, w.pose, w.root),
            losses.reproj_residual(
                pts[:, ctx.det_points], ctx.det_xy, ctx.det_score, ctx.T_cam_world, ctx.camera, w.reproj
            ),
            losses.norm_residual(self.prior.z(quat_to_rotvec(joint_quat)).reshape(F, -1), w.prior / F),
            losses.tv_residual(joints, ctx.fps, w.tv),
            losses.limit_residual(joint_quat, sk.joint_limits, w.limit),
        ]
        feet = pts[:, sk.sole_points]
        if w.feet:
            out.append(losses.squared_residual((feet - ctx.feet_ref) / np.sqrt(F * feet.shape[1]), w.feet))
        if w.skate:
            d = np.diff(np.concatenate([ctx.feet_prev[None], feet], 0), axis=0)[..., [0, 2]]
            out.append(losses.norm_residual(d, w.skate * ctx.feet_planted / F))
        if w.joints:
            out.append(losses.squared_residual((joints[2:] - ctx.joints_ref) / np.sqrt(F * joints.shape[1]), w.joints))
        if w.joint_vel:
            jv = np.diff(joints[1:], axis=0) * ctx.fps
            out.append(losses.squared_residual((jv - ctx.joints_vel_ref) / np.sqrt(F * jv.shape[1]), w.joint_vel))
        if w.terminal:
            out.append(
                np.sqrt(
                    w.terminal
                    * losses.terminal_term(
                        com, ctx.com_ref, ctx.com_prev, ctx.com_vel_ref, base_quat, ctx.root_quat_ref, ctx.fps
                    )
                )[None]
            )
        if w.assist and self.assist_bw is not None:
            out.append(np.sqrt(w.assist / F) * self.assist_bw)
        if w.offset:
            out.append(
                losses.squared_residual(
                    ctx.control_points(params)[ctx.n_fixed :] / np.sqrt(ctx.control_points(params)[ctx.n_fixed :].size),
                    w.offset,
                )
            )
        return np.concatenate(out)

    def residuals(self, params_batch: np.ndarray) -> list:
        """(B, n_params) -> B residual vectors (None for a rollout that diverged)."""
        return [self._residuals(x, *self._simulate(np.asarray(x))) for x in np.asarray(params_batch)]

    def _loss(self, params, base_pos, base_quat, joint_quat) -> tuple[float, dict]:
        if self.diverged or not (np.all(np.isfinite(base_pos)) and np.all(np.isfinite(joint_quat))):
            return DIVERGED_LOSS, {"diverged": 1.0}
        if np.max(np.abs(base_pos - self.ctx.com_ref)) > 5.0:  # flung away: no need to score it
            return DIVERGED_LOSS, {"diverged": 1.0}
        t = self._terms(base_pos, base_quat, joint_quat)
        if self.ctx.weights.offset:
            t["offset"] = losses.offset_term(self.ctx.control_points(params), self.ctx.n_fixed)
        return losses.total(t, self.ctx.weights), t

    def evaluate(self, params_batch: np.ndarray) -> np.ndarray:
        """(B, n_params) -> (B,) losses."""
        out = np.empty(len(params_batch))
        for i, x in enumerate(params_batch):
            out[i] = self._loss(x, *self._simulate(np.asarray(x)))[0]
        return out

    def detail(self, params: np.ndarray) -> WindowRecord:
        """The chosen rollout again, with full states and contacts at every recorded frame."""
        states, contacts = [], []

        def on_frame(_f):
            states.append(self.sim.get_state())
            contacts.append(self.sim.contacts())

        bp, bq, jq = self._simulate(np.asarray(params), on_frame=on_frame)
        loss, terms = self._loss(params, bp, bq, jq)
        return WindowRecord(bp, bq, jq, states, contacts, terms, loss, self.assist_bw)

    def close(self):
        self.sim.close()


def measure_rollout_overhead(
    body: Body, scene: dict | None, dt_s: float, ctx: WindowContext, solver_iterations: int = 10, n: int = 8
) -> dict:
    """Time of a scored rollout ÷ time of its bare stepSimulation calls, side by side in one run."""
    ev = Evaluator(body, scene, dt_s, solver_iterations)
    try:
        ev.set_context(ctx)
        x = np.zeros((1, ctx.n_params))
        ev.evaluate(x)  # warm up
        n_steps = ctx.target_rotvec.shape[0]
        t_roll, t_bare = 0.0, 0.0
        for _ in range(n):
            a = time.perf_counter()
            ev.evaluate(x)
            t_roll += time.perf_counter() - a
            ev.sim.restore(ev.state_id)
            ev.sim.set_targets(ctx.targets(x[0])[0], ctx.gain)
            a = time.perf_counter()
            for _ in range(n_steps):
                ev.sim.step()
            t_bare += time.perf_counter() - a
        return {
            "rollout_overhead": round(t_roll / t_bare, 3),
            "step_us": round(t_bare / (n * n_steps) * 1e6, 1),
            "rollout_ms": round(t_roll / n * 1e3, 3),
        }
    finally:
        ev.close()
