"""Physics (paper §3.1): the only module that talks to pybullet.

World frame: ground plane through the origin, +y up, gravity along -y. One `Sim` owns one
DIRECT client with the body and the scene; rollouts restore a saved state (a few µs) instead of
rebuilding (~70 ms). Motors: POSITION_CONTROL on every spherical joint (Bullet's articulated-
islands motor constraints, stable at ~100 Hz), with per-joint force limits.
Quaternions here: x, y, z, w (pybullet's order).
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from ..body.model import Body
from ..body.rotation import quat_mul, quat_to_matrix, rotvec_to_quat

SCENE_DEFAULTS = {
    "ground": {
        "height_m": 0.0,
        "tilt_deg": [0.0, 0.0],
        "lateral_friction": 0.9,
        "rolling_friction": 0.0,
        "spinning_friction": 0.0,
        "restitution": 0.0,
        "contact_stiffness": None,
        "contact_damping": None,
    },
    "obstacles": [],
    "gravity_mps2": 9.81,
}


BULLET_ERP = 0.2
"""Bullet's error reduction of multibody joint motors per step: a spherical motor with gain kp drives the joint
velocity to erp * kp * (angle error) / dt (btMultiBodySphericalJointMotor; it ignores target velocities)."""


class SimulationDiverged(RuntimeError):
    """The state became NaN or the body was flung away; says at which frame."""


def resolve_scene(scene: dict | None) -> dict:
    """Scene with every default filled in (a hard floor)."""
    scene = dict(scene or {})
    ground = {**SCENE_DEFAULTS["ground"], **scene.get("ground", {})}
    obstacles = [
        {"rotation_deg": [0, 0, 0], "lateral_friction": 0.9, "restitution": 0.0, **o}
        for o in scene.get("obstacles", [])
    ]
    return {
        "schema": "physmotion.scene/1",
        "ground": ground,
        "obstacles": obstacles,
        "gravity_mps2": scene.get("gravity_mps2", SCENE_DEFAULTS["gravity_mps2"]),
    }


@dataclass
class SimState:
    """Full state of the body. base_pos is the pelvis link frame (not its COM)."""

    base_pos: np.ndarray  # (3,)
    base_quat: np.ndarray  # (4,) x y z w
    base_lin_vel: np.ndarray  # (3,) world
    base_ang_vel: np.ndarray  # (3,) world
    joint_quat: np.ndarray  # (J, 4) local, x y z w
    joint_vel: np.ndarray  # (J, 3) local angular velocity

    def to_dict(self) -> dict:
        return {k: np.asarray(v).tolist() for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, d: dict) -> "SimState":
        return cls(**{k: np.asarray(v, dtype=float) for k, v in d.items()})


def _euler_xyz_quat(deg) -> list:
    return list(pb.getQuaternionFromEuler([np.radians(a) for a in deg]))


class Sim:
    """One physics world: ground, obstacles, body."""

    def __init__(self, body: Body, scene: dict | None = None, *, dt_s: float = 0.01, solver_iterations: int = 10):
        self.body = body
        self.scene = resolve_scene(scene)
        self.dt_s = dt_s
        self.cid = pb.connect(pb.DIRECT)
        c = self.cid
        pb.setPhysicsEngineParameter(
            fixedTimeStep=dt_s,
            numSolverIterations=solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        pb.setGravity(0, -self.scene["gravity_mps2"], 0, physicsClientId=c)
        self._build_ground()
        self._build_obstacles()
        self._build_body()

    # --- construction ------------------------------------------------------------------
    def _build_ground(self):
        g, c = self.scene["ground"], self.cid
        shape = pb.createCollisionShape(pb.GEOM_PLANE, planeNormal=[0, 0, 1], physicsClientId=c)
        # The plane's normal is its local z; turn it to +y, then apply the user's tilt and height.
        q_up = pb.getQuaternionFromEuler([-np.pi / 2, 0, 0])
        q_tilt = _euler_xyz_quat([g["tilt_deg"][0], 0, g["tilt_deg"][1]])
        _, q = pb.multiplyTransforms([0, 0, 0], q_tilt, [0, 0, 0], q_up)
        self.ground_id = pb.createMultiBody(
            0, shape, basePosition=[0, g["height_m"], 0], baseOrientation=q, physicsClientId=c
        )
        self._surface(self.ground_id, -1, g)

    def _surface(self, uid, link, g):
        kw = dict(
            lateralFriction=g["lateral_friction"],
            restitution=g.get("restitution", 0.0),
            rollingFriction=g.get("rolling_friction", 0.0),
            spinningFriction=g.get("spinning_friction", 0.0),
        )
        if g.get("contact_stiffness"):
            kw.update(contactStiffness=g["contact_stiffness"], contactDamping=g.get("contact_damping") or 0.0)
        pb.changeDynamics(uid, link, physicsClientId=self.cid, **kw)

    def _build_obstacles(self):
        self.obstacle_ids = []
        for o in self.scene["obstacles"]:
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=o["half_extents_m"], physicsClientId=self.cid)
            uid = pb.createMultiBody(
                0,
                shape,
                basePosition=o["center_m"],
                baseOrientation=_euler_xyz_quat(o["rotation_deg"]),
                physicsClientId=self.cid,
            )
            self._surface(uid, -1, o)
            self.obstacle_ids.append(uid)

    def _build_body(self):
        c, sk = self.cid, self.body.skeleton
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="physmotion_body_")
        with os.fdopen(fd, "w") as f:
            f.write(self.body.urdf())
        try:
            flags = (
                pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT | pb.URDF_USE_INERTIA_FROM_FILE
            )
            self.uid = pb.loadURDF(path, useFixedBase=False, flags=flags, physicsClientId=c)
        finally:
            os.unlink(path)
        # pybullet numbers links depth-first; map them to the skeleton's order by name.
        by_name = {
            pb.getJointInfo(self.uid, j, physicsClientId=c)[12].decode(): j
            for j in range(pb.getNumJoints(self.uid, physicsClientId=c))
        }
        self.link_of_pb = {-1: sk.link_names[0], **{by_name[n]: n for n in sk.link_names[1:]}}
        # Actuated joints: skeleton joint indices and their pybullet indices. Locked joints stay
        # at identity (their URDF joint is fixed).
        self.active = np.flatnonzero(~sk.joint_fixed)
        self.joints = [by_name[sk.link_names[i + 1]] for i in self.active]
        self.n_skeleton_joints = sk.n_joints
        # Body surfaces: friction 1 so the scene's value governs (Bullet multiplies the two). Sleeping
        # off: saveState/restoreState does not restore it, which makes rollouts history-dependent.
        for j in range(-1, pb.getNumJoints(self.uid, physicsClientId=c)):
            pb.changeDynamics(
                self.uid,
                j,
                lateralFriction=1.0,
                restitution=1.0,
                rollingFriction=0.0,
                spinningFriction=0.0,
                linearDamping=0.0,
                angularDamping=0.0,
                jointDamping=0.0,
                activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING,
                physicsClientId=c,
            )
        self._disable_rest_overlaps()
        self.forces = [[float(f)] * 3 for f in self.body.max_torque_nm[self.active]]
        self.n_joints = len(self.joints)
        self._identity = np.tile([0, 0, 0, 1.0], (sk.n_joints, 1))
        self.base_com = self.body.link_com[0].copy()
        self._assist = None  # the root assist's constraint, made on first use (see assist_step)

    def _disable_rest_overlaps(self):
        """Non-adjacent capsules that already touch in the rest pose (thigh and abdomen, upper arm
        and chest side) are treated as anatomically adjacent: their collision is switched off."""
        c = self.cid
        self.set_state(self.rest_state(height=5.0))
        pb.performCollisionDetection(physicsClientId=c)
        self.disabled_pairs = []
        for cp in pb.getContactPoints(self.uid, self.uid, physicsClientId=c):
            a, b = cp[3], cp[4]
            if a != b and cp[8] < 0.005 and (a, b) not in self.disabled_pairs and (b, a) not in self.disabled_pairs:
                pb.setCollisionFilterPair(self.uid, self.uid, a, b, 0, physicsClientId=c)
                self.disabled_pairs.append((a, b))

    # --- state -------------------------------------------------------------------------
    def rest_state(self, height: float | None = None) -> SimState:
        """Standing rest pose with the soles on the floor (or the pelvis at `height`)."""
        J = self.body.skeleton.n_joints
        y = height if height is not None else -self.lowest_point_rest()
        return SimState(
            np.array([0, y, 0.0]),
            np.array([0, 0, 0, 1.0]),
            np.zeros(3),
            np.zeros(3),
            np.tile([0, 0, 0, 1.0], (J, 1)),
            np.zeros((J, 3)),
        )

    def lowest_point_rest(self) -> float:
        """Lowest capsule point below the pelvis in the rest pose (negative)."""
        sk, b = self.body.skeleton, self.body
        R, p = sk.fk(b.shape, np.zeros(3), np.eye(3), np.tile(np.eye(3), (sk.n_joints, 1, 1)))
        return min(min((p[l] + R[l] @ a)[1], (p[l] + R[l] @ e)[1]) - r for l, a, e, r in b.capsules)

    def set_state(self, s: SimState) -> None:
        c, uid = self.cid, self.uid
        q = np.asarray(s.base_quat, dtype=float)
        com = np.asarray(s.base_pos) + quat_to_matrix(q) @ self.body.link_com[0]
        pb.resetBasePositionAndOrientation(uid, com.tolist(), q.tolist(), physicsClientId=c)
        # Base velocity is that of the base COM frame.
        w = np.asarray(s.base_ang_vel, dtype=float)
        v_com = np.asarray(s.base_lin_vel) + np.cross(w, com - np.asarray(s.base_pos))
        pb.resetBaseVelocity(uid, v_com.tolist(), w.tolist(), physicsClientId=c)
        pb.resetJointStatesMultiDof(
            uid,
            self.joints,
            targetValues=np.asarray(s.joint_quat)[self.active].tolist(),
            targetVelocities=np.asarray(s.joint_vel)[self.active].tolist(),
            physicsClientId=c,
        )

    def get_state(self) -> SimState:
        c, uid = self.cid, self.uid
        com, q = pb.getBasePositionAndOrientation(uid, physicsClientId=c)
        v, w = pb.getBaseVelocity(uid, physicsClientId=c)
        q = np.array(q)
        pos = np.array(com) - quat_to_matrix(q) @ self.body.link_com[0]
        w = np.array(w)
        lin = np.array(v) - np.cross(w, np.array(com) - pos)
        js = pb.getJointStatesMultiDof(uid, self.joints, physicsClientId=c)
        jq, jv = self._identity.copy(), np.zeros((self.n_skeleton_joints, 3))
        jq[self.active] = [j[0] for j in js]
        jv[self.active] = [j[1] for j in js]
        return SimState(pos, q, lin, w, jq, jv)

    def save(self) -> int:
        return pb.saveState(physicsClientId=self.cid)

    def restore(self, state_id: int) -> None:
        """Restore a saved state with no contact history. restoreState keeps the contact manifolds of
        whatever ran before (their cached impulses seed the solver), so a rollout would depend on the
        previous one; lifting the body away and running collision detection drops those manifolds."""
        self.drop_contacts()
        pb.restoreState(stateId=state_id, physicsClientId=self.cid)

    def add_base_velocity(self, linear: np.ndarray, angular: np.ndarray) -> None:
        """Add to the root's linear (m/s) and angular (rad/s) velocity, world frame: the whole body moves
        with it (the links' velocities are the root's plus the joints')."""
        lin, ang = pb.getBaseVelocity(self.uid, physicsClientId=self.cid)
        pb.resetBaseVelocity(
            self.uid,
            (np.asarray(lin) + linear).tolist(),
            (np.asarray(ang) + angular).tolist(),
            physicsClientId=self.cid,
        )

    def drop_contacts(self) -> None:
        c = self.cid
        pb.resetBasePositionAndOrientation(self.uid, [0, 1000.0, 0], [0, 0, 0, 1], physicsClientId=c)
        pb.performCollisionDetection(physicsClientId=c)

    def forget(self, state_id: int) -> None:
        pb.removeState(state_id, physicsClientId=self.cid)

    # --- stepping ----------------------------------------------------------------------
    def set_targets(self, joint_quat: np.ndarray, gain: float) -> None:
        """POSITION_CONTROL targets (J, 4) for every actuated joint, force-limited per joint."""
        pb.setJointMotorControlMultiDofArray(
            self.uid,
            self.joints,
            pb.POSITION_CONTROL,
            targetPositions=joint_quat[self.active].tolist(),
            positionGains=[gain] * self.n_joints,
            forces=self.forces,
            physicsClientId=self.cid,
        )

    def step(self) -> None:
        pb.stepSimulation(physicsClientId=self.cid)

    def read_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cheap per-frame read: pelvis link-frame position (3,), its quaternion (4,), joint quats (J, 4)."""
        c, uid = self.cid, self.uid
        com, q = pb.getBasePositionAndOrientation(uid, physicsClientId=c)
        js = pb.getJointStatesMultiDof(uid, self.joints, physicsClientId=c)
        q = np.array(q)
        jq = self._identity.copy()
        jq[self.active] = [j[0] for j in js]
        return np.array(com) - quat_to_matrix(q) @ self.base_com, q, jq

    def rollout(
        self,
        targets: np.ndarray,
        substeps: int,
        gain: float,
        assist: dict | None = None,
        first: int = 0,
        measure: bool = False,
    ):
        """Run len(targets) steps with per-step joint targets (N, J, 4); record the pose after every
        `substeps` steps. Returns base_pos (F, 3), base_quat (F, 4), joint_quat (F, J, 4), F = N // substeps.
        assist: the root assist (`assist_step`) with its per-step reference, indexed from step `first`; with
        `measure`, the mean force it applied over each recorded frame is left in `assist_force_n` (F,)."""
        n = targets.shape[0]
        F = n // substeps
        base_pos = np.empty((F, 3))
        base_quat = np.empty((F, 4))
        joint_quat = np.empty((F, self.n_skeleton_joints, 4))
        tl = targets[:, self.active].tolist()
        c, uid, joints, forces = self.cid, self.uid, self.joints, self.forces
        gains = [gain] * self.n_joints
        setm, stepf, mode = pb.setJointMotorControlMultiDofArray, pb.stepSimulation, pb.POSITION_CONTROL
        self.assist_begin(assist, F)
        f = 0
        for k in range(n):
            setm(uid, joints, mode, targetPositions=tl[k], positionGains=gains, forces=forces, physicsClientId=c)
            if assist is None:
                stepf(physicsClientId=c)
            else:
                self.assisted_step(assist, first + k, f, substeps, measure)
            if (k + 1) % substeps == 0:
                base_pos[f], base_quat[f], joint_quat[f] = self.read_pose()
                f += 1
        return base_pos, base_quat, joint_quat

    # --- the root assist: a bounded pull of the pelvis towards the kinematic track ------------
    def assist_step(self, assist: dict, k: int) -> None:
        """Before step k: the root assist asks for the reference pelvis' velocity plus a pull towards its pose
        (lists: pelvis centre of mass "com" (N, 3), velocity "vel" (N, 3), orientation "quat" (N, 4), angular
        velocity "omega" (N, 3); pull rate "rate" 1/s) with its force bound "max_force" (N on each axis, N m
        about each). It is a fixed constraint from the pelvis to a world frame: Bullet's solver gives the pelvis,
        within the bound, the velocity that closes BULLET_ERP of the frame's offset in a step, so the frame is put
        where that velocity is the one asked for. Implicit: an explicit PD on the light pelvis link is unstable
        at the gains that move the whole body."""
        c = self.cid
        if self._assist is None:
            self._assist = pb.createConstraint(
                self.uid, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0], [0, 0, 0], physicsClientId=c
            )
        com, q = pb.getBasePositionAndOrientation(self.uid, physicsClientId=c)
        pos, quat = _assist_frame(assist, k, com, q, self.dt_s / BULLET_ERP)
        pb.changeConstraint(
            self._assist, pos, jointChildFrameOrientation=quat, maxForce=assist["max_force"], physicsClientId=c
        )

    def assist_begin(self, assist: dict | None, frames: int) -> None:
        """Before a rollout of `frames` recorded frames: zero `assist_force_n`; without an assist, no constraint."""
        self.assist_force_n = np.zeros(frames)
        if assist is None:
            self.assist_off()

    def assisted_step(self, assist: dict, k: int, f: int, substeps: int, measure: bool) -> None:
        """Step k of a rollout with the root assist (frame f of `substeps` steps each); with `measure`, add this
        step's share of the force it applied to assist_force_n[f]."""
        self.assist_step(assist, k)
        pb.stepSimulation(physicsClientId=self.cid)
        if measure:
            self.assist_force_n[f] += self.assist_applied() / substeps

    def assist_applied(self) -> float:
        """Magnitude of the force (N) the assist applied in the last step."""
        f = pb.getConstraintState(self._assist, physicsClientId=self.cid)
        return float(np.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2))

    def assist_off(self) -> None:
        """Remove the assist's constraint (a world without it simulates as one that never had it)."""
        if self._assist is not None:
            pb.removeConstraint(self._assist, physicsClientId=self.cid)
            self._assist = None

    # --- torque control (the tracking controller) ---------------------------------------
    def read_raw(self):
        """The state as the tracking controller reads it: pelvis frame position (3,) and quaternion (4,), the
        pelvis frame's linear and angular velocity in world axes (3,), (3,), and the actuated joints'
        quaternions (n, 4) and child-frame angular velocities (n, 3)."""
        c, uid = self.cid, self.uid
        com, q = pb.getBasePositionAndOrientation(uid, physicsClientId=c)
        v, w = pb.getBaseVelocity(uid, physicsClientId=c)
        q, com, w = np.array(q), np.array(com), np.array(w)
        r = quat_to_matrix(q) @ self.base_com  # pelvis frame origin -> its COM
        js = pb.getJointStatesMultiDof(uid, self.joints, physicsClientId=c)
        lin = np.array(v) - (w[[1, 2, 0]] * r[[2, 0, 1]] - w[[2, 0, 1]] * r[[1, 2, 0]])  # v_com - w x r
        return com - r, q, lin, w, np.array([j[0] for j in js]), np.array([j[1] for j in js])

    def contact_points(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """(link name, point on the body (world), normal from the other surface towards the body) of every
        current contact with the ground or an obstacle (not with itself)."""
        return [
            (self.link_of_pb[cp[3]], np.array(cp[5]), np.array(cp[7]))
            for cp in pb.getContactPoints(bodyA=self.uid, physicsClientId=self.cid)
            if cp[2] != self.uid
        ]

    def motors_off(self) -> None:
        """Switch the joint motors' position servo off (force 0) before driving the joints by torque."""
        n = self.n_joints
        pb.setJointMotorControlMultiDofArray(
            self.uid,
            self.joints,
            pb.POSITION_CONTROL,
            targetPositions=[[0, 0, 0, 1]] * n,
            positionGains=[0.0] * n,
            forces=[[0.0] * 3] * n,
            physicsClientId=self.cid,
        )

    def apply_torques(self, tau: np.ndarray) -> None:
        """Joint torques (n, 3), child-link frame, for the next step only (pybullet clears them after a step)."""
        pb.setJointMotorControlMultiDofArray(
            self.uid, self.joints, pb.TORQUE_CONTROL, forces=np.asarray(tau).tolist(), physicsClientId=self.cid
        )

    def hold_velocities(self, joint_quat: np.ndarray, joint_vel: np.ndarray, forces: list) -> None:
        """Drive each actuated joint towards angular velocity `joint_vel` (n, 3, child frame) over the next step
        with at most `forces` (n lists of 3, N m): Bullet's spherical motor sets the joint velocity to
        erp * kp * (angle to its target) / dt, so a target one step ahead at that velocity and kp = 1 / erp asks
        for exactly that velocity. It is solved with the contacts (implicit), which damps what explicit torques
        alone would leave to oscillate."""
        targets = quat_mul(np.asarray(joint_quat), rotvec_to_quat(np.asarray(joint_vel) * self.dt_s))
        pb.setJointMotorControlMultiDofArray(
            self.uid,
            self.joints,
            pb.POSITION_CONTROL,
            targetPositions=targets.tolist(),
            positionGains=[1.0 / BULLET_ERP] * self.n_joints,
            forces=forces,
            physicsClientId=self.cid,
        )

    def contacts(self) -> list[dict]:
        """Contacts of the body with the ground, obstacles and itself now: link, point (world), normal force (N)."""
        out = []
        others = {
            self.ground_id: "ground",
            **{u: f"obstacle{i}" for i, u in enumerate(self.obstacle_ids)},
            self.uid: "self",
        }
        for cp in pb.getContactPoints(bodyA=self.uid, physicsClientId=self.cid):
            if cp[9] <= 0:
                continue
            out.append(
                {
                    "body": self.link_of_pb[cp[3]],
                    "other": others.get(cp[2], "?"),
                    "point": [round(x, 4) for x in cp[6]],
                    "normal_force": round(cp[9], 2),
                }
            )
        return out

    def close(self) -> None:
        if self.cid is not None and pb.isConnected(self.cid):
            pb.disconnect(self.cid)
        self.cid = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def _assist_frame(a: dict, k: int, com, q, s: float) -> tuple[list, list]:
    """Where Sim.assist_step puts the assist's frame (position, quaternion x y z w) for step k, from the pelvis'
    centre of mass `com` and orientation `q` now; s = step / ERP. Plain floats: this runs every physics step,
    and numpy's per-call cost on 3-vectors was a third of a step (156 against 9 us)."""
    rate, rc, rv, rq, rw = a["rate"], a["com"][k], a["vel"][k], a["quat"][k], a["omega"][k]
    pos = [com[i] + (rv[i] + rate * (rc[i] - com[i])) * s for i in range(3)]
    x, y, z, w = _qmul(rq, (-q[0], -q[1], -q[2], q[3]))  # the rotation from now to the reference
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    n = math.sqrt(x * x + y * y + z * z)
    f = 2 * math.atan2(n, w) / n if n > 1e-12 else 2.0
    t = [(rw[i] + rate * e * f) * s for i, e in enumerate((x, y, z))]
    th = math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
    h = math.sin(th / 2) / th if th > 1e-12 else 0.5
    return pos, list(_qmul((t[0] * h, t[1] * h, t[2] * h, math.cos(th / 2)), q))


def _qmul(a, b) -> tuple:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )
