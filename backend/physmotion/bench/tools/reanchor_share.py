"""How much of a benchmark run's physics error sits at its re-anchorings: every clip scored twice,
on all frames and with the frames around each re-anchoring left out.

    .venv/bin/physmotion bench --clips train --budget default --save-results --out DIR [--noise detector]
    .venv/bin/python -m physmotion.bench.tools.reanchor_share DIR

DIR is a `physmotion bench --save-results` folder (bench.json and <clip>.result.json, or with
`--seeds N` one seed<S>/ folder of them per seed); the ground truth is made again from the clip name
with the noise preset and seed bench.json names. Several seeds: each clip once per seed, and the
means over every clip and seed. Left out
around a re-anchoring at frame f: frames f - 1 .. f + reanchor_blend_frames (the jump and its
crossfade), for both tracks, so that a frame pair touching them counts for neither. Prints per clip
velocity error, foot skate and MPJPE-G of both tracks, all frames / jumps left out, then the means.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from physmotion.bench import metrics
from physmotion.bench.tools.saved_bench import saved_clips

KEYS = ("mpjpe_g_mm", "vel_err_m_s", "foot_skate_pct")


def _frames(track: dict) -> np.ndarray:
    """The frame number of each row of the track (all frames when it names none)."""
    return np.arange(len(track["joints_cam"])) if track.get("frames") is None else np.asarray(track["frames"])


def _without(track: dict, drop: np.ndarray) -> dict:
    """The track with the frames at `drop` (a boolean row mask) removed."""
    out = dict(track)
    for k in (
        "joints_cam",
        "joints_world",
        "lowest_height_world",
        "lowest_point_world",
    ):  # per-frame arrays score_track reads
        if track.get(k) is not None:
            out[k] = np.asarray(track[k])[~drop]
    out["frames"] = _frames(track)[~drop]
    return out


def score_clip(result: dict, gt: dict) -> tuple[list[int], dict]:
    """(re-anchoring frames, {track: (scores on all frames, scores without the jumps)})."""
    blend = int(result["config"]["optimize"].get("reanchor_blend_frames", 0))
    jumps = [w["reanchored"]["frame"] for w in result["windows"] if w.get("reanchored")]
    scores = {}
    for name in ("kinematic", "physics"):
        track = result["tracks"][name]
        frames = _frames(track)
        drop = np.zeros(len(frames), bool)
        for f in jumps:
            drop |= (frames >= f - 1) & (frames <= f + blend)
        args = (gt, result["camera"], result["fps"], result["joint_names"])
        scores[name] = (metrics.score_track(track, *args), metrics.score_track(_without(track, drop), *args))
    return jumps, scores


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    args = ap.parse_args()
    rows = []
    for seed, clip, result, gt in saved_clips(args.folder):
        jumps, s = score_clip(result, gt)
        rows.append(s)
        cells = " | ".join(f"{t} " + " ".join(f"{s[t][0][k]:.3g}/{s[t][1][k]:.3g}" for k in KEYS) for t in s)
        print(f"{clip:10s} seed {seed} re-anchored at {jumps or '-'}: {cells}")
    print("columns: MPJPE-G mm, velocity error m/s, foot skate %; each as all frames / re-anchorings left out")
    for i, label in ((0, "all frames"), (1, "re-anchorings left out")):
        means = {t: {k: float(np.nanmean([r[t][i][k] for r in rows])) for k in KEYS} for t in ("kinematic", "physics")}
        print(
            f"mean, {label}: "
            + "; ".join(
                f"{t} {m['mpjpe_g_mm']:.1f} mm {m['vel_err_m_s']:.3f} m/s {m['foot_skate_pct']:.1f} %"
                for t, m in means.items()
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
