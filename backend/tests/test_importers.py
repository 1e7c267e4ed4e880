"""`physmotion import`: each detector's format, written here as that detector writes it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest_video import write_video

from physmotion import cli
from physmotion.body.skeleton import load_skeleton
from physmotion.io.importers import KeypointImportError, Parsed, parse_input, to_document
from physmotion.io.schema import read_json

W, H, T = 640, 480, 6


def person(layout: str, t: int, x0: float = 200.0, scale: float = 1.0) -> np.ndarray:
    """(K, 3) a standing person of a layout, walking right 4 px a frame; the named joints placed."""
    names = [n for n, _ in load_skeleton().layouts[layout]]
    where = {"shoulder": 100, "hip": 220, "knee": 300, "ankle": 380, "elbow": 160, "wrist": 210}
    kp = np.zeros((len(names), 3))
    for i, n in enumerate(names):
        low = n.lower()
        side = -1 if (low.startswith(("l_", "left", "l")) and not low.startswith("lo")) else 1
        y = next((v for k, v in where.items() if k in low), 60)
        kp[i] = [x0 + 4 * t + side * 25 * scale, 100 + (y - 100) * scale, 0.9]
    return kp


def two_people(layout: str, t: int) -> list[np.ndarray]:
    """The subject (bigger, at x 200) and a smaller bystander at x 500."""
    return [person(layout, t, 500.0, 0.6), person(layout, t, 200.0, 1.0)]


def _hip_x(doc) -> np.ndarray:
    kp = np.array([f["keypoints"] for f in doc["frames"]])
    names = [n for n, _ in load_skeleton().layouts[doc["layout"]]]
    hips = [i for i, n in enumerate(names) if n.lower() in ("l_hip", "r_hip", "left_hip", "right_hip", "lhip", "rhip")]
    return kp[:, hips, 0].mean(axis=1)


def _import(tmp_path, src, *extra) -> dict:
    out = tmp_path / "det.json"
    assert (
        cli.main(["import", str(src), "-o", str(out), "--width", str(W), "--height", str(H), "--fps", "25", *extra])
        == 0
    )
    return read_json(out, "detections")


def test_coco_results_vitpose_mmpose0(tmp_path):
    doc = [
        {"image_id": t, "category_id": 1, "keypoints": p.ravel().tolist(), "score": 0.9}
        for t in range(T)
        for p in two_people("coco17", t)
    ]
    src = tmp_path / "results.json"
    src.write_text(json.dumps(doc))
    det = _import(tmp_path, src)
    assert det["layout"] == "coco17" and len(det["frames"]) == T and det["fps"] == 25.0
    assert np.allclose(_hip_x(det), 200 + 4 * np.arange(T))  # the bigger person, every frame
    assert det["camera"]["estimated"] is True


def test_alphapose_halpe26_with_file_names_as_ids(tmp_path):
    doc = [
        {
            "image_id": f"{t}.jpg",
            "category_id": 1,
            "keypoints": person("halpe26", t).ravel().tolist(),
            "score": 2.7,
            "box": [0, 0, 10, 10],
            "idx": [0],
        }
        for t in range(T)
        if t != 3
    ]
    src = tmp_path / "alphapose-results.json"
    src.write_text(json.dumps(doc))
    det = _import(tmp_path, src)
    assert det["layout"] == "halpe26" and len(det["frames"]) == T
    assert all(s == 0 for _, _, s in det["frames"][3]["keypoints"])  # the frame without a person is kept, empty


def test_mmpose1_rtmpose_predictions(tmp_path):
    doc = {
        "meta_info": {"dataset_name": "coco"},
        "instance_info": [
            {
                "frame_id": t + 1,
                "instances": [
                    {
                        "keypoints": p[:, :2].tolist(),
                        "keypoint_scores": p[:, 2].tolist(),
                        "bbox": [[0, 0, 1, 1]],
                        "bbox_score": 0.9,
                    }
                    for p in two_people("halpe26", t)
                ],
            }
            for t in range(T)
        ],
    }
    src = tmp_path / "results_clip.json"
    src.write_text(json.dumps(doc))
    det = _import(tmp_path, src)
    assert det["layout"] == "halpe26" and np.allclose(_hip_x(det), 200 + 4 * np.arange(T))


def test_yolo_pose_json_and_txt(tmp_path):
    frames = [
        [
            {
                "name": "person",
                "class": 0,
                "confidence": 0.9,
                "box": {"x1": 0, "y1": 0, "x2": 1, "y2": 1},
                "keypoints": {"x": p[:, 0].tolist(), "y": p[:, 1].tolist(), "visible": p[:, 2].tolist()},
            }
            for p in two_people("coco17", t)
        ]
        for t in range(T)
    ]
    src = tmp_path / "yolo.json"
    src.write_text(json.dumps(frames))
    assert np.allclose(_hip_x(_import(tmp_path, src)), 200 + 4 * np.arange(T))
    labels = tmp_path / "labels"
    labels.mkdir()
    for t in range(T):
        lines = []
        for p in two_people("coco17", t):
            n = p.copy()
            n[:, 0] /= W
            n[:, 1] /= H
            lines.append("0 0.5 0.5 0.2 0.6 " + " ".join(f"{v:.6f}" for v in n.ravel()))
        (labels / f"clip_{t}.txt").write_text("\n".join(lines) + "\n")
    det = _import(tmp_path, labels)
    assert np.allclose(_hip_x(det), 200 + 4 * np.arange(T), atol=0.01)


def test_coco_wholebody_becomes_halpe26(tmp_path):
    body = person("coco17", 0)
    feet = np.array(
        [[180, 400, 0.8], [170, 395, 0.8], [185, 385, 0.8], [230, 400, 0.7], [240, 395, 0.7], [225, 385, 0.7]]
    )
    kp = np.concatenate([body, feet, np.full((110, 3), [300.0, 100.0, 0.5])])
    inst = [{"keypoints": kp[:, :2].tolist(), "keypoint_scores": kp[:, 2].tolist()}]
    src = tmp_path / "rtmw.json"
    src.write_text(json.dumps([{"frame_id": t, "instances": inst} for t in range(3)]))
    det = _import(tmp_path, src)
    assert det["layout"] == "halpe26" and "WholeBody" in det["source"]["importer"]
    k = np.array(det["frames"][0]["keypoints"])
    assert np.allclose(k[:17], body) and (k[17:20, 2] == 0).all()
    assert np.allclose(k[20], feet[0]) and np.allclose(k[21], feet[3]) and np.allclose(k[25], feet[5])


def test_openpose_body25_folder(tmp_path):
    folder = tmp_path / "openpose"
    folder.mkdir()
    for t in range(T):
        people = [
            {"person_id": [-1], "pose_keypoints_2d": p.ravel().tolist(), "face_keypoints_2d": []}
            for p in two_people("body25", t)
        ]
        (folder / f"clip_{t:012d}_keypoints.json").write_text(json.dumps({"version": 1.3, "people": people}))
    det = _import(tmp_path, folder)
    assert det["layout"] == "body25" and len(det["frames"]) == T
    assert np.allclose(_hip_x(det), 200 + 4 * np.arange(T))


def test_mediapipe33_normalised_with_world(tmp_path):
    frames = []
    for t in range(T):
        p = person("mediapipe33", t)
        lms = [{"x": x / W, "y": y / H, "z": 0.0, "visibility": s} for x, y, s in p]
        world = [{"x": (x - 200) / 400, "y": (y - 220) / 400, "z": 0.1, "visibility": s} for x, y, s in p]
        frames.append({"pose_landmarks": lms, "pose_world_landmarks": world})
    frames[2] = {"pose_landmarks": []}
    src = tmp_path / "mp.json"
    src.write_text(json.dumps(frames))
    det = _import(tmp_path, src, "--fx", "700")
    assert det["layout"] == "mediapipe33" and det["camera"]["fx"] == 700.0
    hips = _hip_x(det)
    assert np.allclose(hips[[0, 1, 3]], 200 + 4 * np.array([0, 1, 3]), atol=0.01)
    w = np.array(det["frames"][0]["world_landmarks"])
    assert np.allclose(w[[23, 24]].mean(axis=0), 0.0, atol=1e-3)
    assert det["frames"][2]["world_landmarks"] is None


def test_size_and_rate_from_the_video(tmp_path):
    video = write_video(tmp_path / "clip.mp4", n=4, size=(320, 240), fps=10)
    doc = [{"image_id": t, "keypoints": person("coco17", t, 100, 0.4).ravel().tolist()} for t in range(4)]
    src = tmp_path / "r.json"
    src.write_text(json.dumps(doc))
    out = tmp_path / "det.json"
    assert cli.main(["import", str(src), "-o", str(out), "--video", str(video)]) == 0
    det = read_json(out, "detections")
    assert det["image_size"] == [320, 240] and det["fps"] == pytest.approx(10.0)


def test_subject_option_picks_the_other_person(tmp_path):
    doc = [{"image_id": t, "keypoints": p.ravel().tolist()} for t in range(T) for p in two_people("coco17", t)]
    src = tmp_path / "results.json"
    src.write_text(json.dumps(doc))
    det = _import(tmp_path, src, "--subject", "500,200")
    assert np.allclose(_hip_x(det), 500 + 4 * np.arange(T))


def test_jump_to_another_person_is_left_empty():
    frames = [[person("coco17", t)] for t in range(T)]
    frames[3] = [person("coco17", 3, x0=600.0)]  # only a stranger, far away, on frame 3
    parsed = Parsed(frames, "coco-results")
    doc = to_document(parsed, fps=30.0, width=W * 2, height=H, layout=None)
    assert doc["source"]["frames_without_person"] == [3]
    assert not any(f.get("identity_switch") for f in doc["frames"])


# --- bad input ----------------------------------------------------------------------------------


def test_bad_inputs_say_what_is_wrong(tmp_path, capsys):
    out = tmp_path / "det.json"
    cases = {
        "garbage.json": ("{not json", "not valid JSON"),
        "odd.json": (json.dumps({"hello": 1}), "unrecognised keypoints JSON"),
        "k5.json": (json.dumps([{"image_id": 0, "keypoints": [1, 2, 1] * 5}]), "5 keypoints a person"),
        "none.json": (json.dumps([{"image_id": 0, "keypoints": [0, 0, 0] * 17}]), "no frame has a person"),
        "ours.json": (
            json.dumps({"schema": "physmotion.detections/1", "frames": []}),
            "already a physmotion detections file",
        ),
    }
    for name, (text, expect) in cases.items():
        (tmp_path / name).write_text(text)
        assert (
            cli.main(
                ["import", str(tmp_path / name), "-o", str(out), "--width", "640", "--height", "480", "--fps", "30"]
            )
            == 2
        )
        assert expect in capsys.readouterr().err
    (tmp_path / "ok.json").write_text(json.dumps([{"image_id": 0, "keypoints": person("coco17", 0).ravel().tolist()}]))
    assert cli.main(["import", str(tmp_path / "ok.json"), "-o", str(out)]) == 2
    assert "--width --height --fps unknown" in capsys.readouterr().err
    assert (
        cli.main(
            [
                "import",
                str(tmp_path / "ok.json"),
                "-o",
                str(out),
                "--width",
                "640",
                "--height",
                "480",
                "--fps",
                "30",
                "--layout",
                "halpe26",
            ]
        )
        == 2
    )
    assert "--layout halpe26 has 26 keypoints but the input has 17" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(KeypointImportError, match="no such file"):
        parse_input(tmp_path / "missing.json")
