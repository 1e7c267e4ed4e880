"""Keypoints made by other detectors -> a `physmotion.detections/1` file (`physmotion import`).

Formats (found from the input's structure; the layout from the keypoint count, or `--layout`):
  coco-results   a JSON list of {"image_id", "keypoints": [x, y, s, ...], "score"} - the COCO
                 results format that ViTPose, MMPose 0.x and AlphaPose (Halpe-26) write
                 (COCO-WholeBody's 133 keypoints, e.g. RTMW or DWPose, become Halpe-26)
  mmpose         MMPose 1.x / RTMPose predictions: {"instance_info": [{"frame_id", "instances":
                 [{"keypoints": [[x, y], ...], "keypoint_scores": [...]}]}]}, or a bare list of
                 such frames, or one file of instances per frame in a folder
  yolo-json      Ultralytics YOLO-pose `Results.to_json()` per frame: [{"confidence", "box",
                 "keypoints": {"x": [...], "y": [...], "visible": [...]}}], a list of those or a folder
  yolo-txt       a folder of YOLO-pose label files: "cls cx cy w h x1 y1 v1 ..." normalised to [0, 1]
  openpose       a folder of OpenPose `*_keypoints.json`: {"people": [{"pose_keypoints_2d": [75]}]}
  mediapipe      a JSON list of frames, each 33 landmarks {x, y, z, visibility} normalised to [0, 1]
                 (or {"landmark": [...]}, {"pose_landmarks": [...], "pose_world_landmarks": [...]})
Several people in a frame: the track follows one (the largest confident person on the first
frame, or the one nearest `--subject X,Y`), frame to frame by the nearest hip centre, and leaves
a frame empty (score 0) when only someone else is there (`keypoints.IdentityRule`).
Pixels need the image size: from `--video`, `--width/--height`; the rate from `--video` or `--fps`.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..body.skeleton import load_skeleton
from ..kinematic.focal import estimated_camera
from .keypoints import (
    TrackReference,
    anchor,
    camera_given,
    identity_switches,
    keypoints_list,
    new_document,
    write_detections,
)
from .schema import SchemaError

LAYOUT_BY_COUNT = {17: "coco17", 26: "halpe26", 33: "mediapipe33", 25: "body25"}
# COCO-WholeBody (133 keypoints: RTMW, DWPose, RTMPose-wholebody) -> Halpe-26: the 17 body
# keypoints, then its feet (17-22: left big toe, small toe, heel, right big toe, small toe, heel)
# into Halpe's order; head_top, neck and hip_mid have no counterpart and stay missing (score 0).
WHOLEBODY_TO_HALPE = list(range(17)) + [None, None, None, 17, 20, 18, 21, 19, 22]


class KeypointImportError(ValueError):
    """The input cannot be read as keypoints; says what was found and what was expected."""


@dataclass
class Parsed:
    """People per frame: frames[t] is a list of (K, 3) arrays [x, y, score]; world[t] optional (K, 3)."""

    frames: list[list[np.ndarray]]
    fmt: str
    normalized: bool = False
    world: list[np.ndarray | None] | None = None


# --- reading each format ----------------------------------------------------------------------


def _frame_number(key, fallback: int) -> int:
    """An image id or file name -> its frame number (the last integer in it)."""
    if isinstance(key, (int, float)):
        return int(key)
    nums = re.findall(r"\d+", str(key))
    return int(nums[-1]) if nums else fallback


def _flat_to_kp(flat, what: str) -> np.ndarray:
    a = np.asarray(flat, dtype=float)
    if a.ndim != 1 or a.size % 3:
        raise KeypointImportError(f"{what}: {a.size} numbers; expected x, y, score triples (3 per keypoint)")
    return a.reshape(-1, 3)


def _group(items: list[tuple[int, list[np.ndarray]]]) -> list[list[np.ndarray]]:
    """[(frame number, people)] -> people per frame, frames numbered from the smallest one, gaps empty."""
    if not items:
        return []
    first = min(n for n, _ in items)
    last = max(n for n, _ in items)
    frames: list[list[np.ndarray]] = [[] for _ in range(last - first + 1)]
    for n, people in items:
        frames[n - first].extend(people)
    return frames


def parse_coco_results(doc: list) -> Parsed:
    items = []
    for i, d in enumerate(doc):
        items.append((_frame_number(d.get("image_id", i), i), [_flat_to_kp(d["keypoints"], f"[{i}].keypoints")]))
    return Parsed(_group(items), "coco-results")


def _mmpose_instances(instances, what: str) -> list[np.ndarray]:
    people = []
    for j, inst in enumerate(instances):
        xy = np.asarray(inst["keypoints"], dtype=float)
        if xy.ndim == 3:  # some versions nest one more level
            xy = xy[0]
        sc = np.asarray(inst.get("keypoint_scores", np.ones(len(xy))), dtype=float).reshape(-1)
        if xy.ndim != 2 or xy.shape[1] < 2 or len(sc) != len(xy):
            raise KeypointImportError(
                f"{what}[{j}]: keypoints {xy.shape} and keypoint_scores ({len(sc)}) do not match; "
                "expected [[x, y], ...] and one score per keypoint"
            )
        people.append(np.column_stack([xy[:, :2], sc]))
    return people


def parse_mmpose(doc) -> Parsed:
    frames = doc["instance_info"] if isinstance(doc, dict) else doc
    items = [
        (_frame_number(f.get("frame_id", i), i), _mmpose_instances(f["instances"], f"frame {i} instances"))
        for i, f in enumerate(frames)
    ]
    return Parsed(_group(items), "mmpose")


def _yolo_people(dets, what: str) -> list[np.ndarray]:
    people = []
    for j, d in enumerate(dets):
        k = d.get("keypoints")
        if not k:
            continue
        x, y = np.asarray(k["x"], float), np.asarray(k["y"], float)
        v = np.asarray(k.get("visible", np.ones(len(x))), float)
        if not (len(x) == len(y) == len(v)):
            raise KeypointImportError(
                f"{what}[{j}].keypoints: x, y and visible differ in length ({len(x)}, {len(y)}, {len(v)})"
            )
        people.append(np.column_stack([x, y, v]))
    return people


def parse_yolo_json(frames: list) -> Parsed:
    return Parsed([_yolo_people(f, f"frame {i}") for i, f in enumerate(frames)], "yolo-json")


def _mp_landmarks(lms, what: str) -> np.ndarray:
    if isinstance(lms, dict):
        lms = lms.get("landmark", lms.get("landmarks"))
    if not isinstance(lms, list) or len(lms) != 33:
        raise KeypointImportError(
            f"{what}: expected 33 MediaPipe landmarks, "
            f"found {len(lms) if isinstance(lms, list) else type(lms).__name__}"
        )
    return np.array([[l["x"], l["y"], l.get("z", 0.0), l.get("visibility", 1.0)] for l in lms], dtype=float)


def parse_mediapipe(frames: list) -> Parsed:
    people, world = [], []
    for i, f in enumerate(frames):
        if (
            f is None
            or f == []
            or (isinstance(f, dict) and not (f.get("pose_landmarks") or f.get("landmark") or f.get("landmarks")))
        ):
            people.append([])
            world.append(None)
            continue
        if isinstance(f, dict) and "pose_landmarks" in f:
            pl, wl = f["pose_landmarks"], f.get("pose_world_landmarks")
            if pl and isinstance(pl[0], list):  # the Tasks API: a list per person
                pl, wl = pl[0], (wl[0] if wl else None)
        else:
            pl, wl = f, (f.get("world_landmarks") if isinstance(f, dict) else None)
        a = _mp_landmarks(pl, f"frame {i}")
        people.append([a[:, [0, 1, 3]]])
        if wl:
            w = _mp_landmarks(wl, f"frame {i} world landmarks")[:, :3]
            world.append(w - w[[23, 24]].mean(axis=0))
        else:
            world.append(None)
    return Parsed(people, "mediapipe", normalized=True, world=world if any(w is not None for w in world) else None)


def parse_openpose_folder(files: list[Path]) -> Parsed:
    items = []
    for i, p in enumerate(files):
        doc = _load_json(p)
        people = [
            _flat_to_kp(q["pose_keypoints_2d"], f"{p.name} people[{j}].pose_keypoints_2d")
            for j, q in enumerate(doc.get("people", []))
        ]
        # OpenPose writes (0, 0, 0) for keypoints it did not find
        items.append((_frame_number(p.stem.replace("_keypoints", ""), i), people))
    return Parsed(_group(items), "openpose")


def parse_yolo_txt_folder(files: list[Path]) -> Parsed:
    items = []
    for i, p in enumerate(files):
        people = []
        for ln, line in enumerate(p.read_text().splitlines()):
            vals = line.split()
            if not vals:
                continue
            nums = np.asarray(vals[5:], dtype=float)
            if nums.size % 3:
                raise KeypointImportError(
                    f"{p}:{ln + 1}: {nums.size} keypoint numbers; expected x y visibility triples after 'cls cx cy w h'"
                )
            people.append(nums.reshape(-1, 3))
        items.append((_frame_number(p.stem, i), people))
    return Parsed(_group(items), "yolo-txt", normalized=True)


# --- finding the format -----------------------------------------------------------------------


def _load_json(path: Path):
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise KeypointImportError(
            f"{path}: not valid JSON ({e.msg} at line {e.lineno}); expected keypoints JSON"
        ) from None
    except UnicodeDecodeError:
        raise KeypointImportError(f"{path}: not a text file; expected keypoints JSON (or a folder of them)") from None


def _first(seq):
    return next((x for x in seq if x), None)


def parse_document(doc) -> Parsed:
    """One JSON document in any of the single-file formats."""
    if isinstance(doc, dict) and "instance_info" in doc:
        return parse_mmpose(doc)
    if isinstance(doc, dict) and "people" in doc:
        raise KeypointImportError("an OpenPose file holds one frame; pass the folder of *_keypoints.json files")
    if isinstance(doc, dict) and doc.get("schema") == "physmotion.detections/1":
        raise KeypointImportError("already a physmotion detections file; give it to `physmotion reconstruct` as it is")
    if isinstance(doc, list) and doc:
        head = doc[0]
        if isinstance(head, dict) and "image_id" in head and "keypoints" in head:
            return parse_coco_results(doc)
        if isinstance(head, dict) and "instances" in head:
            return parse_mmpose(doc)
        item = _first(f for f in doc if f)
        if isinstance(item, list) and item and isinstance(item[0], dict):
            if "keypoints" in item[0] and isinstance(item[0]["keypoints"], dict):
                return parse_yolo_json(doc)
            if {"x", "y"} <= set(item[0]):
                return parse_mediapipe(doc)
        if isinstance(item, dict) and ({"pose_landmarks", "landmark", "landmarks"} & set(item)):
            return parse_mediapipe(doc)
    raise KeypointImportError(
        "unrecognised keypoints JSON; expected COCO results (a list of {image_id, keypoints}), MMPose "
        "predictions ({instance_info: [...]}), YOLO-pose to_json() frames or MediaPipe landmarks"
    )


def parse_input(path: str | Path) -> Parsed:
    """A file or folder in one of the formats -> people per frame."""
    path = Path(path)
    if not path.exists():
        raise KeypointImportError(f"{path}: no such file or folder")
    if path.is_dir():
        jsons = sorted(path.glob("*.json"), key=lambda p: (_frame_number(p.stem.replace("_keypoints", ""), 0), p.name))
        txts = sorted(path.glob("*.txt"), key=lambda p: (_frame_number(p.stem, 0), p.name))
        if jsons and all(p.name.endswith("_keypoints.json") for p in jsons):
            return parse_openpose_folder(jsons)
        if jsons:
            frames = []
            for p in jsons:
                doc = _load_json(p)
                if isinstance(doc, dict) and "people" in doc:
                    return parse_openpose_folder(jsons)
                frames.append(doc)
            parsed = parse_document(frames)
            return parsed
        if txts:
            return parse_yolo_txt_folder(txts)
        raise KeypointImportError(f"{path}: a folder without *.json or *.txt keypoint files")
    return parse_document(_load_json(path))


# --- one person, one layout -------------------------------------------------------------------


def wholebody_to_halpe(kp: np.ndarray) -> np.ndarray:
    """(133, 3) COCO-WholeBody keypoints -> (26, 3) Halpe-26 (three of them missing)."""
    out = np.zeros((26, 3))
    for i, j in enumerate(WHOLEBODY_TO_HALPE):
        if j is not None:
            out[i] = kp[j]
    return out


def _layout_for(parsed: Parsed, layout: str | None) -> str:
    counts = {len(p) for people in parsed.frames for p in people}
    if counts == {133} and layout in (None, "halpe26"):
        parsed.frames = [[wholebody_to_halpe(p) for p in people] for people in parsed.frames]
        parsed.fmt += " (COCO-WholeBody 133 -> Halpe-26)"
        return "halpe26"
    if not counts:
        raise KeypointImportError(f"{parsed.fmt} input: no person in any frame; nothing to import")
    if len(counts) > 1:
        raise KeypointImportError(
            f"{parsed.fmt} input: people with different keypoint counts {sorted(counts)}; expected one layout"
        )
    k = counts.pop()
    if layout is None:
        if k not in LAYOUT_BY_COUNT:
            raise KeypointImportError(
                f"{parsed.fmt} input: {k} keypoints a person; expected 17 (COCO), 26 (Halpe), 25 (OpenPose "
                "BODY_25), 33 (MediaPipe) or 133 (COCO-WholeBody); name the layout with --layout"
            )
        return LAYOUT_BY_COUNT[k]
    n = len(load_skeleton().layouts[layout])
    if n != k:
        raise KeypointImportError(f"--layout {layout} has {n} keypoints but the input has {k} a person")
    return layout


def _size_of(kp: np.ndarray) -> float:
    ok = kp[:, 2] > 0
    if ok.sum() < 2:
        return 0.0
    span = kp[ok, :2].max(axis=0) - kp[ok, :2].min(axis=0)
    return float(span[0] * span[1]) * float(kp[ok, 2].mean())


def follow_one(
    frames: list[list[np.ndarray]], layout: str, times_s: np.ndarray, subject=None
) -> list[np.ndarray | None]:
    """One person a frame: start with the largest confident person (or the one nearest `subject`
    (x, y) on the first frame with people), then the nearest hip centre that is not a switch."""
    track = TrackReference()
    out: list[np.ndarray | None] = []
    for t, people in enumerate(frames):
        cands = [(p, anchor(p, layout)) for p in people]
        cands = [(p, a) for p, a in cands if a is not None]
        if not cands:
            out.append(None)
            continue
        if track.ref is None:
            if subject is not None:
                pick = min(cands, key=lambda c: float(np.linalg.norm(c[1].hip - np.asarray(subject, float))))
            else:
                pick = max(cands, key=lambda c: _size_of(c[0]))
        else:
            ok = [c for c in cands if not track.is_switch(c[1], float(times_s[t]))]
            if not ok:
                out.append(None)
                continue
            pick = min(ok, key=lambda c: float(np.linalg.norm(c[1].hip - track.ref.hip)))
        track.update(pick[1], float(times_s[t]))
        out.append(pick[0])
    return out


def to_document(
    parsed: Parsed,
    *,
    fps: float,
    width: int,
    height: int,
    layout: str | None = None,
    fx: float | None = None,
    subject=None,
    source_name: str = "",
) -> dict:
    """Parsed keypoints -> a detections document (validated by write_detections)."""
    layout = _layout_for(parsed, layout)
    K = len(load_skeleton().layouts[layout])
    frames = parsed.frames
    if parsed.normalized:
        frames = [[p * [width, height, 1.0] for p in people] for people in frames]
    frames = [[np.where(np.isfinite(p), p, 0.0) for p in people] for people in frames]
    times = np.arange(len(frames)) / fps
    picked = follow_one(frames, layout, times, subject)
    if not any(p is not None for p in picked):
        raise KeypointImportError(
            f"{parsed.fmt} input: no frame has a person with shoulders and hips; nothing to import"
        )
    recs = []
    for t, p in enumerate(picked):
        rec = {"keypoints": keypoints_list(p) if p is not None else [[0.0, 0.0, 0.0]] * K}
        w = parsed.world[t] if parsed.world is not None else None
        rec["world_landmarks"] = np.round(w, 4).tolist() if (w is not None and p is not None) else None
        recs.append(rec)
    kp = np.array([r["keypoints"] for r in recs], dtype=float)
    for i in identity_switches(kp, times, layout):
        recs[i]["identity_switch"] = True
    camera = camera_given(width, height, fx) if fx is not None else estimated_camera(kp, layout, (width, height), fps)
    source = {
        "importer": parsed.fmt,
        "input": source_name,
        "people_per_frame_max": max(len(p) for p in frames),
        "frames_without_person": [t for t, p in enumerate(picked) if p is None],
    }
    return new_document(fps=fps, image_size=(width, height), layout=layout, frames=recs, camera=camera, source=source)


# --- command line -----------------------------------------------------------------------------


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "input", help="keypoints JSON file, or a folder (OpenPose *_keypoints.json, per-frame JSON, YOLO *.txt)"
    )
    p.add_argument("-o", "--output", required=True, help="detections file to write (physmotion.detections/1 JSON)")
    p.add_argument(
        "--layout", choices=sorted(LAYOUT_BY_COUNT.values()), help="keypoint layout (default: from the count)"
    )
    p.add_argument("--video", help="the video the keypoints came from: gives the image size and the frame rate")
    p.add_argument("--fps", type=float, help="frames per second (without --video)")
    p.add_argument("--width", type=int, help="image width in pixels (without --video)")
    p.add_argument("--height", type=int, help="image height in pixels (without --video)")
    p.add_argument(
        "--fx",
        type=float,
        help="focal length in pixels (default: estimated from the person's vertical lines and horizon, "
        "else the field-of-view prior; marked estimated)",
    )
    p.add_argument("--subject", help="X,Y: follow the person nearest this pixel on the first frame with people")


def _size_and_rate(args) -> tuple[int, int, float]:
    width, height, fps = args.width, args.height, args.fps
    if args.video:
        from ..video.decode import probe  # PyAV only when a video is named

        info = probe(args.video)
        width, height, fps = width or info.width, height or info.height, fps or info.fps
    missing = [n for n, v in (("--width", width), ("--height", height), ("--fps", fps)) if not v]
    if missing:
        raise KeypointImportError(
            f"{' '.join(missing)} unknown: keypoint files do not say the image size and frame rate; "
            "pass --video VIDEO, or --width W --height H --fps F"
        )
    if width <= 0 or height <= 0 or not 0 < fps <= 1000:
        raise KeypointImportError(
            f"image size {width}x{height} / rate {fps} fps: expected positive pixels and 0 < fps <= 1000"
        )
    return int(width), int(height), float(fps)


def main(args) -> int:
    try:
        subject = tuple(float(v) for v in args.subject.split(",")) if args.subject else None
        if subject is not None and len(subject) != 2:
            raise KeypointImportError(f"--subject {args.subject!r}: expected X,Y in pixels")
        width, height, fps = _size_and_rate(args)
        parsed = parse_input(args.input)
        doc = to_document(
            parsed,
            fps=fps,
            width=width,
            height=height,
            layout=args.layout,
            fx=args.fx,
            subject=subject,
            source_name=Path(args.input).name,
        )
        write_detections(args.output, doc)
    except (KeypointImportError, SchemaError, ValueError, KeyError, TypeError) as e:
        msg = f"missing field {e}" if isinstance(e, KeyError) else str(e)
        print(f"error: {args.input}: {msg}", file=sys.stderr)
        return 2
    n = len(doc["frames"])
    print(
        f"{args.output}: {n} frames ({doc['layout']}, from {doc['source']['importer']}), "
        f"{n - len(doc['source']['frames_without_person'])} with the subject"
    )
    return 0
