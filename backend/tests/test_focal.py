"""Focal length from the detections (kinematic.focal): a walking person seen by a tilted camera, the
fallbacks to the prior, and the camera record it writes."""

import math

import numpy as np
import pytest

from physmotion.body.skeleton import load_skeleton
from physmotion.io.keypoints import new_document
from physmotion.io.schema import validate
from physmotion.kinematic import focal

HEIGHTS = {"ankle": 0.08, "hip": 0.92, "shoulder": 1.42, "ear": 1.6}  # metres above the floor


def walking_doc(
    f=1000.0,
    tilt_deg=20.0,
    cam_h=2.0,
    size=(1280, 720),
    frames=90,
    noise=1.0,
    start=(-1.5, 4.0),
    end=(1.5, 8.0),
    lean_deg=focal.WALK_LEAN_DEG,
) -> dict:
    """A coco17 detections document of a person (left and right ankles, hips, shoulders, ears at fixed
    heights, leaning `lean_deg` forwards) walking in a straight line from `start` to `end` (x, z on the
    floor, metres) in front of a camera `cam_h` m up, pitched down by `tilt_deg`, focal f px, principal
    point at the image centre."""
    rng = np.random.default_rng(0)
    th = math.radians(tilt_deg)
    R = np.array([[1.0, 0.0, 0.0], [0.0, -math.cos(th), -math.sin(th)], [0.0, -math.sin(th), math.cos(th)]])
    names = [n for n, _ in load_skeleton().layouts["coco17"]]
    W, H = size
    kps = np.zeros((frames, len(names), 3))
    travel = np.array([end[0] - start[0], 0.0, end[1] - start[1]])
    forward = travel / max(float(np.linalg.norm(travel)), 1e-9) * math.tan(math.radians(lean_deg))
    for t, s in enumerate(np.linspace(0.0, 1.0, frames)):
        x, z = start[0] + (end[0] - start[0]) * s, start[1] + (end[1] - start[1]) * s
        for side, dx in (("l", 0.1), ("r", -0.1)):
            for part, h in HEIGHTS.items():
                X = np.array([x + dx, h, z]) + (h - HEIGHTS["ankle"]) * forward
                Xc = R @ (X - [0.0, cam_h, 0.0])
                u, v = f * Xc[0] / Xc[2] + W / 2, f * Xc[1] / Xc[2] + H / 2
                kps[t, names.index(f"{side}_{part}")] = [u + rng.normal(0, noise), v + rng.normal(0, noise), 0.9]
    return new_document(
        fps=30.0, image_size=size, layout="coco17", frames=[{"keypoints": k.tolist()} for k in kps], camera=None
    )


@pytest.mark.parametrize("tilt", [15.0, 30.0])
def test_recovers_the_focal_of_a_tilted_camera(tilt):
    e = focal.estimate_focal(walking_doc(tilt_deg=tilt))
    assert e.method == "vertical-vanishing-point" and e.reason == ""
    assert abs(e.fx - 1000.0) < 30.0  # 3 %
    assert e.interval[0] < 1000.0 < e.interval[1] and 0 < e.sd < 0.15 * e.fx
    assert e.evidence["upright_frames"] == 90 and abs(e.evidence["tilt_deg"] - tilt) < 1.5


def test_an_unexpected_lean_stays_inside_the_uncertainty():
    for lean in (focal.WALK_LEAN_DEG - 2.0, focal.WALK_LEAN_DEG + 2.0):
        e = focal.estimate_focal(walking_doc(lean_deg=lean))
        assert e.method == "vertical-vanishing-point" and abs(e.fx - 1000.0) < 1.5 * e.sd


def test_level_camera_falls_back_to_the_prior():
    e = focal.estimate_focal(walking_doc(tilt_deg=0.0, cam_h=1.0))
    prior = math.hypot(1280, 720)
    assert e.method == "prior" and e.fx == pytest.approx(prior) and e.reason
    assert e.interval[0] < 0.7 * prior and e.interval[1] > 1.3 * prior  # wide: 80-40 degree diagonal views


def test_too_few_upright_frames_fall_back():
    e = focal.estimate_focal(walking_doc(frames=8))
    assert e.method == "prior" and "upright" in e.reason and e.evidence["upright_frames"] == 8


def test_a_person_who_stays_in_place_falls_back():
    e = focal.estimate_focal(walking_doc(start=(0.5, 5.0), end=(0.5, 5.0)))
    assert e.method == "prior" and e.reason


def test_leaning_or_bent_bodies_are_not_upright():
    doc = walking_doc(frames=20)
    for fr in doc["frames"]:
        kp = np.array(fr["keypoints"])
        kp[[3, 4], 0] += 400.0  # ears far to the side: a body bent over
        fr["keypoints"] = kp.tolist()
    e = focal.estimate_focal(doc)
    assert e.method == "prior" and e.evidence["upright_frames"] == 0


@pytest.mark.parametrize("bad", [math.nan, -5.0, 1e7, 1.0])
def test_a_focal_out_of_range_falls_back_with_a_reason(monkeypatch, bad):
    real = focal.focal_from_chain
    monkeypatch.setattr(focal, "focal_from_chain", lambda pts, p: (bad, real(pts, p)[1]))
    monkeypatch.setattr(focal, "lean_sensitivity", lambda *a: 0.0)
    e = focal.estimate_focal(walking_doc(frames=30))
    assert e.method == "prior" and e.fx == pytest.approx(math.hypot(1280, 720)) and e.reason


def test_unknown_layout_and_no_frames_fall_back():
    doc = walking_doc(frames=12)
    assert focal.estimate_focal({**doc, "layout": "openpose18"}).method == "prior"
    assert focal.estimate_focal({**doc, "frames": []}).method == "prior"


def test_camera_record_is_valid_in_detections_and_result_schema():
    doc = walking_doc()
    for e in (focal.estimate_focal(doc), focal.estimate_focal(walking_doc(frames=8))):
        cam = e.camera(1280, 720)
        assert cam["estimated"] is True and cam["focal"]["method"] == e.method
        lo, hi = cam["focal"]["interval_px"]
        assert lo <= cam["fx"] <= hi and cam["focal"]["sd_px"] > 0
        validate("detections", {**doc, "camera": cam})


def test_estimated_camera_is_safe_on_odd_input():
    doc = walking_doc()
    kps = np.array([fr["keypoints"] for fr in doc["frames"]])
    cam = focal.estimated_camera(kps, "coco17", (1280, 720), 30.0)
    assert cam["focal"]["method"] == "vertical-vanishing-point" and abs(cam["fx"] - 1000.0) < 30.0
    for bad in (np.zeros((0, 17, 3)), np.full((20, 17, 3), np.nan), np.zeros((5, 17))):
        cam = focal.estimated_camera(bad, "coco17", (1280, 720))
        assert cam["focal"]["method"] == "prior" and cam["fx"] == pytest.approx(math.hypot(1280, 720))
    assert focal.estimated_camera(kps, "openpose18", (1280, 720))["focal"]["reason"]


# --- where the estimate is used --------------------------------------------------------------


def test_estimate_camera_uses_the_keypoints_and_a_given_fx_wins():
    from physmotion.io.observations import estimate_camera

    kps = np.array([fr["keypoints"] for fr in walking_doc()["frames"]])
    cam = estimate_camera((1280, 720), keypoints=kps, layout="coco17", fps=30.0)
    assert cam["estimated"] is True and cam["focal"]["method"] == "vertical-vanishing-point"
    assert abs(cam["fx"] - 1000.0) < 30.0 and cam["fy"] == cam["fx"] and (cam["cx"], cam["cy"]) == (640.0, 360.0)
    cam = estimate_camera((1280, 720), fx=1400.0, keypoints=kps, layout="coco17")
    assert cam["fx"] == 1400.0 and cam["estimated"] is False and "focal" not in cam


def test_a_file_without_camera_is_fitted_with_the_estimate():
    from physmotion.io.observations import load_detections
    from physmotion.kinematic.fit import _camera

    det = load_detections(walking_doc())
    assert det.camera is None
    cam = _camera(det, None)
    assert cam["estimated"] is True and cam["focal"]["method"] == "vertical-vanishing-point"
    assert abs(cam["fx"] - 1000.0) < 30.0
    cam = _camera(det, 1400.0)
    assert cam["fx"] == 1400.0 and cam["estimated"] is False and "focal" not in cam


def test_the_focal_record_round_trips_and_is_checked():
    from physmotion.io.observations import load_detections
    from physmotion.io.schema import SchemaError
    from physmotion.kinematic.fit import _camera

    doc = walking_doc()
    cam = focal.estimate_focal(doc).camera(1280, 720)
    doc["camera"] = cam
    validate("detections", doc)
    det = load_detections(doc)
    assert det.camera["focal"] == cam["focal"] and _camera(det, None)["focal"] == cam["focal"]
    over = _camera(det, 1500.0)  # a user-given fx wins, and the record of the estimate goes
    assert over["fx"] == 1500.0 and over["estimated"] is False and "focal" not in over
    with pytest.raises(SchemaError):
        validate("detections", {**doc, "camera": {**cam, "focal": {**cam["focal"], "method": "guess"}}})


def test_import_writes_the_estimated_camera(tmp_path):
    import json

    from physmotion import cli
    from physmotion.io.schema import read_json

    doc = walking_doc()
    coco = [
        {"image_id": t, "category_id": 1, "keypoints": np.ravel(fr["keypoints"]).tolist(), "score": 0.9}
        for t, fr in enumerate(doc["frames"])
    ]
    src, out = tmp_path / "results.json", tmp_path / "det.json"
    src.write_text(json.dumps(coco))
    args = ["import", str(src), "-o", str(out), "--width", "1280", "--height", "720", "--fps", "30"]
    assert cli.main(args) == 0
    cam = read_json(out, "detections")["camera"]
    assert cam["estimated"] is True and cam["focal"]["method"] == "vertical-vanishing-point"
    assert abs(cam["fx"] - 1000.0) < 30.0
    assert cli.main([*args, "--fx", "1234"]) == 0
    cam = read_json(out, "detections")["camera"]
    assert cam["fx"] == 1234.0 and cam["estimated"] is False and "focal" not in cam
