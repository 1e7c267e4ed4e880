"""The articulated body as data (shared/skeleton.json) and its forward kinematics in numpy.

Frames: every link frame sits at its joint; in the rest pose all link frames share the root's
axes (+y up, +z forward, +x the body's left). A joint rotation R_parent_child is the child's
rotation in its parent's frame, exactly what pybullet reports for a spherical joint whose URDF
origin has no rotation. Offsets are linear in the shape vector, so FK is cheap and exact.
Quaternions (where they appear): x, y, z, w.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..io.schema import load_shared


def _terms_matrix(terms, shape_names) -> np.ndarray:
    """[[param, [x, y, z]], ...] -> (3, S) matrix A with offset = A @ shape."""
    A = np.zeros((3, len(shape_names)))
    for param, vec in terms:
        A[:, shape_names.index(param)] += np.asarray(vec, dtype=float)
    return A


@dataclass(frozen=True)
class Capsule:
    link: int
    A_from: np.ndarray  # (3, S)
    A_to: np.ndarray  # (3, S)
    radius_param: int
    radius_ratio: float


class Skeleton:
    """Loaded once from shared/skeleton.json; pure data plus FK."""

    def __init__(self, doc: dict):
        self.doc = doc
        self.shape_names: list[str] = list(doc["shape_params"])
        self.shape_ratios = np.array([doc["shape_params"][n]["ratio"] for n in self.shape_names])
        self.link_names: list[str] = [l["name"] for l in doc["links"]]
        L = len(self.link_names)
        self.parents = np.array(
            [-1 if l["parent"] is None else self.link_names.index(l["parent"]) for l in doc["links"]]
        )
        assert self.parents[0] == -1 and all(self.parents[i] < i for i in range(1, L)), (
            "links must be in topological order"
        )
        self.A_offset = np.stack([_terms_matrix(l["offset"], self.shape_names) for l in doc["links"]])  # (L,3,S)
        self.mass_fraction = np.array([l["mass_fraction"] for l in doc["links"]])
        self.capsules: list[Capsule] = []
        for i, l in enumerate(doc["links"]):
            for c in l["capsules"]:
                self.capsules.append(
                    Capsule(
                        i,
                        _terms_matrix(c["from"], self.shape_names),
                        _terms_matrix(c["to"], self.shape_names),
                        self.shape_names.index(c["radius"][0]),
                        float(c["radius"][1]),
                    )
                )
        joints = doc["joints"]
        # Joint i (0-based) drives link i + 1.
        self.joint_names: list[str] = [joints[n]["joint"] for n in self.link_names[1:]]
        self.joint_limits = np.array([joints[n]["limits"] for n in self.link_names[1:]], dtype=float)  # (J,3,2)
        self.max_torque_nm = np.array([joints[n]["max_torque_nm"] for n in self.link_names[1:]], dtype=float)
        # Joints the simulation locks at the rest angle (see skeleton.json); the rest are actuated.
        self.joint_fixed = np.array([joints[n].get("physics") == "fixed" for n in self.link_names[1:]])
        pts = {k: v for k, v in doc["points"].items() if k != "doc"}
        self.point_names: list[str] = list(pts)
        self.point_link = np.array([self.link_names.index(v[0]) for v in pts.values()])
        self.A_point = np.stack([_terms_matrix(v[1], self.shape_names) for v in pts.values()])  # (P,3,S)
        self.result_joints: list[str] = list(doc["result_joints"])
        self.result_idx = np.array([self.point_names.index(n) for n in self.result_joints])
        self.layouts: dict[str, list[tuple[str, str | None]]] = {
            k: [tuple(e) for e in v] for k, v in doc["layouts"].items() if k != "doc"
        }
        self.foot_points = {
            side: [self.point_names.index(n) for n in names] for side, names in doc["foot_points"].items()
        }
        # heel and toe of each foot (the first two foot points): what the skate metric watches
        self.sole_points = np.array([i for idx in self.foot_points.values() for i in idx[:2]])

    # --- sizes -------------------------------------------------------------------------
    @property
    def n_links(self) -> int:
        return len(self.link_names)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def default_shape(self, height_m: float = 1.75) -> np.ndarray:
        """(S,) segment lengths of an average body of that height (anthropometric ratios)."""
        return self.shape_ratios * (height_m / self.height(self.shape_ratios))

    def height(self, shape: np.ndarray) -> float:
        s = dict(zip(self.shape_names, np.asarray(shape, dtype=float)))
        return float(0.26 * s["foot"] + s["shin"] + s["thigh"] + s["torso"] + 1.8 * s["head"])

    def offsets(self, shape: np.ndarray) -> np.ndarray:
        """(L, 3) rest offsets of each link's joint in its parent's frame (root: zero)."""
        return self.A_offset @ np.asarray(shape, dtype=float)

    def point_offsets(self, shape: np.ndarray) -> np.ndarray:
        """(P, 3) offsets of the named points in their links' frames."""
        return self.A_point @ np.asarray(shape, dtype=float)

    # --- kinematics ----------------------------------------------------------------------
    def fk(self, shape: np.ndarray, root_pos: np.ndarray, root_R: np.ndarray, joint_R: np.ndarray):
        """Forward kinematics.

        root_pos (..., 3), root_R (..., 3, 3), joint_R (..., J, 3, 3) local joint rotations.
        Returns (R_world (..., L, 3, 3), p_world (..., L, 3)) of the link frames.
        """
        off = self.offsets(shape)
        lead = root_pos.shape[:-1]
        R = np.empty(lead + (self.n_links, 3, 3))
        p = np.empty(lead + (self.n_links, 3))
        R[..., 0, :, :] = root_R
        p[..., 0, :] = root_pos
        for i in range(1, self.n_links):
            par = self.parents[i]
            Rp = R[..., par, :, :]
            p[..., i, :] = p[..., par, :] + np.einsum("...ij,j->...i", Rp, off[i])
            R[..., i, :, :] = Rp @ joint_R[..., i - 1, :, :]
        return R, p

    def points(self, shape: np.ndarray, R_world: np.ndarray, p_world: np.ndarray) -> np.ndarray:
        """(..., P, 3) world positions of every named point."""
        off = self.point_offsets(shape)
        Rl = R_world[..., self.point_link, :, :]
        return p_world[..., self.point_link, :] + np.einsum("...pij,pj->...pi", Rl, off)

    def layout_map(self, layout: str) -> tuple[np.ndarray, np.ndarray]:
        """For a detector layout: (keypoint indices used, matching point indices)."""
        if layout not in self.layouts:
            raise ValueError(f"unknown layout {layout!r}; expected one of {sorted(self.layouts)}")
        kp, pt = [], []
        for i, (_, point) in enumerate(self.layouts[layout]):
            if point is not None:
                kp.append(i)
                pt.append(self.point_names.index(point))
        return np.array(kp), np.array(pt)

    def capsule_geometry(self, shape: np.ndarray):
        """List of (link, p_from (3,), p_to (3,), radius) in link frames for this shape."""
        shape = np.asarray(shape, dtype=float)
        return [
            (c.link, c.A_from @ shape, c.A_to @ shape, c.radius_ratio * shape[c.radius_param]) for c in self.capsules
        ]


@functools.lru_cache(maxsize=1)
def load_skeleton() -> Skeleton:
    return Skeleton(load_shared("skeleton.json"))
