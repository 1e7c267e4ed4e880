"""Draw a detections file's skeleton on a few frames of its video, side by side, into one PNG.

    .venv/bin/python -m physmotion.bench.tools.detect_overlay VIDEO DETECTIONS.json [MORE.json ...] -o overlay.png
        [--frames 0,30,60] [--width 360]

One row per detections file (e.g. the plain detector above, the chosen subject below).

Bones join the layout's keypoints by the body points they observe (shared/skeleton.json), so any
layout draws; keypoints with score < 0.3 are left out. Frames flagged as identity switches get a
red border.
"""

from __future__ import annotations

import argparse
import sys

import cv2
import numpy as np

from physmotion.body.skeleton import load_skeleton
from physmotion.io.schema import read_json
from physmotion.video.decode import Video

BONES = [
    ("l_shoulder", "r_shoulder"),
    ("l_hip", "r_hip"),
    ("l_shoulder", "l_hip"),
    ("r_shoulder", "r_hip"),
    ("l_shoulder", "l_elbow"),
    ("l_elbow", "l_wrist"),
    ("r_shoulder", "r_elbow"),
    ("r_elbow", "r_wrist"),
    ("l_hip", "l_knee"),
    ("l_knee", "l_ankle"),
    ("r_hip", "r_knee"),
    ("r_knee", "r_ankle"),
    ("l_ankle", "l_heel"),
    ("l_heel", "l_big_toe"),
    ("l_ankle", "l_big_toe"),
    ("r_ankle", "r_heel"),
    ("r_heel", "r_big_toe"),
    ("r_ankle", "r_big_toe"),
    ("nose", "l_eye"),
    ("nose", "r_eye"),
    ("l_eye", "l_ear"),
    ("r_eye", "r_ear"),
    ("neck", "nose"),
]
LEFT, RIGHT, MID = (255, 140, 0), (0, 160, 255), (60, 255, 60)  # RGB


def bones_for(layout: str) -> list[tuple[int, int, tuple]]:
    """(keypoint i, keypoint j, colour) for every bone whose two body points the layout has."""
    idx = {p: i for i, (_, p) in enumerate(load_skeleton().layouts[layout]) if p is not None}
    out = []
    for a, b in BONES:
        if a in idx and b in idx:
            col = (
                LEFT
                if a.startswith("l_") and b.startswith("l_")
                else RIGHT
                if a.startswith("r_") and b.startswith("r_")
                else MID
            )
            out.append((idx[a], idx[b], col))
    return out


def draw(img: np.ndarray, kp: np.ndarray, bones, min_score: float = 0.3) -> np.ndarray:
    """img (H, W, 3) RGB with the skeleton of kp (K, 3) drawn on it (a copy)."""
    out = img.copy()
    t = max(2, img.shape[0] // 300)
    for i, j, col in bones:
        if kp[i, 2] >= min_score and kp[j, 2] >= min_score:
            cv2.line(out, tuple(int(v) for v in kp[i, :2]), tuple(int(v) for v in kp[j, :2]), col, t, cv2.LINE_AA)
    for x, y, s in kp:
        if s >= min_score:
            cv2.circle(out, (int(x), int(y)), t + 1, (255, 255, 255), -1, cv2.LINE_AA)
    return out


def _tile(img: np.ndarray, doc: dict, f: int, width: int) -> np.ndarray:
    """Frame f with doc's skeleton, scaled to `width`, labelled; a red border on identity switches."""
    rec = doc["frames"][f]
    tile = draw(img, np.array(rec["keypoints"], dtype=float), bones_for(doc["layout"]))
    if rec.get("identity_switch"):
        cv2.rectangle(tile, (0, 0), (tile.shape[1] - 1, tile.shape[0] - 1), (255, 0, 0), max(4, tile.shape[0] // 100))
    h = int(round(tile.shape[0] * width / tile.shape[1]))
    tile = cv2.resize(tile, (width, h), interpolation=cv2.INTER_AREA)
    label = f"frame {f}" + (" switch" if rec.get("identity_switch") else "")
    (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.6, 2)
    cv2.rectangle(tile, (4, 4), (12 + tw, 12 + th), (0, 0, 0), -1)
    cv2.putText(tile, label, (8, 8 + th), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
    return tile


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("video")
    ap.add_argument("detections", nargs="+", help="one or more detections files of this video: one row each")
    ap.add_argument("-o", "--output", required=True, help="PNG to write")
    ap.add_argument("--frames", default=None, help="comma-separated frame indices (default: 4 spread over the video)")
    ap.add_argument("--width", type=int, default=360, help="width of each frame in the PNG, pixels")
    args = ap.parse_args(argv)
    docs = [read_json(d, "detections") for d in args.detections]
    n = min(len(d["frames"]) for d in docs)
    frames = (
        [int(f) for f in args.frames.split(",")] if args.frames else [int(round(x)) for x in np.linspace(0, n - 1, 4)]
    )
    bad = [f for f in frames if not 0 <= f < n]
    if bad:
        print(f"error: frames {bad} are outside the detections' 0..{n - 1}", file=sys.stderr)
        return 2
    video = Video(args.video)
    images = {f: video.frame(f) for f in frames}
    rows = [np.concatenate([_tile(images[f], doc, f, args.width) for f in frames], axis=1) for doc in docs]
    grid = np.concatenate(rows, axis=0)
    if not cv2.imwrite(args.output, cv2.cvtColor(grid, cv2.COLOR_RGB2BGR)):
        print(f"error: could not write {args.output}", file=sys.stderr)
        return 2
    print(f"{args.output}: frames {frames}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
