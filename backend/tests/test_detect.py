"""Detection with the real MediaPipe Pose on the first frames of the in-repo sample, and the
identity / mask / camera helpers it relies on. Nothing here mocks the detector."""

from __future__ import annotations

import json
import math
from pathlib import Path

import av
import numpy as np
import pytest
from conftest_video import SAMPLE_VIDEO, SAMPLES, write_video

from physmotion import cli
from physmotion.io.keypoints import IdentityRule, camera_prior, identity_switches, write_detections
from physmotion.io.schema import SchemaError, read_json, validate
from physmotion.video.decode import Video
from physmotion.video.detect import (
    DetectError,
    _rle,
    choose_subject,
    colour_distance,
    detect_video,
    rle_decode,
    torso_colours,
)

# On frame 0 of the sample: the subject (bare-chested man) in the middle, a woman standing at the left.
MAN_HIP_X = (300, 560)
WOMAN_BOX = (0, 260, 160, 780)


@pytest.fixture(scope="module")
def sample_doc():
    return detect_video(SAMPLE_VIDEO, max_frames=8)


def _hips(doc) -> np.ndarray:
    kp = np.array([f["keypoints"] for f in doc["frames"]])
    return kp[:, [23, 24], :2].mean(axis=1)


def test_detects_the_sample_person_offline(sample_doc):
    doc = sample_doc
    validate("detections", doc)
    assert doc["layout"] == "mediapipe33" and doc["image_size"] == [1080, 1920] and doc["fps"] == pytest.approx(60.0)
    assert len(doc["frames"]) == 8 and np.allclose(doc["timestamps_s"], np.arange(8) / 60.0, atol=1e-4)
    kp = np.array([f["keypoints"] for f in doc["frames"]])
    assert kp.shape == (8, 33, 3)
    assert (kp[..., 2] >= 0).all() and (kp[..., 2] <= 1).all() and kp[..., 2].mean() > 0.6
    hips = _hips(doc)
    assert (hips[:, 0] > MAN_HIP_X[0]).all() and (hips[:, 0] < MAN_HIP_X[1]).all()
    assert doc["source"]["identity_switches"] == [] and doc["source"]["frames_without_person"] == []


def test_world_landmarks_are_hip_centred_camera_axes(sample_doc):
    w = np.array(sample_doc["frames"][0]["world_landmarks"])
    assert w.shape == (33, 3)
    assert np.allclose(w[[23, 24]].mean(axis=0), 0.0, atol=1e-3)
    assert w[0, 1] < -0.4  # the nose is above the hips: y points down
    assert 0.2 < np.linalg.norm(w[11] - w[12]) < 0.6  # shoulder width in metres
    kp = np.array(sample_doc["frames"][0]["keypoints"])
    # the left shoulder (index 11) is right of the right shoulder in both, as x points right
    assert np.sign(w[11, 0] - w[12, 0]) == np.sign(kp[11, 0] - kp[12, 0])


def test_camera_prior_is_marked_estimated(sample_doc):
    cam = sample_doc["camera"]
    assert cam["estimated"] is True
    assert cam["fx"] == pytest.approx(math.hypot(1080, 1920)) and (cam["cx"], cam["cy"]) == (540.0, 960.0)
    assert camera_prior(1280, 720)["fx"] == pytest.approx(math.hypot(1280, 720))


def test_subject_box_follows_the_background_person():
    doc = detect_video(SAMPLE_VIDEO, max_frames=6, subject_box=WOMAN_BOX, fx=1500.0)
    hips = _hips(doc)
    assert doc["source"]["frames_without_person"] == []
    assert (hips[:, 0] < 200).all(), hips  # she stays the subject, not the man in front
    assert doc["camera"]["fx"] == 1500.0 and doc["camera"]["estimated"] is False


def test_subject_point_picks_the_person_under_it():
    img = Video(SAMPLE_VIDEO).frame(0)
    man = choose_subject(img, point=(430, 700))
    assert MAN_HIP_X[0] < man.kp[[23, 24], 0].mean() < MAN_HIP_X[1]
    woman = choose_subject(img, point=(70, 450))
    assert woman.kp[[23, 24], 0].mean() < 200
    with pytest.raises(DetectError, match="outside the 1080x1920 image"):
        choose_subject(img, point=(5000, 10))


def test_mask_is_stored_compactly():
    doc = detect_video(SAMPLE_VIDEO, max_frames=2, mask=True)
    m = doc["frames"][1]["mask"]
    assert m["size"] == [128, 72]
    on = rle_decode(m)
    assert 0.03 < on.mean() < 0.5  # the person covers part of the frame
    ys, xs = np.nonzero(on)
    assert MAN_HIP_X[0] / 15 < xs.mean() < MAN_HIP_X[1] / 15  # 1080 px -> 72 columns


def test_rle_round_trip():
    rng = np.random.default_rng(1)
    m = (rng.random((50, 40)) > 0.7).astype(np.float32)
    for mask in (m, 1.0 - m):
        r = _rle(mask, max_side=128)
        assert r["size"] == [50, 40] and sum(r["counts"]) == 2000
        assert (rle_decode(r) == (mask > 0.5)).all()


def test_frames_without_any_person_are_an_error(tmp_path):
    path = write_video(tmp_path / "empty_room.mp4", n=4, size=(160, 120))
    with pytest.raises(DetectError, match="no person detected in any of the 4 frames"):
        detect_video(path)


def test_rotated_phone_video_gives_upright_keypoints(tmp_path, sample_doc):
    """The sample stored sideways with a rotation flag detects as the upright original."""
    import av

    frames = [f.image for f in Video(SAMPLE_VIDEO).frames(0, 3, size=(270, 480))]
    path = tmp_path / "sideways.mp4"
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=60)
        s.width, s.height, s.pix_fmt = 480, 270, "yuv420p"
        s.set_display_rotation(90)  # a counter-clockwise turn makes the stored frame upright
        for img in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(np.rot90(img, -1)), format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    doc = detect_video(path)
    assert doc["image_size"] == [270, 480] and doc["source"]["rotation_deg"] == 90
    assert np.allclose(_hips(doc)[0], _hips(sample_doc)[0] / 4.0, atol=12)


# --- identity switches, on keypoint tracks ----------------------------------------------------


def _track(hips, torso=100.0, T=None):
    """(T, 33, 3) mediapipe33 keypoints: only shoulders and hips placed, around the hip centres (T, 2)."""
    hips = np.asarray(hips, dtype=float)
    kp = np.zeros((len(hips), 33, 3))
    for t, (x, y) in enumerate(hips):
        if np.isnan(x):
            continue
        kp[t, 23] = [x + 15, y, 1]
        kp[t, 24] = [x - 15, y, 1]
        kp[t, 11] = [x + 20, y - torso, 1]
        kp[t, 12] = [x - 20, y - torso, 1]
    return kp


def test_identity_switch_found_at_a_jump_and_back():
    hips = [(500 + 5 * t, 400) for t in range(20)]
    hips[10:15] = [(100, 700)] * 5  # someone else for five frames
    times = np.arange(20) / 30.0
    assert identity_switches(_track(hips), times, "mediapipe33") == [10, 15]


def test_fast_motion_and_short_gaps_are_not_switches():
    hips = [(500 + 60 * t, 400) for t in range(15)]  # 0.6 torso lengths a frame, 18 torso/s
    hips[5:8] = [(np.nan, np.nan)] * 3  # lost for three frames
    times = np.arange(15) / 30.0
    assert identity_switches(_track(hips), times, "mediapipe33") == []
    far = [(500, 400)] * 5 + [(np.nan, np.nan)] * 60 + [(1500, 400)] * 5  # back after 2 s, 10 torso away
    assert identity_switches(_track(far), np.arange(70) / 30.0, "mediapipe33") == [65]
    assert IdentityRule().allowed_jump(10.0) == IdentityRule().allowed_jump(0.5)


# --- people crossing ----------------------------------------------------------------------------

CROSSING = SAMPLES / "pose2sim_multiperson" / "cam01.mp4"
CROSSING_FIRST = 66  # frames 66-99: the man walks behind the woman standing in front (from about frame 82)


@pytest.fixture(scope="module")
def crossing_clip(tmp_path_factory) -> Path:
    """Frames 66-99 of the multi-person sample's cam01 at half size (544x960, 60 fps)."""
    path = tmp_path_factory.mktemp("crossing") / "crossing.mp4"
    frames = [f.image for f in Video(CROSSING).frames(CROSSING_FIRST, 100, size=(544, 960))]
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=60)
        s.width, s.height, s.pix_fmt = 544, 960, "yuv420p"
        for img in frames:
            for pkt in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
    return path


@pytest.mark.slow
def test_the_subject_is_kept_when_someone_crosses_in_front(crossing_clip):
    """The man (picked on the clip's first frame) passes behind the woman: from frame 84 the
    position rule alone let the lock go over to her (her hips 1.9 torso lengths from his, within
    what it allows after three frames unseen); her torso's colours keep her out. Every frame has
    the man or nobody, and the man again from frame 83 (the detector finds him with her greyed out)."""
    doc = detect_video(crossing_clip, subject=(233, 380))
    hips = _hips(doc)
    seen = np.array([f["keypoints"][23][2] > 0 for f in doc["frames"]])
    woman = np.linalg.norm(hips - [355, 660], axis=1) < 100  # she stands still at about (355, 660)
    assert not (woman & seen).any(), [CROSSING_FIRST + i for i in np.flatnonzero(woman & seen)]
    assert seen[: 82 - CROSSING_FIRST].all() and seen[84 - CROSSING_FIRST :].mean() > 0.8, seen
    assert doc["source"]["rejected_frames"], "the woman was offered and refused"


def test_torso_colours_tell_people_apart():
    img = np.zeros((200, 200, 3), np.uint8)
    img[:, :100] = (230, 180, 150)  # skin
    img[:, 100:] = (240, 240, 240)  # a white shirt
    kp = np.zeros((33, 3))
    kp[:, 2] = 1.0

    def torso(x0):
        kp[[11, 12, 23, 24], :2] = [[x0 + 80, 40], [x0 + 20, 40], [x0 + 75, 140], [x0 + 25, 140]]
        return torso_colours(img, kp)

    a, b, c = torso(0), torso(100), torso(5)
    assert a is not None and b is not None and c is not None and a.sum() == pytest.approx(1.0)
    assert colour_distance(a, b) > 0.9 and colour_distance(a, c) < 0.05
    kp[[11, 12, 23, 24], :2] = [[50, 40], [52, 40], [50, 140], [52, 140]]  # seen edge-on: no colours to compare
    assert torso_colours(img, kp) is None


# --- the command --------------------------------------------------------------------------------


def test_cli_detect_writes_a_valid_file(tmp_path, capsys):
    out = tmp_path / "det.json"
    assert cli.main(["detect", str(SAMPLE_VIDEO), "-o", str(out), "--max-frames", "3", "--quiet", "--fx", "1400"]) == 0
    doc = read_json(out, "detections")
    assert len(doc["frames"]) == 3 and doc["camera"]["fx"] == 1400.0
    assert out.stat().st_mode & 0o777 == 0o644
    assert "identity switches at none" in capsys.readouterr().out


def test_cli_detect_bad_input_leaves_nothing(tmp_path, capsys):
    bad = tmp_path / "notes.mp4"
    bad.write_text("not a video")
    out = tmp_path / "det.json"
    assert cli.main(["detect", str(bad), "-o", str(out), "--quiet"]) == 2
    assert "not a readable video" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.mp4"]


def test_write_detections_is_all_or_nothing(tmp_path):
    out = tmp_path / "det.json"
    out.write_text("old")
    with pytest.raises(SchemaError):
        write_detections(out, {"schema": "physmotion.detections/1", "fps": 30.0, "frames": []})
    assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["det.json"]
    with pytest.raises(SchemaError, match="not a finite number"):
        write_detections(
            out,
            {
                "schema": "physmotion.detections/1",
                "fps": float("nan"),
                "image_size": [2, 2],
                "layout": "coco17",
                "frames": [{"keypoints": [[0, 0, 0]] * 17}],
            },
        )
    assert json.loads(json.dumps(out.read_text())) == "old"
