"""End to end on a short synthetic clip: detections -> result file that validates, replay, CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest

from physmotion.bench.synth import make_clip
from physmotion.io import schema
from physmotion.physics.optimize import config_for_budget
from physmotion.reconstruct import Reconstruction

TINY = dict(window_frames=8, overlap_frames=3, popsize=6, iterations=3)


@pytest.fixture(scope="module")
def clip():
    return make_clip("walk", max_frames=14)


@pytest.fixture(scope="module")
def run(clip):
    det, _ = clip
    rec = Reconstruction(det)
    cfg = config_for_budget("fast", **TINY)
    windows = rec.optimize(cfg, workers=0)
    return rec, cfg, windows, rec.result(cfg, windows, budget="fast")


def test_result_validates_and_has_both_tracks(run):
    rec, cfg, windows, res = run
    schema.validate("result", res)
    T = len(rec.det.keypoints)
    for track in ("kinematic", "physics"):
        jc = np.array(res["tracks"][track]["joints_cam"])
        assert jc.shape == (T, len(res["joint_names"]), 3) and np.all(np.isfinite(jc))
    phys = res["tracks"]["physics"]
    assert phys["frames"] == list(range(T))
    assert len(phys["contacts"]) == T and any(phys["contacts"][1:])
    assert all(c["normal_force"] > 0 for fc in phys["contacts"] for c in fc)
    assert len(res["windows"]) == len(windows) and all(w["evaluations"] == 1 + 3 * 6 for w in res["windows"])
    m = res["metrics"]
    assert m["timing"]["rollout_overhead"] > 0 and m["timing"]["rollouts"] == sum(
        w["evaluations"] for w in res["windows"]
    )
    assert m["physics"]["reproj_px"] >= 0
    json.dumps(res)  # plain JSON


def test_replay_of_stored_controls_reproduces_the_track_and_edits_change_it(run):
    rec, cfg, windows, res = run
    params = {w["start"]: np.array(w["params"]) for w in res["windows"]}
    again = rec.replay(cfg, params)
    assert np.allclose(again[-1].record.base_pos, windows[-1].record.base_pos, atol=1e-5)
    rec.set_scene({"ground": {"lateral_friction": 0.05}})
    slippery = rec.replay(cfg, params)
    rec.set_scene(None)
    assert not np.allclose(slippery[-1].record.base_pos, windows[-1].record.base_pos, atol=1e-3)


@pytest.mark.slow
def test_cli_reconstruct_writes_a_result_and_refuses_bad_input(clip, tmp_path):
    det, _ = clip
    src = tmp_path / "det.json"
    src.write_text(json.dumps(det))
    out = tmp_path / "result.json"
    cmd = [
        sys.executable,
        "-m",
        "physmotion",
        "reconstruct",
        str(src),
        "-o",
        str(out),
        "--budget",
        "fast",
        "--no-physics",
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "kinematic" in p.stdout and "reproj_px" in p.stdout
    schema.validate("result", json.loads(out.read_text()))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**det, "layout": "coco99"}))
    p = subprocess.run(
        [*cmd[:4], str(bad), "-o", str(tmp_path / "r2.json")], capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 2 and "layout" in p.stderr
    assert not (tmp_path / "r2.json").exists()


def test_progress_into_a_file_is_one_line_per_window_without_carriage_returns(tmp_path):
    """A log of `physmotion reconstruct` written to a file or a pipe is plain lines, one per finished window."""
    from types import SimpleNamespace

    from physmotion.reconstruct import _progress_printer

    with open(tmp_path / "log.txt", "w") as f:
        on_progress, on_window = _progress_printer(f)
        for it in range(1, 4):
            on_progress(
                {
                    "window": 0,
                    "n_windows": 2,
                    "iteration": it,
                    "iterations": 3,
                    "best_loss": 1.0 / it,
                    "evaluations": 12 * it,
                    "eta_s": 3.0,
                }
            )
        on_window(SimpleNamespace(start=0, end=16, loss_history=[1.0, 0.3], evaluations=36, wall_s=1.5))
    text = (tmp_path / "log.txt").read_text()
    assert "\r" not in text and text.count("\n") == 1 and "window frames 0-15" in text


def test_a_seed_given_beside_a_config_wins_and_the_result_records_it():
    from physmotion.bench.synth import make_clip
    from physmotion.physics.optimize import config_for_budget
    from physmotion.reconstruct import reconstruct

    det, _ = make_clip("walk", seed=0, max_frames=8)
    cfg = config_for_budget("fast", seed=3)
    assert reconstruct(det, physics=False, optimize=cfg)["config"]["optimize"]["seed"] == 3
    assert reconstruct(det, physics=False, optimize=cfg, seed=5)["config"]["optimize"]["seed"] == 5
    assert reconstruct(det, physics=False, seed=7)["config"]["optimize"]["seed"] == 7
