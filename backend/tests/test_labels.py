"""Left/right label repair (kinematic/labels.py) on a synthetic walk with the labels exchanged."""

import numpy as np
import pytest
from conftest import make_synthetic_clip

from physmotion.bench import synth
from physmotion.io.observations import load_detections
from physmotion.kinematic.labels import mirror_groups, repair_left_right


def _exchange(doc, layout_pairs, frames):
    for t in frames:
        kp = doc["frames"][t]["keypoints"]
        wl = doc["frames"][t]["world_landmarks"]
        for i, j in layout_pairs:
            kp[i], kp[j] = kp[j], kp[i]
            if wl is not None:
                wl[i], wl[j] = wl[j], wl[i]


@pytest.mark.parametrize(
    "layout, group, left, right",
    [
        ("mediapipe33", "lower", "left_foot_index", "right_foot_index"),
        ("mediapipe33", "upper", "left_index", "right_index"),
        ("mediapipe33", "face", "mouth_left", "mouth_right"),
        ("body25", "upper", "LShoulder", "RShoulder"),
        ("coco17", "lower", "l_hip", "r_hip"),
    ],
)
def test_every_layout_pairs_its_left_and_right_points_by_name(layout, group, left, right):
    from physmotion.body.skeleton import load_skeleton

    names = [n for n, _ in load_skeleton().layouts[layout]]
    pairs = [tuple(p) for p in mirror_groups(layout)[group].tolist()]
    assert (names.index(left), names.index(right)) in pairs
    assert all(names[i] != names[j] for i, j in pairs)


def test_a_clean_walk_is_left_as_detected(synthetic_detections):
    det = load_detections(synthetic_detections)
    out, rep = repair_left_right(det)
    assert rep.n_frames == 0
    assert out is det


def test_a_flicker_and_a_mirrored_stretch_are_undone(synthetic_detections):
    det0 = load_detections(synthetic_detections)
    groups = mirror_groups(det0.layout)
    doc = synthetic_detections
    _exchange(doc, groups["upper"].tolist(), [10])  # one frame's upper body
    _exchange(doc, np.concatenate([groups["upper"], groups["lower"]]).tolist(), range(25, 40))  # the body to the end
    det, rep = repair_left_right(load_detections(doc))
    assert rep.swapped["upper"] == [10, *range(25, 40)]
    assert rep.swapped["lower"] == list(range(25, 40))
    np.testing.assert_allclose(det.keypoints, det0.keypoints)
    np.testing.assert_allclose(det.scores, det0.scores)
    np.testing.assert_allclose(det.world, det0.world)


@pytest.mark.parametrize("with_world", [True, False])
def test_shoulders_facing_against_the_hips_are_relabelled(with_world):
    """The upper body exchanged over a stretch whose ends are missing (no jump to see): the torso
    tells, from the detector's 3d landmarks or, without them, in the image."""
    doc, _ = make_synthetic_clip(with_world=with_world)
    det0 = load_detections(doc)
    _exchange(doc, mirror_groups(det0.layout)["upper"].tolist(), range(12, 30))
    for t in (11, 30):
        doc["frames"][t]["keypoints"] = [[0.0, 0.0, 0.0]] * len(doc["frames"][t]["keypoints"])
    det, rep = repair_left_right(load_detections(doc))
    assert rep.swapped["upper"] == list(range(12, 30))
    assert rep.swapped["lower"] == []


@pytest.mark.parametrize("clip", ["walk", "getup_facedown", "backflip"])
def test_a_side_view_where_left_and_right_cross_is_left_as_detected(clip):
    """Seen from the side, arms and legs pass each other in the image every step: a crossing looks
    like an exchange from one frame to the next, and the shoulder and hip vectors are short."""
    doc, _ = synth.make_clip(clip, noise="default", camera=synth.CameraSetup(azimuth_deg=90.0))
    _, rep = repair_left_right(load_detections(doc))
    assert rep.n_frames == 0, rep.swapped


def test_the_kinematic_fit_undoes_a_mirrored_stretch_and_says_where(synthetic_clip):
    """Legs and arms exchanged from frame 25: the repaired fit puts the ankles where they are, the
    fit of the labels as detected puts them on the other side; the track's info lists the frames."""
    from physmotion.body.skeleton import load_skeleton
    from physmotion.kinematic.fit import KinematicConfig, fit_kinematic

    doc, truth = synthetic_clip
    groups = mirror_groups(doc["layout"])
    _exchange(doc, np.concatenate([groups["upper"], groups["lower"]]).tolist(), range(25, 40))
    names = load_skeleton().point_names
    ankles = [names.index("l_ankle"), names.index("r_ankle")]
    err = {}
    for repair in (True, False):
        kin = fit_kinematic(doc, KinematicConfig(variant="SO", left_right_repair=repair))
        d = kin.points_cam()[25:, ankles] - truth["points_cam"][25:, ankles]
        err[repair] = float(np.linalg.norm(d, axis=-1).mean())
        if repair:
            assert kin.info["left_right_repaired"]["lower"] == list(range(25, 40))
    assert err[True] < 0.05 < err[False]
