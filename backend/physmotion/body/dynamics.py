"""Rigid-body dynamics of the simulated body (pinocchio): what the tracking controller needs to plan.

The model is built from the same `Body` data that `sim.py` gives pybullet (link offsets, masses, centres of
mass, the simulated inertias, welded toes merged into the feet), so pinocchio and Bullet describe one body:
the accelerations pinocchio predicts for a torque are those Bullet integrates (tested in test_tracking.py).
Only this module imports pinocchio.

Conventions (pinocchio's, which match pybullet's multibody): configuration q = (pelvis frame position,
pelvis quaternion x y z w, one quaternion x y z w per actuated joint); velocity v = (pelvis linear velocity in
the pelvis frame, pelvis angular velocity in the pelvis frame, each joint's angular velocity in its child
link's frame). Generalized forces on a spherical joint are torques in the child link's frame, as pybullet's
TORQUE_CONTROL takes them. World: +y up.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .model import Body


def _depth_first(parents: np.ndarray) -> list[int]:
    """Link indices in depth-first order: pinocchio's CRBA needs every subtree to be contiguous."""
    children: dict[int, list[int]] = {i: [] for i in range(len(parents))}
    for c in range(1, len(parents)):
        children[int(parents[c])].append(c)
    order, stack = [], [0]
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(children[i]))
    return order


def build_model(body: Body, gravity_mps2: float = 9.81) -> pin.Model:
    """A pinocchio model of `body`: a free-flyer pelvis and a spherical joint per actuated skeleton joint,
    each link's mass, centre of mass and simulated (floored) inertia; welded links merged into their parent.
    Every link has a BODY frame named after it."""
    sk = body.skeleton
    off = body.offsets
    model = pin.Model()
    model.gravity.linear = np.array([0.0, -gravity_mps2, 0.0])
    where: dict = {}  # link -> (pinocchio joint id, the link frame's placement in that joint's frame)
    for i in _depth_first(sk.parents):
        inertia = pin.Inertia(
            float(body.link_mass_kg[i]), body.link_com[i].copy(), np.diag(np.diag(body.simulated_inertia(i)))
        )
        if i == 0:
            joint, place = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root"), pin.SE3.Identity()
        else:
            parent_joint, parent_place = where[int(sk.parents[i])]
            place = parent_place * pin.SE3(np.eye(3), off[i].copy())
            if sk.joint_fixed[i - 1]:
                joint = parent_joint
            else:
                joint = model.addJoint(parent_joint, pin.JointModelSpherical(), place, sk.joint_names[i - 1])
                place = pin.SE3.Identity()
        model.appendBodyToJoint(joint, inertia, place)
        model.addFrame(pin.Frame(sk.link_names[i], joint, 0, place, pin.FrameType.BODY))
        where[i] = (joint, place)
    return model


class Dynamics:
    """The pinocchio model of a body with index maps to the simulation's actuated joints (`active`, skeleton
    joint indices in the order `Sim.joints` drives them)."""

    def __init__(self, body: Body, active: np.ndarray, gravity_mps2: float = 9.81):
        sk = body.skeleton
        self.model = build_model(body, gravity_mps2)
        self.data = self.model.createData()
        self.ref_data = self.model.createData()  # for reference quantities, so that `data` keeps the state's
        names = list(self.model.names)
        joints = [names.index(sk.joint_names[i]) for i in active]
        self.idx_q = np.array([self.model.joints[j].idx_q for j in joints])  # first of 4 entries per joint
        self.idx_v = np.array([self.model.joints[j].idx_v for j in joints])  # first of 3 entries per joint
        self.q_of_joint = (self.idx_q[:, None] + np.arange(4)).ravel()
        self.v_of_joint = (self.idx_v[:, None] + np.arange(3)).ravel()
        self.frame_of_link = {n: self.model.getFrameId(n) for n in sk.link_names}
        self.nv = self.model.nv
        self.mass_kg = float(sum(x.mass for x in self.model.inertias))

    def generalized(self, base_pos, base_quat, base_lin_world, base_ang_world, joint_quat, joint_vel):
        """(q, v) from the simulation's reading: pelvis frame position and quaternion, the pelvis frame's
        linear and angular velocity in world axes, the actuated joints' quaternions (n, 4) and velocities (n, 3)."""
        R = pin.Quaternion(float(base_quat[3]), float(base_quat[0]), float(base_quat[1]), float(base_quat[2])).matrix()
        q = np.empty(self.model.nq)
        v = np.empty(self.nv)
        q[:3], q[3:7] = base_pos, base_quat
        v[:3], v[3:6] = R.T @ base_lin_world, R.T @ base_ang_world
        q[self.q_of_joint] = np.asarray(joint_quat).ravel()
        v[self.v_of_joint] = np.asarray(joint_vel).ravel()
        return q, v

    def joint_part(self, x: np.ndarray) -> np.ndarray:
        """(n, 3) the actuated joints' entries of a velocity-space vector (torques, accelerations)."""
        return x[self.v_of_joint].reshape(-1, 3)

    def point_jacobian(self, link: str, p_world: np.ndarray) -> np.ndarray:
        """(3, nv) Jacobian of the world velocity of a point fixed to `link` at `p_world` (after
        computeJointJacobians and updateFramePlacements on `data`)."""
        fid = self.frame_of_link[link]
        J = pin.getFrameJacobian(self.model, self.data, fid, pin.LOCAL_WORLD_ALIGNED)
        r = p_world - self.data.oMf[fid].translation
        return J[:3] - np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]]) @ J[3:]

    def point_height_in(self, data: pin.Data, link: str, p_world: np.ndarray) -> float:
        """World height of the point of `link` now at `p_world`, when the body is posed as in `data` instead."""
        fid = self.frame_of_link[link]
        return float(data.oMf[fid].act(self.data.oMf[fid].actInv(p_world))[1])
