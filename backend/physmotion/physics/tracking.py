"""The tracking controller: joint torques from targets, target velocities and target accelerations.

Every physics step it plans, from the body's state, accelerations close to a PD law on the reference
(joints, pelvis) that the body can actually have, and the torques that produce them:
1. contact forces: at the points where the body touches the ground or an obstacle now, forces inside a
   friction pyramid (no pulling) that best give the reference's centre-of-mass acceleration (plus a PD on its
   position and velocity) and the centroidal angular-momentum rate the PD targets imply (a bounded
   least-squares problem, `scipy.optimize.nnls`); a point whose reference position has left the ground gets
   little force, so that support fades out before a foot lifts;
2. accelerations: the closest (weighted) to the PD targets that the Newton-Euler equations of the unactuated
   pelvis allow with those forces, keeping loaded contact points still (weighted);
3. torques: inverse dynamics of those accelerations with those forces (torque-limited), applied as joint
   torques, with each joint's motor asked for the planned velocity at a fraction of its force limit (Bullet
   solves that implicitly with the contacts, which damps what explicit torques leave to ring).
The pelvis is never pushed: it moves only by the contact forces Bullet computes. Dynamics from pinocchio
(physmotion.body.dynamics), simulation from pybullet (physmotion.physics.sim).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.optimize import nnls

from ..body.dynamics import Dynamics
from .sim import Sim


@dataclass(frozen=True)
class TrackingGains:
    """Gains and weights of the tracking controller (accelerations in 1/s^2 and 1/s: PD on the reference)."""

    kp_joint: float = 400.0
    """Joint angle gain, 1/s^2 (natural frequency 20 rad/s)."""
    kd_joint: float = 40.0
    """Joint angular velocity gain, 1/s (critically damped with kp_joint)."""
    kp_root: float = 400.0
    """Pelvis orientation gain, 1/s^2."""
    kd_root: float = 40.0
    kp_com: float = 100.0
    """Centre-of-mass position gain, 1/s^2 (the contact forces' target)."""
    kd_com: float = 20.0
    w_joint: float = 1.0
    """Weight of a joint's acceleration error in step 2."""
    w_root_rot: float = 10.0
    """Weight of the pelvis' angular acceleration error (the pelvis orientation costs more than a joint's)."""
    w_root_lin: float = 0.1
    """Weight of the pelvis' linear acceleration error (the COM task sets it instead)."""
    w_root_rot_flight: float = 0.1
    """The pelvis orientation's weight while nothing touches: in flight the angular momentum is what it is, and
    turning the pelvis to its reference would have to bend every joint (as a falling cat does)."""
    w_force: float = 1.0
    """Weight of the contact force's error against m (a_com - g), per N^2."""
    w_moment: float = 10.0
    """Weight of the centroidal angular momentum rate error, per (N m)^2."""
    w_contact: float = 1000.0
    """Weight of a loaded contact point's acceleration in step 2 (keeps planted points still)."""
    friction: float = 0.7
    """Friction coefficient of the planning pyramid (inside the scene's 0.9, so planned forces do not slide)."""
    force_reg: float = 1e-4
    """Regularization of the contact forces (spreads the load over the points)."""
    fade_m: tuple = (0.01, 0.04)
    """A contact point whose reference position is this high (m) above the ground carries full / almost no
    planned force: support fades out before the reference lifts the foot."""
    dcm_gain: float = 3.0
    """Gain (1/s) of the divergent component of motion's error on level ground; 0: the COM PD alone."""
    cop_margin_m: float = 0.02
    """How far inside the support polygon the planned centre of pressure stays."""
    flat_foot_m: float = 0.03
    """A foot whose sole corners are all this close to the ground in the reference is a flat contact..."""
    flat_now_m: float = 0.01
    """... if they are also within this of its lowest contact point now."""
    motor_force: float = 0.2
    """Fraction of each joint's torque limit its velocity motor may use (0: torques only)."""
    free_stance_legs: bool = True
    """Leave the legs standing on flat feet to the torques alone (no velocity motor)."""


class Tracker:
    """Per-step control of one simulated body towards a reference (q, v, a in pinocchio's convention)."""

    def __init__(self, sim: Sim, gains: TrackingGains = TrackingGains()):
        self.sim, self.g = sim, gains
        self.dyn = Dynamics(sim.body, sim.active, sim.scene["gravity_mps2"])
        nv = self.dyn.nv
        joints = np.zeros(nv, bool)
        joints[self.dyn.v_of_joint] = True
        self.Kp = np.where(joints, gains.kp_joint, 0.0)
        self.Kd = np.where(joints, gains.kd_joint, 0.0)
        self.Kp[3:6], self.Kd[3:6] = gains.kp_root, gains.kd_root
        self.W = np.where(joints, gains.w_joint, 0.0)
        self.W[:3], self.W[3:6] = gains.w_root_lin, gains.w_root_rot
        limits = sim.body.max_torque_nm[sim.active]
        self.tau_max = np.repeat(limits, 3).reshape(-1, 3)
        self.motor_forces = [[float(x) * gains.motor_force] * 3 for x in limits]
        self.gravity = self.dyn.model.gravity.linear.copy()
        self.soles, self.foot_of = _soles(sim.body)
        names = [sim.body.skeleton.joint_names[i] for i in sim.active]
        self.leg_of = [
            next(
                (f"{side}_foot" for side in "lr" if n.startswith(side + "_") and n[2:] in ("hip", "knee", "ankle")),
                None,
            )
            for n in names
        ]
        self.flat_feet: set = set()

    def start(self) -> None:
        """Call once after the state is set: the joints are then driven by torque (and velocity motors)."""
        self.sim.motors_off()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.dyn.generalized(*self.sim.read_raw())

    def control(self, q_ref: np.ndarray, v_ref: np.ndarray, a_ref: np.ndarray) -> np.ndarray:
        """Plan and apply this step's torques; returns them (n, 3)."""
        d, g = self.dyn, self.g
        m, data = d.model, d.data
        q, v = self.state()
        a_des = a_ref + self.Kp * pin.difference(m, q, q_ref) + self.Kd * (v_ref - v)
        com_ref, vcom_ref, acom_ref = self._reference_com(q_ref, v_ref, a_ref)
        pin.computeAllTerms(m, data, q, v)
        pin.updateFramePlacements(m, data)
        M, h = data.M, data.nle  # computeAllTerms fills both triangles of M
        com, vcom = data.com[0], data.vcom[0]
        acom_des = acom_ref + g.kp_com * (com_ref - com) + g.kd_com * (vcom_ref - vcom)
        pin.dccrba(m, data, q, v)
        moment_des = (data.Ag @ a_des + data.dAg @ v)[3:]
        contacts = self._contacts()
        J = [d.point_jacobian(link, p) for link, p, _ in contacts]
        support = np.array([self._support(link, p) for link, p, _ in contacts])
        if g.dcm_gain > 0:
            acom_des = self._dcm(acom_des, com, vcom, com_ref, vcom_ref, acom_ref, contacts, support)
        forces = self._contact_forces(contacts, com, acom_des, moment_des, support)
        generalized = sum((Jp.T @ f for Jp, f in zip(J, forces)), np.zeros(d.nv))
        held = [Jp for Jp, f, (_, _, n), s_ in zip(J, forces, contacts, support) if f @ n > 0 or s_ >= 0.5]
        a = self._accelerations(M, h, a_des, held, bool(contacts), generalized)
        tau = d.joint_part(M @ a + h - generalized)
        tau = np.clip(tau, -self.tau_max, self.tau_max)
        self.sim.apply_torques(tau)
        if g.motor_force > 0:
            forces = self.motor_forces
            if (
                self.flat_feet and g.free_stance_legs
            ):  # a leg standing on a flat foot is left to the torques: its motors would fight the balance
                forces = [[0.0] * 3 if self.leg_of[k] in self.flat_feet else f for k, f in enumerate(forces)]
            self.sim.hold_velocities(q[d.q_of_joint].reshape(-1, 4), d.joint_part(v + a * self.sim.dt_s), forces)
        return tau

    def _contacts(self) -> list:
        """The contacts the plan uses: Bullet's contact points, except that a foot the reference has flat on the
        ground is one flat contact, its sole's corners (where its capsules end) standing for its points: the
        plan then holds the whole foot still and keeps the centre of pressure inside the sole, which point
        contacts that come and go as the foot rocks cannot."""
        out, feet = [], {}
        self.flat_feet = set()
        for link, p, n in self.sim.contact_points():
            foot = self.foot_of.get(link)
            if foot is None:
                out.append((link, p, n))
            else:
                feet.setdefault(foot, []).append((link, p, n))
        data, ref = self.dyn.data, self.dyn.ref_data
        for foot, pts in feet.items():
            M, M_ref = data.oMf[self.dyn.frame_of_link[foot]], ref.oMf[self.dyn.frame_of_link[foot]]
            sole = self.soles[foot]
            corners = (M.rotation @ sole.T).T + M.translation
            ground = min(p[1] for _, p, _ in pts)
            if (M_ref.rotation @ sole.T + M_ref.translation[:, None])[1].max() > self.g.flat_foot_m or corners[
                :, 1
            ].max() - ground > self.g.flat_now_m:
                out.extend(pts)  # heel or toes off (in the reference or now): the foot rolls on what touches
                continue
            normal = np.mean([n for _, _, n in pts], 0)
            normal /= np.linalg.norm(normal)
            out.extend((foot, c, normal) for c in corners)
            self.flat_feet.add(foot)
        return out

    def _dcm(self, acom_des, com, vcom, com_ref, vcom_ref, acom_ref, contacts, support) -> np.ndarray:
        """On level support, the horizontal COM acceleration from divergent-component-of-motion tracking with the
        centre of pressure kept inside the support polygon (shrunk by `cop_margin_m`): the inverted pendulum can
        only be pushed from where the feet are, and a PD that asks for more tips the foot over. Elsewhere
        (no contact, contacts that are not level ground) the PD's acceleration stands."""
        level = [p for (_, p, n), s_ in zip(contacts, support) if n[1] > 0.95 and s_ >= 0.5]
        if not level:
            return acom_des
        pts = np.array(level)
        h = com[1] - pts[:, 1].mean()
        gy = -self.gravity[1] + acom_des[1]
        if h < 0.2 or gy < 1.0:
            return acom_des
        w = np.sqrt(gy / h)
        xz = [0, 2]
        xi, xi_ref = com[xz] + vcom[xz] / w, com_ref[xz] + vcom_ref[xz] / w
        cop_ref = com_ref[xz] - acom_ref[xz] / (w * w)
        cop = _clamp_to_polygon(cop_ref + (1 + self.g.dcm_gain / w) * (xi - xi_ref), pts[:, xz], self.g.cop_margin_m)
        out = acom_des.copy()
        out[xz] = w * w * (com[xz] - cop)
        return out

    def _reference_com(self, q_ref, v_ref, a_ref):
        m, rd = self.dyn.model, self.dyn.ref_data
        pin.centerOfMass(m, rd, q_ref, v_ref, a_ref)
        pin.updateFramePlacements(m, rd)
        return rd.com[0].copy(), rd.vcom[0].copy(), rd.acom[0].copy()

    def _contact_forces(self, contacts, com, acom_des, moment_des, support) -> np.ndarray:
        """(n_contacts, 3) planned contact forces, world axes (support: each point's `_support`)."""
        n = len(contacts)
        if n == 0:
            return np.zeros((0, 3))
        g, mu = self.g, self.g.friction
        edges = _pyramids(np.array([normal for _, _, normal in contacts]), mu)  # (4n, 3)
        r = np.repeat(np.array([p for _, p, _ in contacts]) - com, 4, axis=0)
        moments = _cross(r, edges)
        fade = np.repeat(support, 4)
        A = np.vstack(
            [np.sqrt(g.w_force) * edges.T, np.sqrt(g.w_moment) * moments.T, np.diag(np.sqrt(g.force_reg) / fade)]
        )
        b = np.concatenate(
            [
                np.sqrt(g.w_force) * self.dyn.mass_kg * (acom_des - self.gravity),
                np.sqrt(g.w_moment) * moment_des,
                np.zeros(4 * n),
            ]
        )
        beta, _ = nnls(A, b, maxiter=20 * A.shape[1])
        return (edges * beta[:, None]).reshape(n, 4, 3).sum(1)

    def _support(self, link: str, p: np.ndarray) -> float:
        """1 where the reference has this body point on the ground, fading to ~0 as it lifts off."""
        lo, hi = self.g.fade_m
        y = self.dyn.point_height_in(self.dyn.ref_data, link, p)
        return float(np.clip((hi - y) / (hi - lo), 1e-3, 1.0))

    def _accelerations(self, M, h, a_des, held, touching, generalized) -> np.ndarray:
        """Accelerations closest to a_des (weights W; the `held` contact points' Jacobians, those loaded or on the
        ground in the reference, kept still with weight w_contact) that satisfy the pelvis' Newton-Euler
        equations M_u a + h_u = (J^T f)_u."""
        w = self.W.copy()
        if not touching:
            w[3:6] = self.g.w_root_rot_flight
        W, rhs = np.diag(w), w * a_des
        for Jp in held:
            W = W + self.g.w_contact * Jp.T @ Jp
        Winv = np.linalg.inv(W)
        a_star = Winv @ rhs
        Mu = M[:6]
        y = np.linalg.solve(Mu @ Winv @ Mu.T, generalized[:6] - h[:6] - Mu @ a_star)
        return a_star + Winv @ Mu.T @ y


def _pyramids(normals: np.ndarray, mu: float) -> np.ndarray:
    """(4n, 3) unit edges of a friction pyramid around each of `normals` (n, 3), four per normal."""
    axis = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    t1 = _cross(normals, np.broadcast_to(axis, normals.shape))
    t1 /= np.sqrt((t1 * t1).sum(1, keepdims=True))
    t2 = _cross(normals, t1)
    n = normals[:, None]
    edges = np.concatenate([n + mu * t1[:, None], n - mu * t1[:, None], n + mu * t2[:, None], n - mu * t2[:, None]], 1)
    return edges.reshape(-1, 3) / np.sqrt(1 + mu * mu)


def frame_reference(
    dyn: Dynamics, root_pos: np.ndarray, root_quat: np.ndarray, joint_quat: np.ndarray, fps: float, half: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame reference (q (T, nq), v (T, nv), a (T, nv)) of a kinematic track: pelvis position (T, 3) and
    quaternion (T, 4), the actuated joints' quaternions (T, n, 4). v and a come from a least-squares quadratic
    in the tangent space over +-half frames (it smooths the track's frame-to-frame noise a little)."""
    m = dyn.model
    T = len(root_pos)
    Q = np.empty((T, m.nq))
    Q[:, :3], Q[:, 3:7] = root_pos, root_quat
    Q[:, dyn.q_of_joint] = np.asarray(joint_quat).reshape(T, -1)
    V, A = np.zeros((T, m.nv)), np.zeros((T, m.nv))
    for f in range(T):
        ks = [k for k in range(-half, half + 1) if 0 <= f + k < T and k != 0]
        if not ks:
            continue
        t = np.array(ks, dtype=float) / fps
        D = np.stack([pin.difference(m, Q[f], Q[f + k]) for k in ks])
        X = np.stack([t, 0.5 * t * t], 1) if len(ks) >= 2 else t[:, None]
        coef = np.linalg.lstsq(X, D, rcond=None)[0]
        V[f] = coef[0]
        if len(coef) > 1:
            A[f] = coef[1]
    return Q, V, A


def step_reference(
    dyn: Dynamics, Q: np.ndarray, V: np.ndarray, A: np.ndarray, t_frames: np.ndarray, fps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reference at fractional frame times t_frames (N,): a second-order expansion from the frame before."""
    m = dyn.model
    f = np.clip(np.floor(t_frames).astype(int), 0, len(Q) - 1)
    tau = (t_frames - f)[:, None] / fps
    Vs, As = V[f] + A[f] * tau, A[f].copy()
    Qs = np.stack([pin.integrate(m, Q[i], V[i] * s + 0.5 * A[i] * s * s) for i, s in zip(f, tau[:, 0])])
    return Qs, Vs, As


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (np.cross's generality costs more than the product here)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        1,
    )


def _clamp_to_polygon(p: np.ndarray, pts: np.ndarray, margin: float) -> np.ndarray:
    """The point of the convex hull of `pts` (k, 2), shrunk towards its centroid by `margin`, nearest to p (2,)."""
    c = pts.mean(0)
    hull = _hull(pts)
    d = np.linalg.norm(hull - c, axis=1, keepdims=True)
    hull = c + (hull - c) * np.clip(1 - margin / np.maximum(d, 1e-9), 0, 1)
    if len(hull) == 1:
        return hull[0]
    if len(hull) >= 3 and all(_cross2(b - a, p - a) >= 0 for a, b in zip(hull, np.roll(hull, -1, 0))):
        return p
    best, best_d = None, np.inf
    for a, b in zip(hull, np.roll(hull, -1, 0)):
        ab = b - a
        t = np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0, 1)
        q = a + t * ab
        if (dist := np.linalg.norm(p - q)) < best_d:
            best, best_d = q, dist
    return best


def _cross2(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _hull(pts: np.ndarray) -> np.ndarray:
    """Convex hull (counter-clockwise, monotone chain) of a few 2d points; collinear points give the segment's ends."""
    P = sorted(set(map(tuple, np.round(pts, 6))))
    if len(P) <= 2:
        return np.array(P)

    def half(points):
        out = []
        for q in points:
            while len(out) >= 2 and _cross2(np.subtract(out[-1], out[-2]), np.subtract(q, out[-2])) <= 0:
                out.pop()
            out.append(q)
        return out

    lower, upper = half(P), half(P[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _soles(body) -> tuple[dict, dict]:
    """({foot link: (k, 3) the bottom of its and its welded toes' capsule ends, in the foot's frame}, {link: its
    foot}) for the two feet; in the rest pose a foot's frame has +y up, so the bottom is r below each end."""
    sk = body.skeleton
    soles, foot_of = {}, {}
    for foot in ("l_foot", "r_foot"):
        i = sk.link_names.index(foot)
        links = {i: np.zeros(3)}
        for c in range(sk.n_links):
            if sk.parents[c] == i and sk.joint_fixed[c - 1]:
                links[c] = body.offsets[c]
        pts = [
            off + e - np.array([0, r, 0])
            for (l, a, b, r) in body.capsules
            if l in links
            for off in [links[l]]
            for e in (a, b)
        ]
        soles[foot] = np.array(pts)
        foot_of.update({sk.link_names[l]: foot for l in links})
    return soles, foot_of
