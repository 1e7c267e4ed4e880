"""Gaps with no person end to end: a bridged gap is reconstructed through (no image weight, the
kinematic track interpolates, the physics simulates it, the result marks it), a long gap cuts the
video into pieces reconstructed separately, the trim, the result schema of the coverage, export."""

import copy
import json

import numpy as np
import pytest

from physmotion.bench.synth import make_clip
from physmotion.io import schema
from physmotion.io.export import bvh_text, export_bytes, glb_bytes, joints_csv
from physmotion.io.observations import load_detections
from physmotion.kinematic.fit import KinematicConfig, fit_kinematic
from physmotion.physics import losses
from physmotion.physics.optimize import config_for_budget
from physmotion.reconstruct import Reconstruction, reconstruct

TINY = dict(window_frames=8, overlap_frames=3, popsize=6, iterations=3)
GAP = list(range(12, 27))  # 15 frames, 0.5 s at 30 fps


def _blank(doc, frames):
    for t in frames:
        for kp in doc["frames"][t]["keypoints"]:
            kp[2] = 0.0
    return doc


@pytest.fixture(scope="module")
def walk():
    return make_clip("walk", max_frames=38)


@pytest.fixture(scope="module")
def bridged(walk):
    """A reconstruct() run at a tiny budget of the walk with 15 frames blanked in the middle."""
    doc = _blank(copy.deepcopy(walk[0]), GAP)
    windows = []
    res = reconstruct(
        doc, optimize=config_for_budget("fast", **TINY), workers=0, executor="inline", on_window=windows.append
    )
    return doc, res, windows


def test_a_15_frame_gap_is_reconstructed_through_and_marked(bridged):
    doc, res, windows = bridged
    schema.validate("result", json.loads(json.dumps(res)))
    T = len(doc["frames"])
    cov = res["coverage"]
    assert cov["n_frames"] == T and cov["max_gap_frames"] == 30
    assert [i for i, o in enumerate(cov["observed"]) if not o] == GAP
    assert cov["gaps"] == [{"first": 12, "last": 26, "bridged": True}] and cov["pieces"] == [
        {"first": 0, "last": T - 1}
    ]
    assert res["kinematic_info"]["interpolated_frames"] == GAP
    # the physics simulated every frame, the gap included, in windows that run through it
    phys = res["tracks"]["physics"]
    assert phys["frames"] == list(range(T)) and "frames" not in res["tracks"]["kinematic"]
    assert any(w.start < 12 and w.end > 13 for w in windows) and any(w.start < 26 < w.end for w in windows)
    root = np.asarray(phys["root_pos_world"])
    assert np.isfinite(root).all()
    assert np.linalg.norm(np.diff(root[10:29], axis=0), axis=-1).max() < 0.1  # no jump: m per frame, walking


@pytest.mark.slow
def test_the_gap_has_no_image_weight_and_interpolated_references(walk):
    doc = _blank(copy.deepcopy(walk[0]), GAP)
    rec = Reconstruction(doc)
    prob = rec.prob
    assert (prob.det_score[GAP] == 0).all() and (prob.det_score[:12] > 0).any()
    # no reprojection pull: moving the (filled-in) keypoints of the gap's frames changes nothing
    pts = rec.kin.points_world()[:, prob.det_points]
    base = losses.reproj_term(pts[10:30], prob.det_xy[10:30], prob.det_score[10:30], prob.T_cam_world, prob.camera)
    moved = prob.det_xy[10:30].copy()
    moved[2:17] += 300.0
    assert losses.reproj_term(pts[10:30], moved, prob.det_score[10:30], prob.T_cam_world, prob.camera) == pytest.approx(
        base
    )
    # the kinematic references there run smoothly between the observed frames (the temporal term's path)
    truth = walk[1]["joints_cam"]
    err = np.linalg.norm(rec.kin.joints_cam - truth, axis=-1).mean(axis=1)
    assert err[GAP].max() < 0.15
    acc = np.linalg.norm(np.diff(prob.joints[9:30], n=2, axis=0), axis=-1).max()
    assert acc < 0.05  # m per frame^2


def test_without_a_temporal_term_the_gap_is_the_interpolation(walk):
    doc = _blank(copy.deepcopy(walk[0]), GAP)
    track = fit_kinematic(doc, KinematicConfig(variant="SO", max_iter=4, max_iter_seed=8))
    pos = track.root_pos_cam
    w = (np.arange(12, 27) - 11) / 16.0
    assert np.allclose(pos[12:27], (1 - w)[:, None] * pos[11] + w[:, None] * pos[27], atol=1e-9)
    rv = track.joint_rotvec
    assert np.allclose(rv[12:27], (1 - w)[:, None, None] * rv[11] + w[:, None, None] * rv[27], atol=1e-9)


@pytest.fixture(scope="module")
def pieces(walk):
    """The walk with a 10-frame gap and max_gap_s 0.2 s (6 frames): two pieces."""
    doc = _blank(copy.deepcopy(walk[0]), range(14, 24))
    rec = Reconstruction(doc, kinematic=KinematicConfig(max_gap_s=0.2))
    cfg = config_for_budget("fast", **TINY)
    seen = []
    windows = rec.optimize(cfg, workers=0, executor="inline", on_window=lambda w: seen.append(w))
    return rec, cfg, windows, seen, rec.result(cfg, windows, budget="fast")


def test_a_long_gap_cuts_the_video_into_pieces_reconstructed_separately(pieces):
    rec, cfg, windows, seen, res = pieces
    schema.validate("result", json.loads(json.dumps(res)))
    cov = res["coverage"]
    assert cov["pieces"] == [{"first": 0, "last": 13}, {"first": 24, "last": 37}]
    assert cov["gaps"] == [{"first": 14, "last": 23, "bridged": False}]
    kept = list(range(14)) + list(range(24, 38))
    for name in ("kinematic", "physics"):
        t = res["tracks"][name]
        assert t["frames"] == kept and len(t["joints_world"]) == len(kept) and len(t["joints_cam"]) == len(kept)
    assert len(res["tracks"]["physics"]["contacts"]) == len(kept)
    # windows never cross the gap; each piece starts its own run (video frames, numbered across the pieces)
    spans = [(w.start, w.end, w.keep_end) for w in windows]
    assert spans == rec.plan(cfg) and [w.index for w in windows] == list(range(len(windows)))
    assert all(e <= 14 or s >= 24 for s, e, _ in spans) and {s for s, _, _ in spans} >= {0, 24}
    assert [(w.start, w.end) for w in seen] == [(s, e) for s, e, _ in spans]
    assert all(w.handover.start == w.start for w in windows)
    # the second piece's physics starts from the kinematic state at its first frame
    phys = np.asarray(res["tracks"]["physics"]["root_pos_world"])
    kin = np.asarray(res["tracks"]["kinematic"]["root_pos_world"])
    assert np.linalg.norm(phys[14] - kin[14]) < 0.12
    # the metrics do not count the jump across the gap as motion
    assert res["metrics"]["physics"]["accel_mps2"] < 50 and res["metrics"]["kinematic"]["accel_mps2"] < 50
    assert res["metrics"]["timing"]["video_s"] == pytest.approx(28 / 30, abs=1e-3)


def test_pieces_replay_and_resume(pieces):
    rec, cfg, windows, _, res = pieces
    params = {w["start"]: np.array(w["params"]) for w in res["windows"]}
    again = rec.replay(cfg, params)
    assert [(w.start, w.end) for w in again] == [(w.start, w.end) for w in windows]
    assert np.allclose(again[-1].record.base_pos, windows[-1].record.base_pos, atol=1e-5)
    arr = rec.physics_arrays(again)
    assert arr["frames"] == res["tracks"]["physics"]["frames"]
    # resuming after the last window of the first piece runs the second piece only
    last_first = [w for w in windows if w.start < 14][-1]
    rest = rec.optimize(cfg, workers=0, executor="inline", after=last_first.handover)
    assert [w.start for w in rest] == [w.start for w in windows if w.start >= 24]
    # a frame range in the second piece re-optimizes only its windows there
    ranged = rec.optimize(cfg, workers=0, executor="inline", frames=(30, 33))
    assert ranged and all(w.start >= 24 for w in ranged)
    with pytest.raises(ValueError, match="pieces"):
        rec.optimize(cfg, workers=0, executor="inline", segments=2)


def test_export_of_a_result_in_pieces(pieces):
    res = pieces[-1]
    bvh = bvh_text(res)
    assert "Frames: 14\n" in bvh  # one piece (the longest; both have 14 frames: the first)
    assert "Frames: 14\n" in bvh_text(res, piece=1)
    with pytest.raises(ValueError, match="piece 2"):
        bvh_text(res, piece=2)
    glb = glb_bytes(res)
    n = int.from_bytes(glb[12:16], "little")
    doc = json.loads(glb[20 : 20 + n])
    assert [a["name"] for a in doc["animations"]] == ["piece 1", "piece 2"]
    assert doc["accessors"][doc["animations"][1]["samplers"][0]["input"]]["min"] == [pytest.approx(24 / 30)]
    rows = joints_csv(res).splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == list(range(14)) + list(range(24, 38))
    assert export_bytes(res, "json")


def test_trim(walk):
    doc = copy.deepcopy(walk[0])
    rec = Reconstruction(doc, trim=(5, 30), kinematic=KinematicConfig(variant="SO", max_iter=3, max_iter_seed=6))
    res = rec.result(config_for_budget("fast", **TINY), [])
    schema.validate("result", json.loads(json.dumps(res)))
    assert res["coverage"]["trim"] == [5, 30] and res["coverage"]["pieces"] == [{"first": 5, "last": 30}]
    assert res["tracks"]["kinematic"]["frames"] == list(range(5, 31))
    assert rec.kin.info["fitted_frames"] == 26
    assert rec.plan(config_for_budget("fast", **TINY))[0][0] == 5
    with pytest.raises(schema.SchemaError, match="trim") as e:
        Reconstruction(doc, trim=(30, 5))
    assert e.value.field == "trim"


def test_kinematic_fit_of_pieces_covers_every_frame(walk):
    doc = _blank(copy.deepcopy(walk[0]), range(14, 24))
    det = load_detections(doc, max_gap_s=0.2)
    track = fit_kinematic(det, KinematicConfig(variant="SO+T", max_iter=4, max_iter_seed=8, max_gap_s=0.2))
    assert track.n_frames == 38 and track.info["pieces"] == [[0, 13], [24, 37]]
    assert track.info["fitted_frames"] == 28 + 8  # the pieces and 8 free frames between them
    err = np.linalg.norm(track.joints_cam - walk[1]["joints_cam"], axis=-1).mean(axis=1)
    assert err[:14].max() < 0.1 and err[24:].max() < 0.1
    # outside the pieces and the free frames (14-21): the nearest fitted pose
    assert np.array_equal(track.root_pos_cam[22], track.root_pos_cam[21])
    assert np.array_equal(track.root_pos_cam[23], track.root_pos_cam[24])


def test_result_schema_of_the_coverage(bridged):
    res = json.loads(json.dumps(bridged[1]))
    schema.validate("result", res)
    old = {k: v for k, v in res.items() if k != "coverage"}
    schema.validate("result", old)  # results made before it still validate
    for bad in (
        {"observed": ["yes"]},
        {"pieces": [{"first": 0}]},
        {"gaps": [{"first": 1, "last": 2}]},
        {"trim": [3]},
        {"n_frames": 1},
    ):
        doc = copy.deepcopy(res)
        doc["coverage"].update(bad)
        with pytest.raises(schema.SchemaError, match="coverage"):
            schema.validate("result", doc)
    doc = copy.deepcopy(res)
    del doc["coverage"]["pieces"]
    with pytest.raises(schema.SchemaError, match="pieces"):
        schema.validate("result", doc)


def test_no_person_at_all_is_still_a_clear_error(walk):
    doc = _blank(copy.deepcopy(walk[0]), range(38))
    with pytest.raises(schema.SchemaError, match="no person in any of the 38 frames"):
        Reconstruction(doc)
