"""Ground-plane estimate on the bundled real video against its lab calibration.

The sample (backend/data/samples/pose2sim_single_person_cam01.mp4) comes with the lab's Qualisys
calibration (pose2sim_calib.qca.txt, same package and licence), read by physmotion.bench.triangulate
(read_qualisys: its conventions are in that module's docstring); the world's z is up, so the floor
normal in cam01's OpenCV coordinates (x right, y down, z forward) is R (0, 0, 1) = (r13, -r23, -r33).
Check printed below: the man stands in frame 0, and the line from his ankles to his shoulders
should be within a few degrees of that normal.

Prints, for each level-camera prior weight, the estimated normal, its angle to the calibrated
one, and both as roll / pitch. Usage (video extra installed for detection):
    .venv/bin/python -m physmotion.bench.tools.ground_sample [--detections FILE] [--priors 0,10,50]
`--synthetic N` instead scores the ground of the first N frames of the benchmark's training clips
(a level virtual camera) against their true planes, per prior.
"""

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

SAMPLES = Path(__file__).resolve().parents[3] / "data" / "samples"  # backend/data/samples


def calibrated_floor_normal(path: Path, camera: str = "cam01") -> np.ndarray:
    from physmotion.bench.triangulate import CalibrationError, floor_normal_cam, read_qualisys

    try:
        cams = read_qualisys(path)
    except CalibrationError as e:
        raise SystemExit(str(e)) from None
    if camera not in cams:
        raise SystemExit(f"{path}: no camera {camera!r} (it has {', '.join(cams)})")
    return floor_normal_cam(cams[camera])


def roll_pitch(n: np.ndarray) -> tuple[float, float]:
    """Degrees: roll = the normal's tilt towards camera x; pitch = towards camera -z (looking down)."""
    n = n / np.linalg.norm(n)
    return float(np.degrees(np.arcsin(n[0]))), float(np.degrees(np.arctan2(-n[2], -n[1])))


def angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--detections", help="detections of the sample (default: run physmotion detect)")
    ap.add_argument("--priors", default="0,10,50", help="ground_roll_prior values to compare")
    ap.add_argument("--synthetic", type=int, metavar="N", help="the benchmark clips' first N frames instead")
    args = ap.parse_args()
    from physmotion.body.skeleton import load_skeleton
    from physmotion.kinematic.fit import KinematicConfig, fit_kinematic

    if args.synthetic:
        return synthetic(args.synthetic, [float(x) for x in args.priors.split(",")])

    truth = calibrated_floor_normal(SAMPLES / "pose2sim_calib.qca.txt")
    det_path = args.detections
    if det_path is None:
        det_path = str(Path(tempfile.mkdtemp()) / "sample.detections.json")
        subprocess.run(
            [
                sys.executable,
                "-m",
                "physmotion",
                "detect",
                str(SAMPLES / "pose2sim_single_person_cam01.mp4"),
                "-o",
                det_path,
            ],
            check=True,
        )
    det = json.loads(Path(det_path).read_text())
    r, p = roll_pitch(truth)
    print(f"calibrated floor normal (camera) {np.round(truth, 3).tolist()}: roll {r:.1f} deg, pitch {p:.1f} deg")
    names = load_skeleton().point_names
    for i, prior in enumerate(float(x) for x in args.priors.split(",")):
        track = fit_kinematic(det, KinematicConfig(ground_roll_prior=prior))
        n = np.asarray(track.ground["normal"])
        if i == 0:
            P = track.points_cam()[0]
            mid = lambda a, b: (P[names.index(a)] + P[names.index(b)]) / 2  # noqa: B023 (used in this iteration)
            body = mid("l_shoulder", "r_shoulder") - mid("l_ankle", "r_ankle")
            print(f"check: ankles -> shoulders in frame 0 (standing) is {angle(body, truth):.1f} deg from it")
        r, p = roll_pitch(n)
        print(
            f"ground_roll_prior {prior:g}: normal {np.round(n, 3).tolist()}, {angle(n, truth):.1f} deg off "
            f"(roll {r:.1f}, pitch {p:.1f})",
            flush=True,
        )
    return 0


def synthetic(frames: int, priors: list) -> int:
    from physmotion.bench.synth import TRAIN_CLIPS, make_clip
    from physmotion.kinematic.fit import KinematicConfig, fit_kinematic

    clips = [make_clip(name, max_frames=frames) for name in TRAIN_CLIPS]
    for prior in priors:
        errs = [
            angle(
                np.asarray(fit_kinematic(det, KinematicConfig(ground_roll_prior=prior)).ground["normal"]),
                np.asarray(gt["ground"]["normal"]),
            )
            for det, gt in clips
        ]
        print(
            f"ground_roll_prior {prior:g}: "
            + ", ".join(f"{n} {e:.1f}" for n, e in zip(TRAIN_CLIPS, errs))
            + f" deg; mean {np.mean(errs):.1f} deg",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
