"""The benchmark runner, with a stand-in reconstruction (the real one is tested with its stage)."""

import json
import sys
import types

import numpy as np
import pytest

from physmotion.bench import suite as bench
from physmotion.bench.synth import make_clip
from physmotion.cli import build_parser
from physmotion.io.schema import validate


def fake_reconstruct(detections, budget="fast", workers=None, ground=None, scene=None, seed=0, on_progress=None):
    """Truth plus noise (kinematic) / a small offset (physics), in the result format."""
    name = detections["source"]["synthetic"]
    if name == "run":
        raise RuntimeError("simulation diverged in window 2 (stand-in failure)")
    T = len(detections["frames"])
    _, gt = make_clip(name, noise="none", max_frames=T)
    rng = np.random.default_rng(seed)
    jitter = rng.normal(0.0, 0.02, gt["joints_cam"].shape)
    tracks = {
        "kinematic": {
            "joints_cam": (gt["joints_cam"] + jitter).tolist(),
            "joints_world": (gt["joints_world"] + jitter).tolist(),
        },
        "physics": {"joints_cam": (gt["joints_cam"] + 0.01).tolist(), "joints_world": gt["joints_world"].tolist()},
    }
    return {
        "schema": "physmotion.result/1",
        "fps": detections["fps"],
        "image_size": detections["image_size"],
        "camera": detections["camera"],
        "ground": gt["ground"],
        "joint_names": gt["joint_names"],
        "tracks": tracks,
        "body": {},
        "scene": {},
        "windows": [],
        "metrics": {
            "kinematic": {},
            "timing": {"wall_s": 0.1, "rollouts": 1200, "rollout_overhead": 1.12, "sim_steps": 40000},
        },
    }


def test_stand_in_matches_the_result_schema():
    det, _ = make_clip("walk", max_frames=4)
    validate("result", fake_reconstruct(det))


def test_bench_writes_json_and_markdown_and_survives_a_failing_clip(tmp_path):
    report = bench.run_bench(
        ["walk", "run", "jump"],
        budget="fast",
        out_dir=tmp_path,
        max_frames=6,
        reconstruct=fake_reconstruct,
        save_results=True,
    )
    assert (tmp_path / "walk.result.json").exists() and (tmp_path / "run.detections.json").exists()
    data = json.loads((tmp_path / "bench.json").read_text())
    md = (tmp_path / "bench.md").read_text()
    assert [c["clip"] for c in data["clips"]] == ["walk", "run", "jump"]
    run = data["clips"][1]
    assert "diverged" in run["error"] and run["tracks"] == {}
    assert "| run | FAILED | RuntimeError: simulation diverged" in md
    walk = report["clips"][0]
    assert walk["error"] is None and walk["frames"] == 6 and walk["rollouts"] == 1200
    assert walk["rollouts_per_video_s"] == pytest.approx(1200 / 0.2)
    phys, kin = walk["tracks"]["physics"], walk["tracks"]["kinematic"]
    assert phys["mpjpe_pa_mm"] == pytest.approx(0.0, abs=1e-6) and phys["mpjpe_g_mm"] == pytest.approx(
        1000 * np.sqrt(3) * 0.01
    )
    assert kin["jitter_ratio"] > phys["jitter_ratio"]
    s = data["summary"]
    assert s["clips_ok"] == 2 and s["clips_failed"] == 1
    assert s["physics_over_kinematic"]["vel_err_m_s"] < 0.1
    assert s["targets"]["rollout_overhead"]["pass"] is True
    assert "| **physics / kinematic** |" in md and "rollout overhead" in md and "| walk | physics |" in md


def test_ablation_calls_the_kinematic_stage_per_variant(monkeypatch, tmp_path):
    seen = []

    class KinematicConfig:
        def __init__(self, variant="SO+GT"):
            self.variant = variant

    def fit_kinematic(det, cfg=None, ground=None):
        seen.append(cfg.variant)
        if cfg.variant == "SO+T":
            raise ValueError("stand-in failure")
        _, gt = make_clip("walk", noise="none", max_frames=len(det["frames"]))
        return {"joints_cam": gt["joints_cam"], "joints_world": gt["joints_world"], "joint_names": gt["joint_names"]}

    fake = types.ModuleType("physmotion.kinematic.fit")
    fake.KinematicConfig, fake.fit_kinematic = KinematicConfig, fit_kinematic
    monkeypatch.setitem(sys.modules, "physmotion.kinematic.fit", fake)
    ab = bench.run_ablation(["walk"], max_frames=4)
    assert seen == list(bench.ABLATION_VARIANTS)
    assert ab["variants"]["SO+GT"]["mean"]["mpjpe_g_mm"] == pytest.approx(0.0, abs=1e-9)
    assert "stand-in failure" in ab["variants"]["SO+T"]["failed"]["walk"]
    md = bench.render_markdown(
        {
            "config": {
                "clips": ["walk"],
                "budget": "fast",
                "layout": "halpe26",
                "noise": "default",
                "seed": 0,
                "workers": None,
                "known_ground": False,
                "machine": "test",
            },
            "clips": [],
            "ablation": ab,
        }
    )
    assert "| +SO+GT |" in md and "| +S |" in md


def test_cli_options():
    args = build_parser("bench").parse_args(
        ["bench", "--clips", "walk,run", "--budget", "default", "--out", "x", "--workers", "2", "--ablation"]
    )
    assert args.clips == "walk,run" and args.budget == "default" and args.workers == 2 and args.ablation
    assert bench.main(build_parser("bench").parse_args(["bench", "--clips", "moonwalk"])) == 2


def test_several_seeds_give_means_over_seeds_and_their_spread(tmp_path):
    report = bench.run_bench(
        ["walk", "jump"], budget="fast", out_dir=tmp_path, max_frames=6, reconstruct=fake_reconstruct, seed=3, seeds=2
    )
    assert [(c["clip"], c["seed"]) for c in report["clips"]] == [("walk", 3), ("jump", 3), ("walk", 4), ("jump", 4)]
    s = report["summary"]
    assert set(s["seeds"]) == {3, 4}
    # the stand-in's kinematic jitter depends on the seed, so the per-seed means differ
    k3, k4 = s["seeds"][3]["kinematic"]["mpjpe_g_mm"], s["seeds"][4]["kinematic"]["mpjpe_g_mm"]
    assert k3 != k4 and s["mean"]["kinematic"]["mpjpe_g_mm"] == pytest.approx((k3 + k4) / 2)
    md = (tmp_path / "bench.md").read_text()
    assert "seeds 3–4" in md and "| walk (2 seeds) | physics |" in md and "| walk seed 4 |" in md
    assert "Means of each seed" in md and "| **max − min** |" in md
    assert bench.main(build_parser("bench").parse_args(["bench", "--clips", "walk", "--seeds", "0"])) == 2


def test_optimize_settings_reach_the_reconstruction_and_the_report(tmp_path):
    from physmotion.physics.losses import LossWeights
    from physmotion.physics.optimize import BUDGETS

    seen = []

    def recording(det, optimize=None, **kw):
        seen.append(optimize)
        return fake_reconstruct(det, **kw)

    bench.run_bench(
        ["walk"],
        budget="default",
        out_dir=tmp_path,
        max_frames=6,
        reconstruct=recording,
        optimize={"iterations": 7, "weights": {"joint_vel": 2}},
        seed=5,
    )
    cfg = seen[0]
    assert cfg.iterations == 7 and cfg.popsize == BUDGETS["default"]["popsize"] and cfg.seed == 5
    assert cfg.weights.joint_vel == 2 and cfg.weights.com == LossWeights().com  # the rest of the weights stay
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["config"]["optimize"] == {"iterations": 7, "weights": {"joint_vel": 2}}
    assert '# physmotion bench — budget `default` with `{"iterations": 7' in (tmp_path / "bench.md").read_text()
    bench.run_bench(
        ["walk"],
        budget="fast",
        out_dir=tmp_path,
        max_frames=6,
        reconstruct=recording,
        optimize={"iterations": 7},
        independent_windows=True,
    )
    assert seen[1].independent_windows and seen[1].iterations == 7 and not seen[0].independent_windows


@pytest.mark.parametrize(
    "text, says",
    [
        ('{"iterations": ', "not JSON"),
        ("[1]", "JSON object"),
        ('{"itterations": 5}', "itterations"),
        ('{"seed": 3}', "--seed"),
        ('{"weights": {"happiness": 1}}', "happiness"),
    ],
)
def test_bad_optimize_settings_fail_before_the_first_clip(text, says):
    with pytest.raises(ValueError, match=says):
        bench.parse_overrides(text, "fast")
    assert bench.main(build_parser("bench").parse_args(["bench", "--clips", "walk", "--optimize", text])) == 2
    if text.startswith("{") and text.endswith("}"):  # the Python API checks the same before the first clip
        with pytest.raises(ValueError, match=says):
            bench.run_bench(["walk"], optimize=json.loads(text), reconstruct=fake_reconstruct)
