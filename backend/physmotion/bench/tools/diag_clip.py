"""Where a physics track goes wrong, frame by frame: one benchmark clip reconstructed, then printed
against the ground truth.

    .venv/bin/python -m physmotion.bench.tools.diag_clip walk ['{"weights": {"skate": 10}}'] [--budget fast]
        [--frames 40] [--seed 0] [--cache DIR] [--body '{"inertia_floor_kgm2": 0}']

Prints, for the kinematic and the physics track:
- the velocity error (m/s, camera coordinates, as the benchmark) of every frame pair, and the joints
  with the largest; split into the pelvis's and that of the joints relative to the pelvis;
- the velocity error of each bone vector (which part of the chain the joints' error comes from);
- the mean acceleration of every joint's rotation (rad/s^2; the simulated body against the kinematic
  track it follows: a joint far above its kinematic value jitters);
- which frame pairs of each planted ground-truth foot point the track slides in (the benchmark's
  foot-skate rule);
then each joint's simulated rotation against the kinematic one (how well the motors track, and how far
the CMA-ES offsets take the optimized joints), the COM of the physics track from the kinematic one in
every frame, and for each re-anchoring how far the simulated body was from the kinematic track (cm
per joint) in the frame before the jump; each window's loss split into its weighted terms. Windows and
re-anchorings last.
"""

import argparse
import json
import sys

import numpy as np

from physmotion.bench import metrics
from physmotion.bench.synth import make_clip
from physmotion.bench.tools import kinematic_cache
from physmotion.body.rotation import matrix_to_rotvec, rotvec_to_matrix
from physmotion.body.skeleton import load_skeleton
from physmotion.physics.optimize import config_for_budget


def _common(result: dict, gt: dict):
    names, gn = list(result["joint_names"]), list(gt["joint_names"])
    common = [n for n in names if n in gn]
    return common, [names.index(n) for n in common], [gn.index(n) for n in common]


def velocity_lines(result: dict, gt: dict, fps: float, track: str) -> list[str]:
    common, ri, gi = _common(result, gt)
    P = np.asarray(result["tracks"][track]["joints_cam"])[:, ri]
    G = np.asarray(gt["joints_cam"])[: len(P), gi]
    dv = np.linalg.norm((P[1:] - P[:-1]) - (G[1:] - G[:-1]), axis=-1) * fps  # (T-1, J)
    worst = np.argsort(-dv.mean(0))[:5]
    out = [
        f"  velocity error {dv.mean():.3f} m/s; per frame pair: " + " ".join(f"{x:.2f}" for x in dv.mean(1)),
        "  worst joints: " + ", ".join(f"{common[i]} {dv.mean(0)[i]:.2f}" for i in worst),
    ]
    if "pelvis" in common:  # split: the pelvis's own velocity error, and the error of the joints relative to it
        k = common.index("pelvis")
        rel = (
            np.linalg.norm(
                ((P[1:] - P[1:, k : k + 1]) - (P[:-1] - P[:-1, k : k + 1]))
                - ((G[1:] - G[1:, k : k + 1]) - (G[:-1] - G[:-1, k : k + 1])),
                axis=-1,
            )
            * fps
        )
        out.append(
            f"  pelvis velocity error {dv[:, k].mean():.3f} m/s, relative to the pelvis {rel.mean():.3f}; "
            "pelvis per frame pair: " + " ".join(f"{x:.2f}" for x in dv[:, k])
        )
    return out


# Bones whose direction the velocity error is split along (parent joint -> child joint).
BONES = (
    ("pelvis", "chest"),
    ("chest", "neck"),
    ("neck", "head_top"),
    ("l_shoulder", "l_elbow"),
    ("l_elbow", "l_wrist"),
    ("r_shoulder", "r_elbow"),
    ("r_elbow", "r_wrist"),
    ("l_hip", "l_knee"),
    ("l_knee", "l_ankle"),
    ("r_hip", "r_knee"),
    ("r_knee", "r_ankle"),
)


def bone_velocity_line(result: dict, gt: dict, fps: float, track: str) -> str:
    """Velocity error of each bone vector (child joint minus parent joint, camera coordinates, m/s):
    a bone's error is its world angular velocity error times its length, so it shows which part of the
    chain the joints' velocity error comes from."""
    names, gn = list(result["joint_names"]), list(gt["joint_names"])
    P = np.asarray(result["tracks"][track]["joints_cam"])
    G = np.asarray(gt["joints_cam"])[: len(P)]
    cells = []
    for a, b in BONES:
        if {a, b} <= set(names) and {a, b} <= set(gn):
            dp = np.diff(P[:, names.index(b)] - P[:, names.index(a)], axis=0)
            dg = np.diff(G[:, gn.index(b)] - G[:, gn.index(a)], axis=0)
            cells.append(f"{a}->{b} {np.linalg.norm(dp - dg, axis=-1).mean() * fps:.2f}")
    return "  bone velocity error m/s: " + " ".join(cells)


def tracking_line(result: dict, fps: float) -> str:
    """Each joint's simulated rotation against the kinematic one it is driven towards: mean angle (deg)
    and mean difference of the frame-to-frame rotation (rad/s). Joints marked * carry CMA-ES offsets
    (opt_dofs), so their difference is the optimizer's doing; the others show how well the motors track
    (the locked ones, the toes, do not move in the simulation)."""
    joints = [link["joint"] for link in result["body"]["links"][1:]]
    sk = load_skeleton()
    locked = dict(zip(sk.link_names[1:], sk.joint_fixed))
    opt = {d.split(":")[0] for d in result["config"]["optimize"].get("opt_dofs", ())}
    Rk = rotvec_to_matrix(np.asarray(result["tracks"]["kinematic"]["joint_rotvecs"]))
    Rp = rotvec_to_matrix(np.asarray(result["tracks"]["physics"]["joint_rotvecs"]))
    angle = np.degrees(np.linalg.norm(matrix_to_rotvec(np.swapaxes(Rk, -1, -2) @ Rp), axis=-1)).mean(0)

    def step(R):  # rotation from each frame to the next, as a rotation vector in the joint's parent frame
        return matrix_to_rotvec(R[1:] @ np.swapaxes(R[:-1], -1, -2))

    dw = np.linalg.norm(step(Rp) - step(Rk), axis=-1).mean(0) * fps
    links = [link["name"] for link in result["body"]["links"][1:]]
    mark = ["*" if j in opt else " (locked)" if locked.get(n) else "" for j, n in zip(joints, links)]
    return "  tracking, physics against kinematic rotation (deg, rad/s; * = optimized): " + " ".join(
        f"{j}{m}:{a:.1f}/{w:.2f}" for j, m, a, w in zip(joints, mark, angle, dw)
    )


def joint_acceleration_line(result: dict, track: str, fps: float) -> str:
    joints = [link["joint"] for link in result["body"]["links"][1:]]
    rv = np.asarray(result["tracks"][track]["joint_rotvecs"])
    acc = np.linalg.norm(rv[2:] - 2 * rv[1:-1] + rv[:-2], axis=-1).mean(0) * fps**2
    return "  joint rotation acceleration rad/s^2: " + " ".join(f"{j}:{a:.0f}" for j, a in zip(joints, acc))


def skate_line(result: dict, gt: dict, track: str) -> str:
    names = list(result["joint_names"])
    W = np.asarray(result["tracks"][track]["joints_world"])
    cells = []
    for side, prefix in (("L", "l_"), ("R", "r_")):
        for part, matches in metrics._FOOT_MATCH.items():
            g = prefix + part
            m = next((prefix + x for x in matches if prefix + x in names), None)
            if g not in gt["feet"] or m is None:
                continue
            G = np.asarray(gt["feet"][g])[: len(W)]
            P = W[:, names.index(m)]
            planted, slid = metrics.planted_and_slid(G[:-1], G[1:], P[:-1], P[1:])
            cells.append(f"{side} {part}: {int(planted.sum())} planted, slides at {np.flatnonzero(slid).tolist()}")
    return "  skate (frame pair t means t -> t+1): " + "; ".join(cells)


def com_line(result: dict) -> str:
    K = np.asarray(result["tracks"]["kinematic"]["com_world"])
    P = np.asarray(result["tracks"]["physics"]["com_world"])
    d = 100 * (P - K)
    return "COM of the physics track from the kinematic one per frame, cm (|d| horizontal/vertical): " + " ".join(
        f"{np.linalg.norm(x[[0, 2]]):.0f}/{x[1]:+.0f}" for x in d
    )


def reanchor_lines(result: dict) -> list[str]:
    names = list(result["joint_names"])
    K = np.asarray(result["tracks"]["kinematic"]["joints_world"])
    P = np.asarray(result["tracks"]["physics"]["joints_world"])
    out = []
    for w in result.get("windows", []):
        jump = w.get("reanchored")
        if not jump:
            continue
        f = jump["frame"] - 1
        d = 100 * np.linalg.norm(P[f] - K[f], axis=-1)
        out.append(
            f"re-anchored at {jump['frame']} (COM {100 * jump['com_m']:.0f} cm, pelvis {jump['root_deg']:.0f} deg); "
            f"frame {f}, physics from kinematic, cm: " + " ".join(f"{n}:{x:.0f}" for n, x in zip(names, d))
        )
    return out


def loss_lines(result: dict, cfg) -> list[str]:
    """Each window's loss split into its weighted terms, largest first: what CMA-ES was trading off."""
    lines = ["window loss by weighted term:"]
    for w in result.get("windows", []):
        raw = w.get("loss", {})
        parts = {k: getattr(cfg.weights, k) * v for k, v in raw.items() if getattr(cfg.weights, k, 0)}
        lines.append(
            f"  frames {w['start']}-{w['end'] - 1}: total {raw.get('total', float('nan')):.4f}  "
            + " ".join(f"{k} {v:.4f}" for k, v in sorted(parts.items(), key=lambda kv: -kv[1]))
        )
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("clip")
    ap.add_argument(
        "overrides", nargs="?", default="{}", help="JSON: OptimizeConfig fields; 'weights' a dict of LossWeights"
    )
    ap.add_argument("--budget", default="fast")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--cache", default=None, help="directory to keep the kinematic stage in between runs")
    ap.add_argument("--body", default="{}", help="JSON: Body fields to set (inertia_floor_kgm2)")
    args = ap.parse_args()
    over = json.loads(args.overrides)
    cfg = config_for_budget(args.budget, seed=args.seed, **over)
    det, gt = make_clip(args.clip, seed=args.seed, max_frames=args.frames)
    rec = kinematic_cache.reconstruction(det, None, {}, args.cache)
    kinematic_cache.set_body(rec, json.loads(args.body))
    result = rec.result(cfg, rec.optimize(cfg, workers=args.workers), budget=args.budget)
    fps = float(det["fps"])
    for track in ("kinematic", "physics"):
        print(track)
        for line in velocity_lines(result, gt, fps, track):
            print(line)
        print(bone_velocity_line(result, gt, fps, track))
        print(joint_acceleration_line(result, track, fps))
        print(skate_line(result, gt, track))
    print(tracking_line(result, fps))
    print(com_line(result))
    for line in reanchor_lines(result):
        print(line)
    for line in loss_lines(result, cfg):
        print(line)
    print(
        "windows (start, end, re-anchored at):",
        [(w["start"], w["end"], (w.get("reanchored") or {}).get("frame")) for w in result.get("windows", [])],
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
