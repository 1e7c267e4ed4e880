"""Kinematic stage on synthetic input with known truth (tests/conftest.py make_synthetic_clip)."""

import numpy as np
import pytest
from conftest import make_synthetic_clip

from physmotion.body.skeleton import load_skeleton
from physmotion.io.observations import load_detections
from physmotion.io.schema import SchemaError
from physmotion.kinematic.fit import VARIANTS, KinematicConfig, KinematicTrack, fit_kinematic


def mpjpe_pa_mm(X: np.ndarray, Y: np.ndarray) -> float:
    """Mean per-joint error after a per-frame similarity (Procrustes) alignment of X (T, J, 3) to Y."""
    errs = []
    for x, y in zip(X, Y):
        a, b = x - x.mean(0), y - y.mean(0)
        U, S, Vt = np.linalg.svd(a.T @ b)
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
        R = Vt.T @ D @ U.T
        s = np.sum(S * np.diag(D)) / np.sum(a * a)
        errs.append(np.linalg.norm(s * a @ R.T - b, axis=1).mean())
    return 1000.0 * float(np.mean(errs))


def ground_errors(track: KinematicTrack, truth: dict):
    """(normal angle in degrees, height of the true floor above the estimated plane in metres)."""
    n, n_true = np.array(track.ground["normal"]), np.array(truth["ground"]["normal"])
    angle = np.degrees(np.arccos(np.clip(n @ n_true, -1.0, 1.0)))
    return angle, float((np.array(truth["ground"]["point"]) - np.array(track.ground["point"])) @ n)


@pytest.fixture(scope="module")
def full_fit():
    doc, truth = make_synthetic_clip(T=30)
    return fit_kinematic(load_detections(doc)), truth


def test_recovers_ground_shape_and_pose(full_fit):
    track, truth = full_fit
    angle, height = ground_errors(track, truth)
    assert angle < 3.0 and abs(height) < 0.03
    assert np.all(np.abs(track.shape / truth["shape"] - 1.0) < 0.05)
    assert abs(track.height_m - truth["height_m"]) < 0.04
    joints_true = truth["points_cam"][:, load_skeleton().result_idx]
    assert mpjpe_pa_mm(track.joints_cam, joints_true) < 25.0
    assert np.linalg.norm(track.joints_cam - joints_true, axis=-1).mean() < 0.05  # MPJPE-G, camera coordinates


def test_track_layout_and_world_frame(full_fit):
    track, truth = full_fit
    skel = load_skeleton()
    T = len(truth["root_pos_cam"])
    assert track.root_pos_cam.shape == (T, 3) and track.root_R_cam.shape == (T, 3, 3)
    assert track.joint_rotvec.shape == (T, skel.n_joints, 3)
    assert track.points_cam().shape == (T, len(skel.point_names), 3)
    assert track.joint_names == skel.result_joints and track.joints_world.shape == (T, len(skel.result_joints), 3)
    lim = skel.joint_limits
    assert np.all(track.joint_rotvec >= lim[..., 0] - 1e-9) and np.all(track.joint_rotvec <= lim[..., 1] + 1e-9)
    R = track.T_world_cam[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
    assert np.allclose(R @ track.ground["normal"], [0, 1, 0], atol=1e-9)  # world +y = ground normal
    origin = track.T_world_cam @ np.r_[track.ground["point"], 1.0]
    assert np.allclose(origin[:3], 0.0, atol=1e-9)
    p0 = track.root_pos_world[0]
    assert abs(p0[0]) < 1e-9 and abs(p0[2]) < 1e-9 and 0.7 < p0[1] < 1.2  # origin below frame 0's pelvis
    assert (R @ [0, 0, 1])[0] == pytest.approx(0.0, abs=1e-9)  # camera forward has no world-x part
    feet = track.points_world()[:, skel.foot_points["left"] + skel.foot_points["right"], 1]
    assert np.all(feet.min(axis=1) > -0.05) and np.all(feet.min(axis=1) < 0.08)  # standing on the floor
    assert track.info["seed_frames"] and len(track.info["seed_frames"]) == 5
    assert track.info["time_per_frame_ms"] > 0 and "refine" in track.info["loss"]


def test_given_ground_and_height(synthetic_clip):
    doc, truth = synthetic_clip
    det = load_detections(doc).subset(slice(0, 12))
    track = fit_kinematic(
        det, KinematicConfig(variant="SO+G", max_iter=10), ground=truth["ground"], height_m=truth["height_m"]
    )
    assert track.info["ground_source"] == "given"
    assert np.allclose(track.ground["normal"], truth["ground"]["normal"], atol=1e-9)
    assert track.height_m == pytest.approx(truth["height_m"], abs=0.01)
    assert np.all(np.abs(track.shape / truth["shape"] - 1.0) < 0.05)


def test_two_d_only_uses_ground_for_scale():
    doc, truth = make_synthetic_clip(T=12, with_world=False, seed=1)
    track = fit_kinematic(doc, KinematicConfig(variant="SO+G", max_iter=8), ground=truth["ground"])
    assert track.height_m == pytest.approx(truth["height_m"], rel=0.05)
    err_g = np.linalg.norm(track.joints_cam - truth["points_cam"][:, load_skeleton().result_idx], axis=-1).mean()
    assert err_g < 0.25  # 2d alone leaves limb depths ambiguous; scale and position come out right


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_runs(synthetic_clip, variant):
    doc, truth = synthetic_clip
    det = load_detections(doc).subset(slice(0, 10))
    seen = []
    track = fit_kinematic(
        det,
        config=KinematicConfig(variant=variant, max_iter=4, max_iter_seed=8),
        progress=lambda stage, frac: seen.append((stage, frac)),
    )
    assert track.info["variant"] == variant and np.isfinite(track.root_pos_cam).all()
    assert seen[0] == ("seed_shape", 0.0) and seen[-1] == ("done", 1.0)
    assert [f for _, f in seen] == sorted(f for _, f in seen)
    assert ("pose" in track.info["loss"]) == (variant != "S")
    assert ("temporal" in track.info["loss"]) == ("T" in variant)
    assert ("refine" in track.info["loss"]) == ("G" in variant)
    assert "contact" not in track.info["loss"] or variant == "SO+GTC"  # runs only where a foot is planted


def test_contact_term_holds_planted_feet():
    """+C on the benchmark's mocap walk: where the truth has a heel planted, the track's ankle moves
    less from frame to frame than without the contact term, and the pose is no worse."""
    from physmotion.bench.metrics import mpjpe, planted_motion
    from physmotion.bench.synth import make_clip

    det, truth = make_clip("walk", max_frames=24)
    gn = list(truth["joint_names"])
    moved, err = {}, {}
    for v in ("SO+GT", "SO+GTC"):
        track = fit_kinematic(det, KinematicConfig(variant=v))
        jc, names = track.joints_cam, track.joint_names
        moved[v] = float(
            np.concatenate(
                [planted_motion(truth["feet"][f"{s}_heel"], jc[:, names.index(f"{s}_ankle")]) for s in "lr"]
            ).mean()
        )
        common = [n for n in names if n in gn]
        truth_joints = np.asarray(truth["joints_cam"])[:, [gn.index(n) for n in common]]
        err[v] = mpjpe(jc[:, [names.index(n) for n in common]], truth_joints)
        if v == "SO+GTC":
            assert track.info["locked_foot_points"] > 0 and "contact" in track.info["loss"]
    assert moved["SO+GTC"] < 0.75 * moved["SO+GT"], moved
    assert err["SO+GTC"] < err["SO+GT"] + 0.002, err


def test_unknown_variant(synthetic_detections):
    with pytest.raises(ValueError, match="variant='SOG'.*expected one of"):
        fit_kinematic(synthetic_detections, KinematicConfig(variant="SOG"))


def test_camera_estimate_and_override(synthetic_clip):
    doc, _ = synthetic_clip
    del doc["camera"]
    doc["frames"] = doc["frames"][:6]
    cfg = KinematicConfig(variant="S", max_iter_seed=3)
    track = fit_kinematic(doc, cfg)
    assert track.camera["estimated"] is True and track.camera["fx"] == pytest.approx(np.hypot(1280, 720))
    track = fit_kinematic(doc, cfg, fx=1000.0)
    assert track.camera["estimated"] is False and track.camera["fx"] == 1000.0 and track.camera["cx"] == 640.0


@pytest.mark.parametrize(
    "ground, message",
    [
        ({"normal": [0, 0, 0], "point": [0, 1, 4]}, "zero length"),
        ({"normal": [0, -1, 0], "point": [0, -1.5, 4]}, "above the person's pelvis"),  # a ceiling
        ({"normal": [0, 1, 0], "point": [0, 1.5, 4]}, "above the person's pelvis"),  # the floor, normal pointing down
        ({"normal": [1, 0, 0], "point": [-1, 0, 4]}, "never comes within 0.5 m"),  # a wall
        ({"normal": [0, -1, 0], "point": [0, 3, 4]}, "never comes within 0.5 m"),  # a floor far below the feet
        ({"normal": [0, -1, float("nan")], "point": [0, 1, 4]}, "finite"),
    ],
)
def test_ground_the_body_cannot_stand_on(synthetic_clip, ground, message):
    doc, _ = synthetic_clip
    doc["frames"] = doc["frames"][:6]
    with pytest.raises(SchemaError, match=message):
        fit_kinematic(doc, KinematicConfig(variant="S", max_iter_seed=3), ground=ground)


def test_gap_frames_are_bridged(synthetic_clip):
    doc, truth = synthetic_clip
    doc["frames"] = doc["frames"][:14]
    for t in (6, 7):
        for kp in doc["frames"][t]["keypoints"]:
            kp[2] = 0.0
    track = fit_kinematic(doc, KinematicConfig(variant="SO+T", max_iter=8))
    assert track.info["interpolated_frames"] == [6, 7]
    assert 6 not in track.info["seed_frames"] and 7 not in track.info["seed_frames"]
    joints_true = truth["points_cam"][:14, load_skeleton().result_idx]
    err = np.linalg.norm(track.joints_cam - joints_true, axis=-1).mean(axis=1)
    assert err[6:8].max() < 0.08


def test_paper_first_difference_temporal_term(synthetic_clip):
    doc, _ = synthetic_clip
    det = load_detections(doc).subset(slice(0, 8))
    track = fit_kinematic(det, KinematicConfig(variant="SO+T", temporal_order=1, max_iter=4, max_iter_seed=8))
    assert np.isfinite(track.joint_rotvec).all() and track.info["config"]["temporal_order"] == 1


def test_frames_without_3d_landmarks(synthetic_clip):
    doc, truth = synthetic_clip
    doc["frames"] = doc["frames"][:10]
    for t in (3, 4, 5):
        doc["frames"][t]["world_landmarks"] = None
    track = fit_kinematic(doc, KinematicConfig(variant="SO+T", max_iter=6))
    joints_true = truth["points_cam"][:10, load_skeleton().result_idx]
    assert np.linalg.norm(track.joints_cam - joints_true, axis=-1).mean(axis=1)[3:6].max() < 0.1


def test_level_camera_prior_fixes_a_rolling_ground():
    """The first 40 frames of the benchmark cartwheel: the body turns over and the lowest points
    lie near a line, so the plane is free to roll; the level-camera prior pins that (docs/design/kinematic.md)."""
    from physmotion.bench.synth import make_clip

    det, truth = make_clip("cartwheel", max_frames=40)
    errors = {}
    for roll in (0.0, 50.0):
        track = fit_kinematic(load_detections(det), KinematicConfig(variant="SO", ground_roll_prior=roll))
        errors[roll] = ground_errors(track, truth)[0]
    assert errors[50.0] < 4.0 < 15.0 < errors[0.0], errors


# --- long clips: chunked temporal fit ---------------------------------------------------------

CHUNK, OVERLAP = 16, 6


@pytest.fixture(scope="module")
def chunked_fits():
    """The same 40-frame clip fitted as one problem (default: 150-frame chunks) and in 4 chunks of 15."""
    doc, truth = make_synthetic_clip(T=40)
    det = load_detections(doc)
    whole = fit_kinematic(det)
    chunked = fit_kinematic(det, KinematicConfig(temporal_chunk_frames=CHUNK, temporal_chunk_overlap=OVERLAP))
    return whole, chunked, truth


def _acceleration_mm(track: KinematicTrack) -> np.ndarray:
    """(T - 2,) mean over joints of the second difference of joint positions, mm / frame^2 (index i: frame i + 1)."""
    return 1000.0 * np.linalg.norm(np.diff(track.joints_cam, n=2, axis=0), axis=-1).mean(axis=1)


def test_chunk_spans_cover_the_clip():
    from physmotion.kinematic.fit import _chunk_spans

    assert _chunk_spans(40, 40, 6) == [(0, 40)]
    for T, chunk, overlap in [(40, 16, 6), (400, 150, 30), (3000, 150, 30), (151, 150, 30)]:
        spans = _chunk_spans(T, chunk, overlap)
        assert spans[0][0] == 0 and spans[-1][1] == T
        assert all(b - a <= chunk for a, b in spans)
        assert all(overlap <= b0 - a1 <= chunk // 2 + 1 for (a0, b0), (a1, b1) in zip(spans, spans[1:]))


def test_chunked_track_matches_one_problem(chunked_fits):
    whole, chunked, truth = chunked_fits
    assert chunked.info["loss"]["temporal"]["chunks"] == 4 and chunked.info["loss"]["refine"]["chunks"] == 4
    assert "chunks" not in whole.info["loss"]["temporal"]
    diff = np.linalg.norm(chunked.joints_cam - whole.joints_cam, axis=-1)
    assert diff.mean() < 0.006 and diff.max() < 0.03  # measured: mean 2.1 mm, max 7.7 mm
    joints_true = truth["points_cam"][:, load_skeleton().result_idx]
    err = [np.linalg.norm(t.joints_cam - joints_true, axis=-1).mean() for t in (whole, chunked)]
    assert err[1] < err[0] + 0.003  # MPJPE-G no worse (measured: 9.7 chunked, 10.0 one problem)
    for stage in ("temporal", "refine"):  # the joined track's cost on the all-frames problem
        assert chunked.info["loss"][stage]["cost"] < 1.03 * whole.info["loss"][stage]["cost"]  # measured 1.001, 1.001


def test_chunked_track_has_no_seam(chunked_fits):
    from physmotion.kinematic.fit import _chunk_spans

    whole, chunked, _ = chunked_fits
    T = chunked.n_frames
    spans = _chunk_spans(T, CHUNK, OVERLAP)
    shared = np.zeros(T - 1, bool)  # steps t -> t + 1 that touch frames shared by two chunks
    for (_, b0), (a1, _) in zip(spans, spans[1:]):
        shared[a1 - 1 : b0] = True
    # a seam is a step in (chunked - one-problem track); measured: at most 1.1 mm at the joins,
    # 0.5 elsewhere (a hard switch in the middle of the shared frames: 1.7); joint steps are ~40 mm
    jump = 1000.0 * np.linalg.norm(np.diff(chunked.joints_cam - whole.joints_cam, axis=0), axis=-1).mean(axis=1)
    assert jump[shared].max() < 2.5 and jump[~shared].max() < 1.5
    step = 1000.0 * np.linalg.norm(np.diff(chunked.joints_cam, axis=0), axis=-1).mean(axis=1)
    step_whole = 1000.0 * np.linalg.norm(np.diff(whole.joints_cam, axis=0), axis=-1).mean(axis=1)
    assert np.abs(step - step_whole).max() < 1.0  # frame-to-frame displacement, mm (measured 0.2)
    acc, acc_whole = _acceleration_mm(chunked), _acceleration_mm(whole)
    assert np.max(acc - acc_whole) < 2.0  # mm / frame^2 (measured 0.5)


def test_clip_no_longer_than_a_chunk_is_one_problem():
    doc, _ = make_synthetic_clip(T=20)
    det = load_detections(doc)
    a = fit_kinematic(det, KinematicConfig(variant="SO+T", temporal_chunk_frames=20))
    b = fit_kinematic(det, KinematicConfig(variant="SO+T", temporal_chunk_frames=0))
    assert "chunks" not in a.info["loss"]["temporal"]
    assert np.array_equal(a.joint_rotvec, b.joint_rotvec) and np.array_equal(a.root_pos_cam, b.root_pos_cam)
    assert a.info["loss"]["temporal"]["cost"] == b.info["loss"]["temporal"]["cost"]


def test_per_frame_fit_in_blocks_matches_one_problem():
    """+O has no temporal term: its frames are independent, so blocks of 16 frames give the poses of
    one 40-frame problem (up to the LM's shared stopping rule)."""
    doc, truth = make_synthetic_clip(T=40)
    det = load_detections(doc)
    one = fit_kinematic(det, KinematicConfig(variant="SO", temporal_chunk_frames=0))
    blocks = fit_kinematic(det, KinematicConfig(variant="SO", temporal_chunk_frames=16))
    assert blocks.info["loss"]["pose"]["chunks"] == 3
    diff_mm = 1000 * np.linalg.norm(blocks.joints_cam - one.joints_cam, axis=-1).mean()
    assert diff_mm < 2.0, diff_mm


@pytest.mark.parametrize("term", ["per_frame", "temporal", "temporal_context", "ground_and_lock", "free_shape"])
def test_normal_equations_match_a_dense_jacobian(term):
    """The solver's J^T J and J^T r, assembled frame by frame from one batched evaluation, equal those
    of scipy's plain finite-difference Jacobian of the whole residual vector, for every kind of term."""
    from scipy.optimize._numdiff import approx_derivative

    from physmotion.kinematic import fit as K

    doc, _ = make_synthetic_clip(T=7)
    det = load_detections(doc)
    cfg, skel = KinematicConfig(), load_skeleton()
    data = K._Data(skel, det, K._camera(det, None), cfg)
    shape = skel.default_shape(1.7)
    st = K._direct_estimate(data, shape, np.arange(det.n_frames))
    plane = (np.array([0.0, -0.995, 0.0998]), 1.2)
    lock = (np.random.default_rng(0).random((6, 8)) > 0.5).astype(float)
    idx, free, kw = np.arange(7), False, {}
    if term == "temporal":
        kw = dict(temporal=True)
    elif term == "temporal_context":
        idx, kw = np.arange(2, 7), dict(temporal=True, context=st.take(np.arange(2)))
    elif term == "ground_and_lock":
        kw = dict(temporal=True, plane=plane, lock=lock)
    elif term == "free_shape":
        idx, free, kw = np.arange(4), True, dict(plane=plane, height=(1.7, 0.1))
    sub = st.take(idx)
    prob = K._Problem(data, idx, sub.root_R, shape, free, **kw)
    x = K._pack(sub).ravel() + 0.01 * np.random.default_rng(1).standard_normal(len(idx) * prob.n_pf)
    if free:
        x = np.concatenate([1.05 * shape, x])
    r = prob(x)
    J = approx_derivative(prob, x, method="2-point", abs_step=1e-6 * np.maximum(1.0, np.abs(x)), f0=r)
    system, g, _ = prob.normal_equations(x)
    assert np.abs(g - J.T @ r).max() < 1e-6 * np.abs(J.T @ r).max()
    assert np.abs(system.diagonal() - np.diag(J.T @ J)).max() < 1e-6 * np.diag(J.T @ J).max()
    damping = np.full(len(x), 0.1)
    want = np.linalg.solve(J.T @ J + np.diag(damping), -g)
    assert np.abs(system.solve(damping, -g) - want).max() < 1e-4 * np.abs(want).max()


@pytest.mark.slow
def test_the_temporal_term_smooths_60_fps_as_it_smooths_30_fps():
    """The temporal term's per-frame sigmas are scaled to the frame rate: the same walk (1.3 s, default noise)
    at 60 fps is as smooth as at 30 (unscaled: velocity error 0.27 m/s against 0.17, jitter 2.0x the truth's)."""
    from physmotion.bench.metrics import score_track
    from physmotion.bench.synth import make_clip
    from physmotion.reconstruct import reconstruct

    scores = {}
    for fps in (30.0, 60.0):
        det, gt = make_clip("walk", seed=0, max_frames=int(1.3 * fps), fps=fps)
        res = reconstruct(det, physics=False)
        scores[fps] = score_track(res["tracks"]["kinematic"], gt, res["camera"], fps, res["joint_names"])
    assert scores[60.0]["vel_err_m_s"] < 1.2 * scores[30.0]["vel_err_m_s"]
    assert scores[60.0]["jitter_ratio"] < 1.2
