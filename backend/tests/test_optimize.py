"""Trajectory optimization: splines, windows, CMA-ES lowering the loss, determinism, cancel."""

import threading
from dataclasses import replace

import numpy as np
import pytest

from physmotion.body.model import build_body
from physmotion.body.rotation import rotvec_to_matrix
from physmotion.physics.executors.local import InlineExecutor, LocalExecutor
from physmotion.physics.losses import project
from physmotion.physics.optimize import (
    Cancelled,
    PhysicsProblem,
    config_for_budget,
    initial_state,
    optimize_windows,
    plan_windows,
    spline_basis,
    substeps_for,
    window_context,
)
from physmotion.physics.sim import Sim


def test_spline_basis_is_a_partition_of_unity_and_reproduces_lines():
    B = spline_basis(45, 16, 4.0)
    assert B.shape == (45, 7)
    assert np.allclose(B.sum(1), 1.0)
    assert np.all(B >= 0)
    # clamped cubic B-splines reproduce a linear function exactly from Greville-placed control points
    knots = np.concatenate([[0] * 3, np.linspace(0, 45, 5), [45] * 3])
    greville = np.array([knots[i + 1 : i + 4].mean() for i in range(7)])
    t = np.arange(1, 46, dtype=float)
    t[-1] -= 1e-9
    assert np.allclose(B @ (2 * greville + 1), 2 * t + 1, atol=1e-6)


def test_windows_cover_every_frame_once():
    cfg = config_for_budget("fast", window_frames=10, overlap_frames=4)
    wins = plan_windows(47, cfg)
    kept = [f for s, e, k in wins for f in range(s + 1, k + 1)]
    assert kept == list(range(1, 47))
    assert all(e - s <= 10 for s, e, k in wins)
    assert all(w2[0] == w1[2] for w1, w2 in zip(wins, wins[1:]))  # each starts where the last kept part ends
    with pytest.raises(ValueError, match="overlap"):
        plan_windows(20, config_for_budget("fast", window_frames=8, overlap_frames=8))


def standing_problem(T=12, fps=30.0, fly_vx=None):
    """A standing body waving an arm, seen by a camera 4 m in front; detections are exact. With
    `fly_vx`: lifted 2 m and thrown, the track flies ballistic at fly_vx m/s."""
    body = build_body(height_m=1.75)
    sk = body.skeleton
    sim = Sim(body)
    y0 = -sim.lowest_point_rest()
    sim.close()
    t = np.arange(T) / fps
    root_pos = np.stack([0 * t, y0 + 0 * t, 0 * t], 1)
    if fly_vx is not None:
        root_pos += np.stack([fly_vx * t, 2.0 - 0.5 * 9.81 * t**2, 0 * t], 1)
    root_R = np.tile(np.eye(3), (T, 1, 1))
    jr = np.zeros((T, sk.n_joints, 3))
    jr[:, sk.joint_names.index("l_shoulder"), 2] = 0.6 * np.sin(2 * np.pi * t)
    T_cam_world = np.eye(4)
    T_cam_world[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T_cam_world[:3, 3] = -T_cam_world[:3, :3] @ np.array([0, 1.0, 4.0])
    cam = {"fx": 1000.0, "fy": 1000.0, "cx": 640.0, "cy": 360.0}
    R, p = sk.fk(body.shape, root_pos, root_R, rotvec_to_matrix(jr))
    _, pt = sk.layout_map("coco17")
    xy = project(sk.points(body.shape, R, p)[:, pt], T_cam_world, cam)
    return PhysicsProblem(body, fps, cam, T_cam_world, root_pos, root_R, jr, xy, np.ones(xy.shape[:2]), pt)


def _run(prob, cfg, executor=None, **kw):
    dt = 1.0 / (prob.fps * substeps_for(prob.fps, cfg.sim_hz))
    ex = executor or InlineExecutor(prob.body, None, dt)
    try:
        return optimize_windows(prob, ex, cfg, **kw)
    finally:
        ex.close()


TINY = dict(window_frames=8, overlap_frames=3, popsize=6, iterations=4, sigma0=0.05, knot_every_frames=4.0)


def test_cma_lowers_the_loss_of_a_perturbed_window():
    prob = standing_problem(T=9)
    # start far from the kinematic targets: CMA-ES must find its way back (the spline alone)
    cfg = config_for_budget(
        "fast", **{**TINY, "iterations": 20, "popsize": 8}, start_velocity_sigma=(), root_assist=0.0
    )
    n_dofs = sum(len(d.split(":")[1]) for d in cfg.opt_dofs)
    res = _run(prob, cfg, warm={0: np.full((spline_basis(24, 8, 4.0).shape[1] - 1) * n_dofs, 0.15)})
    h = res[0].loss_history
    assert h[-1] < 0.9 * h[0]
    assert res[0].evaluations == 1 + 20 * 8


@pytest.mark.slow
def test_the_start_velocity_is_searched_where_only_it_can_fix_the_motion():
    """In flight no joint target changes the COM's path: only the start velocity can (without the root assist,
    whose force would). The body starts at rest while the kinematic track flies at 1 m/s; with the start
    velocity searched CMA-ES finds it."""
    prob = standing_problem(T=8, fly_vx=1.0)
    s0 = initial_state(prob, 0)
    s0.base_lin_vel[:] = 0.0
    cfg = config_for_budget("fast", **{**TINY, "iterations": 25, "popsize": 8}, opt_dofs=("spine:x",), root_assist=0.0)
    off = _run(prob, replace(cfg, start_velocity_sigma=()), start_state=s0)[0]
    on = _run(prob, cfg, start_state=s0)[0]
    assert len(on.x) == len(off.x) + 6
    assert on.record.loss < 0.5 * off.record.loss
    vx_end = [w.record.states[-1].base_lin_vel[0] for w in (on, off)]  # the root's forward velocity at the end
    assert abs(vx_end[0] - 1.0) < 0.1 and abs(vx_end[1]) < 0.1
    assert off.start_velocity is None and abs(on.start_velocity[0][0] - 1.0) < 0.1  # reported with the window


def test_a_planted_start_turns_the_velocity_change_into_a_rotation_about_the_foot():
    """Standing on both feet, the searched start velocity is a rigid rotation about the planted sole points:
    the pivot does not move, and the COM gets the asked change less its part along the pivot-COM line."""
    from physmotion.physics.optimize import window_context

    prob = standing_problem(T=9)
    cfg = config_for_budget("fast", **TINY)
    ctx = window_context(
        prob, cfg, 0, 0, 8, initial_state(prob, 0), np.stack([prob.joints[0]] * 2), kinematic_start=True
    )
    assert ctx.start_pivot is not None and ctx.start_pivot[1] < 0.1  # on the floor
    x = np.zeros(ctx.n_params)
    x[ctx.n_spline : ctx.n_spline + 3] = np.array([0.5, 0.2, 0.0]) / ctx.start_velocity_scale[0]
    lin, ang = ctx.start_velocity(x)
    assert np.allclose(lin + np.cross(ang, ctx.start_pivot - ctx.start_base_com), 0, atol=1e-9)  # the pivot stays
    r = ctx.com_prev - ctx.start_pivot
    want = np.array([0.5, 0.2, 0.0]) - (np.array([0.5, 0.2, 0.0]) @ r) / (r @ r) * r
    assert np.allclose(lin + np.cross(ang, ctx.com_prev - ctx.start_base_com), want, atol=1e-9)
    free = window_context(
        prob,
        replace(cfg, start_velocity_pivot=False),
        0,
        0,
        8,
        initial_state(prob, 0),
        np.stack([prob.joints[0]] * 2),
        kinematic_start=True,
    )
    assert np.allclose(free.start_velocity(x)[0], [0.5, 0.2, 0.0]) and not np.any(free.start_velocity(x)[1])


def test_stored_controls_fit_a_window_that_now_starts_from_another_kind_of_state():
    """A replay after an edit may re-anchor elsewhere: its windows gain or lose the 6 start-velocity values."""
    from physmotion.physics.optimize import window_context

    prob = standing_problem(T=9)
    cfg = config_for_budget("fast", **TINY)
    s0 = initial_state(prob, 0)
    kin = window_context(prob, cfg, 0, 0, 8, s0, np.stack([prob.joints[0]] * 2), kinematic_start=True)
    sim = window_context(prob, cfg, 0, 0, 8, s0, np.stack([prob.joints[0]] * 2))
    assert kin.n_params == sim.n_params + 6 == kin.n_spline + 6
    x = np.arange(kin.n_params, dtype=float)
    assert np.array_equal(sim.fit_params(x), x[: sim.n_params])
    assert np.array_equal(kin.fit_params(x[: sim.n_params]), np.concatenate([x[: sim.n_params], np.zeros(6)]))
    assert np.array_equal(kin.fit_params(x), x)
    with pytest.raises(ValueError, match="re-optimize"):
        kin.fit_params(x[:5])


@pytest.mark.parametrize("controller", ["aia", "track"])
@pytest.mark.slow
def test_same_seed_same_result_and_workers_do_not_change_it(controller):
    prob = standing_problem(T=12)
    cfg = config_for_budget("fast", controller=controller, **TINY)
    a = _run(prob, cfg)
    b = _run(prob, cfg)
    assert [w.loss_history for w in a] == [w.loss_history for w in b]
    dt = 1.0 / (prob.fps * substeps_for(prob.fps, cfg.sim_hz))
    c = _run(prob, cfg, executor=LocalExecutor(prob.body, None, dt, n_workers=2))
    assert [w.loss_history for w in a] == [w.loss_history for w in c]
    assert np.array_equal(a[-1].record.base_pos, c[-1].record.base_pos)


def test_windows_stream_out_and_cancel_stops_within_one_generation():
    prob = standing_problem(T=20)
    cfg = config_for_budget("fast", **TINY)
    cancel = threading.Event()
    seen, progress = [], []

    def on_window(w):
        seen.append((w.start, w.keep_end))
        cancel.set()  # cancel as soon as the first window is handed over

    with pytest.raises(Cancelled):
        _run(prob, cfg, on_window=on_window, cancel=cancel, on_progress=progress.append)
    assert seen == [(0, 5)]
    # the next window did not get past its first generation check
    assert all(p["window"] == 0 for p in progress)
    assert progress[-1]["iteration"] == cfg.iterations and progress[-1]["evaluations"] > 0


def test_initial_state_snaps_a_nearly_grounded_pose_onto_the_floor():
    prob = standing_problem(T=6)
    prob.root_pos[:, 1] += 0.04  # floating 4 cm
    s = initial_state(prob, 0)
    assert s.base_pos[1] == pytest.approx(prob.root_pos[0, 1] - 0.04 + 0.002, abs=1e-6)


def test_resuming_after_a_finished_window_gives_the_uninterrupted_result():
    from physmotion.physics.optimize import Handover

    prob = standing_problem(T=20)
    cfg = config_for_budget("fast", **TINY)
    full = _run(prob, cfg)
    assert len(full) >= 3
    stored = Handover.from_dict(full[0].handover.to_dict())  # as a server would store it
    rest = _run(prob, cfg, after=stored)
    assert [w.start for w in rest] == [w.start for w in full[1:]]
    assert [w.loss_history for w in rest] == [w.loss_history for w in full[1:]]
    assert np.array_equal(rest[-1].record.base_pos, full[-1].record.base_pos)
    # a re-anchored handover carries the lost window's tail, so the resumed window is crossfaded too
    cfg = replace(cfg, independent_windows=True)
    full = _run(prob, cfg)
    rest = _run(prob, cfg, after=Handover.from_dict(full[0].handover.to_dict()))
    assert np.array_equal(rest[0].record.base_pos, full[1].record.base_pos)


def test_a_body_flung_away_is_a_clear_error_not_a_result():
    from physmotion.physics.sim import SimulationDiverged

    prob = standing_problem(T=9)
    cfg = config_for_budget("fast", **TINY)
    s = initial_state(prob, 0)
    s.base_lin_vel = np.array([0.0, 60.0, 0.0])  # launched 60 m/s upwards: leaves the reference at once
    with pytest.raises(SimulationDiverged, match="frames 0-7"):
        _run(prob, cfg, start_state=s)


def test_reanchoring_starts_a_lost_body_again_from_the_kinematic_state():
    """A body that has lost track (here: the handed-over state moved 1 m away) is put back on the
    kinematic track for the next window, and the jump is reported; one still on track is left alone."""
    from dataclasses import replace

    from physmotion.physics.optimize import Handover, _reanchor, _state_joints

    prob = standing_problem(T=12)
    cfg = config_for_budget("fast", reanchor_com_m=0.3)
    on = initial_state(prob, 5)
    h = Handover(0, on, np.stack([_state_joints(prob, on)] * 2), None)
    assert _reanchor(prob, cfg, h, 5) is h
    lost = replace(on, base_pos=on.base_pos + np.array([1.0, 0.0, 0.0]))
    h2 = _reanchor(prob, cfg, Handover(0, lost, h.joints_prev, None), 5)
    assert h2.reanchored["frame"] == 5 and abs(h2.reanchored["com_m"] - 1.0) < 1e-6
    assert np.allclose(h2.state.base_pos, initial_state(prob, 5).base_pos)


@pytest.mark.slow
def test_a_window_lost_after_a_chained_start_is_optimized_again_from_the_kinematic_state_at_its_start():
    """reanchor_retry: the jump moves from where the lost window ended to where it began (the body was
    still close there), the window before hands over again, and a replay of the stored controls runs
    the same way. The bound is set between the first two windows' errors of a run that never re-anchors."""
    from physmotion.physics.executors.local import InlineExecutor
    from physmotion.physics.optimize import replay_windows, tracking_error

    prob = standing_problem(T=20)
    free = _run(prob, config_for_budget("fast", **TINY, reanchor_com_m=10.0, root_assist=0.0))
    err = [tracking_error(prob, w.handover.state, w.keep_end)[0] for w in free]
    assert err[1] > err[0], f"the test needs the second window to drift further than the first: {err}"
    cfg = config_for_budget(
        "fast", **TINY, reanchor_com_m=(err[0] + err[1]) / 2, reanchor_root_deg=90.0, root_assist=0.0
    )
    seen = []
    res = _run(prob, cfg, on_window=lambda w: seen.append((w.start, w.handover)))
    first, second = res[0], res[1]
    assert first.handover.reanchored["frame"] == second.start == first.keep_end
    assert abs(first.handover.reanchored["com_m"] - err[0]) < 1e-3  # the jump is the first window's small error
    assert second.restart is first.handover and second.start_velocity is not None  # started as a kinematic window
    end = second.record.states[second.keep_end - second.start - 1]  # the retry was kept: it ended on track
    assert tracking_error(prob, end, second.keep_end)[0] < cfg.reanchor_com_m
    assert [(f, h.reanchored) for f, h in seen[:3]] == [(0, None), (0, first.handover.reanchored), (5, None)]
    # a job resumed after window 0's first handover retries the same way (the handover keeps what it fades from)
    rest = _run(prob, cfg, after=seen[0][1])
    assert rest[0].restart.reanchored == first.handover.reanchored
    assert np.array_equal(rest[0].record.base_pos, second.record.base_pos)
    assert second.evaluations == 2 * (1 + TINY["iterations"] * TINY["popsize"])  # both tries counted
    off = _run(prob, replace(cfg, reanchor_retry=False))
    assert off[0].handover.reanchored is None and off[1].handover.reanchored["frame"] == off[1].keep_end
    dt = 1.0 / (prob.fps * substeps_for(prob.fps, cfg.sim_hz))
    ex = InlineExecutor(prob.body, None, dt)
    try:
        again = replay_windows(prob, ex, cfg, {w.start: w.x for w in res})
    finally:
        ex.close()
    assert [w.handover.reanchored for w in again] == [w.handover.reanchored for w in res]
    assert all(np.array_equal(a.record.base_pos, b.record.base_pos) for a, b in zip(again, res))


def test_crossfade_blends_from_the_lost_tail_into_the_restarted_window():
    """Frame j of n after a re-anchoring shows (1 - a) of the lost window and a of the new one,
    a = j / (n + 1): positions linear, rotations normalized (and sign-aligned) quaternions."""
    from physmotion.physics.optimize import crossfade
    from physmotion.physics.rollout import WindowRecord

    n, J = 3, 2
    tail = {
        "base_pos": np.zeros((n, 3)),
        "base_quat": np.tile([0, 0, 0, 1.0], (n, 1)),
        "joint_quat": np.tile([0, 0, 0, 1.0], (n, J, 1)),
    }
    q90 = np.array([0, np.sin(np.pi / 4), 0, np.cos(np.pi / 4)])
    arrays = [np.tile([4.0, 0, 0], (5, 1)), np.tile(-q90, (5, 1)), np.tile(q90, (5, J, 1))]
    for arr in arrays:  # as a record that came back from Ray: read-only arrays
        arr.setflags(write=False)
    rec = WindowRecord(*arrays, [None] * 5, [[]] * 5, {}, 0.0)
    crossfade(rec, tail, 5)  # longer than the tail: the tail's 3 frames
    assert np.allclose(rec.base_pos[:, 0], [1.0, 2.0, 3.0, 4.0, 4.0])  # 1/4, 2/4, 3/4 of the way, then its own
    angles = np.degrees(2 * np.arccos(np.clip(np.abs(rec.base_quat[:, 3]), 0, 1)))
    assert np.all(np.diff(angles[:4]) > 0) and np.isclose(angles[4], 90)  # -q90 is q90: no detour through 270
    assert np.allclose(np.linalg.norm(rec.joint_quat, axis=-1), 1.0)


def test_independent_windows_start_each_window_from_the_kinematic_track():
    """The paper's protocol: every window after the first starts from the kinematic state at its
    start frame, each join is reported, and the frames after it are crossfaded from the window before."""
    prob = standing_problem(T=14)
    cfg = config_for_budget("fast", **TINY, independent_windows=True)
    res = _run(prob, cfg)
    assert len(res) >= 3
    for w, nxt in zip(res, res[1:]):
        assert w.handover.reanchored["frame"] == nxt.start == w.keep_end
        assert np.allclose(w.handover.state.base_pos, initial_state(prob, nxt.start).base_pos)
        assert w.handover.tail["base_pos"].shape == (w.end - 1 - w.keep_end, 3)
    plain = _run(prob, replace(cfg, reanchor_blend_frames=0))
    a, b = res[1].record.base_pos, plain[1].record.base_pos
    n = min(cfg.at_fps(prob.fps).reanchor_blend_frames, res[0].end - 1 - res[0].keep_end)
    assert not np.allclose(a[:n], b[:n]) and np.allclose(a[n:], b[n:])  # only the blended frames change


def test_planted_follows_the_benchmark_rule_on_the_kinematic_feet():
    from physmotion.physics.optimize import planted

    # one point: standing (low, still), then lifting, then swinging high
    y = np.array([0.01, 0.01, 0.01, 0.04, 0.12, 0.12])
    x = np.array([0.0, 0.005, 0.01, 0.05, 0.15, 0.25])
    feet = np.stack([x, y, 0 * x], -1)[:, None]
    assert planted(feet)[:, 0].tolist() == [1, 1, 1, 0, 0, 0]  # (2, 3): low but moved 4 cm
    prob = standing_problem(T=6)
    assert prob.feet.shape == (6, 4, 3) and prob.feet_planted.all()  # a standing body has both feet planted


def test_feet_terms_measure_distance_and_sliding_of_planted_points():
    from physmotion.physics.losses import feet_terms

    ref = np.zeros((3, 2, 3))
    feet = ref.copy()
    feet[:, 0, 0] = [0.01, 0.02, 0.03]  # point 0 slides 1 cm a frame; point 1 stays
    pos, slide = feet_terms(feet, ref, np.zeros((2, 3)), np.array([[1.0, 1.0]] * 3))
    assert slide == pytest.approx(0.01)
    assert pos == pytest.approx(np.mean([0.01**2, 0, 0.02**2, 0, 0.03**2, 0]))
    assert feet_terms(feet, ref, np.zeros((2, 3)), np.zeros((3, 2)))[1] == 0.0  # not planted: sliding is free


def test_joint_velocity_term_compares_frame_to_frame_motion_with_the_reference():
    from physmotion.physics.losses import joint_vel_term

    prev = np.zeros((2, 3))
    joints = np.zeros((3, 2, 3))
    joints[:, 0, 0] = [0.01, 0.02, 0.03]  # joint 0 moves 1 cm a frame along x (0.3 m/s at 30 fps); joint 1 stays
    ref = np.zeros((3, 2, 3))
    assert joint_vel_term(joints, prev, ref, 30.0) == pytest.approx(0.3**2 / 2)  # mean over frames and joints
    ref[:, 0, 0] = 0.3
    assert joint_vel_term(joints, prev, ref, 30.0) == pytest.approx(0.0, abs=1e-12)
    # the first frame's velocity is measured from the frame before the window (the handover's joints)
    moved = prev.copy()
    moved[0, 0] = 0.01  # joint 0 was already at 1 cm: it stands still into the first frame
    assert joint_vel_term(joints, moved, ref, 30.0) == pytest.approx(0.3**2 / 6)


def test_the_joint_velocity_term_reaches_the_rollout_loss():
    prob = standing_problem(T=9)
    base = config_for_budget("fast", **TINY)
    cfg = config_for_budget("fast", **TINY, weights=replace(base.weights, joint_vel=1.0))
    from physmotion.physics.optimize import control_base, window_context
    from physmotion.physics.rollout import Evaluator

    prob.control_base = control_base(prob, cfg)
    dt = 1.0 / (prob.fps * substeps_for(prob.fps, cfg.sim_hz))
    ev = Evaluator(prob.body, None, dt)
    try:
        s0 = initial_state(prob, 0)
        ctx = window_context(prob, cfg, 0, 0, 9, s0, np.repeat(prob.joints[:1], 2, 0))
        ev.set_context(ctx)
        terms = ev.detail(np.zeros(ctx.n_params)).terms
        assert terms["joint_vel"] < 0.05  # the body moves as the track does (it waves an arm)
        ctx.joints_vel_ref = ctx.joints_vel_ref + np.array([1.0, 0.0, 0.0])  # a track walking off at 1 m/s
        assert ev.detail(np.zeros(ctx.n_params)).terms["joint_vel"] == pytest.approx(1.0, abs=0.15)
    finally:
        ev.close()


def test_the_offset_term_scores_the_free_control_points_and_reaches_the_rollout_loss():
    from physmotion.physics.losses import offset_term

    cp = np.array([[0.5, 0.5], [0.1, 0.0], [0.1, 0.2]])  # the first (fixed at the seam) does not count
    assert offset_term(cp) == pytest.approx((0.01 + 0.01 + 0.04) / 4)
    prob = standing_problem(T=9)
    base = config_for_budget("fast", **TINY)
    from physmotion.physics.optimize import control_base, window_context
    from physmotion.physics.rollout import Evaluator

    dt = 1.0 / (prob.fps * substeps_for(prob.fps, base.sim_hz))
    ev = Evaluator(prob.body, None, dt)
    try:
        losses_at = {}
        for w in (0.0, 10.0):
            cfg = config_for_budget("fast", **TINY, weights=replace(base.weights, offset=w))
            prob.control_base = control_base(prob, cfg)
            ctx = window_context(prob, cfg, 0, 0, 9, initial_state(prob, 0), np.repeat(prob.joints[:1], 2, 0))
            ev.set_context(ctx)
            x = np.full(ctx.n_params, 0.1)
            rec = ev.detail(x)
            assert ("offset" in rec.terms) == (w > 0)
            losses_at[w] = float(ev.evaluate(x[None])[0])
            assert rec.loss == pytest.approx(losses_at[w])
        assert rec.terms["offset"] == pytest.approx(0.01)  # every free control point 0.1 rad
        assert losses_at[10.0] == pytest.approx(losses_at[0.0] + 10.0 * 0.01)
    finally:
        ev.close()


def test_the_feet_terms_reach_the_rollout_loss():
    prob = standing_problem(T=9)
    base = config_for_budget("fast", **TINY)
    cfg = config_for_budget("fast", **TINY, weights=replace(base.weights, feet=40.0, skate=10.0))
    from physmotion.physics.optimize import control_base, window_context
    from physmotion.physics.rollout import Evaluator

    prob.control_base = control_base(prob, cfg)
    dt = 1.0 / (prob.fps * substeps_for(prob.fps, cfg.sim_hz))
    ev = Evaluator(prob.body, None, dt)
    try:
        s0 = initial_state(prob, 0)
        ctx = window_context(prob, cfg, 0, 0, 9, s0, np.zeros((2, len(prob.body.skeleton.result_idx), 3)))
        ev.set_context(ctx)
        terms = ev.detail(np.zeros(ctx.n_params)).terms
        assert {"feet", "skate"} <= set(terms) and terms["feet"] < 1e-3  # standing still: feet where they should be
        ctx.feet_ref = ctx.feet_ref + np.array([0.2, 0.0, 0.0])  # references 20 cm away
        assert ev.detail(np.zeros(ctx.n_params)).terms["feet"] > 0.03
    finally:
        ev.close()


def test_ankle_balance_feedback_holds_a_pushed_standing_body_closer_to_its_track():
    """`balance_kp` / `balance_kd` (off by default) lean the ankle targets towards the kinematic COM. A
    standing body pushed forward at 0.3 m/s drifts off open loop; with the feedback it stays nearer."""
    prob = standing_problem(T=31)
    s0 = initial_state(prob, 0)
    s0.base_lin_vel = s0.base_lin_vel + np.array([0.0, 0.0, 0.3])
    base = config_for_budget(
        "fast",
        window_frames=31,
        overlap_frames=3,
        iterations=0,
        start_velocity_sigma=(),
        reanchor_com_m=0.0,
        root_assist=0.0,  # the ankle feedback on the paper's physics: no residual force
    )
    drift = {}
    for kp, kd in ((0.0, 0.0), (0.5, 0.3)):
        rec = _run(prob, replace(base, balance_kp=kp, balance_kd=kd), start_state=s0)[0].record
        drift[kp] = np.linalg.norm(rec.base_pos - prob.root_pos[1:], axis=1).mean()  # pelvis off its track, m
    assert drift[0.0] > 0.04  # the push moves the open-loop body off its track ...
    assert drift[0.5] < 0.6 * drift[0.0]  # ... and the ankles bring it back (leaning the wrong way, it falls)


@pytest.mark.parametrize(
    "fps, frames", [(30.0, (16, 6, 8.0)), (60.0, (32, 12, 16.0)), (240.0, (128, 48, 64.0)), (5.0, (4, 1, 4 / 3))]
)
def test_windows_and_knots_are_sized_in_seconds(fps, frames):
    """The default window is 16/30 s whatever the frame rate (at least the 4 frames the B-spline needs)."""
    cfg = config_for_budget("fast").at_fps(fps)
    assert (cfg.window_frames, cfg.overlap_frames) == frames[:2]
    assert cfg.knot_every_frames == pytest.approx(frames[2])
    kept = [f for s, e, k in plan_windows(100, cfg) for f in range(s + 1, k + 1)]
    assert kept == list(range(1, 100))


def test_frames_given_in_the_settings_win_over_seconds():
    cfg = config_for_budget("fast", window_frames=10, overlap_frames=4, knot_every_frames=5.0).at_fps(60.0)
    assert (cfg.window_frames, cfg.overlap_frames, cfg.knot_every_frames) == (10, 4, 5.0)


@pytest.mark.parametrize("fps", [4.9, 241.0, float("nan")])
def test_a_frame_rate_outside_5_to_240_fps_is_refused(fps):
    with pytest.raises(ValueError, match="fps"):
        config_for_budget("fast").at_fps(fps)


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("popsize", 1, "popsize"),
        ("iterations", -1, "iterations"),
        ("window_s", 0.0, "window_s"),
        ("overlap_s", 1.0, "overlap_s"),
        ("solver_iterations", 0, "solver_iterations"),
        ("tracking", {"kp_joint": -1.0}, "tracking.kp_joint"),
        ("tracking", {"motor_force": 2.0}, "tracking.motor_force"),
        ("tracking", {"fade_m": [0.05, 0.01]}, "tracking.fade_m"),
        ("tracking", {"friction": 0.0}, "tracking.friction"),
        ("root_assist", -0.1, "root_assist"),
        ("root_assist", float("nan"), "root_assist"),
        ("root_assist", 3.0, "root_assist"),
        ("root_assist_hz", 0.0, "root_assist_hz"),
    ],
)
def test_settings_the_optimizer_cannot_run_with_are_refused_naming_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        config_for_budget("fast", **{field: value})


def test_the_residual_vector_sums_to_the_loss():
    """Levenberg-Marquardt steps on residuals whose squares add up to the loss CMA-ES ranks by (every term on)."""
    from physmotion.physics.rollout import Evaluator

    prob = standing_problem(T=9)
    w = {"skate": 2.0, "joints": 5.0, "terminal": 1.0, "offset": 3.0, "assist": 4.0}
    cfg = config_for_budget("fast", **TINY, weights=w, root_assist=0.2)
    ctx = window_context(
        prob, cfg.at_fps(prob.fps), 0, 0, 8, initial_state(prob, 0), np.stack([prob.joints[0]] * 2), True
    )
    ev = Evaluator(prob.body, None, 1.0 / (prob.fps * substeps_for(prob.fps, cfg.sim_hz)))
    ev.set_context(ctx)
    X = np.random.default_rng(0).normal(size=(3, ctx.n_params)) * 0.05
    assert np.allclose([r @ r for r in ev.residuals(X)], ev.evaluate(X), rtol=1e-4)


@pytest.mark.slow
def test_levenberg_marquardt_lowers_a_perturbed_window_more_than_cma_es_at_the_same_budget():
    """The spline offsets start 0.15 rad off: with the same 161 rollouts one Gauss-Newton step beats CMA-ES."""
    prob = standing_problem(T=9)
    cfg = config_for_budget(
        "fast", **{**TINY, "iterations": 20, "popsize": 8}, start_velocity_sigma=(), root_assist=0.0
    )
    n_dofs = sum(len(d.split(":")[1]) for d in cfg.opt_dofs)
    warm = {0: np.full((spline_basis(24, 8, 4.0).shape[1] - 1) * n_dofs, 0.15)}
    cma_run = _run(prob, cfg, warm=warm)[0]
    lm = _run(prob, replace(cfg, optimizer="lm"), warm=warm)[0]
    h = lm.loss_history
    assert all(b <= a for a, b in zip(h, h[1:]))  # a step is kept only when it lowers the loss
    assert lm.evaluations <= 1 + 20 * 8
    assert lm.record.loss < 0.8 * cma_run.record.loss  # one Jacobian step (84 parameters, 161 rollouts)


@pytest.mark.slow
def test_levenberg_marquardt_gives_the_same_result_with_one_or_two_workers():
    prob = standing_problem(T=12)
    cfg = config_for_budget("fast", optimizer="lm", **{**TINY, "iterations": 30})
    a = _run(prob, cfg)
    dt = 1.0 / (prob.fps * substeps_for(prob.fps, cfg.sim_hz))
    b = _run(prob, cfg, executor=LocalExecutor(prob.body, None, dt, n_workers=2))
    assert [w.loss_history for w in a] == [w.loss_history for w in b]


def test_unknown_optimizer_is_refused():
    with pytest.raises(ValueError, match="optimizer 'adam'"):
        config_for_budget("fast", optimizer="adam")


def test_the_root_assist_keeps_a_pushed_body_on_its_track_and_the_result_reports_it():
    """The standing problem with the start state pushed (0.8 m/s sideways): open loop the body leaves its track;
    with the root assist it ends closer, and the window summary gives the force it used (body weights)."""
    from dataclasses import replace as dc_replace

    from physmotion.io.result import window_summary

    prob = standing_problem(T=12)
    start = initial_state(prob, 0)
    pushed = dc_replace(start, base_lin_vel=start.base_lin_vel + np.array([0.8, 0.0, 0.0]))
    err = {}
    for bound, w in ((0.0, 0.0), (0.3, 0.0)):
        cfg = config_for_budget(
            "fast", **TINY, start_velocity_sigma=(), reanchor_com_m=0, root_assist=bound, weights={"assist": w}
        )
        res = _run(prob, cfg, start_state=pushed)
        last = res[-1]
        s = last.record.states[-1]
        err[(bound, w)] = float(np.linalg.norm(s.base_pos - prob.root_pos[last.end - 1]))
        summary = window_summary(last)
        if bound:
            ra = summary["root_assist"]
            assert 0 < ra["mean_bw"] <= ra["max_bw"] <= bound * 3**0.5 + 1e-6  # the bound is per axis
            assert last.record.terms["assist"] == pytest.approx(float(np.mean(last.record.assist_bw**2)))
        else:
            assert summary["root_assist"] is None
    assert err[(0.3, 0.0)] < 0.5 * err[(0.0, 0.0)]


def test_the_paper_preset_is_the_papers_physics_and_the_others_assist_the_root():
    assert config_for_budget("paper").root_assist == 0.0
    assert config_for_budget("fast").root_assist == config_for_budget("default").root_assist == 0.3
    assert config_for_budget("paper", root_assist=0.2).root_assist == 0.2  # a setting still wins over the preset


def test_a_window_continues_the_offsets_of_the_one_before_in_value_and_rate():
    """seam_rate: the window's first two control points come from the previous window's offsets, so the
    target offsets leave the seam at the value and the rate they arrived with, whatever the search picks."""
    from scipy.interpolate import BSpline

    from physmotion.physics.optimize import Handover, _seam_points, _spline_knots, window_context

    prob = standing_problem(T=12)
    rng = np.random.default_rng(0)
    for seam_rate in (True, False):
        cfg = config_for_budget("fast", **TINY, seam_rate=seam_rate).at_fps(prob.fps)
        s0 = initial_state(prob, 0)
        first = window_context(prob, cfg, 0, 0, 8, s0, np.repeat(prob.joints[:1], 2, 0))
        off_prev = first.offsets(rng.normal(0, 0.1, first.n_params))
        prev = Handover(0, s0, np.repeat(prob.joints[:1], 2, 0), off_prev)
        ctx = window_context(prob, cfg, 1, 5, 12, s0, np.repeat(prob.joints[:1], 2, 0))
        _seam_points(ctx, prev, cfg)
        k = 5 * ctx.substeps - 1  # the previous window's last step before the seam
        rate_prev = off_prev[k] - off_prev[k - 1]  # per step
        assert ctx.n_params == (ctx.basis.shape[1] - (2 if seam_rate else 1)) * len(ctx.dof_joint)
        knots = _spline_knots(ctx.basis.shape[0], ctx.end - ctx.start, cfg.knot_every_frames)
        gaps = []
        for _ in range(3):
            cp = ctx.control_points(rng.normal(0, 0.1, ctx.n_params))
            start = BSpline(knots, cp, 3)
            assert np.allclose(start(0.0), off_prev[k])  # continuous in value either way
            gaps.append(np.abs(start.derivative(1)(0.0) - rate_prev).max())
        if seam_rate:
            assert max(gaps) < 1e-9
        else:
            assert min(gaps) > 0.2 * np.abs(rate_prev).max()  # a kink: the search sets the rate
