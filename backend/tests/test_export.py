"""Export: BVH read back with the `bvh` parser (FK of its channels = the track's joints), GLB read
back with pygltflib, CSV and JSON of joints, and the `physmotion export` command."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from physmotion.bench.synth import make_clip
from physmotion.cli import main as cli_main
from physmotion.io import export
from physmotion.physics.optimize import config_for_budget
from physmotion.reconstruct import reconstruct

TINY = dict(window_frames=8, overlap_frames=3, popsize=6, iterations=3)
# result joints that sit at a link origin -> that link
AT_LINK = {
    "pelvis": "pelvis",
    "l_hip": "l_thigh",
    "r_hip": "r_thigh",
    "l_knee": "l_shin",
    "r_knee": "r_shin",
    "l_ankle": "l_foot",
    "r_ankle": "r_foot",
    "l_shoulder": "l_upper_arm",
    "r_shoulder": "r_upper_arm",
    "l_elbow": "l_forearm",
    "r_elbow": "r_forearm",
    "l_wrist": "l_hand",
    "r_wrist": "r_hand",
    "neck": "neck",
    "spine": "abdomen",
    "chest": "chest",
    "l_toe": "l_toes",
    "r_toe": "r_toes",
}


@pytest.fixture(scope="module")
def result():
    det, _ = make_clip("walk", max_frames=14)
    return reconstruct(det, executor="inline", optimize=config_for_budget("fast", **TINY))


def bvh_positions(text: str, scale: float = 100.0) -> dict:
    """World positions (metres) per joint per frame, by FK over the parsed BVH channels."""
    from bvh import Bvh

    m = Bvh(text)
    names = m.get_joints_names()
    pos = {}
    for f in range(m.nframes):
        R, p = {}, {}
        for n in names:
            chans = m.joint_channels(n)
            vals = m.frame_joint_channels(f, n, chans)
            rot = Rotation.identity()
            for c, v in zip(chans, vals):
                if c.endswith("rotation"):
                    rot = rot * Rotation.from_euler(c[0].lower(), v, degrees=True)
            off = np.array(m.joint_offset(n), dtype=float)
            parent = m.joint_parent(n)
            if parent is None:
                p[n] = np.array([vals[chans.index(a)] for a in ("Xposition", "Yposition", "Zposition")], dtype=float)
                R[n] = rot
            else:
                pn = parent.name
                p[n] = p[pn] + R[pn].apply(off)
                R[n] = R[pn] * rot
            pos.setdefault(n, []).append(p[n] / scale)
    return {n: np.array(v) for n, v in pos.items()}


@pytest.mark.parametrize("track", ["physics", "kinematic"])
def test_bvh_read_back_gives_the_tracks_joint_positions(result, track):
    text = export.bvh_text(result, track)
    pos = bvh_positions(text)
    t = result["tracks"][track]
    joints = np.asarray(t["joints_world"])
    names = result["joint_names"]
    assert len(pos["pelvis"]) == len(joints)
    for jn, link in AT_LINK.items():
        err = np.abs(pos[link] - joints[:, names.index(jn)]).max()
        assert err < 2e-4, f"{jn}: BVH FK differs from joints_world by {err * 1000:.2f} mm"


def test_bvh_frame_time_and_count(result):
    from bvh import Bvh

    m = Bvh(export.bvh_text(result))
    assert m.nframes == len(result["tracks"]["physics"]["joints_world"])
    assert m.frame_time == pytest.approx(1.0 / result["fps"], rel=1e-6)
    assert len(m.get_joints_names()) == len(result["body"]["links"])


def test_glb_parses_and_animates_every_link(result):
    import pygltflib

    data = export.glb_bytes(result)
    assert data[:4] == b"glTF" and struct.unpack("<I", data[8:12])[0] == len(data)
    g = pygltflib.GLTF2.load_from_bytes(data)
    assert len(g.nodes) == len(result["body"]["links"])
    anim = g.animations[0]
    targets = {(c.target.node, c.target.path) for c in anim.channels}
    assert (0, "translation") in targets and all((i, "rotation") in targets for i in range(len(g.nodes)))
    blob = g.binary_blob()
    acc = g.accessors[anim.samplers[0].output]  # root translation
    view = g.bufferViews[acc.bufferView]
    arr = np.frombuffer(blob[view.byteOffset : view.byteOffset + view.byteLength], dtype="<f4").reshape(-1, 3)
    assert np.allclose(arr, result["tracks"]["physics"]["root_pos_world"], atol=1e-5)
    times = g.accessors[anim.samplers[0].input]
    assert times.count == len(arr) and times.min[0] == 0.0


def test_csv_and_json_of_joints(result):
    rows = export.joints_csv(result).strip().splitlines()
    header = rows[0].split(",")
    assert header[:2] == ["frame", "time_s"] and len(header) == 2 + 3 * len(result["joint_names"])
    first = np.array(rows[1].split(",")[2:], dtype=float).reshape(-1, 3)
    assert np.allclose(first, result["tracks"]["physics"]["joints_world"][0], atol=1e-5)
    doc = export.joints_json(result, "kinematic")
    assert doc["track"] == "kinematic" and len(doc["frames"]) == len(doc["joints_world"])


def test_missing_track_says_what_to_do(result):
    kin_only = {**result, "tracks": {"kinematic": result["tracks"]["kinematic"]}}
    with pytest.raises(export.ExportError, match="no 'physics' track"):
        export.bvh_text(kin_only, "physics")
    with pytest.raises(export.ExportError, match="unknown export format"):
        export.export_bytes(result, "fbx")


@pytest.mark.parametrize("fmt", export.FORMATS)
def test_cli_export_writes_each_format(result, tmp_path, fmt):
    src = tmp_path / "result.json"
    src.write_text(json.dumps(result))
    out = tmp_path / f"motion.{fmt}"
    assert cli_main(["export", str(src), "--format", fmt, "-o", str(out)]) == 0
    assert out.read_bytes() == export.export_bytes(result, fmt)


def test_cli_export_rejects_a_file_that_is_not_a_result(tmp_path, capsys):
    src = tmp_path / "x.json"
    src.write_text("{}")
    assert cli_main(["export", str(src), "--format", "bvh", "-o", str(tmp_path / "o.bvh")]) == 2
    assert "error" in capsys.readouterr().err
