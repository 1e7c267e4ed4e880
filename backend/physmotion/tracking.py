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
(physmotion.dynamics), simulation from pybullet (physmotion.sim).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.optimize import nnls

from .dynamics import Dynamics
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
    motor_force: float = 0.2
    """Fraction of each joint's torque limit its velocity motor may use (0: torques only)."""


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
        contacts = self.sim.contact_points()
        J = [d.point_jacobian(link, p) for link, p, _ in contacts]
        forces = self._contact_forces(contacts, com, acom_des, moment_des)
        generalized = sum((Jp.T @ f for Jp, f in zip(J, forces)), np.zeros(d.nv))
        a = self._accelerations(M, h, a_des, J, forces, contacts, generalized)
        tau = d.joint_part(M @ a + h - generalized)
        tau = np.clip(tau, -self.tau_max, self.tau_max)
        self.sim.apply_torques(tau)
        if g.motor_force > 0:
            self.sim.hold_velocities(q[d.q_of_joint].reshape(-1, 4), d.joint_part(v + a * self.sim.dt_s), self.motor_forces)
        return tau

    def _reference_com(self, q_ref, v_ref, a_ref):
        m, rd = self.dyn.model, self.dyn.ref_data
        pin.centerOfMass(m, rd, q_ref, v_ref, a_ref)
        pin.updateFramePlacements(m, rd)
        return rd.com[0].copy(), rd.vcom[0].copy(), rd.acom[0].copy()

    def _contact_forces(self, contacts, com, acom_des, moment_des) -> np.ndarray:
        """(n_contacts, 3) planned contact forces, world axes."""
        n = len(contacts)
        if n == 0:
            return np.zeros((0, 3))
        g, mu = self.g, self.g.friction
        edges = _pyramids(np.array([normal for _, _, normal in contacts]), mu)  # (4n, 3)
        r = np.repeat(np.array([p for _, p, _ in contacts]) - com, 4, axis=0)
        moments = _cross(r, edges)
        fade = np.repeat([self._support(link, p) for link, p, _ in contacts], 4)
        A = np.vstack([np.sqrt(g.w_force) * edges.T, np.sqrt(g.w_moment) * moments.T, np.diag(np.sqrt(g.force_reg) / fade)])
        b = np.concatenate([np.sqrt(g.w_force) * self.dyn.mass_kg * (acom_des - self.gravity),
                            np.sqrt(g.w_moment) * moment_des, np.zeros(4 * n)])
        beta, _ = nnls(A, b, maxiter=20 * A.shape[1])
        return (edges * beta[:, None]).reshape(n, 4, 3).sum(1)

    def _support(self, link: str, p: np.ndarray) -> float:
        """1 where the reference has this body point on the ground, fading to ~0 as it lifts off."""
        lo, hi = self.g.fade_m
        y = self.dyn.point_height_in(self.dyn.ref_data, link, p)
        return float(np.clip((hi - y) / (hi - lo), 1e-3, 1.0))

    def _accelerations(self, M, h, a_des, J, forces, contacts, generalized) -> np.ndarray:
        """Accelerations closest to a_des (weights W, loaded contact points held still with weight w_contact)
        that satisfy the pelvis' Newton-Euler equations M_u a + h_u = (J^T f)_u."""
        w = self.W.copy()
        if not contacts:
            w[3:6] = self.g.w_root_rot_flight
        W, rhs = np.diag(w), w * a_des
        for Jp, f, (_, _, normal) in zip(J, forces, contacts):
            if f @ normal > 0:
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


def frame_reference(dyn: Dynamics, root_pos: np.ndarray, root_quat: np.ndarray, joint_quat: np.ndarray, fps: float,
                    half: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def step_reference(dyn: Dynamics, Q: np.ndarray, V: np.ndarray, A: np.ndarray, t_frames: np.ndarray,
                   fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reference at fractional frame times t_frames (N,): a second-order expansion from the frame before."""
    m = dyn.model
    f = np.clip(np.floor(t_frames).astype(int), 0, len(Q) - 1)
    tau = (t_frames - f)[:, None] / fps
    Vs, As = V[f] + A[f] * tau, A[f].copy()
    Qs = np.stack([pin.integrate(m, Q[i], V[i] * s + 0.5 * A[i] * s * s) for i, s in zip(f, tau[:, 0])])
    return Qs, Vs, As


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (np.cross's generality costs more than the product here)."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], 1)
