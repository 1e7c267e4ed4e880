"""Left/right label repair of one view's detections, before the kinematic fit.

A monocular 2d detector sometimes exchanges a person's left and right: for a stretch of frames
(the whole body mirrored, as if the person faced the other way), or for one frame among good ones
(flicker), often for the arms or the legs alone. The positions are still right; the labels jump.
Fitted as given, the body crosses its legs or turns its pelvis half round, and the planted foot of
the video lifts in the track (docs/design/kinematic.md "Left and right").

The mirrored keypoint pairs fall in three groups, the upper body (shoulders, arms, hands), the
lower (hips, legs, feet) and the face, relabelled jointly by a Viterbi over the frames, each group
in one of two states (1 = its pairs exchanged). Three costs:
- moving from one frame to the next costs each group's keypoint displacement under the two
  frames' labellings (a true turn moves the points smoothly, an exchange makes them jump by the
  distance between left and right);
- shoulders that face against the hips cost (one of the two groups is mislabelled: a torso does
  not twist half round), judged on the detector's 3d landmarks where it has them, else in the
  image;
- every frame kept exchanged costs a little, so a labelling is changed only where the other two
  ask for it, and a clip that starts mirrored stays as the detector had it.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, replace

import numpy as np

from ..body.skeleton import load_skeleton
from ..io.observations import Detections

GROUPS = {  # keypoint name fragments (of every layout in shared/skeleton.json) of each group
    "lower": ("hip", "knee", "ankle", "heel", "toe", "foot"),
    "upper": ("shoulder", "elbow", "wrist", "pinky", "index", "thumb"),
    "face": ("eye", "ear", "mouth"),
}
MIN_SCORE = 0.3
"""Keypoints scored lower take no part in the continuity cost."""
MIN_SEPARATION = 0.03
"""A pair whose left and right points are closer than this (in units of the person's image size)
in either of two frames takes no part in their continuity cost: points that cross each other
(arms swinging past in a side view) look the same as a label exchange from one frame to the next."""
TWIST_3D = 0.1
"""Weight of the 3d landmarks' shoulder-hip cosine, in units of the person's image size: about a
frontal view's hip width in the image (0.1 of the person's size), whose 2d cosine is weighted so."""
MAX_STEP_S = 0.1
"""Frames further apart than this (a gap in the detections) are not compared: the labelling after
the gap starts afresh, as the detector has it unless continuity after the gap says otherwise."""


@dataclass(frozen=True)
class LabelRepair:
    """What the repair did: per group, the frames whose pairs were exchanged."""

    swapped: dict

    @property
    def n_frames(self) -> int:
        """Frames with any group exchanged."""
        return len(set().union(*self.swapped.values())) if self.swapped else 0

    def as_dict(self) -> dict:
        return {g: [int(t) for t in f] for g, f in self.swapped.items()}


def _side(name: str) -> tuple[str, str] | None:
    """'l_knee' -> ('l', 'knee'); 'left_eye_inner' -> ('l', 'eye_inner'); 'RShoulder' -> ('r', 'shoulder');
    'mouth_left' -> ('l', 'mouth'); a name with no side -> None."""
    patterns = ((r"^(l|left)_(.+)$", "l"), (r"^(r|right)_(.+)$", "r"), (r"^L([A-Z].*)$", "l"), (r"^R([A-Z].*)$", "r"))
    for pat, side in patterns:
        m = re.match(pat, name)
        if m:
            return side, m.groups()[-1].lower()
    m = re.match(r"^(.+)_(left|right)$", name)
    return (m.group(2)[0], m.group(1).lower()) if m else None


def mirror_groups(layout: str) -> dict[str, np.ndarray]:
    """{group: (n, 2) keypoint index pairs (left, right)} of a layout; groups without a pair are left out."""
    names = [n for n, _ in load_skeleton().layouts[layout]]
    sides: dict[str, dict[str, int]] = {}
    for i, n in enumerate(names):
        s = _side(n)
        if s:
            sides.setdefault(s[1], {})[s[0]] = i
    out: dict[str, list] = {}
    for part, lr in sides.items():
        if "l" not in lr or "r" not in lr:
            continue
        group = next((g for g, frags in GROUPS.items() if any(f in part for f in frags)), None)
        if group == "upper" and "foot" in part:  # MediaPipe's foot_index is a foot, not a finger
            group = "lower"
        if group:
            out.setdefault(group, []).append((lr["l"], lr["r"]))
    return {g: np.array(sorted(p), dtype=int) for g, p in out.items()}


def _scale(det: Detections) -> np.ndarray:
    """(T,) pixel scale of each frame: the extent of its well-scored keypoints (at least 1 px)."""
    ok = det.scores >= MIN_SCORE
    kp = np.where(ok[..., None], det.keypoints, np.nan)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # frames with no scored keypoint: NaN
        ext = np.nanmax(kp, axis=1) - np.nanmin(kp, axis=1)
        s = np.nanmax(ext, axis=1)
    return np.where(np.isfinite(s) & (s > 1), s, np.nan)


def _step_costs(det: Detections, pairs: np.ndarray, frames: np.ndarray, scale: float, max_step: int):
    """For consecutive `frames` a -> b: (keep, swap) mean displacement of the group's scored points,
    in units of `scale`, when b has the same labelling as a (keep) or the other one (swap); NaN where
    no pair is scored in both (and apart, MIN_SEPARATION) or b is more than `max_step` frames after a."""
    L, R = pairs[:, 0], pairs[:, 1]
    a, b = frames[:-1], frames[1:]
    xa_l, xa_r = det.keypoints[a][:, L], det.keypoints[a][:, R]
    xb_l, xb_r = det.keypoints[b][:, L], det.keypoints[b][:, R]
    sc = det.scores
    ok = (np.minimum(sc[a][:, L], sc[a][:, R]) >= MIN_SCORE) & (np.minimum(sc[b][:, L], sc[b][:, R]) >= MIN_SCORE)
    sep = np.minimum(np.linalg.norm(xa_l - xa_r, axis=-1), np.linalg.norm(xb_l - xb_r, axis=-1))
    ok &= sep >= MIN_SEPARATION * scale
    keep = np.linalg.norm(xb_l - xa_l, axis=-1) + np.linalg.norm(xb_r - xa_r, axis=-1)
    swap = np.linalg.norm(xb_l - xa_r, axis=-1) + np.linalg.norm(xb_r - xa_l, axis=-1)
    n = ok.sum(1) * (b - a <= max_step)  # across a longer gap the motion tells nothing
    with np.errstate(all="ignore"):
        k = np.where(n > 0, (keep * ok).sum(1) / n, np.nan) / scale
        s = np.where(n > 0, (swap * ok).sum(1) / n, np.nan) / scale
    return k, s


def _twist(det: Detections, frames: np.ndarray, scale: float) -> np.ndarray:
    """(n,) whether each frame's shoulders face the way its hips do, as labelled: the cosine
    between the left-to-right shoulder and hip vectors (negative: they face against each other).
    From the detector's 3d landmarks where it has them (any view: 0.1 x the cosine), else in the
    image, times the hip vector's length in units of `scale` (a side view's short vectors say
    little); 0 where a point is missing."""
    names = [n for n, _ in load_skeleton().layouts[det.layout]]
    sides = {(s[1], s[0]): i for i, n in enumerate(names) if (s := _side(n))}
    if not all(k in sides for k in (("shoulder", "l"), ("shoulder", "r"), ("hip", "l"), ("hip", "r"))):
        return np.zeros(len(frames))
    ids = [sides[("shoulder", "l")], sides[("shoulder", "r")], sides[("hip", "l")], sides[("hip", "r")]]
    ok = (det.scores[frames][:, ids] >= MIN_SCORE).all(1)
    c2 = _cosine(det.keypoints[frames], ids)
    with np.errstate(all="ignore"):
        out = c2 * np.linalg.norm(det.keypoints[frames][:, ids[3]] - det.keypoints[frames][:, ids[2]], axis=-1) / scale
    if det.world is not None and det.world_valid is not None:
        lifted = det.world_valid[frames]
        out = np.where(lifted, TWIST_3D * _cosine(det.world[frames], ids), out)
    return np.where(ok & np.isfinite(out), out, 0.0)


def _cosine(X: np.ndarray, ids: list) -> np.ndarray:
    """(n,) cosine between the ids[0] -> ids[1] and ids[2] -> ids[3] vectors of (n, K, d) points (NaN if one is 0)."""
    a, b = X[:, ids[1]] - X[:, ids[0]], X[:, ids[3]] - X[:, ids[2]]
    with np.errstate(all="ignore"):
        return (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))


def _viterbi(steps: list, unary: np.ndarray) -> np.ndarray:
    """Best joint state sequence of G two-state chains over n frames. steps: per chain (keep, swap)
    step costs (n-1,) each; unary (n, 2**G): each frame's cost of each joint state (bit g = chain g
    exchanged). Returns (n, G) 0/1 states."""
    G, n = len(steps), unary.shape[0]
    bits = (np.arange(2**G)[:, None] >> np.arange(G)) & 1  # (S, G)
    differ = bits[:, None, :] != bits[None, :, :]  # (from, to, G): the chain's labelling changes
    cost = unary[0].copy()
    back = np.zeros((n, 2**G), dtype=int)
    for i in range(1, n):
        trans = np.zeros((2**G, 2**G))
        for g, (keep, swap) in enumerate(steps):
            k, s = keep[i - 1], swap[i - 1]
            if np.isfinite(k) and np.isfinite(s):
                trans += np.where(differ[..., g], s, k)
        tot = cost[:, None] + trans
        back[i] = np.argmin(tot, axis=0)
        cost = tot[back[i], np.arange(2**G)] + unary[i]
    states = np.zeros(n, dtype=int)
    states[-1] = int(np.argmin(cost))
    for i in range(n - 1, 0, -1):
        states[i - 1] = back[i, states[i]]
    return bits[states]


def repair_left_right(
    det: Detections, stay_cost: float = 0.003, twist_cost: float = 1.0
) -> tuple[Detections, LabelRepair]:
    """Detections with left/right exchanges undone, and what was exchanged.

    Costs are in units of the person's size in the image (the step costs are the mean keypoint
    displacement in those units). stay_cost: each frame a group is kept exchanged; 0.003 changes
    a labelling for the rest of a clip only if the jump it removes is worth more than 0.3 % of the
    person's size per frame that follows. twist_cost: weight of shoulders facing against the hips
    (their cosine times the hip width in those units)."""
    groups = mirror_groups(det.layout)
    frames = np.flatnonzero(det.frame_valid)
    scale = float(np.nanmedian(_scale(det)[frames])) if len(frames) else float("nan")
    if len(frames) < 2 or not np.isfinite(scale):
        return det, LabelRepair({g: [] for g in groups})
    names = list(groups)
    max_step = max(2, round(MAX_STEP_S * det.fps))
    steps = [_step_costs(det, groups[g], frames, scale, max_step) for g in names]
    bits = (np.arange(2 ** len(names))[:, None] >> np.arange(len(names))) & 1
    unary = stay_cost * bits.sum(1)[None, :].astype(float).repeat(len(frames), 0)
    if "upper" in names and "lower" in names:  # shoulders that face against the hips: one of them is mislabelled
        up, low = names.index("upper"), names.index("lower")
        c = _twist(det, frames, scale)[:, None]  # exchanging one of the two groups flips its sign
        unary += twist_cost * np.maximum(np.where(bits[:, up] == bits[:, low], -c, c), 0.0)
    states = _viterbi(steps, unary)
    kp, sc = det.keypoints.copy(), det.scores.copy()
    world = None if det.world is None else det.world.copy()
    swapped = {}
    for j, g in enumerate(names):
        pairs = groups[g]
        rows = frames[states[:, j] == 1]
        swapped[g] = [int(t) for t in rows]
        if len(rows):
            src = np.arange(kp.shape[1])
            src[pairs[:, 0]], src[pairs[:, 1]] = pairs[:, 1], pairs[:, 0]
            kp[rows] = kp[rows][:, src]
            sc[rows] = sc[rows][:, src]
            if world is not None:
                world[rows] = world[rows][:, src]
    if not any(swapped.values()):
        return det, LabelRepair(swapped)
    return replace(det, keypoints=kp, scores=sc, world=world), LabelRepair(swapped)
