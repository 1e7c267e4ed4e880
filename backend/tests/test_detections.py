"""Reading detections: arrays, every bad input's error, gaps (bridged or cutting pieces), the trim, the camera prior."""

import json
import math

import numpy as np
import pytest

from physmotion.body.skeleton import load_skeleton
from physmotion.io.observations import MAX_GAP_S, estimate_camera, find_pieces, load_detections, max_gap_frames
from physmotion.io.schema import SchemaError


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
    assert (det.scores[10:13] == 0).all()  # no image weight
    assert det.gaps == [(10, 12, True)] and det.pieces == [(0, 39)]


def test_gaps_at_the_ends_hold_the_nearest_frame(synthetic_detections):
    before = load_detections(synthetic_detections)
    _blank(synthetic_detections, [0, 1, 38, 39])
    det = load_detections(synthetic_detections)
    assert np.allclose(det.keypoints[0], before.keypoints[2]) and np.allclose(det.keypoints[39], before.keypoints[37])
    assert det.interpolated.sum() == 4 and (det.scores[0] == 0).all()
    assert det.gaps == [(0, 1, True), (38, 39, True)] and det.pieces == [(0, 39)]


def _long_doc(doc, T):
    """`doc` with its frames repeated back and forth to T frames (a longer clip for long gaps)."""
    frames = doc["frames"]
    cycle = frames + frames[-2:0:-1]
    doc["frames"] = [json.loads(json.dumps(cycle[t % len(cycle)])) for t in range(T)]
    return doc


@pytest.mark.parametrize("n, bridged", [(3, True), (20, True), (200, False)])
def test_gaps_of_3_20_and_200_frames(synthetic_detections, n, bridged):
    """At 30 fps and the default 1 s, gaps of 3 and 20 frames are bridged (one piece through them),
    200 frames cut the video into two pieces that leave the gap out; nothing is refused."""
    doc = _long_doc(synthetic_detections, 300)
    a = 50
    _blank(doc, range(a, a + n))
    det = load_detections(doc)
    assert det.max_gap_frames == max_gap_frames(MAX_GAP_S, 30.0) == 30
    assert det.gaps == [(a, a + n - 1, bridged)]
    assert (
        not det.frame_valid[a : a + n].any()
        and det.interpolated[a : a + n].all()
        and (det.scores[a : a + n] == 0).all()
    )
    if bridged:
        assert det.pieces == [(0, 299)] and det.in_piece.all()
    else:
        assert det.pieces == [(0, a - 1), (a + n, 299)]
        assert not det.in_piece[a : a + n].any() and det.in_piece.sum() == 300 - n


def test_max_gap_is_a_setting(synthetic_detections):
    _blank(synthetic_detections, range(15, 24))  # 9 frames, 0.3 s
    assert load_detections(synthetic_detections).pieces == [(0, 39)]
    det = load_detections(synthetic_detections, max_gap_s=0.2)  # 6 frames at 30 fps
    assert det.pieces == [(0, 14), (24, 39)] and det.gaps == [(15, 23, False)]
    assert load_detections(synthetic_detections, max_gap_s=0).pieces == [(0, 14), (24, 39)]
    with pytest.raises(SchemaError, match="max_gap_s") as e:
        load_detections(synthetic_detections, max_gap_s=-1)
    assert e.value.field == "max_gap_s"


def test_long_gaps_at_the_ends_and_lone_frames():
    valid = np.ones(100, dtype=bool)
    valid[:40] = False  # the person walks in late
    valid[41:60] = False  # ... one lone detection before that (a flicker): no piece
    valid[90:] = False  # and out early
    gaps, pieces = find_pieces(valid, 8)
    assert pieces == [(60, 89)]
    assert gaps == [(0, 59, False), (90, 99, False)]
    assert find_pieces(np.ones(5, dtype=bool), 0) == ([], [(0, 4)])


def test_only_single_frames_is_an_error(synthetic_detections):
    _blank(synthetic_detections, [t for t in range(40) if t not in (5, 30)])
    with pytest.raises(SchemaError, match="only in single frames.*5, 30") as e:
        load_detections(synthetic_detections, max_gap_s=0.5)
    assert e.value.field == "frames"


def test_trim(synthetic_detections):
    det = load_detections(synthetic_detections, trim=(5, 20))
    assert det.pieces == [(5, 20)] and det.trim == (5, 20) and det.in_piece.sum() == 16
    _blank(synthetic_detections, range(10, 30))
    det = load_detections(synthetic_detections, max_gap_s=0.5, trim=[5, 35])
    assert det.pieces == [(5, 9), (30, 35)]
    for bad, match in [
        ((20, 10), "first <= last"),
        ((0, 40), "<= 39"),
        ((-1, 3), "<= 39"),
        ((1.5, 3), "first <= last"),
        ("0-3", "first <= last"),
        ((12, 25), "no person in frames 12..25"),
    ]:
        with pytest.raises(SchemaError, match=match) as e:
            load_detections(synthetic_detections, max_gap_s=0.5, trim=bad)
        assert e.value.field == "trim"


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
