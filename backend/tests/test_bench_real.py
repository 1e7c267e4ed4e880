"""The real-video suite: the lab calibration, robust triangulation, the joint mapping, one real case."""

import copy
import json
import shutil

import numpy as np
import pytest

from physmotion.bench import real as br
from physmotion.bench import suite as bench
from physmotion.bench.triangulate import (
    CalibrationError,
    _rotvec_matrix,
    distort,
    fill_and_smooth,
    fix_mirrors,
    fix_swaps,
    read_qualisys,
    refine_rotations,
    reject_spikes,
    stranger_views,
    triangulate_robust,
    undistort,
)
from physmotion.body.skeleton import load_skeleton
from physmotion.cli import build_parser

CALIB = br.SAMPLE_DIR / br.CALIBRATION


@pytest.fixture(scope="module")
def cams():
    return read_qualisys(CALIB)


@pytest.fixture(scope="module")
def footage():
    return br.load_footage()


# --- calibration -----------------------------------------------------------------------------


def test_the_lab_calibration_reads_as_documented(cams):
    assert list(cams) == list(br.VIEWS)
    c1 = cams["cam01"]
    assert c1.size == (1088, 1920)
    assert c1.K[0, 0] == pytest.approx(107599.671875 / 64) and c1.K[1, 2] == pytest.approx(60680.792969 / 64)
    assert c1.centre_m == pytest.approx([1.4602, -1.9092, 1.8965], abs=1e-4)
    assert cams["cam03"].centre_m == pytest.approx([-3.2169, 2.2312, 2.0882], abs=1e-4)
    assert c1.dist[0] == pytest.approx(-0.046183 / 64)
    for c in cams.values():
        assert np.allclose(c.R @ c.R.T, np.eye(3), atol=1e-9) and np.linalg.det(c.R) == pytest.approx(1.0)
        p = c.to_camera(np.zeros(3))  # the world origin, on the walkway, is in front of every camera and in its image
        uv = c.project(np.zeros(3))
        assert p[2] > 2.0 and 0 < uv[0] < c.size[0] and 0 < uv[1] < c.size[1]
        assert c.ground()["normal"][1] < -0.8  # the floor's up normal points up in the image (-y)


def test_distortion_round_trip(cams):
    x = np.random.default_rng(0).uniform(-0.4, 0.4, (50, 2))
    d = cams["cam02"].dist
    assert np.abs(distort(x, d) - x).max() > 1e-5  # there is some distortion...
    assert undistort(distort(x, d), d) == pytest.approx(x, abs=1e-10)  # ...and it is undone


def test_triangulated_points_reproject_within_a_few_pixels_after_refinement(cams, footage):
    """The woman's landmarks seen well by all four views: with the file's rotations some view is
    20-40 px off (median); with each camera's rotation refined against the others every view is
    within 13 px (the detector's own spread between views)."""
    uv, sc = br._stack(footage.people["woman"], list(br.VIEWS))
    pts, s = br._flat(uv), br._flat(sc)
    ok = (s > 0.8).all(1)
    err = lambda cs: np.median(triangulate_robust(cs, pts[ok], s[ok], max_err_px=1e9).err_px, axis=0)
    before, after = err([cams[v] for v in br.VIEWS]), err([footage.cams[v] for v in br.VIEWS])
    assert before.max() > 30 and after.max() < 13
    rep = footage.refinement
    assert all(0.1 < d < 3.0 for d in rep["correction_deg"].values())
    assert rep["median_px_after"]["cam01"] < rep["median_px_before"]["cam01"] - 5


def test_calibration_errors_say_what_and_how(tmp_path):
    with pytest.raises(CalibrationError, match="no such file"):
        read_qualisys(tmp_path / "Calib.qca.txt")
    (tmp_path / "a.txt").write_text("not xml <")
    with pytest.raises(CalibrationError, match="not XML"):
        read_qualisys(tmp_path / "a.txt")
    (tmp_path / "b.txt").write_text("<calibration><cameras/></calibration>")
    with pytest.raises(CalibrationError, match="no <camera>"):
        read_qualisys(tmp_path / "b.txt")
    (tmp_path / "c.txt").write_text(CALIB.read_text().replace(' r11="0.5536380477336265"', ""))
    with pytest.raises(CalibrationError, match="cam01.*lacks r11"):
        read_qualisys(tmp_path / "c.txt")


def test_a_missing_view_or_a_wrong_calibration_is_a_clear_error(tmp_path):
    shutil.copy(CALIB, tmp_path / br.CALIBRATION)
    with pytest.raises(br.RealBenchError, match="cam01_man.detections.json: no such file.*--redetect"):
        br.load_cached(tmp_path, "man")
    (tmp_path / br.CALIBRATION).write_text(CALIB.read_text().replace('serial="cam04"', 'serial="cam09"'))
    with pytest.raises(br.RealBenchError, match="no camera cam04"):
        br.load_cameras(tmp_path)
    (tmp_path / br.CALIBRATION).write_text(CALIB.read_text())
    doc = {"image_size": [1920, 1080]}
    with pytest.raises(br.RealBenchError, match="calibrated for 1088x1920.*1920x1080"):
        br.load_cameras(tmp_path, docs={"cam02": doc})


# --- triangulation on synthetic points -------------------------------------------------------


def _synthetic(cams, T=20, seed=0):
    """Two arms' points (a left/right pair each) moving in front of the lab's cameras, projected."""
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None]
    base = np.array([[0.2, 0.0, 1.2], [-0.2, 0.0, 1.2], [0.3, 0.1, 0.9], [-0.3, 0.1, 0.9]])  # l, r, l, r
    X = base[None] + 0.01 * t[..., None] * np.array([1.0, 0.5, 0.0])
    order = [cams[v] for v in br.VIEWS]
    uv = np.stack([c.project(X) for c in order], 1) + rng.normal(0, 0.5, (T, 4, 4, 2))  # (T, V, K, 2)
    return order, X, uv, np.ones((T, 4, 4))


def test_a_swapped_view_is_repaired_and_an_outlier_view_rejected(cams):
    order, X, uv, sc = _synthetic(cams)
    pairs = [(0, 1), (2, 3)]
    bad = uv.copy()
    bad[5:9, 2, [0, 1]] = uv[5:9, 2, [1, 0]]  # cam03 confuses the first pair's left and right in frames 5-8
    bad[3, 1, 3] += [80.0, -40.0]  # cam02 puts point 3 of frame 3 far off
    fixed, score, swapped = fix_swaps(order, bad, sc, pairs)
    assert swapped[5:9, 2, 0].all() and swapped.sum() == 4  # exactly those, nothing else
    assert fixed[5:9, 2] == pytest.approx(uv[5:9, 2])
    flat = br._flat(fixed)
    tri = triangulate_robust(order, flat, br._flat(score), max_err_px=15.0)
    K = X.shape[1]
    assert tri.rejected[3 * K + 3].tolist() == [False, True, False, False] and tri.rejected.sum() == 1
    assert np.abs(tri.X.reshape(X.shape) - X).max() < 0.01  # every point within 1 cm
    plain = triangulate_robust(order, br._flat(bad), br._flat(sc), max_err_px=1e9)
    assert np.abs(plain.X.reshape(X.shape) - X).max() > 0.03  # without the repairs, some are not


def test_most_views_swapped_gives_a_mirror_that_the_motion_undoes(cams):
    order, X, uv, sc = _synthetic(cams)
    bad = uv.copy()
    for v in (1, 2, 3):  # three of four views confuse the first pair in frames 10-14
        bad[10:15, v, [0, 1]] = uv[10:15, v, [1, 0]]
    fixed, score, _ = fix_swaps(order, bad, sc, [(0, 1), (2, 3)])
    tri = triangulate_robust(order, br._flat(fixed), br._flat(score), max_err_px=15.0)
    Xt = tri.X.reshape(X.shape)
    assert np.abs(Xt[10:15, 0] - X[10:15, 1]).max() < 0.01  # consistent, but mirrored
    Xm, mirrored = fix_mirrors(Xt, [(0, 1), (2, 3)])
    assert mirrored[10:15, 0].all() and mirrored.sum() == 5
    assert np.abs(Xm - X).max() < 0.01


def test_someone_elses_detection_in_a_view_is_found(cams):
    order, X, uv, sc = _synthetic(cams)
    other = np.stack([c.project(X + [1.0, 0.8, 0.0]) for c in order], 1)
    uv[12:, 3] = other[12:, 3]  # cam04 follows someone else from frame 12
    strangers = stranger_views(order, uv, sc, [0, 1, 2, 3])
    assert strangers[12:, 3].all() and strangers.sum() == len(X) - 12


def test_refinement_recovers_a_turned_camera(cams):
    order = [cams[v] for v in br.VIEWS]
    rng = np.random.default_rng(1)
    X = rng.uniform([-1, -1, 0], [1, 1, 1.8], (400, 3))
    uv = np.stack([c.project(X) for c in order], 1)
    turned = list(order)
    turned[2] = order[2].with_rotation(_rotvec_matrix(np.radians([0.8, -0.5, 0.3])) @ order[2].R)
    refined, rep = refine_rotations(turned, uv, np.ones(uv.shape[:2]))
    assert rep["median_px_before"]["cam03"] > 5 and max(rep["median_px_after"].values()) < 1.0
    assert rep["correction_deg"]["cam03"] > 0.8


def test_smoothing_fills_short_gaps_and_drops_spikes():
    t = np.arange(60) / 60.0
    X = np.stack([np.sin(t), np.cos(t), t], -1)[:, None].repeat(2, 1)  # (60, 2, 3)
    X[20, 0] += [0.3, 0.0, 0.0]  # a spike
    X[30:35, 1] = np.nan  # a short gap
    X[40:55, 1] = np.nan  # a long one
    clean, spikes = reject_spikes(X)
    assert spikes[20, 0] and spikes.sum() == 1
    out = fill_and_smooth(clean, 60.0)
    assert np.isfinite(out[30:35, 1]).all() and np.isnan(out[40:55, 1]).all()
    assert np.abs(out[20, 0] - [np.sin(t[20]), np.cos(t[20]), t[20]]).max() < 0.005


# --- the joint mapping ----------------------------------------------------------------------


def test_joints_are_mapped_by_name():
    sk = load_skeleton()
    assert set(br.SCORED_JOINTS) <= set(sk.result_joints)
    assert set(br.LANDMARKS) <= {pt for _, pt in sk.layouts[br.LAYOUT]}
    X = np.random.default_rng(2).normal(size=(3, len(br.LANDMARKS), 3))
    J = br.scored_joints(X)
    L = br.LANDMARKS
    names = list(br.SCORED_JOINTS)
    assert J[:, names.index("pelvis")] == pytest.approx((X[:, L.index("l_hip")] + X[:, L.index("r_hip")]) / 2)
    assert J[:, names.index("head")] == pytest.approx((X[:, L.index("l_ear")] + X[:, L.index("r_ear")]) / 2)
    assert J[:, names.index("r_elbow")] == pytest.approx(X[:, L.index("r_elbow")])
    assert len(names) == 12 and not {"neck", "l_toe", "l_wrist"} & set(names)


def test_the_truth_is_in_the_held_out_camera_and_above_its_floor(cams):
    X = np.random.default_rng(3).uniform(0.0, 1.5, (4, len(br.LANDMARKS), 3))
    cam = cams["cam02"]
    gt = br.truth_for_camera(X, cam, floor_z_m=0.05)
    J = br.scored_joints(X)
    assert gt["joints_cam"] == pytest.approx(J @ cam.R.T + cam.t)
    assert gt["joints_world"][..., 1] == pytest.approx(J[..., 2] - 0.05)  # y up, from the surface at z = 5 cm
    feet_z = np.stack([X[:, br.LANDMARKS.index(lm), 2] for lm in br.FEET.values()], 1)
    assert gt["lowest_point_world"][:, 1] == pytest.approx(feet_z.min(1) - 0.05)
    assert gt["feet"]["l_toe"][:, 1] == pytest.approx(X[:, br.LANDMARKS.index("l_big_toe"), 2] - 0.05)
    n, p = np.array(gt["ground"]["normal"]), np.array(gt["ground"]["point"])
    assert n @ (cam.to_camera(np.array([0.3, -0.2, 0.05])) - p) == pytest.approx(
        0.0, abs=1e-9
    )  # the surface in the camera


def test_a_result_equal_to_the_truth_scores_zero(footage):
    case = br.prepare_case(footage, "cam02", "woman", max_frames=20)
    names = list(load_skeleton().result_joints)
    T = len(case.scored)
    full = {n: np.zeros((T, 3)) for n in names}
    for j, n in enumerate(br.SCORED_JOINTS):
        full[n] = case.truth["joints_cam"][:, j]
    cam = np.stack([full[n] for n in names], 1)
    world = np.stack([full[n] for n in names], 1)
    world[:, [names.index(n) for n in br.SCORED_JOINTS]] = case.truth["joints_world"]
    result = {
        "camera": case.detections["camera"],
        "fps": 60.0,
        "joint_names": names,
        "tracks": {
            "kinematic": {"joints_cam": cam, "joints_world": world},
            "physics": {"joints_cam": cam + [0.01, 0, 0], "joints_world": world, "frames": list(range(T))},
        },
    }
    scores = br.score_case(case, result)
    k, p = scores["kinematic"], scores["physics"]
    assert k["joints"] == len(br.SCORED_JOINTS) and k["frames"] == int(case.scored.sum())
    assert k["mpjpe_g_mm"] == pytest.approx(0.0, abs=1e-6) and k["vel_err_m_s"] == pytest.approx(0.0, abs=1e-6)
    assert p["mpjpe_g_mm"] == pytest.approx(10.0) and p["mpjpe_pa_mm"] == pytest.approx(0.0, abs=1e-6)


def test_the_held_out_view_losing_its_subject_ends_the_case(footage):
    """From frame 40 the held-out detections are the other person's: the case stops there."""
    fo = copy.copy(footage)
    fo.people = {p: dict(d) for p, d in footage.people.items()}
    doc = copy.deepcopy(footage.people["woman"]["cam02"])
    doc["frames"][40:] = footage.people["man"]["cam02"]["frames"][40:]
    fo.people["woman"]["cam02"] = doc
    start = br.prepare_case(footage, "cam02", "woman").frames[0]
    assert start < 5  # the truth starts where the other views all see her torso
    case = br.prepare_case(fo, "cam02", "woman")
    assert case.frames == (start, 40) and len(case.detections["frames"]) == 40 - start
    assert case.detections["camera"]["fx"] == pytest.approx(footage.cams["cam02"].K[0, 0])


def test_the_pseudo_truths_quality_is_reported(footage):
    case = br.prepare_case(footage, "cam04", "woman")
    q = case.quality
    assert set(q["reprojection_px"]) == set(br.VIEWS)
    assert all(q["reprojection_px"][v]["median"] < 12 for v in ("cam01", "cam02", "cam03"))
    assert q["limb_spread_mean_pct"] < 10 and 0 <= q["outlier_view_pct"] < 60
    assert case.floor["on"] == "calibrated floor" and abs(case.floor["lowest_foot_still_cm"]) < 3
    man = br.prepare_case(footage, "cam03", "man")
    assert man.floor["on"] == "raised surface" and man.floor["ground_z_cm"] > 3  # he is on the walkway


def test_shared_detections_are_set_aside(footage):
    """Where a view's subject lock went over to the other person (here the man's cam01 detections
    made the woman's from frame 90), both people's detections there are set aside; elsewhere not.
    Today's lock holds the man through the crossing, so the cached footage shares only a frame."""
    c1 = br.VIEWS.index("cam01")
    people = {p: dict(d) for p, d in footage.people.items()}
    man = copy.deepcopy(people["man"]["cam01"])
    man["frames"][90:] = copy.deepcopy(people["woman"]["cam01"]["frames"][90:])
    people["man"]["cam01"] = man
    sh = br.shared_detections(people, list(br.VIEWS))
    assert sh["man"][90:, c1].all() and sh["woman"][90:, c1].all() and not sh["man"][:60, c1].any()
    assert footage.shared["man"][:, c1].sum() <= 1 and not footage.shared["man"][:60].any()


# --- cases and the command line -------------------------------------------------------------


def test_cases_and_suites_from_the_command_line():
    assert br.parse_cases("cam01:man") == [("cam01", "man")]
    assert br.parse_cases("cam02,woman") == [
        ("cam02", "man"),
        ("cam02", "woman"),
        ("cam01", "woman"),
        ("cam03", "woman"),
        ("cam04", "woman"),
    ]
    assert len(br.parse_cases(None)) == 8
    with pytest.raises(ValueError, match="cam09"):
        br.parse_cases("cam09:man")
    assert bench.resolve_suite(None, None) == ("iid", "default")
    assert bench.resolve_suite(None, "detector") == ("detector", "detector")
    assert bench.resolve_suite("detector", None) == ("detector", "detector")
    assert bench.resolve_suite("iid", "none") == ("iid", "none")
    with pytest.raises(ValueError, match="disagree"):
        bench.resolve_suite("iid", "detector")
    with pytest.raises(ValueError, match="synthetic"):
        bench.resolve_suite("real", "default")
    parse = lambda *a: build_parser("bench").parse_args(["bench", *a])
    assert bench.main(parse("--suite", "real", "--cases", "cam09:man")) == 2
    assert bench.main(parse("--suite", "iid", "--noise", "detector")) == 2
    assert bench.main(parse("--suite", "real", "--optimize", '{"itterations": 2}')) == 2


def test_one_real_case_end_to_end(tmp_path, footage):
    """cam02's view of the woman, the first 10 frames, a tiny budget: the real detector's cached
    landmarks, real pybullet; both tracks scored, in the report and its markdown."""
    report = br.run_real(
        [("cam02", "woman")],
        out_dir=tmp_path,
        max_frames=10,
        workers=1,
        optimize={"iterations": 2, "popsize": 4},
        save_results=True,
        footage=footage,
    )
    rec = report["clips"][0]
    assert rec["error"] is None, rec.get("traceback")
    start = br.prepare_case(footage, "cam02", "woman").frames[0]
    assert rec["case"]["frames"] == [start, start + 10] and rec["frames"] == 10
    for track in ("kinematic", "physics"):
        m = rec["tracks"][track]
        assert m["joints"] == len(br.SCORED_JOINTS)
        assert 20 < m["mpjpe_pa_mm"] < 200 and m["mpjpe_g_mm"] < 1000 and m["err_2d_px"] < 60
    saved = json.loads((tmp_path / "cam02_woman.detections.json").read_text())
    assert saved["camera"]["estimated"] is False and len(saved["frames"]) == 10
    result = json.loads((tmp_path / "cam02_woman.result.json").read_text())
    assert result["camera"]["fx"] == pytest.approx(saved["camera"]["fx"])  # the calibrated intrinsics were used
    md = (tmp_path / "bench.md").read_text()
    assert "| cam02:woman | physics |" in md and "| **mean ± sd** | kinematic |" in md and "| cam03 |" in md
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["suite"] == "real" and data["config"]["optimize"] == {"iterations": 2, "popsize": 4}
    assert 5 < data["truth_agreement"]["woman"]["mpjpe_mm"] < 40 and "differ by" in md


def test_known_ground_is_the_surface_the_person_stands_on(tmp_path, footage):
    """--known-ground hands the reconstruction the calibrated floor in the held-out camera, raised to
    the walkway's top for the man; without it, no ground."""
    seen = []

    def stand_in(det, budget, workers, ground, seed):
        seen.append(ground)
        raise RuntimeError("stand-in: stop after the call")

    for known in (True, False):
        rec = br.run_case(footage, "cam04", "man", known_ground=known, max_frames=5, reconstruct=stand_in)
        assert "stand-in" in rec["error"]
    g, cam = seen[0], footage.cams["cam04"]
    assert g["normal"] == pytest.approx((cam.R @ [0, 0, 1]).tolist())
    h = footage.floors["man"]["ground_z_cm"] / 100
    assert h > 0.03 and np.array(g["point"]) == pytest.approx(cam.to_camera(np.array([0.0, 0.0, h])))
    assert seen[1] is None
