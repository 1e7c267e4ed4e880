"""Body (paper §3.1): capsules sized from the estimated shape, masses from an anthropometric table.

The body is data: `Body` holds per-link mass, centre of mass, inertia and capsules, built from
shared/skeleton.json and a shape vector. `urdf()` writes it for pybullet (spherical joints);
`to_dict()` is what the result file and the studio draw.

Mass distribution: de Leva (1996), male segment mass fractions (head+neck 6.94 %, upper/middle/
lower trunk 15.96/16.33/11.17 %, upper arm 2.71 %, forearm 1.62 %, hand 0.61 %, thigh 14.16 %,
shank 4.33 %, foot 1.37 % split 1.10 % foot + 0.27 % toes), stored in skeleton.json.
Inertia: each link's mass is spread over its capsules by volume (uniform density per link),
each capsule's inertia is that of a solid cylinder plus two hemispheres, combined about the
link's centre of mass with the parallel-axis theorem. The simulation raises the smallest moments of
the light jointed links to a floor (`Body.inertia_floor_kgm2`) so that the solver converges.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .rotation import quat_to_matrix
from .skeleton import Skeleton, load_skeleton

BMI_DEFAULT = 22.0
INERTIA_FLOOR_KGM2 = 0.01
"""Smallest principal moment of inertia a jointed link is simulated with (see Body.inertia_floor_kgm2)."""


def default_mass_kg(height_m: float) -> float:
    """Body mass at BMI 22 (the default when the user gives none)."""
    return BMI_DEFAULT * height_m**2


def capsule_volume(radius: float, length: float) -> float:
    return np.pi * radius**2 * length + 4.0 / 3.0 * np.pi * radius**3


def capsule_inertia(mass: float, radius: float, length: float) -> np.ndarray:
    """(3,) principal moments about the centre: (perpendicular, perpendicular, along the axis)."""
    vc = np.pi * radius**2 * length
    vs = 4.0 / 3.0 * np.pi * radius**3
    mc, ms = mass * vc / (vc + vs), mass * vs / (vc + vs)
    i_axis = mc * radius**2 / 2 + ms * 2 * radius**2 / 5
    i_perp = mc * (length**2 / 12 + radius**2 / 4) + ms * (2 * radius**2 / 5 + length**2 / 4 + 3 * length * radius / 8)
    return np.array([i_perp, i_perp, i_axis])


def _frame_from_z(d: np.ndarray) -> np.ndarray:
    """Rotation whose z axis is the unit vector d (capsules in URDF lie along z)."""
    d = d / np.linalg.norm(d)
    a = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(a, d)
    x /= np.linalg.norm(x)
    y = np.cross(d, x)
    return np.stack([x, y, d], axis=1)


def _rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = np.arcsin(-np.clip(R[2, 0], -1, 1))
    if abs(np.cos(pitch)) > 1e-6:
        roll = np.arctan2(R[2, 1], R[2, 2])
        yaw = np.arctan2(R[1, 0], R[0, 0])
    else:
        roll, yaw = np.arctan2(-R[1, 2], R[1, 1]), 0.0
    return float(roll), float(pitch), float(yaw)


@dataclass
class Body:
    """A person-sized articulated body. Link frames sit at joints (see skeleton.py)."""

    skeleton: Skeleton
    shape: np.ndarray  # (S,) segment lengths, metres
    height_m: float
    mass_kg: float
    link_mass_kg: np.ndarray  # (L,)
    link_com: np.ndarray  # (L, 3) centre of mass in the link frame
    link_inertia: np.ndarray  # (L, 3, 3) about the link's COM, link axes
    capsules: list = field(default_factory=list)  # (link, p_from (3,), p_to (3,), radius) in link frames
    max_torque_nm: np.ndarray = None  # (J,)
    inertia_floor_kgm2: float = INERTIA_FLOOR_KGM2
    """The simulation raises each principal moment of a link with a spherical joint to at least this
    (kg m^2); link_inertia keeps the anthropometric values. Why: Bullet's iterative solver does not
    converge across a light link between heavy ones (the neck, 0.7 kg and 0.0008 kg m^2, between chest
    and head; the foot, 0.0005-0.0014, between shin and ground; the hand). Open loop over the first
    10 frames with 10 solver iterations (physmotion.bench.tools.open_loop --body), mean joint error against
    the targets walk / jump / spin 1.2 / 1.0 / 1.4 deg without, 0.5 / 0.5 / 0.6 with the floor; the
    loaded ankle 4-5 deg off without, no joint above 1.7 with it. On the mini bench (two seeds) the
    physics MPJPE-G drops 88 -> 77 and 109 -> 96 mm, jitter 1.46 -> 1.37 and 1.48 -> 1.32. It plays the
    part of MuJoCo's joint armature; 0 turns it off (0.02 measured the same as 0.01)."""

    def simulated_inertia(self, i: int) -> np.ndarray:
        """(3, 3) inertia of link i as simulated: link_inertia with each principal moment of a
        jointed link raised to inertia_floor_kgm2 (the root and welded links keep theirs)."""
        I = self.link_inertia[i].copy()
        if i > 0 and not self.skeleton.joint_fixed[i - 1]:
            I[np.diag_indices(3)] = np.maximum(np.diag(I), self.inertia_floor_kgm2)
        return I

    @property
    def offsets(self) -> np.ndarray:
        return self.skeleton.offsets(self.shape)

    def fk_quat(self, base_pos, base_quat, joint_quat) -> tuple[np.ndarray, np.ndarray]:
        """(R, p) of every link, world, from a pose as the simulation gives it: the pelvis position, its quaternion
        and the joints' quaternions (x y z w), with any leading frame axes."""
        R_root, R_joints = quat_to_matrix(np.asarray(base_quat)), quat_to_matrix(np.asarray(joint_quat))
        return self.skeleton.fk(self.shape, np.asarray(base_pos), R_root, R_joints)

    def com(self, R_world: np.ndarray, p_world: np.ndarray) -> np.ndarray:
        """(..., 3) whole-body centre of mass from link frames (..., L, 3, 3), (..., L, 3)."""
        c = p_world + np.einsum("...lij,lj->...li", R_world, self.link_com)
        return np.einsum("...li,l->...i", c, self.link_mass_kg) / self.mass_kg

    def urdf(self) -> str:
        """URDF text: one link per skeleton link, spherical joints, capsule collision shapes."""
        sk = self.skeleton
        off = self.offsets
        lines = ['<?xml version="1.0"?>', '<robot name="physmotion_body">']
        for i, name in enumerate(sk.link_names):
            I = self.simulated_inertia(i)
            c = self.link_com[i]
            lines.append(f'  <link name="{name}">')
            # Only the diagonal: pybullet diagonalises a full tensor by rotating the inertial frame,
            # and for spherical joints that rotates the joint axes away from our FK. The
            # off-diagonal terms of these near-symmetric links are a few percent at most.
            lines.append("    <inertial>")
            lines.append(f'      <origin xyz="{c[0]:.6f} {c[1]:.6f} {c[2]:.6f}" rpy="0 0 0"/>')
            lines.append(f'      <mass value="{self.link_mass_kg[i]:.6f}"/>')
            lines.append(
                f'      <inertia ixx="{I[0, 0]:.8f}" ixy="0" ixz="0" iyy="{I[1, 1]:.8f}" iyz="0" izz="{I[2, 2]:.8f}"/>'
            )
            lines.append("    </inertial>")
            for link, a, b, r in self.capsules:
                if link != i:
                    continue
                mid = (a + b) / 2
                L = float(np.linalg.norm(b - a))
                roll, pitch, yaw = _rpy(_frame_from_z(b - a)) if L > 1e-9 else (0.0, 0.0, 0.0)
                lines.append("    <collision>")
                lines.append(
                    f'      <origin xyz="{mid[0]:.6f} {mid[1]:.6f} {mid[2]:.6f}" '
                    f'rpy="{roll:.6f} {pitch:.6f} {yaw:.6f}"/>'
                )
                lines.append(f'      <geometry><capsule radius="{r:.6f}" length="{max(L, 1e-4):.6f}"/></geometry>')
                lines.append("    </collision>")
            lines.append("  </link>")
        for i in range(1, sk.n_links):
            o = off[i]
            kind = "fixed" if sk.joint_fixed[i - 1] else "spherical"
            lines.append(f'  <joint name="{sk.joint_names[i - 1]}" type="{kind}">')
            lines.append(f'    <parent link="{sk.link_names[sk.parents[i]]}"/><child link="{sk.link_names[i]}"/>')
            lines.append(f'    <origin xyz="{o[0]:.6f} {o[1]:.6f} {o[2]:.6f}" rpy="0 0 0"/><axis xyz="1 0 0"/>')
            lines.append("  </joint>")
        lines.append("</robot>")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        sk = self.skeleton
        return {
            "shape": dict(zip(sk.shape_names, np.round(self.shape, 5).tolist())),
            "height_m": round(self.height_m, 4),
            "mass_kg": round(self.mass_kg, 3),
            "links": [
                {
                    "name": n,
                    "parent": None if sk.parents[i] < 0 else sk.link_names[sk.parents[i]],
                    "offset": np.round(self.offsets[i], 5).tolist(),
                    "mass_kg": round(float(self.link_mass_kg[i]), 4),
                    "com": np.round(self.link_com[i], 5).tolist(),
                    "inertia_diag": np.round(np.diag(self.link_inertia[i]), 6).tolist(),
                    "simulated_inertia_diag": np.round(np.diag(self.simulated_inertia(i)), 6).tolist(),
                    "joint": None if i == 0 else sk.joint_names[i - 1],
                    "capsules": [
                        {"from": np.round(a, 5).tolist(), "to": np.round(b, 5).tolist(), "radius": round(float(r), 5)}
                        for (l, a, b, r) in self.capsules
                        if l == i
                    ],
                }
                for i, n in enumerate(sk.link_names)
            ],
            "max_torque_nm": dict(zip(sk.joint_names, np.round(self.max_torque_nm, 2).tolist())),
            "inertia_floor_kgm2": self.inertia_floor_kgm2,
        }


def build_body(
    shape: np.ndarray | None = None,
    *,
    height_m: float | None = None,
    mass_kg: float | None = None,
    skeleton: Skeleton | None = None,
) -> Body:
    """Body from a shape vector (segment lengths). `height_m` rescales the shape to that height;
    `mass_kg` defaults to BMI 22 at the resulting height. Torque limits scale with mass / 70 kg."""
    sk = skeleton or load_skeleton()
    shape = sk.default_shape(height_m or 1.75) if shape is None else np.asarray(shape, dtype=float)
    if height_m is not None:
        shape = shape * (height_m / sk.height(shape))
    if not np.all(np.isfinite(shape)) or np.any(shape <= 0):
        raise ValueError(f"body shape must be positive segment lengths, got {shape.tolist()}")
    height = sk.height(shape)
    if not 0.5 <= height <= 2.6:
        raise ValueError(
            f"body height {height:.2f} m is outside 0.5–2.6 m; give the person's height (--height) or check the camera"
        )
    mass = default_mass_kg(height) if mass_kg is None else float(mass_kg)
    if not 10 <= mass <= 400:
        raise ValueError(f"body mass {mass} kg is outside 10–400 kg")
    caps = sk.capsule_geometry(shape)
    L = sk.n_links
    link_mass = sk.mass_fraction / sk.mass_fraction.sum() * mass
    com = np.zeros((L, 3))
    inertia = np.zeros((L, 3, 3))
    for i in range(L):
        mine = [(a, b, r) for (l, a, b, r) in caps if l == i]
        vols = np.array([capsule_volume(r, np.linalg.norm(b - a)) for a, b, r in mine])
        masses = link_mass[i] * vols / vols.sum()
        centres = np.array([(a + b) / 2 for a, b, r in mine])
        com[i] = masses @ centres / link_mass[i]
        for (a, b, r), m, c in zip(mine, masses, centres):
            Rz = _frame_from_z(b - a) if np.linalg.norm(b - a) > 1e-9 else np.eye(3)
            Ic = Rz @ np.diag(capsule_inertia(m, r, np.linalg.norm(b - a))) @ Rz.T
            d = c - com[i]
            inertia[i] += Ic + m * (d @ d * np.eye(3) - np.outer(d, d))
    return Body(sk, shape, height, mass, link_mass, com, inertia, caps, sk.max_torque_nm * mass / 70.0)
