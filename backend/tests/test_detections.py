"""Reading detections: arrays, every bad input's error, the short-gap treatment, the camera prior."""
import json
import math

import numpy as np
import pytest

from physmotion.observations import GAP_WEIGHT, MAX_GAP_FRAMES, estimate_camera, load_detections
from physmotion.schema import SchemaError
from physmotion.skeleton import load_skeleton


def _blank(doc, frames):
    for t in frames:
        for kp in doc["frames"][t]["keypoints"]:
            kp[2] = 0.0


def test_loads_arrays(synthetic_detections):
    det = load_detections(synthetic_detections)
    T, K = len(synthetic_detections["frames"]), len(synthetic_detections["frames"][0]["keypoints"])
    assert det.keypoints.shape == (T, K, 2) and det.scores.shape == (T, K) and det.world.shape == (T, K, 3)
    assert det.layout == "halpe26" and det.fps == 30.0 and det.image_size == (1280, 720)
    assert det.camera["fx"] == 1000.0 and det.camera["estimated"] is False
    assert det.frame_valid.all() and not det.interpolated.any() and det.world_valid.all()
    kp, pt = load_skeleton().layout_map("halpe26")
    assert (det.kp_idx == kp).all() and (det.pt_idx == pt).all()
    assert det.subset(slice(0, 5)).n_frames == 5


def test_reads_file(tmp_path, synthetic_detections):
    p = tmp_path / "det.json"
    p.write_text(json.dumps(synthetic_detections))
    assert load_detections(p).n_frames == len(synthetic_detections["frames"])
    assert load_detections(str(p)).n_frames == len(synthetic_detections["frames"])


def test_missing_file_and_bad_json(tmp_path):
    with pytest.raises(SchemaError, match="no such file"):
        load_detections(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(SchemaError, match="not valid JSON.*line 1"):
        load_detections(bad)


def test_schema_violation_names_field(synthetic_detections):
    del synthetic_detections["fps"]
    with pytest.raises(SchemaError, match="fps") as e:
        load_detections(synthetic_detections)
    assert "fps" in str(e.value)


def test_unknown_layout(synthetic_detections):
    synthetic_detections["layout"] = "openpose18"
    with pytest.raises(SchemaError, match=r"unknown layout 'openpose18'.*coco17.*physmotion import") as e:
        load_detections(synthetic_detections)
    assert e.value.field == "layout"


def test_wrong_keypoint_count(synthetic_detections):
    synthetic_detections["frames"][3]["keypoints"].pop()
    with pytest.raises(SchemaError, match=r"frames\[3\]\.keypoints: 25 keypoints, but layout 'halpe26' has 26") as e:
        load_detections(synthetic_detections)
    assert e.value.field == "frames[3].keypoints"


def test_wrong_landmark_count(synthetic_detections):
    synthetic_detections["frames"][4]["world_landmarks"] = synthetic_detections["frames"][4]["world_landmarks"][:10]
    with pytest.raises(SchemaError, match=r"frames\[4\]\.world_landmarks: 10 landmarks"):
        load_detections(synthetic_detections)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_coordinates(synthetic_detections, value):
    synthetic_detections["frames"][2]["keypoints"][5][0] = value
    with pytest.raises(SchemaError, match=r"frames\[2\]\.keypoints\[5\]\[0\].*not a finite number") as e:
        load_detections(synthetic_detections)
    assert e.value.field.startswith("frames[2].keypoints[5]")


def test_non_finite_in_file(tmp_path, synthetic_detections):
    synthetic_detections["frames"][1]["world_landmarks"][0][2] = math.nan
    p = tmp_path / "nan.json"
    p.write_text(json.dumps(synthetic_detections))  # Python writes NaN, which JSON readers accept
    with pytest.raises(SchemaError, match=r"nan.json: frames\[1\]\.world_landmarks\[0\]\[2\]"):
        load_detections(p)


@pytest.mark.parametrize("score", [-0.2, 1.5])
def test_scores_out_of_range(synthetic_detections, score):
    synthetic_detections["frames"][6]["keypoints"][2][2] = score
    with pytest.raises(SchemaError, match=r"frames\[6\]\.keypoints\[2\]: score .* outside \[0, 1\].*rescale"):
        load_detections(synthetic_detections)


def test_fewer_than_two_frames(synthetic_detections):
    synthetic_detections["frames"] = synthetic_detections["frames"][:1]
    with pytest.raises(SchemaError, match="at least 2 frames"):
        load_detections(synthetic_detections)


def test_no_person_anywhere(synthetic_detections):
    _blank(synthetic_detections, range(len(synthetic_detections["frames"])))
    with pytest.raises(SchemaError, match="no person in any of the 40 frames"):
        load_detections(synthetic_detections)


def test_interior_gap_is_interpolated(synthetic_detections):
    before = load_detections(synthetic_detections)
    _blank(synthetic_detections, [10, 11, 12])
    det = load_detections(synthetic_detections)
    assert det.interpolated[10:13].all() and det.interpolated.sum() == 3
    assert not det.frame_valid[10:13].any()
    for i, t in enumerate([10, 11, 12]):
        w = (i + 1) / 4.0
        expect = (1 - w) * before.keypoints[9] + w * before.keypoints[13]
        assert np.allclose(det.keypoints[t], expect)
        assert np.allclose(det.world[t], (1 - w) * before.world[9] + w * before.world[13])
    assert np.allclose(det.scores[11], GAP_WEIGHT * np.minimum(before.scores[9], before.scores[13]))


def test_gaps_at_the_ends_hold_the_nearest_frame(synthetic_detections):
    before = load_detections(synthetic_detections)
    _blank(synthetic_detections, [0, 1, 38, 39])
    det = load_detections(synthetic_detections)
    assert np.allclose(det.keypoints[0], before.keypoints[2]) and np.allclose(det.keypoints[39], before.keypoints[37])
    assert det.interpolated.sum() == 4 and (det.scores[0] <= GAP_WEIGHT).all()


def test_long_gap_is_an_error(synthetic_detections):
    n = MAX_GAP_FRAMES + 1
    _blank(synthetic_detections, range(15, 15 + n))
    with pytest.raises(SchemaError, match=rf"frames\[15\]\.\.frames\[{15 + n - 1}\]: no person in {n} consecutive.*Cut the video") as e:
        load_detections(synthetic_detections)
    assert e.value.field == "frames[15]"
    assert load_detections(synthetic_detections, max_gap=n).interpolated.sum() == n


def test_camera_prior_and_override():
    cam = estimate_camera((1280, 720))
    assert cam["fx"] == pytest.approx(math.hypot(1280, 720)) and cam["fy"] == cam["fx"]
    assert (cam["cx"], cam["cy"], cam["estimated"]) == (640.0, 360.0, True)
    cam = estimate_camera((1280, 720), fx=900.0)
    assert cam["fx"] == 900.0 and cam["estimated"] is False
    with pytest.raises(SchemaError, match="not a positive number of pixels"):
        estimate_camera((1280, 720), fx=-3.0)


def test_no_camera_in_file(synthetic_detections):
    del synthetic_detections["camera"]
    assert load_detections(synthetic_detections).camera is None
