"""The physics stage's error budget (physmotion.bench.budget) on a tiny input: the three tables' structure,
and properties that must hold whatever the engine's settings."""

import json

import numpy as np
import pytest

from physmotion.bench import budget as bb


def test_budgets_are_parsed_and_cut_to_the_rollout_cap():
    fast, default, paper, custom = bb.parse_budgets("fast,default,paper,48x240", 7200)
    assert (fast.popsize, fast.iterations, fast.run_iterations, fast.cut, fast.big) == (12, 30, 30, False, False)
    assert not default.big and default.rollouts == bb.BIG_ROLLOUTS
    assert (paper.popsize, paper.iterations, paper.run_iterations, paper.cut, paper.big) == (100, 2000, 72, True, True)
    assert custom.rollouts == 48 * 150 and "cut to 48×150 (of 48×240)" in custom.name
    assert bb.parse_budgets("paper", None)[0].run_iterations == 2000
    for bad in ("huge", "1x10", "12x0", ","):
        with pytest.raises(ValueError):
            bb.parse_budgets(bad, None)


def test_optimize_overrides_are_checked_before_any_clip_runs():
    assert bb.parse_optimize('{"weights": {"reproj": 0.09}, "motor_gain": 8}') == {
        "weights": {"reproj": 0.09},
        "motor_gain": 8,
    }
    for bad in ('{"popsize": 48}', '{"seed": 1}', '{"no_such_field": 1}', "[1]", "{oops"):
        with pytest.raises(ValueError):
            bb.parse_optimize(bad)
    cfg = bb.budget_config(bb.parse_budgets("8x5", None)[0], {"motor_gain": 8}, seed=3)
    assert (cfg.popsize, cfg.iterations, cfg.seed, cfg.motor_gain) == (8, 5, 3, 8)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("budget")
    report = bb.run_budget(
        ["walk", "jump"],
        frames=16,
        budgets="8x2,8x5",
        workers=0,
        max_rollouts=None,
        big_clips=("jump",),
        on_log=lambda m: None,
    )
    bb.write_report(report, out)
    return report, out


@pytest.mark.slow
def test_the_three_tables_have_every_clip_budget_and_trajectory(run):
    report, out = run
    ctl = report["controller"]["rows"]
    assert [r["clip"] for r in ctl] == ["walk", "jump"]
    for r in ctl:
        assert set(r["at"]) == {"0.1", "0.33", "0.67", "1"}
        assert r["at"]["0.1"]["frame"] == 3 and r["at"]["0.67"] is None  # 16 frames: 0.67 s is past the clip
        assert r["joint_err_deg_first"] >= 0 and r["open_loop"]["mpjpe_g_mm"] > 0
    names = [b["name"] for b in report["config"]["budgets"]]
    assert names == ["8×2", "8×5"]
    for clip in ("walk", "jump"):
        runs = report["optimizer"]["rows"][clip]
        assert list(runs) == names
        assert [len(runs[n]["history"]) for n in names] == [3, 6]
        rows = report["objective"]["rows"][clip]
        assert list(rows) == ["kinematic", "truth", "open loop", *names]
        for row in rows.values():
            assert abs(sum(row["weighted"].values()) - row["loss"]) < 1e-9  # the split adds up to the loss
            assert row["mpjpe_g_mm"] > 0 and row["vel_err_m_s"] > 0
        # the mocap mapped to the body is nearer the mocap than the kinematic track, and the kinematic track's loss
        # has no COM or pose term: the objective's references are that track
        assert rows["truth"]["mpjpe_g_mm"] < rows["kinematic"]["mpjpe_g_mm"]
        assert rows["kinematic"]["weighted"]["com"] < 1e-6 and rows["kinematic"]["weighted"]["pose"] < 1e-6
        for check in report["checks"][clip].values():  # scored here as the optimizer scored it
            assert abs(check["rescored_minus_loss"]) < 1e-9 and abs(check["open_loop_minus_first"]) < 1e-9
    md = (out / "budget.md").read_text()
    for heading in ("## 1. The controller", "## 2. The optimizer", "## 3. The objective", "Loss history on jump"):
        assert heading in md
    assert json.loads((out / "budget.json").read_text())["optimizer"]["rows"]["walk"]["8×5"]["evaluations"] == 41


@pytest.mark.slow
def test_more_generations_never_end_with_a_higher_loss(run):
    """Same seed, same window, same popsize: the longer run samples what the shorter one did, then more."""
    report, _ = run
    for runs in report["optimizer"]["rows"].values():
        short, long = runs["8×2"]["history"], runs["8×5"]["history"]
        assert long[: len(short)] == pytest.approx(
            short, rel=1e-12
        )  # the same samples (to rounding: numpy sums differ in the last bit with memory alignment)
        slack = 1e-12 * abs(short[-1])  # the same rounding as above: equal losses may differ in the last bit
        assert long[-1] <= short[-1] + slack
        assert all(b <= a + slack for a, b in zip(long, long[1:]))
        assert runs["8×5"]["loss"] == pytest.approx(long[-1], rel=1e-12)  # the replayed best: the same to rounding


def test_the_truth_pays_less_2d_error_than_a_perturbed_truth():
    case = bb.load_case("walk", 8)
    prob = case.prob
    cfg = bb.budget_config(bb.parse_budgets("fast", None)[0], {}, seed=0)
    truth = bb.truth_on_body(prob, case.gt, range(8))
    assert truth["residual_mm"] < 15 and truth["points"] == len(prob.body.skeleton.result_joints)
    rng = np.random.default_rng(0)
    bp, bq, jq = truth["poses"]
    from physmotion.body.rotation import quat_to_rotvec, rotvec_to_quat

    jq_off = rotvec_to_quat(quat_to_rotvec(jq) + rng.normal(0, 0.05, jq.shape[:-1] + (3,)))
    perturbed = (bp + np.array([0.02, 0.0, 0.0]), bq, jq_off)
    scorer = bb.Scorer(case.rec, cfg)
    try:
        t, p = scorer(0, 8, truth["poses"]), scorer(0, 8, perturbed)
    finally:
        scorer.close()
    assert t["terms"]["reproj"] < p["terms"]["reproj"]
    assert (
        bb.score_poses(case, range(8), truth["poses"])["mpjpe_g_mm"]
        < bb.score_poses(case, range(8), perturbed)["mpjpe_g_mm"]
    )
