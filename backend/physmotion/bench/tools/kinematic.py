"""Kinematic stage alone on the benchmark clips: wall time of each stage and the track's scores.

    .venv/bin/python -m physmotion.bench.tools.kinematic [--clips walk,run] [--seed 0] [--frames N]
    .venv/bin/python -m physmotion.bench.tools.kinematic --against /tmp/old/backend

--against runs a second checkout's back end (its `backend/` folder, e.g. a `git worktree` of an
older commit) on the same clips, interleaved clip by clip with this one, each fit in its own
process, so that both see the same load; it prints the time ratio and the largest score difference.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

KEYS = ("mpjpe_g_mm", "mpjpe_pa_mm", "vel_err_m_s", "foot_skate_pct")


def fit_one(clip: str, seed: int, frames: int | None) -> dict:
    """Fit one clip here (whatever `physmotion` this interpreter imports); its timings and scores."""
    from physmotion.bench.suite import _as_track, make_clip, score_track
    from physmotion.kinematic.fit import fit_kinematic

    det, gt = make_clip(clip, seed=seed, noise="default", max_frames=frames)
    t0 = time.perf_counter()
    out = fit_kinematic(det)
    wall = time.perf_counter() - t0
    track = _as_track(out)
    m = score_track(track, gt, det["camera"], det["fps"], track["joint_names"])
    return {
        "clip": clip,
        "frames": len(det["frames"]),
        "wall_s": wall,
        "stages_s": out.info["timings_s"],
        "scores": {k: float(m[k]) for k in KEYS},
    }


def run_in(backend: str | None, clip: str, seed: int, frames: int | None) -> dict:
    env = dict(os.environ)
    if backend:
        env["PYTHONPATH"] = os.path.abspath(backend)
    # this file by path, not -m: the other checkout's physmotion (first on PYTHONPATH) may have no bench.tools
    cmd = [sys.executable, __file__, "--one", clip, "--seed", str(seed)] + (["--frames", str(frames)] if frames else [])
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", default="walk,run,jump,dance_a,cartwheel,spin")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=None, help="first N frames of each clip (default: whole clips)")
    ap.add_argument("--against", default=None, help="another checkout's backend/ folder, run interleaved")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(fit_one(args.one, args.seed, args.frames)))
        return 0
    here = str(Path(__file__).resolve().parents[3])  # this checkout's backend/
    runs = {"this": here} | ({"against": args.against} if args.against else {})
    total = {k: 0.0 for k in runs}
    worst = 0.0
    for clip in args.clips.split(","):
        res = {k: run_in(path, clip, args.seed, args.frames) for k, path in runs.items()}
        for k, r in res.items():
            total[k] += r["wall_s"]
            stages = " ".join(f"{s[:-2]} {v:.1f}" for s, v in r["stages_s"].items() if s != "total_s")
            print(
                f"{clip:10s} {k:8s} {r['frames']:4d} frames  {r['wall_s']:6.1f} s  ({stages})  "
                + " ".join(f"{s} {v:.3f}" for s, v in r["scores"].items()),
                flush=True,
            )
        if "against" in res:
            worst = max(worst, max(abs(res["this"]["scores"][s] - res["against"]["scores"][s]) for s in KEYS))
    print("TOTAL", " ".join(f"{k} {v:.1f} s" for k, v in total.items()))
    if args.against:
        print(f"RATIO against / this: {total['against'] / total['this']:.2f}; largest score difference {worst:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
