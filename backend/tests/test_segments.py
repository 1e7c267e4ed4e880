"""Parallel segments (physmotion.physics.segments): the plan, segments=1 unchanged, S=2 joined and replayed
into one continuous physics track with a seam report that validates, both segments' samples in
one executor call, determinism across runs, the local pool and Ray."""

import json
import threading

import numpy as np
import pytest

from physmotion.bench.synth import make_clip
from physmotion.io import schema
from physmotion.physics.executors.local import InlineExecutor, LocalExecutor
from physmotion.physics.optimize import Cancelled, config_for_budget, plan_windows, substeps_for
from physmotion.physics.segments import control_positions, join_params, optimize_segments, plan_segments
from physmotion.reconstruct import Reconstruction, add_args, print_summary

# 16 frames, windows of 6 frames sharing 2: 4 windows; S = 2 shares window 2 (frames 8-13, kept 9-12)
TINY = dict(window_frames=6, overlap_frames=2, popsize=6, iterations=3)


def test_plan_cuts_the_whole_plan_into_overlapping_runs():
    cfg = config_for_budget("fast").at_fps(30.0)
    windows, segs = plan_segments(133, cfg, 4)
    assert windows == plan_windows(133, cfg)
    assert segs[0].windows[0] == 0 and segs[-1].windows[-1] == len(windows) - 1
    for a, b in zip(segs, segs[1:]):
        assert a.shared == [b.windows[0]] == [a.windows[-1]]  # one shared window
        assert b.start == windows[b.windows[0]][0] and a.end == windows[a.shared[-1]][2]
    assert max(len(s.windows) for s in segs) - min(len(s.windows) for s in segs) <= 1
    _, one = plan_segments(133, cfg, 1)
    assert len(one) == 1 and one[0].windows == list(range(len(windows))) and not one[0].shared
    with pytest.raises(ValueError, match="need at least 6 windows"):
        plan_segments(38, cfg, 3)  # 4 windows


@pytest.fixture(scope="module")
def rec():
    det, _ = make_clip("walk", max_frames=16)
    return Reconstruction(det)


@pytest.fixture(scope="module")
def cfg():
    # one CMA-ES run per window (no retry of a lost window, OptimizeConfig.reanchor_retry): the evaluation
    # counts below are exact
    return config_for_budget("fast", **TINY, reanchor_retry=False, root_assist=0.0)  # the seams of pure physics


@pytest.fixture(scope="module")
def two(rec, cfg):
    """S = 2 through Reconstruction, and the unsegmented run, on the same clip."""
    w1 = rec.optimize(cfg, workers=0)
    r1 = rec.result(cfg, w1, budget="fast")
    w2 = rec.optimize(cfg, workers=0, segments=2)
    r2 = rec.result(cfg, w2, budget="fast")
    return w1, r1, w2, r2


def _no_timing(res: dict) -> str:
    res = json.loads(json.dumps(res))
    res["metrics"].pop("timing")
    for w in res["windows"]:
        w.pop("wall_s")
    return json.dumps(res, sort_keys=True)


def test_one_segment_is_todays_result(rec, cfg, two):
    w1, r1, _, _ = two
    again = rec.optimize(cfg, workers=0, segments=1)
    r = rec.result(cfg, again, budget="fast")
    assert "segments" not in r and "segments" not in r["config"]
    assert _no_timing(r) == _no_timing(r1)


def test_two_segments_give_one_continuous_replayed_track_with_a_seam_report(rec, cfg, two):
    w1, r1, w2, r2 = two
    schema.validate("result", r2)
    T = len(rec.det.keypoints)
    seg = r2["segments"]
    assert seg["count"] == 2 and r2["config"]["segments"] == 2
    assert [(g["start"], g["end"]) for g in seg["ranges"]] == [(0, 12), (8, 15)]
    assert len(seg["seams"]) == 1
    seam = seg["seams"][0]
    assert seam["frame"] == 12 and seam["shared_frames"] == [8, 12]
    for key in ("jump", "stitched_jump", "start_jump"):
        j = seam[key]
        assert set(j) == {"root_pos_m", "root_orient_deg", "joint_rms_deg", "com_vel_mps"}
        assert all(np.isfinite(v) and v >= 0 for v in j.values())
    assert seam["start_jump"]["root_pos_m"] > 0  # a kinematic restart is not where the physics got to
    assert isinstance(seam["replay_reanchored"], bool) and set(seg["reanchored"]) == {"replay", "segments"}
    assert seg["loss"]["replay"] > 0 and len(seg["loss"]["per_window"]) == len(plan_windows(T, cfg.at_fps(30.0)))
    assert set(seg["metrics"]) == {"segments", "replay"}
    # the physics track: full length, and it IS the continuous replay of the joined controls
    phys = r2["tracks"]["physics"]
    assert phys["frames"] == list(range(T))
    assert np.array(phys["joints_cam"]).shape == (T, len(r2["joint_names"]), 3)
    params = {w["start"]: np.array(w["params"]) for w in r2["windows"]}
    again = rec.replay(cfg, params)
    assert np.allclose(again[-1].record.base_pos, w2[-1].record.base_pos, atol=1e-5)
    assert np.allclose(np.array(phys["root_pos_world"])[-1], w2[-1].record.base_pos[-1], atol=1e-4)
    # every rollout of both segments is counted; the shared window was optimized twice
    evals = 1 + TINY["popsize"] * TINY["iterations"]
    assert [w["evaluations"] for w in r2["windows"]] == [evals, evals, 2 * evals, evals]
    assert r2["metrics"]["timing"]["rollouts"] == 5 * evals
    # segment 0 is exactly the unsegmented run over its windows (same seeds, same start)
    assert [w.loss_history for w in w2[:2]] == [w.loss_history for w in w1[:2]]
    assert np.array_equal(w2[0].record.base_pos, w1[0].record.base_pos)


def test_the_crossfade_goes_from_the_earlier_to_the_later_segment(rec, cfg, inline_run):
    prob, run = rec.prob, inline_run
    windows, segs = plan_segments(prob.T, cfg, 2)
    params = join_params(prob, cfg, windows, segs, run.runs)
    a, b = run.runs[0][-1].x, run.runs[1][0].x  # window 2 (frames 8-13), by each segment
    D = len(a) // (len(control_positions(cfg, prob.fps, windows[2])) - 1)  # chained: two control points fixed
    # the later segment started there from the kinematic state: its second control point free, and 6 start-velocity
    # values more; the joined controls keep the control points the chained replay searches
    assert cfg.seam_rate and len(b) == len(a) + D + 6
    b = b[D : D + len(a)]
    assert not np.allclose(a, b)
    pos = control_positions(cfg, prob.fps, windows[2])[1:]  # frames of the control points a chained window searches
    assert pos[0] > 8 and pos[-1] >= 12
    w = np.clip((pos - 8) / (12 - 8), 0, 1)  # 0 at the later segment's first frame, 1 at the seam
    xa, xb = a.reshape(len(pos), -1), b.reshape(len(pos), -1)
    assert np.allclose(params[8], ((1 - w)[:, None] * xa + w[:, None] * xb).ravel())
    assert 0 < w[0] < 1 and w[-1] == 1
    assert np.array_equal(params[0], run.runs[0][0].x) and np.array_equal(params[12], run.runs[1][1].x)


class Spy:
    """An InlineExecutor that records its batched calls."""

    def __init__(self, ex):
        self.ex, self.n_workers, self.calls = ex, ex.n_workers, []

    def __getattr__(self, name):
        return getattr(self.ex, name)

    def evaluate_many(self, items):
        self.calls.append([(k, len(X)) for k, X in items])
        return self.ex.evaluate_many(items)


def test_both_segments_samples_go_out_in_one_executor_call(rec, cfg):
    with InlineExecutor(rec.body, rec.scene, rec.dt_s(cfg)) as ex:
        spy = Spy(ex)
        run = optimize_segments(rec.prob, spy, cfg, 2)
    both = [c for c in spy.calls if {k[0] for k, _ in c} == {0, 1}]
    # every generation of the two segments' first windows, and of their second, goes out together
    assert len(both) == 2 * (1 + TINY["iterations"])
    assert all(sum(n for _, n in c) == 2 * TINY["popsize"] for c in both if all(n > 1 for _, n in c))
    assert len(spy.calls) == run.stats["batches"] == 3 * (1 + TINY["iterations"])  # segment 0 has a third window


def _same(a, b):
    assert [[w.loss_history for w in r] for r in a.runs] == [[w.loss_history for w in r] for r in b.runs]
    assert [w.loss_history for w in a.windows] == [w.loss_history for w in b.windows]
    assert np.array_equal(a.windows[-1].record.base_pos, b.windows[-1].record.base_pos)
    assert a.report["seams"] == b.report["seams"]


@pytest.fixture(scope="module")
def inline_run(rec, cfg):
    with InlineExecutor(rec.body, rec.scene, rec.dt_s(cfg)) as ex:
        return optimize_segments(rec.prob, ex, cfg, 2)


@pytest.fixture(scope="module")
def pool_run(rec, cfg):
    with LocalExecutor(rec.body, rec.scene, rec.dt_s(cfg), n_workers=2) as ex:
        return optimize_segments(rec.prob, ex, cfg, 2)


@pytest.mark.slow
def test_same_seed_same_segments(rec, cfg, inline_run, pool_run):
    with InlineExecutor(rec.body, rec.scene, rec.dt_s(cfg)) as ex:
        _same(inline_run, optimize_segments(rec.prob, ex, cfg, 2))
    with LocalExecutor(rec.body, rec.scene, rec.dt_s(cfg), n_workers=2) as ex:
        _same(pool_run, optimize_segments(rec.prob, ex, cfg, 2))
    # in-process rollouts and the pool's agree to the last bit or two, as for one segment (a
    # rollout's loss can differ in its last bit with the rollouts that ran before it in a process)
    a, b = np.array(inline_run.windows[-1].record.base_pos), np.array(pool_run.windows[-1].record.base_pos)
    assert np.allclose(a, b, atol=1e-9)


@pytest.mark.slow
def test_ray_equals_the_local_pool(rec, cfg, pool_run, monkeypatch):
    import ray

    from physmotion.physics.executors.cluster import RayExecutor

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert not ray.is_initialized()
    with RayExecutor(rec.body, rec.scene, rec.dt_s(cfg), n_workers=2) as ex:
        _same(pool_run, optimize_segments(rec.prob, ex, cfg, 2))
    assert not ray.is_initialized()


def test_cancel_stops_every_segment(rec, cfg):
    cancel = threading.Event()
    seen = []

    def on_window(w):
        seen.append(w.start)
        cancel.set()

    with InlineExecutor(rec.body, rec.scene, rec.dt_s(cfg)) as ex:
        with pytest.raises(Cancelled):
            optimize_segments(rec.prob, ex, cfg, 2, on_window=on_window, cancel=cancel)
    assert sorted(seen) == [0, 8]  # both first windows finished in the same round, nothing after


def test_cli_flag_reaches_the_reconstruction_and_the_summary_prints_the_seam(two, monkeypatch, tmp_path, capsys):
    import argparse

    from physmotion import reconstruct as rc

    _, _, _, r2 = two
    p = argparse.ArgumentParser()
    add_args(p)
    src = tmp_path / "det.json"
    src.write_text(json.dumps(make_clip("walk", max_frames=4)[0]))
    args = p.parse_args([str(src), "-o", str(tmp_path / "r.json"), "--segments", "2", "--budget", "fast"])
    got = {}

    def fake(detections, **kw):
        got.update(kw)
        return r2

    monkeypatch.setattr(rc, "reconstruct", fake)
    assert rc.main(args) == 0
    assert got["segments"] == 2
    assert "seam at frame 12" in capsys.readouterr().out
    print_summary(r2, "x")
    with pytest.raises(ValueError, match="segments"):
        Reconstruction.optimize(object.__new__(Reconstruction), config_for_budget("fast"), segments=2, frames=(0, 5))
    assert substeps_for(30.0, 100.0) == 3
