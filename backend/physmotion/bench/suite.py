"""`physmotion bench`: the benchmark suites (DESIGN.md, "How we measure").

`--suite iid` (the default) and `--suite detector` are synthetic (this module); `--suite real` is the
Pose2Sim footage (real.py). For each synthetic clip: synth.make_clip -> reconstruct ->
metrics.score_track for the kinematic and the physics track -> DIR/bench.json and DIR/bench.md.
A failing clip is recorded with its error and the others go on. ``--ablation`` adds the kinematic
stage's ablation (paper table 2).

No quaternions in this module.
"""

from __future__ import annotations

import json
import math
import platform
import time
import traceback
from pathlib import Path

import numpy as np

from .. import __version__
from .metrics import METRIC_KEYS, score_track
from .synth import NOISE_PRESETS, TRAIN_CLIPS, clip_names, make_clip

BUDGETS = ("fast", "default", "paper")
TRACKS = ("kinematic", "physics")
ABLATION_VARIANTS = ("S", "SO", "SO+G", "SO+T", "SO+GT", "SO+GTC")
"""Kinematic variants of the paper's table 2 (+S, +SO, ...) and ours with the contact term (+SO+GTC),
passed as KinematicConfig(variant=...)."""

# The synthetic suites' targets (physics against kinematic; checked in the summary).
TARGETS = {
    "foot_skate_reduction_pct": 75.0,  # physics vs kinematic, at least
    "vel_err_reduction_pct": 30.0,  # at least
    "physics_float_pct": 5.0,  # at most
    "physics_penetration_cm": 2.0,  # at most
    "mpjpe_g_increase_pct": 5.0,  # at most
    "kinematic_mpjpe_pa_mm": 60.0,  # at most
    "wall_s_per_video_s": {"fast": 60.0, "default": 300.0},  # at most
    "rollout_overhead": 1.3,  # at most
}

METRIC_LABELS = {
    "mpjpe_g_mm": "MPJPE-G mm",
    "mpjpe_mm": "MPJPE mm",
    "mpjpe_pa_mm": "MPJPE-PA mm",
    "err_2d_px": "2d px",
    "vel_err_m_s": "vel m/s",
    "foot_skate_pct": "skate %",
    "float_pct": "float %",
    "penetration_pct": "pen. %",
    "penetration_cm": "pen. cm",
    "jitter_ratio": "jitter ×GT",
}


SUITES = {"iid": "default", "detector": "detector", "real": None}
"""suite -> its noise preset: `iid` and `detector` are synthetic (synth.NOISE_PRESETS), `real` is the
Pose2Sim footage (real.py)."""


def add_args(parser) -> None:
    parser.add_argument(
        "--suite",
        choices=list(SUITES),
        default=None,
        help="iid: synthetic detections with independent noise (the default); detector: synthetic, errors that "
        "persist over frames (= --noise detector); real: the Pose2Sim footage, four calibrated views, "
        "each held out in turn against a pseudo ground truth triangulated from the other three",
    )
    parser.add_argument(
        "--cases",
        default=None,
        help="real suite: comma-separated view:person cases (e.g. cam01:man), views or people (default: all 8)",
    )
    parser.add_argument(
        "--redetect",
        action="store_true",
        help="real suite: run the detector on the four views again and rewrite the cached detections first",
    )
    parser.add_argument("--detect-only", action="store_true", help="real suite: only rewrite the cached detections")
    parser.add_argument(
        "--samples",
        default=None,
        metavar="DIR",
        help="real suite: the footage folder (default: backend/data/samples/pose2sim_multiperson)",
    )
    parser.add_argument(
        "--clips",
        default=",".join(TRAIN_CLIPS),
        help="comma-separated clip names, or train / heldout / all (default: the training clips)",
    )
    parser.add_argument("--budget", choices=BUDGETS, default="fast", help="optimization budget preset (default: fast)")
    parser.add_argument("--out", default="bench-out", help="folder for bench.json and bench.md (default: bench-out)")
    parser.add_argument("--workers", type=int, default=None, help="rollout workers (default: number of cores)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic noise and of the optimizer")
    parser.add_argument(
        "--seeds",
        type=int,
        default=1,
        help="repeat every clip with seeds SEED, SEED+1, ... (noise and optimizer); the tables show "
        "the mean over seeds and how far the headline means move from seed to seed (default: 1)",
    )
    parser.add_argument("--layout", default="halpe26", help="keypoint layout of the synthetic detections")
    parser.add_argument(
        "--noise",
        default=None,
        help=f"noise preset of the synthetic suites: {', '.join(NOISE_PRESETS)} "
        "(synth.NOISE_PRESETS; default: the suite's, `default` for iid; `detector` is --suite detector)",
    )
    parser.add_argument("--max-frames", type=int, default=None, help="use only the first N frames of each clip")
    parser.add_argument("--known-ground", action="store_true", help="give the reconstruction the true ground plane")
    parser.add_argument(
        "--independent-windows",
        action="store_true",
        help="the paper's protocol for its Human3.6M table: every window starts from the kinematic "
        "track, the windows are joined by a crossfade (default: windows chain through their states)",
    )
    parser.add_argument(
        "--optimize",
        default=None,
        metavar="JSON",
        help="physics settings over the budget preset, as OptimizeConfig fields in JSON, e.g. "
        '\'{"iterations": 180}\' or \'{"weights": {"joint_vel": 2}}\' (the report records them)',
    )
    parser.add_argument(
        "--ablation", action="store_true", help="also run the kinematic ablation (+S ... +SO+GT, +SO+GTC)"
    )
    parser.add_argument(
        "--save-results", action="store_true", help="also write DIR/<clip>.detections.json and DIR/<clip>.result.json"
    )


def resolve_suite(suite: str | None, noise: str | None) -> tuple[str, str | None]:
    """(--suite, --noise) -> (suite, noise preset). --noise alone keeps working (`detector` is that
    suite, any other preset the iid one); ValueError where the two disagree."""
    if suite is None:
        return ("detector" if noise == "detector" else "iid"), (noise or "default")
    if suite == "real":
        if noise is not None:
            raise ValueError("--noise is for the synthetic suites; the real suite's detections are the detector's own")
        return suite, None
    if noise is not None and noise != SUITES[suite] and (suite == "detector" or noise == "detector"):
        raise ValueError(f"--suite {suite} and --noise {noise} disagree; give one of them")
    return suite, noise or SUITES[suite]


def main(args) -> int:
    try:
        suite, args.noise = resolve_suite(getattr(args, "suite", None), args.noise)
    except ValueError as e:
        print(f"error: {e}")
        return 2
    if suite == "real":
        from . import real as bench_real

        return bench_real.main(args)
    try:
        clips = clip_names(args.clips)
    except ValueError as e:
        print(f"error: {e}")
        return 2
    if args.seeds < 1:
        print(f"error: --seeds {args.seeds}: expected 1 or more")
        return 2
    try:
        overrides = parse_overrides(args.optimize, args.budget)
    except ValueError as e:
        print(f"error: --optimize: {e}")
        return 2
    report = run_bench(
        clips,
        budget=args.budget,
        out_dir=args.out,
        workers=args.workers,
        seed=args.seed,
        seeds=args.seeds,
        layout=args.layout,
        noise=args.noise,
        max_frames=args.max_frames,
        known_ground=args.known_ground,
        save_results=args.save_results,
        on_log=print,
        independent_windows=args.independent_windows,
        optimize=overrides,
    )
    if args.ablation:
        report["ablation"] = run_ablation(
            clips, seed=args.seed, layout=args.layout, noise=args.noise, max_frames=args.max_frames, on_log=print
        )
        write_report(report, args.out)
    print((Path(args.out) / "bench.md").read_text())
    return 0 if all(c.get("error") is None for c in report["clips"]) else 1


# --- running --------------------------------------------------------------------------------------


def _default_reconstruct():
    from ..reconstruct import reconstruct

    return reconstruct


def parse_overrides(text: str | None, budget: str) -> dict:
    """`--optimize` JSON -> a dict of OptimizeConfig fields, checked against the preset now (a typo fails
    before the first clip, not after an hour of benchmark)."""
    if not text:
        return {}
    try:
        overrides = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"not JSON ({e.msg} at character {e.pos}): {text!r}") from None
    if not isinstance(overrides, dict):
        raise ValueError(f'expected a JSON object of settings, e.g. {{"iterations": 180}}; got {text!r}')
    check_overrides(overrides, budget)
    return overrides


def check_overrides(overrides: dict, budget: str) -> None:
    """ValueError unless `overrides` are OptimizeConfig fields (and weights LossWeights fields) other than the seed."""
    from ..physics.optimize import config_for_budget

    if "seed" in overrides:
        raise ValueError("the optimizer's seed is --seed (run_bench's seed)")
    try:
        config_for_budget(budget, **overrides)
    except TypeError as e:  # dataclasses.replace names the unknown field
        raise ValueError(f"{e}; the fields are those of physmotion.physics.optimize.OptimizeConfig") from None


def _with_settings(fn, overrides: dict):
    """A reconstruction function whose physics runs the budget preset with `overrides` (OptimizeConfig fields)."""
    from ..physics.optimize import config_for_budget

    def run(det, budget, workers, ground, seed):
        return fn(
            det,
            budget=budget,
            workers=workers,
            ground=ground,
            seed=seed,
            optimize=config_for_budget(budget, seed=seed, **overrides),
        )

    return run


def _finite(x):
    """JSON-safe: nan / inf -> None."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, (np.floating, np.integer)):
        return _finite(x.item())
    if isinstance(x, np.ndarray):
        return _finite(x.tolist())
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def run_clip(
    name: str,
    budget: str = "fast",
    workers: int | None = None,
    seed: int = 0,
    layout: str = "halpe26",
    noise="default",
    max_frames: int | None = None,
    known_ground: bool = False,
    reconstruct=None,
    save_dir: str | Path | None = None,
) -> dict:
    """One clip end to end. Returns {"clip", "frames", "video_s", "wall_s", "tracks": {track: metrics},
    "rollouts", "rollout_overhead", "config", "error"}; exceptions become "error" (what and where).
    save_dir: also write <clip>.detections.json and <clip>.result.json there."""
    rec = {"clip": name, "error": None, "tracks": {}}
    t0 = time.perf_counter()
    try:
        det, gt = make_clip(name, seed=seed, layout=layout, noise=noise, max_frames=max_frames)
        T = len(det["frames"])
        rec.update(frames=T, video_s=T / det["fps"])
        fn = reconstruct or _default_reconstruct()
        if save_dir is not None:
            _write_json(Path(save_dir) / f"{name}.detections.json", det)
        t1 = time.perf_counter()
        result = fn(det, budget=budget, workers=workers, ground=gt["ground"] if known_ground else None, seed=seed)
        rec["wall_s"] = time.perf_counter() - t1
        if save_dir is not None:
            _write_json(Path(save_dir) / f"{name}.result.json", result)
        camera = result.get("camera") or det["camera"]
        fps = float(result.get("fps") or det["fps"])
        for track in TRACKS:
            if track in result.get("tracks", {}):
                rec["tracks"][track] = score_track(result["tracks"][track], gt, camera, fps, result["joint_names"])
        record_run(rec, result)
        rec["gt_penetration_cm"] = float(100 * np.mean(np.maximum(0.0, -gt["lowest_point_world"][:, 1])))
    except Exception as e:  # one failing clip must not stop the benchmark
        record_error(rec, e, t0)
    add_rates(rec)
    return rec


def record_run(rec: dict, result: dict) -> None:
    """A result's resolved config, re-anchorings and timing (rollouts, overhead, steps) into a clip record."""
    rec["config"] = result.get("config")
    rec["reanchors"] = [w["reanchored"] for w in result.get("windows", []) if w.get("reanchored")]
    timing = _timing(result.get("metrics") or {})
    rec["result_timing"] = timing
    rec["rollouts"] = timing.get("rollouts")
    rec["rollout_overhead"] = timing.get("rollout_overhead")
    rec["sim_steps"] = timing.get("sim_steps")


def record_error(rec: dict, e: Exception, t0: float) -> None:
    """A failing clip's error (what and where) into its record; the benchmark goes on."""
    rec["error"] = f"{type(e).__name__}: {e}"
    rec["traceback"] = traceback.format_exc(limit=6)
    rec.setdefault("wall_s", time.perf_counter() - t0)


def add_rates(rec: dict) -> None:
    """Wall time per video second and rollouts per wall / video second, where the record has them."""
    wall, video = rec.get("wall_s"), rec.get("video_s")
    if wall is not None and video:
        rec["wall_s_per_video_s"] = wall / video
    if rec.get("rollouts") is not None and wall:
        rec["rollouts_per_wall_s"] = rec["rollouts"] / wall
        if video:
            rec["rollouts_per_video_s"] = rec["rollouts"] / video


def _timing(metrics: dict) -> dict:
    """The result's scalar timing figures (wall_s, rollouts, rollout_overhead, sim_steps, ...), found at the
    top level of result["metrics"] or in its "timing" entry."""
    out = {k: v for k, v in metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    nested = metrics.get("timing")
    if isinstance(nested, dict):
        out.update({k: v for k, v in nested.items() if isinstance(v, (int, float)) and not isinstance(v, bool)})
    return out


def run_bench(
    clips,
    budget: str = "fast",
    out_dir: str | Path = "bench-out",
    workers: int | None = None,
    seed: int = 0,
    layout: str = "halpe26",
    noise="default",
    max_frames: int | None = None,
    known_ground: bool = False,
    reconstruct=None,
    save_results: bool = False,
    on_log=None,
    seeds: int = 1,
    independent_windows: bool = False,
    optimize: dict | None = None,
) -> dict:
    """Every clip in turn (for each of `seeds` seeds from `seed`); writes out_dir/bench.json and
    bench.md after each clip; returns the report. Each clip record carries its "seed".
    reconstruct: the reconstruction function (default physmotion.reconstruct.reconstruct).
    Why seeds: the physics is chaotic (one window that re-anchors or not moves a clip by tens of mm),
    so a change is only real when it is larger than the seed-to-seed spread the report shows.
    independent_windows: the paper's protocol (OptimizeConfig.independent_windows) with the default
    reconstruction. optimize: OptimizeConfig fields over the preset (`parse_overrides`)."""
    if budget not in BUDGETS:
        raise ValueError(f"unknown budget {budget!r}; expected one of {BUDGETS}")
    overrides = dict(optimize or {})
    check_overrides(overrides, budget)
    if independent_windows:
        overrides["independent_windows"] = True
    if overrides:
        reconstruct = _with_settings(reconstruct or _default_reconstruct(), overrides)
    report = {
        "schema": "physmotion.bench/1",
        "config": {
            "clips": list(clips),
            "budget": budget,
            "workers": workers,
            "seed": seed,
            "layout": layout,
            "seeds": seeds,
            "noise": noise,
            "max_frames": max_frames,
            "known_ground": known_ground,
            "windows": "independent" if independent_windows else "chained",
            "optimize": dict(optimize or {}),
            "machine": f"{platform.machine()}, {_cores()} cores, Python {platform.python_version()}",
            "version": __version__,
        },
        "clips": [],
    }
    for s in range(seed, seed + seeds):
        tag = f" seed {s}" if seeds > 1 else ""
        for name in clips:
            if on_log:
                on_log(f"[bench] {name}{tag}: reconstructing ({budget})")
            save = (Path(out_dir) / f"seed{s}" if seeds > 1 else out_dir) if save_results else None
            rec = run_clip(
                name, budget, workers, s, layout, noise, max_frames, known_ground, reconstruct, save_dir=save
            )
            rec["seed"] = s
            report["clips"].append(rec)
            if on_log:
                on_log(
                    f"[bench] {name}{tag}: "
                    + (f"FAILED {rec['error']}" if rec["error"] else f"done in {rec['wall_s']:.1f} s")
                )
            report["summary"] = summarize(report["clips"], budget)
            write_report(report, out_dir)
    report["summary"] = summarize(report["clips"], budget)
    write_report(report, out_dir)
    return report


def _cores() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


# --- summary ---------------------------------------------------------------------------------------


def _mean(vals) -> float:
    v = [x for x in vals if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else float("nan")


def _track_means(recs: list[dict]) -> dict:
    """{track: {metric: mean over the records that succeeded}}."""
    ok = [c for c in recs if c.get("error") is None]
    return {t: {k: _mean([c["tracks"][t].get(k) for c in ok if t in c["tracks"]]) for k in METRIC_KEYS} for t in TRACKS}


def per_clip(clips: list[dict]) -> dict:
    """{clip: [its records, one per seed]}, in the order the clips first appear."""
    out: dict = {}
    for c in clips:
        out.setdefault(c["clip"], []).append(c)
    return out


def seed_spread(clips: list[dict]) -> dict:
    """{seed: {track: {metric: mean over that seed's clips}}}: how far the headline means move by seed."""
    seeds = sorted({c.get("seed", 0) for c in clips})
    return {s: _track_means([c for c in clips if c.get("seed", 0) == s]) for s in seeds}


def summarize(clips: list[dict], budget: str) -> dict:
    """Means over the clips that succeeded (with several seeds: each clip's mean over its seeds
    first), physics / kinematic ratios, speed, the issue's targets, and the means of each seed."""
    ok = [c for c in clips if c.get("error") is None]
    by_clip = [_track_means(recs) for recs in per_clip(ok).values()]
    means = {t: {k: _mean([m[t][k] for m in by_clip]) for k in METRIC_KEYS} for t in TRACKS}
    ratio = {}
    for k in METRIC_KEYS:
        a, b = means["kinematic"][k], means["physics"][k]
        ratio[k] = b / a if math.isfinite(a) and math.isfinite(b) and a != 0 else float("nan")
    video = sum(c.get("video_s", 0) for c in ok)
    wall = sum(c.get("wall_s", 0) for c in ok)
    rollouts = [c["rollouts"] for c in ok if c.get("rollouts") is not None]
    speed = {
        "video_s": video,
        "wall_s": wall,
        "wall_s_per_video_s": wall / video if video else float("nan"),
        "rollouts": int(sum(rollouts)) if rollouts else None,
        "rollouts_per_video_s": sum(rollouts) / video if rollouts and video else float("nan"),
        "rollouts_per_wall_s": sum(rollouts) / wall if rollouts and wall else float("nan"),
        "rollout_overhead": _mean([c.get("rollout_overhead") for c in ok]),
    }
    pct = lambda r: 100 * (1 - r) if math.isfinite(r) else float("nan")
    checks = {
        "foot_skate_reduction_pct": (pct(ratio["foot_skate_pct"]), ">=", TARGETS["foot_skate_reduction_pct"]),
        "vel_err_reduction_pct": (pct(ratio["vel_err_m_s"]), ">=", TARGETS["vel_err_reduction_pct"]),
        "physics_float_pct": (means["physics"]["float_pct"], "<=", TARGETS["physics_float_pct"]),
        "physics_penetration_cm": (means["physics"]["penetration_cm"], "<=", TARGETS["physics_penetration_cm"]),
        "mpjpe_g_increase_pct": (-pct(ratio["mpjpe_g_mm"]), "<=", TARGETS["mpjpe_g_increase_pct"]),
        "kinematic_mpjpe_pa_mm": (means["kinematic"]["mpjpe_pa_mm"], "<=", TARGETS["kinematic_mpjpe_pa_mm"]),
        "rollout_overhead": (speed["rollout_overhead"], "<=", TARGETS["rollout_overhead"]),
    }
    if budget in TARGETS["wall_s_per_video_s"]:
        checks["wall_s_per_video_s"] = (speed["wall_s_per_video_s"], "<=", TARGETS["wall_s_per_video_s"][budget])
    targets = {}
    for k, (value, op, limit) in checks.items():
        passed = None if not math.isfinite(value) else (value >= limit if op == ">=" else value <= limit)
        targets[k] = {"value": value, "target": f"{op} {limit}", "pass": passed}
    return {
        "clips_ok": len(ok),
        "clips_failed": len(clips) - len(ok),
        "mean": means,
        "physics_over_kinematic": ratio,
        "speed": speed,
        "targets": targets,
        "seeds": seed_spread(clips),
    }


# --- writing ---------------------------------------------------------------------------------------


def _fmt(v, nd=1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{nd}f}" if abs(v) < 1e4 else f"{v:.3g}"


_DIGITS = {"vel_err_m_s": 2, "jitter_ratio": 2}


def render_markdown(report: dict) -> str:
    """The benchmark as markdown: accuracy and plausibility per clip and track, means, ratios, speed, targets."""
    cfg = report["config"]
    lines = [
        f"# physmotion bench — budget `{cfg['budget']}`"
        + (f" with `{json.dumps(cfg['optimize'])}`" if cfg.get("optimize") else ""),
        "",
        f"Clips: {', '.join(cfg['clips'])}; layout {cfg['layout']}, noise `{cfg['noise']}`, "
        + (
            f"seeds {cfg['seed']}–{cfg['seed'] + cfg['seeds'] - 1}, "
            if cfg.get("seeds", 1) > 1
            else f"seed {cfg['seed']}, "
        )
        + f"workers {cfg['workers'] or 'all cores'}, ground {'given' if cfg['known_ground'] else 'estimated'}, "
        + f"windows {cfg.get('windows', 'chained')}"
        + (f", first {cfg['max_frames']} frames" if cfg.get("max_frames") else "")
        + f". Machine: {cfg['machine']}.",
        "",
    ]
    head = "| clip | track | " + " | ".join(METRIC_LABELS[k] for k in METRIC_KEYS) + " |"
    lines += [head, "|" + "---|" * (len(METRIC_KEYS) + 2)]
    for name, recs in per_clip(report["clips"]).items():
        ok = [c for c in recs if c.get("error") is None]
        for c in recs:
            if c.get("error"):
                label = name + (f" seed {c.get('seed')}" if len(recs) > 1 else "")
                lines.append(
                    f"| {label} | FAILED | "
                    + c["error"].replace("|", "\\|").replace("\n", " ")[:200]
                    + " |"
                    + " |" * (len(METRIC_KEYS) - 1)
                )
        if not ok:
            continue
        label = name + (f" ({len(ok)} seeds)" if len(recs) > 1 else "")
        m_all = _track_means(ok)
        for t in TRACKS:
            if any(t in c["tracks"] for c in ok):
                m = m_all[t]
                lines.append(
                    f"| {label} | {t} | " + " | ".join(_fmt(m.get(k), _DIGITS.get(k, 1)) for k in METRIC_KEYS) + " |"
                )
    s = report.get("summary")
    if s:
        for t in TRACKS:
            lines.append(
                f"| **mean** | {t} | "
                + " | ".join(_fmt(s["mean"][t][k], _DIGITS.get(k, 1)) for k in METRIC_KEYS)
                + " |"
            )
        lines.append(
            "| **physics / kinematic** | | "
            + " | ".join(_fmt(s["physics_over_kinematic"][k], 2) for k in METRIC_KEYS)
            + " |"
        )
    lines += [
        "",
        "| clip | frames | video s | wall s | wall s / video s | rollouts | rollouts / wall s | rollouts / video s "
        "| rollout overhead | mocap pen. cm | re-anchored at |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    several = len({c.get("seed", 0) for c in report["clips"]}) > 1
    for c in report["clips"]:
        label = f"{c['clip']} seed {c.get('seed')}" if several else c["clip"]
        lines.append(
            f"| {label} | {_fmt(c.get('frames'))} | {_fmt(c.get('video_s'), 2)} | {_fmt(c.get('wall_s'))} | "
            f"{_fmt(c.get('wall_s_per_video_s'))} | {_fmt(c.get('rollouts'))} | {_fmt(c.get('rollouts_per_wall_s'))} | "
            f"{_fmt(c.get('rollouts_per_video_s'))} | {_fmt(c.get('rollout_overhead'), 2)} | "
            f"{_fmt(c.get('gt_penetration_cm'), 2)} | "
            f"{', '.join(str(r['frame']) for r in c.get('reanchors') or []) or '–'} |"
        )
    if s:
        sp = s["speed"]
        lines.append(
            f"| **all** | | {_fmt(sp['video_s'], 2)} | {_fmt(sp['wall_s'])} | {_fmt(sp['wall_s_per_video_s'])} | "
            f"{_fmt(sp['rollouts'])} | {_fmt(sp['rollouts_per_wall_s'])} | {_fmt(sp['rollouts_per_video_s'])} | "
            f"{_fmt(sp['rollout_overhead'], 2)} | | {sum(len(c.get('reanchors') or []) for c in report['clips'])} |"
        )
        lines += ["", "| target | value | wanted | |", "|---|---|---|---|"]
        for k, v in s["targets"].items():
            mark = {True: "pass", False: "**FAIL**", None: "–"}[v["pass"]]
            lines.append(f"| {k} | {_fmt(v['value'], 2)} | {v['target']} | {mark} |")
    if s and len(s.get("seeds") or {}) > 1:
        keys = [
            ("kinematic", "mpjpe_g_mm"),
            ("physics", "mpjpe_g_mm"),
            ("kinematic", "vel_err_m_s"),
            ("physics", "vel_err_m_s"),
            ("kinematic", "foot_skate_pct"),
            ("physics", "foot_skate_pct"),
            ("physics", "jitter_ratio"),
        ]
        lines += [
            "",
            "Means of each seed (the spread is what a change must beat to be real):",
            "",
            "| seed | " + " | ".join(f"{t} {METRIC_LABELS[k]}" for t, k in keys) + " |",
            "|" + "---|" * (len(keys) + 1),
        ]
        rows = s["seeds"]
        for sd, m in rows.items():
            lines.append(f"| {sd} | " + " | ".join(_fmt(m[t][k], _DIGITS.get(k, 1)) for t, k in keys) + " |")
        lo_hi = [[m[t][k] for m in rows.values() if math.isfinite(m[t][k])] for t, k in keys]
        lines.append(
            "| **max − min** | "
            + " | ".join(_fmt(max(v) - min(v) if v else None, _DIGITS.get(k, 1)) for v, (t, k) in zip(lo_hi, keys))
            + " |"
        )
    ab = report.get("ablation")
    if ab:
        lines += ["", "## Kinematic ablation (paper table 2)", ""]
        if ab.get("error"):
            lines.append(f"Not run: {ab['error']}")
        else:
            keys = (
                "mpjpe_g_mm",
                "mpjpe_mm",
                "mpjpe_pa_mm",
                "err_2d_px",
                "vel_err_m_s",
                "foot_skate_pct",
                "jitter_ratio",
            )
            lines += [
                "| variant | " + " | ".join(METRIC_LABELS[k] for k in keys) + " | failed clips |",
                "|" + "---|" * (len(keys) + 2),
            ]
            for v, row in ab["variants"].items():
                lines.append(
                    f"| +{v} | "
                    + " | ".join(_fmt(row["mean"].get(k), _DIGITS.get(k, 1)) for k in keys)
                    + f" | {len(row['failed'])} |"
                )
    lines += [
        "",
        "Metrics: MPJPE-G camera coordinates, no alignment; MPJPE pelvis-aligned; MPJPE-PA per-frame Procrustes "
        "with scale; 2d px against the true projections; velocity error in camera coordinates; skate = % of planted "
        "ground-truth foot frames where the result slides > 2 cm; float / pen. = % of frames whose lowest point is "
        "> 5 cm above / below the ground truth's; pen. cm = mean depth below the track's own ground; jitter = mean "
        "joint acceleration ÷ the ground truth's. See physmotion/bench/metrics.py.",
        "",
    ]
    return "\n".join(lines)


def _write_json(path: Path, doc: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_finite(doc)))


def write_report(report: dict, out_dir: str | Path) -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(_finite(report), indent=1))
    (out / "bench.md").write_text(render_markdown(report))


# --- kinematic ablation ----------------------------------------------------------------------------


def _as_track(out) -> dict:
    """fit_kinematic's output -> {"joints_cam", "joints_world", "joint_names"}.

    Accepts a dict, or an object (a KinematicTrack) whose joints_cam / joints_world are arrays or
    methods returning (T, J, 3); joint names default to the skeleton's result_joints.
    """
    from ..body.skeleton import load_skeleton

    def get(obj, k):
        v = obj.get(k) if isinstance(obj, dict) else getattr(obj, k, None)
        return v() if callable(v) else v

    track = get(out, "track") if get(out, "track") is not None else out
    cam = get(track, "joints_cam")
    if cam is None:
        raise TypeError(
            f"fit_kinematic returned {type(out).__name__} without joints_cam; "
            "expected a dict or object carrying (T, J, 3) joints_cam (or a .track that does)"
        )
    names = get(track, "joint_names")
    if names is None:
        names = get(out, "joint_names")
    if names is None:
        names = load_skeleton().result_joints
    return {"joints_cam": cam, "joints_world": get(track, "joints_world"), "joint_names": list(names)}


def run_ablation(
    clips,
    seed: int = 0,
    layout: str = "halpe26",
    noise="default",
    max_frames: int | None = None,
    variants=ABLATION_VARIANTS,
    on_log=None,
) -> dict:
    """Kinematic-only scores of each variant (S, SO, SO+G, SO+T, SO+GT: the paper's +S ...; SO+GTC: ours) on each clip.

    Calls physmotion.kinematic.fit.fit_kinematic(detections dict, KinematicConfig(variant=v)) and
    scores its track like the benchmark's; a failing clip is listed under "failed".
    Returns {"variants": {v: {"clips": {clip: metrics}, "mean": {...}, "failed": {clip: error}}}}
    or {"error": ...} when the kinematic stage cannot be imported.
    """
    try:
        from ..kinematic.fit import KinematicConfig, fit_kinematic
    except ImportError as e:
        return {"error": f"physmotion.kinematic.fit is not available ({e})"}
    data = {name: make_clip(name, seed=seed, layout=layout, noise=noise, max_frames=max_frames) for name in clips}
    res = {}
    for v in variants:
        row = {"clips": {}, "failed": {}}
        for name, (det, gt) in data.items():
            try:
                track = _as_track(fit_kinematic(det, KinematicConfig(variant=v)))
                row["clips"][name] = score_track(track, gt, det["camera"], det["fps"], track["joint_names"])
            except Exception as e:
                row["failed"][name] = f"{type(e).__name__}: {e}"
            if on_log:
                on_log(
                    f"[ablation] {v} {name}: " + ("FAILED " + row["failed"][name] if name in row["failed"] else "done")
                )
        row["mean"] = {k: _mean([m.get(k) for m in row["clips"].values()]) for k in METRIC_KEYS}
        res[v] = row
    return {"variants": res}
