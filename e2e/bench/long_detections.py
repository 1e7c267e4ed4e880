#!/usr/bin/env python3
"""A long detections file from real engine input: the synthetic benchmark's detections
(physmotion.bench.synth.make_clip: pybullet's motion capture seen by the virtual camera, with the
default detector noise, a new noise seed each pass) of a training clip (default: spin, 133
frames), played forward then backward so that the motion stays continuous, repeated until N frames.

    .venv/bin/python e2e/bench/long_detections.py -n 3000 -o long.json
"""
from __future__ import annotations

import argparse
import json

from physmotion.bench.synth import TRAIN_CLIPS, make_clip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", "--frames", type=int, default=3000)
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--clips", default="spin", help=f"comma-separated, of {', '.join(TRAIN_CLIPS)} (a jump in the motion between two)")
    args = ap.parse_args()
    base = None
    frames: list = []
    names = args.clips.split(",")
    k = 0
    while len(frames) < args.frames:
        det, _ = make_clip(names[k % len(names)], seed=k)
        if base is None:
            base = det
        elif det["camera"] != base["camera"] or det["image_size"] != base["image_size"]:
            raise SystemExit("the clips' cameras differ; pick clips seen by the same virtual camera")
        fr = det["frames"]
        frames += fr + fr[-2:0:-1]  # forward, then backward (no repeated end frames)
        k += 1
    doc = {k_: v for k_, v in base.items() if k_ != "frames"}
    doc["frames"] = frames[:args.frames]
    doc.pop("timestamps_s", None)
    with open(args.output, "w") as f:
        json.dump(doc, f)
    print(f"{args.output}: {len(doc['frames'])} frames at {doc['fps']} fps from {', '.join(names[:k] if k < len(names) else names)} "
          f"({k} clip passes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
