"""How well the left/right repair (kinematic/labels.py) labels the detections it is given.

    .venv/bin/python -m physmotion.bench.tools.labels real        # against the real suite's pseudo ground truth
    .venv/bin/python -m physmotion.bench.tools.labels synthetic   # false repairs on the synthetic clips

real: per case, each frame's legs and arms as the held-out view labels them and as repaired, compared with
the truth projected into that view ('S': the truth's exchanged labelling is at least 30 % closer, 's':
closer, '-': as labelled, '.': not comparable); last line: frames mislabelled before and after.
synthetic: every training and held-out clip with i.i.d., detector and no noise, seen from azimuths 0, 60,
90 and 180 degrees (no exchange in any of them): the frames the repair changes; last line: their total.
"""

import sys

import numpy as np

from physmotion.bench import real, synth
from physmotion.body.skeleton import load_skeleton
from physmotion.io.observations import load_detections
from physmotion.kinematic.labels import repair_left_right

LEGS = [("l_hip", "r_hip"), ("l_knee", "r_knee"), ("l_ankle", "r_ankle"), ("l_heel", "r_heel")]
LEGS += [("l_big_toe", "r_big_toe")]
ARMS = [("l_shoulder", "r_shoulder"), ("l_elbow", "r_elbow"), ("l_wrist", "r_wrist")]
MEDIAPIPE = {"l_big_toe": "left_foot_index", "r_big_toe": "right_foot_index"}


def _as_landmarks(det, names: list) -> np.ndarray:
    """(T, len(real.LANDMARKS), 2) pixels of a MediaPipe detection in the bench's landmark order (NaN: missing)."""
    ours = [MEDIAPIPE.get(n, n.replace("l_", "left_", 1).replace("r_", "right_", 1)) for n in real.LANDMARKS]
    idx = [names.index(n) for n in ours]
    uv = det.keypoints[:, idx].astype(float)
    uv[det.scores[:, idx] <= 0] = np.nan
    return uv


def _labels(uv: np.ndarray, P: np.ndarray, group) -> str:
    L = list(real.LANDMARKS)
    out = []
    for t in range(len(uv)):
        keep = swap = 0.0
        n = 0
        for a, b in group:
            ia, ib = L.index(a), L.index(b)
            if not (np.isfinite(P[t, [ia, ib]]).all() and np.isfinite(uv[t, [ia, ib]]).all()):
                continue
            keep += np.linalg.norm(uv[t, ia] - P[t, ia]) + np.linalg.norm(uv[t, ib] - P[t, ib])
            swap += np.linalg.norm(uv[t, ia] - P[t, ib]) + np.linalg.norm(uv[t, ib] - P[t, ia])
            n += 1
        out.append("." if n == 0 else "S" if swap < 0.7 * keep else "s" if swap < keep else "-")
    return "".join(out)


def run_real() -> None:
    footage = real.load_footage()
    wrong = {"legs": [0, 0], "arms": [0, 0]}
    for person in real.PERSONS:
        for view in real.VIEWS:
            truth = real.held_out_truth(footage, view, person)
            det = load_detections(footage.people[person][view])
            fixed, rep = repair_left_right(det)
            names = [n for n, _ in load_skeleton().layouts[det.layout]]
            P = footage.cams[view].project(truth.X)
            print(f"{view}:{person}  repaired frames: " + ", ".join(f"{g} {len(f)}" for g, f in rep.swapped.items()))
            for group, name in ((LEGS, "legs"), (ARMS, "arms")):
                for k, d in enumerate((det, fixed)):
                    s = _labels(_as_landmarks(d, names), P, group)
                    wrong[name][k] += s.count("S") + s.count("s")
                    print(f"  {name} {('as detected', 'repaired   ')[k]} {s}")
    print("mislabelled frames, as detected -> repaired: " + ", ".join(f"{g} {a} -> {b}" for g, (a, b) in wrong.items()))


def run_synthetic() -> None:
    changed = frames = 0
    for noise in ("default", "detector", "none"):
        for azimuth in (60.0, 0.0, 180.0, 90.0):
            row = []
            for clip in synth.TRAIN_CLIPS + synth.HELDOUT_CLIPS:
                doc, _ = synth.make_clip(clip, seed=0, noise=noise, camera=synth.CameraSetup(azimuth_deg=azimuth))
                det = load_detections(doc)
                _, rep = repair_left_right(det)
                changed, frames = changed + rep.n_frames, frames + det.n_frames
                if rep.n_frames:
                    groups = ",".join(f"{g} {len(f)}" for g, f in rep.swapped.items() if f)
                    row.append(f"{clip} {rep.n_frames}/{det.n_frames} ({groups})")
            print(f"noise {noise}, azimuth {azimuth:g}: {'; '.join(row) or 'none changed'}", flush=True)
    print(f"frames changed: {changed} of {frames}")


if __name__ == "__main__":
    which = sys.argv[1] if len(sys.argv) > 1 else ""
    if which not in ("real", "synthetic"):
        sys.exit("usage: python -m physmotion.bench.tools.labels real|synthetic")
    run_real() if which == "real" else run_synthetic()
